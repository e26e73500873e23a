/* The two sound geometric proofs of G_r's candidates, built once per content hash by
 * mpahrl/native.py: ``proven_free`` (free_proof.py) and ``ball_test`` (ball_test.py), sharing
 * the point-box distance. The numpy code of each is its reference.
 *
 * proven_free: the "proven collision-free" test of free_proof.py (FreeProof.proven_free, whose docstring
 * gives the argument) as one loop per candidate: a depth-first walk of the robot's cover trees
 * against the scene's distance lower bounds (obstacle_bounds.py), then of the robot geometry
 * pairs Drake checks against each other. The numpy code is the reference; this computes the same
 * numbers in the same order of operations per point, so the verdicts agree.
 *
 * Buffers (C-contiguous, float64 unless said):
 *   poses (n, 3) base x, y, yaw; P (n, K, 3), R (n, K, 3, 3): arm-chain link frames in the base
 *   frame; alive (n) uint8, in: 1 where to test, out: 1 where proven free.
 *   tree: center (M, 3), radius (M), child0 / n_child / link / group (M) int64, roots (G) int64,
 *   pairs (NP, 2) int64 root nodes.
 *   groups: gi (NG, 9) int64 [nx, ny, nz, box table offset, box list length, first other, others,
 *   member table offset, member row length]; gd (NG, 9) [window lo (3), hi (3), cell origin (3)].
 *   boxes (B, 15) [R (9, row-major), t (3), half extents (3)]; tab: box indices per cell, -1 pad.
 *   others: od (O, 17) [R (9), t (3), r, half length, centre (3)], oi (O, 3) int64 [kind, first
 *   plane, planes]; planes (E, 4) n . x + d; mem uint8: other k listed for a cell.
 *   sc: [base height, margin, reach, cell size].
 *   flags: bit 0: the base's geometries alone (roots whose link is -1; no robot pairs), bit 1: one
 *   set of link frames (P, R of candidate 0) for every candidate.
 *
 * ball_test: the "proven in collision" ball test of builder._BallTest.blocked (whose docstring gives the
 * argument) as one loop per candidate: the balls inside the arm links, turned by the candidate's
 * pan angle and base pose, against the prefilter grid's upper distance bound
 * (ObstacleDistanceGrid.distance_upper_bound) and, near an obstacle, the exact distance to the
 * window's boxes (ObstacleBoxes.distance), as ArmSpheres.any_hit. The numpy code is the
 * reference; each number is computed in the same order of operations, so the verdicts agree.
 *
 * Buffers (C-contiguous, float64 unless said):
 *   rows (n) int64: the candidate's row of C0; trig (n, 4): cos / sin of the base yaw, cos / sin
 *   of yaw + pan offset; t (n, 2): the pan axis in the world; poses (n, 3);
 *   C0 (R, S, 3): balls of each row (arm balls relative to the pan axis); link (S) int64,
 *   radius (S); order (S) int64: the balls from the gripper down (any order gives the verdict);
 *   edt (nx, ny, nz) float32; gi int64 [nx, ny, nz, box cells x, y, z, box list length, boxes];
 *   gd [grid origin (3), res, box origin (3), box cell, margin];
 *   boxes (B, 15) [R (9, row-major), t (3), half extents (3)]; tab: box indices per cell, -1 pad.
 *   hit (n) uint8, out.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#define SPHERE 0
#define CYLINDER 1
#define CAPSULE 2
#define PLANES 3
#define STACK 16384

static double box_point_distance(const double *b, const double *p)
{ /* b: [R (9, row-major), t (3), half extents (3)]; ObstacleBoxes.distance for one box */
    const double *R = b, *t = b + 9;
    double v0 = p[0] - t[0], v1 = p[1] - t[1], v2 = p[2] - t[2], q2 = 0.0;
    for (int k = 0; k < 3; ++k) {
        double q = fabs(v0 * R[k] + v1 * R[3 + k] + v2 * R[6 + k]) - b[12 + k];
        q = q > 0.0 ? q : 0.0;
        q2 += q * q;
    }
    return sqrt(q2);
}

typedef struct {
    const int64_t *gi, *tab, *oi;
    const double *gd, *boxes, *od, *planes;
    const uint8_t *mem;
    double reach, cell;
} Scene;

static void to_local(const double *Rt, const double *p, double *L)
{ /* L = R^T (p - t), as numpy's (p - t) @ R */
    const double *R = Rt, *t = Rt + 9;
    double v0 = p[0] - t[0], v1 = p[1] - t[1], v2 = p[2] - t[2];
    for (int j = 0; j < 3; ++j)
        L[j] = v0 * R[j] + v1 * R[3 + j] + v2 * R[6 + j];
}

static double shape_bound(const double *o, const int64_t *k, const double *planes, const double *L, double thr)
{
    double r = o[12], hl = o[13];
    switch (k[0]) {
    case SPHERE: {
        double a = L[0] - o[14], b = L[1] - o[15], c = L[2] - o[16];
        return sqrt(a * a + b * b + c * c) - r;
    }
    case CYLINDER: {
        double a = hypot(L[0], L[1]) - r, b = fabs(L[2]) - hl;
        return (a > 0 && b > 0) ? hypot(a, b) : (a > b ? a : b);
    }
    case CAPSULE: {
        double z = L[2] < -hl ? -hl : (L[2] > hl ? hl : L[2]), c = L[2] - z;
        return sqrt(L[0] * L[0] + L[1] * L[1] + c * c) - r;
    }
    default: {
        double best = -INFINITY;
        for (int64_t e = 0; e < k[2]; ++e) {
            const double *q = planes + 4 * (k[1] + e);
            double v = L[0] * q[0] + L[1] * q[1] + L[2] * q[2] + q[3];
            if (v > best) {
                best = v;
                if (best > thr) /* clear of this hull already: the max can only grow */
                    break;
            }
        }
        return best;
    }
    }
}

static int clear_of(const Scene *s, int64_t g, const double *p, double thr)
{ /* the lower bound of obstacle_bounds.ObstacleLowerBound.distance at p exceeds thr: each
   * obstacle's bound is computed as there, and the first one within thr ends the test */
    const int64_t *G = s->gi + 9 * g;
    const double *D = s->gd + 9 * g;
    for (int d = 0; d < 3; ++d)
        if (!(p[d] >= D[d] && p[d] <= D[3 + d]))
            return 0; /* outside the window: bound 0 */
    if (!(s->reach > thr))
        return 0;
    int64_t c[3];
    int ok = 1;
    for (int d = 0; d < 3; ++d) {
        c[d] = (int64_t)floor((p[d] - D[6 + d]) / s->cell);
        if (c[d] < 0 || c[d] >= G[d])
            ok = 0;
    }
    if (ok) {
        const int64_t *lst = s->tab + G[3] + ((c[0] * G[1] + c[1]) * G[2] + c[2]) * G[4];
        for (int64_t j = 0; j < G[4] && lst[j] >= 0; ++j) {
            if (!(box_point_distance(s->boxes + 15 * lst[j], p) > thr))
                return 0;
        }
    }
    if (G[6] > 0) {
        for (int d = 0; d < 3; ++d)
            c[d] = c[d] < 0 ? 0 : (c[d] >= G[d] ? G[d] - 1 : c[d]);
        const uint8_t *m = s->mem + G[7] + ((c[0] * G[1] + c[1]) * G[2] + c[2]) * G[8];
        for (int64_t k = 0; k < G[6]; ++k) {
            if (!m[k])
                continue;
            const double *o = s->od + 17 * (G[5] + k);
            double L[3];
            to_local(o, p, L);
            if (!(shape_bound(o, s->oi + 3 * (G[5] + k), s->planes, L, thr) > thr))
                return 0;
        }
    }
    return 1;
}

static void world(const double *c, int64_t k, const double *P, const double *R, double cs, double sn,
                  const double *pose, double h, double *w)
{
    double b0 = c[0], b1 = c[1], b2 = c[2];
    if (k >= 0) {
        const double *Rk = R + 9 * k, *Pk = P + 3 * k;
        b0 = Pk[0] + (Rk[0] * c[0] + Rk[1] * c[1] + Rk[2] * c[2]);
        b1 = Pk[1] + (Rk[3] * c[0] + Rk[4] * c[1] + Rk[5] * c[2]);
        b2 = Pk[2] + (Rk[6] * c[0] + Rk[7] * c[1] + Rk[8] * c[2]);
    }
    w[0] = pose[0] + cs * b0 - sn * b1;
    w[1] = pose[1] + sn * b0 + cs * b1;
    w[2] = b2 + h;
}

void proven_free(int64_t n, const double *poses, const double *P, const double *R, int64_t K,
                 const double *center, const double *radius, const int64_t *child0, const int64_t *n_child,
                 const int64_t *link, const int64_t *group, const int64_t *roots, int64_t G,
                 const int64_t *pairs, int64_t NP,
                 const int64_t *gi, const double *gd, const double *boxes, const int64_t *tab,
                 const double *od, const int64_t *oi, const double *planes, const uint8_t *mem,
                 const double *sc, int64_t flags, uint8_t *alive)
{
    const Scene s = {gi, tab, oi, gd, boxes, od, planes, mem, sc[2], sc[3]};
    const double h = sc[0], margin = sc[1];
    int64_t *stack = malloc(2 * STACK * sizeof(int64_t));
    if (!stack) { /* nothing proven */
        for (int64_t i = 0; i < n; ++i)
            alive[i] = 0;
        return;
    }
    for (int64_t i = 0; i < n; ++i) {
        if (!alive[i])
            continue;
        const int64_t f = (flags & 2) ? 0 : i;
        const double *pose = poses + 3 * i, *Pi = P + 3 * K * f, *Ri = R + 9 * K * f;
        const double cs = cos(pose[2]), sn = sin(pose[2]);
        int clear = 1;
        for (int64_t g = 0; g < G && clear; ++g) {
            if ((flags & 1) && link[roots[g]] >= 0)
                continue;
            int64_t top = 0;
            stack[top++] = roots[g];
            while (top && clear) {
                int64_t v = stack[--top];
                double w[3];
                world(center + 3 * v, link[v], Pi, Ri, cs, sn, pose, h, w);
                if (clear_of(&s, group[v], w, radius[v] + margin))
                    continue;
                if (n_child[v] == 0 || top + n_child[v] > STACK) {
                    clear = 0; /* a leaf may touch (or the stack is full: nothing proven) */
                    break;
                }
                for (int64_t c = 0; c < n_child[v]; ++c)
                    stack[top++] = child0[v] + c;
            }
        }
        for (int64_t p = 0; p < NP && clear && !(flags & 1); ++p) {
            int64_t top = 0;
            stack[top++] = pairs[2 * p];
            stack[top++] = pairs[2 * p + 1];
            while (top && clear) {
                int64_t b = stack[--top], a = stack[--top];
                double wa[3], wb[3];
                world(center + 3 * a, link[a], Pi, Ri, cs, sn, pose, h, wa);
                world(center + 3 * b, link[b], Pi, Ri, cs, sn, pose, h, wb);
                double dx = wa[0] - wb[0], dy = wa[1] - wb[1], dz = wa[2] - wb[2];
                double ra = radius[a], rb = radius[b];
                if (sqrt(dx * dx + dy * dy + dz * dz) > ra + rb + margin)
                    continue;
                int la = n_child[a] == 0, lb = n_child[b] == 0;
                if (la && lb) {
                    clear = 0;
                    break;
                }
                int split_a = !la && (ra >= rb || lb);
                int64_t v = split_a ? a : b;
                if (top + 2 * n_child[v] > 2 * STACK) {
                    clear = 0;
                    break;
                }
                for (int64_t c = 0; c < n_child[v]; ++c) {
                    stack[top++] = split_a ? child0[v] + c : a;
                    stack[top++] = split_a ? b : child0[v] + c;
                }
            }
        }
        alive[i] = (uint8_t)clear;
    }
    free(stack);
}

static double box_distance(const int64_t *gi, const double *gd, const double *boxes, const int64_t *tab,
                           const double *p)
{
    if (gi[7] == 0)
        return INFINITY;
    int64_t c[3];
    for (int d = 0; d < 3; ++d) {
        c[d] = (int64_t)floor((p[d] - gd[4 + d]) / gd[7]);
        if (c[d] < 0 || c[d] >= gi[3 + d])
            return INFINITY;
    }
    const int64_t *lst = tab + ((c[0] * gi[4] + c[1]) * gi[5] + c[2]) * gi[6];
    double out = INFINITY;
    for (int64_t j = 0; j < gi[6] && lst[j] >= 0; ++j) {
        double dist = box_point_distance(boxes + 15 * lst[j], p);
        if (dist < out)
            out = dist;
    }
    return out;
}

void ball_test(int64_t n, const int64_t *rows, const double *trig, const double *t, const double *poses,
               const double *C0, int64_t S, const int64_t *link, const double *radius, const int64_t *order,
               const float *edt, const int64_t *gi, const double *gd, const double *boxes, const int64_t *tab,
               uint8_t *hit)
{
    const double res = gd[3], inv = 1.0 / res, margin = gd[8];
    for (int64_t i = 0; i < n; ++i) {
        const double *row = C0 + 3 * S * rows[i], *tr = trig + 4 * i;
        uint8_t h = 0;
        for (int64_t o = 0; o < S && !h; ++o) {
            const int64_t s = order[o];
            const double *c = row + 3 * s;
            double ox, oy, cc, ss;
            if (link[s] >= 1) {
                ox = t[2 * i], oy = t[2 * i + 1], cc = tr[2], ss = tr[3];
            } else {
                ox = poses[3 * i], oy = poses[3 * i + 1], cc = tr[0], ss = tr[1];
            }
            const double w[3] = {ox + cc * c[0] - ss * c[1], oy + ss * c[0] + cc * c[1], c[2]};
            double f[3], r2 = 0.0, d = INFINITY;
            int64_t idx[3];
            int ok = 1;
            for (int k = 0; k < 3; ++k) {
                f[k] = (w[k] - gd[k]) * inv;
                double rk = rint(f[k]);
                r2 += (f[k] - rk) * (f[k] - rk);
                idx[k] = (int64_t)rk;
                if (idx[k] < 0 || idx[k] >= gi[k])
                    ok = 0;
            }
            if (ok)
                d = (double)edt[(idx[0] * gi[1] + idx[1]) * gi[2] + idx[2]] * (1.0 + 1e-6) + sqrt(r2) * res;
            const double r = radius[s];
            if (d < r - margin)
                h = 1;
            else if (d < r + 2.0 * res && box_distance(gi, gd, boxes, tab, w) < r - margin)
                h = 1;
        }
        hit[i] = h;
    }
}

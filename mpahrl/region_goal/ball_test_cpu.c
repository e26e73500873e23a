/* The "proven in collision" ball test of builder._BallTest.blocked (whose docstring gives the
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
        const double *b = boxes + 15 * lst[j], *R = b, *t = b + 9;
        double v0 = p[0] - t[0], v1 = p[1] - t[1], v2 = p[2] - t[2], q2 = 0.0;
        for (int k = 0; k < 3; ++k) {
            double L = v0 * R[k] + v1 * R[3 + k] + v2 * R[6 + k];
            double q = fabs(L) - b[12 + k];
            q = q > 0.0 ? q : 0.0;
            q2 += q * q;
        }
        double dist = sqrt(q2);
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

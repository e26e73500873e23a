/* One batched R_MP step on the cpu backend: the function ``_mp_step`` of mp_reward.py (its
 * docstring gives the definitions) fused into one loop, so that a step costs one call instead of
 * about fifteen tensor-op dispatches. The buffers are the PathTracker's, all C-contiguous:
 *   wp    (n * k, 11) float32  padded waypoints, yaw column stored + pi
 *   pt    (n * k)     float32  2 + 0.5 * s_k / L_path per waypoint
 *   flat  (n)         int64    flat progress index, updated in place
 *   q     (n, 11)     float32  planning configurations
 *   out   (n)         float32  R_MP
 * ``w`` is lookahead + 2: the nearest waypoint is searched among the first w - 1 entries of the
 * window that starts at flat[e], and the entry after it is the target. */
#include <math.h>
#include <stdint.h>

#define DOF 11
#define YAW 2

void mp_step(const float *wp, const float *pt, int64_t *flat, const float *q, float *out,
             int64_t n, int64_t w, float tol)
{
    const float two_pi = 6.283185307179586f, pi = 3.141592653589793f;
    float dist[w];
    for (int64_t e = 0; e < n; ++e) {
        const float *qe = q + e * DOF;
        const int64_t f = flat[e];
        for (int64_t j = 0; j < w; ++j) {
            const float *row = wp + (f + j) * DOF;
            float s = 0.0f;
            for (int c = 0; c < DOF; ++c) {
                float x = row[c] - qe[c];
                if (c == YAW) /* torch.remainder(x, 2 pi) - pi: the remainder has the divisor's sign */
                    x = x - two_pi * floorf(x / two_pi) - pi;
                s += x * x;
            }
            dist[j] = sqrtf(s);
        }
        int64_t arg = 0; /* the first minimum, as torch.min */
        for (int64_t j = 1; j < w - 1; ++j)
            if (dist[j] < dist[arg]) arg = j;
        const int64_t g = dist[arg] <= tol ? f + arg : f;
        flat[e] = g;
        out[e] = pt[g] - 2.0f * tanhf(2.0f * dist[arg + 1]);
    }
}

/* Per-frame cross products of one tile (host: stmcl/engine/opencl.py:FrameProductsKernel).
 *
 * For row frames f = F0 + r and column frames g = G0 + c:
 *   P[0][r][c] = Σ_k w_k (ux_f ux_g + uz_f uz_g)     (feeds θ's denominator)
 *   P[1][r][c] = Σ_k w_k (ux_f uz_g − uz_f ux_g)     (feeds θ's numerator)
 *   P[2][r][c] = Σ_k w_k  v_f  v_g                   (vertical)
 * Row features are frame-major and already multiplied by w_k: rux[f*J + k].
 * Column features are joint-major: cux[k*ncols_total + g], so neighbouring work-items
 * (neighbouring g) read neighbouring addresses. Each work-item owns one column and ROWS
 * consecutive rows, keeping 3·ROWS accumulators in registers.
 */
#ifndef ROWS
#define ROWS 8
#endif

__kernel void frame_products(__global const float *rux, __global const float *ruz, __global const float *rv,
                             __global const float *cux, __global const float *cuz, __global const float *cv,
                             const int joints, const int F0, const int nf, const int G0, const int ng,
                             const int ncols_total, const int pitch, __global float *P)
{
    const int c = get_global_id(0);
    const int r0 = get_global_id(1) * ROWS;
    if (c >= ng || r0 >= nf) return;
    float pu[ROWS], pv[ROWS], py[ROWS];
    #pragma unroll
    for (int m = 0; m < ROWS; ++m) { pu[m] = 0.0f; pv[m] = 0.0f; py[m] = 0.0f; }
    const int g = G0 + c;
    for (int k = 0; k < joints; ++k) {
        const float gx = cux[k * ncols_total + g];
        const float gz = cuz[k * ncols_total + g];
        const float gy = cv[k * ncols_total + g];
        #pragma unroll
        for (int m = 0; m < ROWS; ++m) {
            const int f = min(F0 + r0 + m, F0 + nf - 1);
            const float fx = rux[f * joints + k], fz = ruz[f * joints + k], fy = rv[f * joints + k];
            pu[m] = fma(fx, gx, fma(fz, gz, pu[m]));
            pv[m] = fma(fx, gz, fma(-fz, gx, pv[m]));
            py[m] = fma(fy, gy, py[m]);
        }
    }
    const int plane = nf * pitch;
    #pragma unroll
    for (int m = 0; m < ROWS; ++m) {
        const int r = r0 + m;
        if (r < nf) {
            P[r * pitch + c] = pu[m];
            P[plane + r * pitch + c] = pv[m];
            P[2 * plane + r * pitch + c] = py[m];
        }
    }
}

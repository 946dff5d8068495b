/* Windowed distances of one tile from its per-frame products
 * (host: stmcl/engine/opencl.py:WindowDistanceKernel; formulas: stmcl/clouds.py).
 *
 * For row window i and column window j:
 *   a = Σ_t w_t [P0(f,g) + dx_i dx_j + dz_i dz_j]
 *   b = Σ_t w_t [P1(f,g) + dx_i dz_j − dz_i dx_j]
 *   c = Σ_t w_t [P2(f,g) − ½ (my_i − my_j)²]
 *   D = S_i + S_j − 2c − 2 √(a² + b²)        (clamped at 0)
 * with f = rframe[i][t] − F0, g = cframe[t][j] − G0 (window frames clamped to each clip).
 * Row window data is window-major [i*T + t]; column data time-major [t*ncols_total + j].
 */
__kernel void window_distance(__global const float *P, const int nf, const int pitch,
                              __global const int *rframe, __global const float *rdx, __global const float *rdz,
                              __global const float *rmy, __global const float *rself,
                              __global const int *cframe, __global const float *cdx, __global const float *cdz,
                              __global const float *cmy, __global const float *cself,
                              __constant float *wt, const int T,
                              const int r0, const int nr, const int F0,
                              const int c0, const int nc, const int G0, const int ncols_total,
                              __global float *D, const int dpitch)
{
    const int jj = get_global_id(0);
    const int ii = get_global_id(1);
    if (jj >= nc || ii >= nr) return;
    const int i = r0 + ii, j = c0 + jj;
    const int plane = nf * pitch;
    float a = 0.0f, b = 0.0f, c = 0.0f;
    for (int t = 0; t < T; ++t) {
        const int f = rframe[i * T + t] - F0;
        const int g = cframe[t * ncols_total + j] - G0;
        const int at = f * pitch + g;
        const float dxi = rdx[i * T + t], dzi = rdz[i * T + t], myi = rmy[i * T + t];
        const float dxj = cdx[t * ncols_total + j], dzj = cdz[t * ncols_total + j];
        const float dmy = myi - cmy[t * ncols_total + j];
        const float w = wt[t];
        a = fma(w, P[at] + fma(dxi, dxj, dzi * dzj), a);
        b = fma(w, P[plane + at] + fma(dxi, dzj, -dzi * dxj), b);
        c = fma(w, P[2 * plane + at] - 0.5f * dmy * dmy, c);
    }
    const float d = rself[i] + cself[j] - 2.0f * c - 2.0f * sqrt(fma(a, a, b * b));
    D[ii * dpitch + jj] = fmax(d, 0.0f);
}

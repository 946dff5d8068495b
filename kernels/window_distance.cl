/* Windowed distances of one tile from its per-frame products
 * (host: stmcl/engine/opencl.py:WindowDistanceKernel; formulas: stmcl/clouds.py).
 *
 * For row window i and column window j:
 *   a = Σ_t w_t [P0(f,g) + dx_i dx_j + dz_i dz_j]
 *   b = Σ_t w_t [P1(f,g) + dx_i dz_j − dz_i dx_j]
 *   c = Σ_t w_t [P2(f,g) − ½ (my_i − my_j)²]
 *   D = S_i + S_j − 2c − 2 √(a² + b²)        (clamped at 0)
 * P is indexed in "extended frame" space: every clip is padded with its replicated end
 * frames, so window i's (clamped) frames are the contiguous run e_i … e_i + T − 1, i.e.
 * f = re[i] − F0 + t and g = ce[j] − G0 + t. Consecutive windows of one clip have
 * consecutive e, so 8 neighbouring columns read one float8 of P per row; a block of 8 that
 * spans a clip boundary (or the tile's end) gathers instead.
 * Each work-item: one row i, 8 consecutive columns j = c0 + 8·gid0 … +7.
 * Row window data is window-major [i*T + t]; column data time-major [t*cstride + j] with
 * cstride ≥ (last j) + 8 (host-padded), so float8 loads of column data stay inside.
 */
#define STEP(p0, p1, p2) { \
        const float w = wt[t]; \
        const float wdx = w * rdx[i * T + t], wdz = w * rdz[i * T + t], myi = rmy[i * T + t]; \
        const float8 dxj = vload8(0, cdx + t * cstride + j), dzj = vload8(0, cdz + t * cstride + j); \
        const float8 dmy = myi - vload8(0, cmy + t * cstride + j); \
        a = w * (p0) + a; a = wdx * dxj + a; a = wdz * dzj + a; \
        b = w * (p1) + b; b = wdx * dzj + b; b = b - wdz * dxj; \
        c = w * (p2) + c; c = c - (0.5f * w) * (dmy * dmy); }

__kernel void window_distance(__global const float *P, const int nf, const int pitch,
                              __global const int *re, __global const float *rdx, __global const float *rdz,
                              __global const float *rmy, __global const float *rself,
                              __global const int *ce, __global const float *cdx, __global const float *cdz,
                              __global const float *cmy, __global const float *cself,
                              __constant float *wt, const int T,
                              const int r0, const int nr, const int F0,
                              const int c0, const int nc, const int G0, const int cstride,
                              __global float *D, const int dpitch)
{
    const int jj = get_global_id(0) * 8;
    const int ii = get_global_id(1);
    if (jj >= nc || ii >= nr) return;
    const int i = r0 + ii, j = c0 + jj;
    const int plane = nf * pitch;
    const int f0 = re[i] - F0;
    float8 a = (float8)(0.0f), b = (float8)(0.0f), c = (float8)(0.0f);
    const int g0 = ce[j] - G0;
    const int full = jj + 8 <= nc;
    if (full && ce[j + 7] - ce[j] == 7) {
        for (int t = 0; t < T; ++t) {
            __global const float *row = P + (f0 + t) * pitch + g0 + t;
            STEP(vload8(0, row), vload8(0, row + plane), vload8(0, row + 2 * plane))
        }
    } else {
        int8 g;
        const int last = c0 + nc - 1;
        g.s0 = ce[min(j + 0, last)] - G0; g.s1 = ce[min(j + 1, last)] - G0;
        g.s2 = ce[min(j + 2, last)] - G0; g.s3 = ce[min(j + 3, last)] - G0;
        g.s4 = ce[min(j + 4, last)] - G0; g.s5 = ce[min(j + 5, last)] - G0;
        g.s6 = ce[min(j + 6, last)] - G0; g.s7 = ce[min(j + 7, last)] - G0;
        for (int t = 0; t < T; ++t) {
            const int8 at = (int8)((f0 + t) * pitch + t) + g;
            float8 p0, p1, p2;
#define GATHER(s) p0.s = P[at.s]; p1.s = P[plane + at.s]; p2.s = P[2 * plane + at.s];
            GATHER(s0) GATHER(s1) GATHER(s2) GATHER(s3) GATHER(s4) GATHER(s5) GATHER(s6) GATHER(s7)
#undef GATHER
            STEP(p0, p1, p2)
        }
    }
    const float8 d = fmax(rself[i] + vload8(0, cself + j) - 2.0f * c - 2.0f * sqrt(a * a + b * b), 0.0f);
    __global float *out = D + ii * dpitch + jj;
    if (full) {
        vstore8(d, 0, out);
    } else {
        const int n = nc - jj;
        out[0] = d.s0;
        if (n > 1) out[1] = d.s1;
        if (n > 2) out[2] = d.s2;
        if (n > 3) out[3] = d.s3;
        if (n > 4) out[4] = d.s4;
        if (n > 5) out[5] = d.s5;
        if (n > 6) out[6] = d.s6;
    }
}

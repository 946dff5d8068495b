/* Windowed distances of one tile from its per-frame products
 * (host: stmcl/engine/opencl_kernels.py:WindowDistanceKernel; formulas: stmcl/clouds.py).
 *
 * For row window i and column window j:
 *   a = Σ_t w_t [P0(f,g) + dx_i dx_j + dz_i dz_j]
 *   b = Σ_t w_t [P1(f,g) + dx_i dz_j − dz_i dx_j]
 *   c = Σ_t w_t P2(f,g)      (P2 holds the height term −½ (my_i − my_j)², see frame_products.cl)
 *   D = S_i + S_j − 2c − 2 √(a² + b²)        (clamped at 0)
 * P starts at P + poff. P is indexed in "extended frame" space: every clip is padded with its replicated end
 * frames, so window i's (clamped) frames are the contiguous run e_i … e_i + T − 1, i.e.
 * f = re[i] − F0 + t and g = ce[j] − G0 + t. Consecutive windows of one clip have
 * consecutive e, so 8 neighbouring columns read one float8 of P per row; a block of 8 that
 * spans a clip boundary (or the tile's end) gathers instead.
 * Each work-item: 4 rows i = r0 + 4·gid1 … +3 (clamped to the tile; extra rows not stored)
 * × 8 consecutive columns j = c0 + 8·gid0 … +7; the rows share the column loads
 * (12 float8 accumulators + 3 column vectors: the 16 AVX2 ymm registers).
 * Row window data is window-major [i*T + t]; column data time-major [t*cstride + j] with
 * cstride ≥ (last j) + 8 (host-padded), so float8 loads of column data stay inside.
 * upper ≠ 0 (symmetric tiles, lower part mirrored on the host): blocks with every i > j are
 * skipped, and so are their frame products (frame_products.cl).
 */
/* One t for row X ∈ {A, B, C, E} (dxj, dzj: the shared column vectors of this t). */
#define STEP(X, iX, p0, p1, p2) { \
        const float wdx = w * rdx[iX * T + t], wdz = w * rdz[iX * T + t]; \
        a##X = w * (p0) + a##X; a##X = wdx * dxj + a##X; a##X = wdz * dzj + a##X; \
        b##X = w * (p1) + b##X; b##X = wdx * dzj + b##X; b##X = b##X - wdz * dxj; \
        c##X = w * (p2) + c##X; }
#define COLS_T \
        const float w = wt[t]; \
        const float8 dxj = LD8(cdx + t * cstride + j), dzj = LD8(cdz + t * cstride + j);
#define FINISH(X, iX, out) { \
        const float8 d0 = rself[iX] + cs - 2.0f * c##X - 2.0f * sqrt(a##X * a##X + b##X * b##X); \
        const float8 d = d0 > 0.0f ? d0 : (float8)(0.0f);  /* fmax(d0, 0) without PoCL's call */ \
        if (full) { ST8(d, out); } else { \
            out[0] = d.s0; if (n > 1) out[1] = d.s1; if (n > 2) out[2] = d.s2; if (n > 3) out[3] = d.s3; \
            if (n > 4) out[4] = d.s4; if (n > 5) out[5] = d.s5; if (n > 6) out[6] = d.s6; } }

/* Each work-item: rows i … i + 3 (sharing the column loads) × 8 consecutive columns. */
__kernel void window_distance(__global const float *P, const int poff, const int nf, const int pitch,
                              __global const int *re, __global const float *rdx, __global const float *rdz,
                              __global const float *rself,
                              __global const int *ce, __global const float *cdx, __global const float *cdz,
                              __global const float *cself,
                              __constant float *wt, const int T,
                              const int r0, const int nr, const int F0,
                              const int c0, const int nc, const int G0, const int cstride,
                              __global float *D, const int dpitch, const int upper)
{
    const int jj = get_global_id(0) * 8;
    const int ii = get_global_id(1) * 4;
    if (jj >= nc || ii >= nr) return;
    /* upper: the host mirrors every strictly-lower pair (i > j) of this tile, so a block
     * entirely below the diagonal is left unwritten */
    if (upper && r0 + ii > c0 + IMIN(jj + 7, nc - 1)) return;
    const int iA = r0 + ii, iB = r0 + IMIN(ii + 1, nr - 1), iC = r0 + IMIN(ii + 2, nr - 1), iE = r0 + IMIN(ii + 3, nr - 1), j = c0 + jj;
    const int plane = nf * pitch;
    P += poff;
    const int fA = re[iA] - F0, fB = re[iB] - F0, fC = re[iC] - F0, fE = re[iE] - F0;
    float8 aA = (float8)(0.0f), bA = (float8)(0.0f), cA = (float8)(0.0f);
    float8 aB = (float8)(0.0f), bB = (float8)(0.0f), cB = (float8)(0.0f);
    float8 aC = (float8)(0.0f), bC = (float8)(0.0f), cC = (float8)(0.0f);
    float8 aE = (float8)(0.0f), bE = (float8)(0.0f), cE = (float8)(0.0f);
    const int g0 = ce[j] - G0;
    const int full = jj + 8 <= nc;
    if (full && ce[j + 7] - ce[j] == 7) {
        for (int t = 0; t < T; ++t) {
            COLS_T
            __global const float *rowA = P + (fA + t) * pitch + g0 + t;
            __global const float *rowB = P + (fB + t) * pitch + g0 + t;
            STEP(A, iA, LD8(rowA), LD8(rowA + plane), LD8(rowA + 2 * plane))
            STEP(B, iB, LD8(rowB), LD8(rowB + plane), LD8(rowB + 2 * plane))
            __global const float *rowC = P + (fC + t) * pitch + g0 + t;
            __global const float *rowE = P + (fE + t) * pitch + g0 + t;
            STEP(C, iC, LD8(rowC), LD8(rowC + plane), LD8(rowC + 2 * plane))
            STEP(E, iE, LD8(rowE), LD8(rowE + plane), LD8(rowE + 2 * plane))
        }
    } else {
        int8 g;
        const int last = c0 + nc - 1;
        g.s0 = ce[IMIN(j + 0, last)] - G0; g.s1 = ce[IMIN(j + 1, last)] - G0;
        g.s2 = ce[IMIN(j + 2, last)] - G0; g.s3 = ce[IMIN(j + 3, last)] - G0;
        g.s4 = ce[IMIN(j + 4, last)] - G0; g.s5 = ce[IMIN(j + 5, last)] - G0;
        g.s6 = ce[IMIN(j + 6, last)] - G0; g.s7 = ce[IMIN(j + 7, last)] - G0;
        for (int t = 0; t < T; ++t) {
            COLS_T
#define GATHER_STEP(X) { \
                const int8 at = (int8)((f##X + t) * pitch + t) + g; \
                const float8 p0 = GATHER8(P, at), p1 = GATHER8(P + plane, at), p2 = GATHER8(P + 2 * plane, at); \
                STEP(X, i##X, p0, p1, p2) }
            GATHER_STEP(A) GATHER_STEP(B) GATHER_STEP(C) GATHER_STEP(E)
#undef GATHER_STEP
        }
    }
    const float8 cs = LD8(cself + j);
    const int n = nc - jj;
    __global float *outA = D + ii * dpitch + jj;
    FINISH(A, iA, outA)
    if (ii + 1 < nr) {
        __global float *outB = outA + dpitch;
        FINISH(B, iB, outB)
    }
    if (ii + 2 < nr) {
        __global float *outC = outA + 2 * dpitch;
        FINISH(C, iC, outC)
    }
    if (ii + 3 < nr) {
        __global float *outE = outA + 3 * dpitch;
        FINISH(E, iE, outE)
    }
}

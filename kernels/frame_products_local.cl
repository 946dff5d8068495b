/* Per-frame cross products of one tile, local-memory tiled (the GPU path; host:
 * stmcl/engine/opencl_kernels.py:LocalFrameProductsKernel). Same arguments and outputs as
 * frame_products.cl (the register path, the CPU default), which defines P[0..2]:
 *   P[0][r][c] = Σ_k w_k (ux_f ux_g + uz_f uz_g)
 *   P[1][r][c] = Σ_k w_k (ux_f uz_g − uz_f ux_g)
 *   P[2][r][c] = Σ_k w_k  v_f  v_g − ½ (y_f − y_g)²        f = F0 + r, g = G0 + c
 * stored at P + poff with row pitch `pitch`, for rows r < nf and columns c < ng rounded up to 8
 * (the register path's float8 columns, read from the padded column arrays); upper ≠ 0 skips
 * only work-groups whose every frame pair has f > g, so every element the register path
 * writes is written here too (and some it skips: values that are never read).
 *
 * P is a K = J (joints) inner product of 3 features: the classic tiled GEMM. A work-group of
 * TX × TY items owns a BM × BN block of P (BM = TY·RM rows, BN = TX·RN columns); per chunk of
 * KC joints it stages the block's row features (frame-major rux[f*J + k], already × w_k) and
 * column features (joint-major cux[k*cstride + g]) in __local memory, then each item
 * accumulates an RM × RN register block: rows ty + m·TY, columns tx + n·TX (consecutive items
 * read consecutive local columns and store consecutive P columns). Joints past J in the last
 * chunk are loaded as zeros (adding 0·0 leaves every sum unchanged). The per-joint operations
 * are the register path's, in the same order (k = 0 … J − 1), so P agrees to float32 rounding.
 */
#ifndef TX
#define TX 16
#endif
#ifndef TY
#define TY 16
#endif
#ifndef RM
#define RM 4
#endif
#ifndef RN
#define RN 4
#endif
#ifndef KC
#define KC 8
#endif
#define BM (TY * RM)
#define BN (TX * RN)
#define NT (TX * TY)
#define LDR (BM + 4) /* row tiles' local pitch: the 8 joints of one row land in 8 different banks */

__kernel __attribute__((reqd_work_group_size(TX, TY, 1)))
void frame_products_local(__global const float *rux, __global const float *ruz, __global const float *rv,
                          __global const float *ry, __global const float *cux, __global const float *cuz,
                          __global const float *cv, __global const float *cy,
                          const int joints, const int F0, const int nf, const int G0, const int ng,
                          const int cstride, const int pitch, const int upper, __global float *P, const int poff)
{
    __local float lrx[KC * LDR], lrz[KC * LDR], lrv[KC * LDR];
    __local float lcx[KC * BN], lcz[KC * BN], lcv[KC * BN];
    const int tx = get_local_id(0), ty = get_local_id(1), lid = ty * TX + tx;
    const int rb = get_group_id(1) * BM, cb = get_group_id(0) * BN; /* the block's first row / column */
    const int ng8 = (ng + 7) & ~7;
    /* whole-group exits only (every item takes the same branch: no barrier is split) */
    if (rb >= nf || cb >= ng8) return;
    if (upper && F0 + rb > G0 + IMIN(cb + BN, ng8) - 1) return;

    float au[RM][RN], av[RM][RN], ay[RM][RN];
#pragma unroll
    for (int m = 0; m < RM; ++m)
#pragma unroll
        for (int n = 0; n < RN; ++n) { au[m][n] = 0.0f; av[m][n] = 0.0f; ay[m][n] = 0.0f; }

    for (int k0 = 0; k0 < joints; k0 += KC) {
        const int kc = IMIN(KC, joints - k0);
        /* rows: BM × KC values per feature; consecutive items read consecutive joints of a row */
        for (int l = lid; l < BM * KC; l += NT) {
            const int r = l / KC, k = l - r * KC;
            const int at = IMIN(F0 + rb + r, F0 + nf - 1) * joints + k0 + IMIN(k, kc - 1);
            const int ok = k < kc;
            lrx[k * LDR + r] = ok ? rux[at] : 0.0f;
            lrz[k * LDR + r] = ok ? ruz[at] : 0.0f;
            lrv[k * LDR + r] = ok ? rv[at] : 0.0f;
        }
        /* columns: KC × BN values per feature; consecutive items read consecutive frames (coalesced) */
        for (int l = lid; l < BN * KC; l += NT) {
            const int k = l / BN, c = l - k * BN;
            const int at = (k0 + IMIN(k, kc - 1)) * cstride + G0 + IMIN(cb + c, ng8 - 1);
            const int ok = k < kc;
            lcx[k * BN + c] = ok ? cux[at] : 0.0f;
            lcz[k * BN + c] = ok ? cuz[at] : 0.0f;
            lcv[k * BN + c] = ok ? cv[at] : 0.0f;
        }
        barrier(CLK_LOCAL_MEM_FENCE);
#pragma unroll
        for (int k = 0; k < KC; ++k) {
            float fx[RM], fz[RM], fy[RM], gx[RN], gz[RN], gy[RN];
#pragma unroll
            for (int m = 0; m < RM; ++m) {
                fx[m] = lrx[k * LDR + ty + m * TY]; fz[m] = lrz[k * LDR + ty + m * TY];
                fy[m] = lrv[k * LDR + ty + m * TY];
            }
#pragma unroll
            for (int n = 0; n < RN; ++n) {
                gx[n] = lcx[k * BN + tx + n * TX]; gz[n] = lcz[k * BN + tx + n * TX];
                gy[n] = lcv[k * BN + tx + n * TX];
            }
#pragma unroll
            for (int m = 0; m < RM; ++m)
#pragma unroll
                for (int n = 0; n < RN; ++n) {
                    au[m][n] = fx[m] * gx[n] + au[m][n]; au[m][n] = fz[m] * gz[n] + au[m][n];
                    av[m][n] = fx[m] * gz[n] + av[m][n]; av[m][n] = av[m][n] - fz[m] * gx[n];
                    ay[m][n] = fy[m] * gy[n] + ay[m][n];
                }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }

    const int plane = nf * pitch;
    P += poff;
#pragma unroll
    for (int m = 0; m < RM; ++m) {
        const int r = rb + ty + m * TY;
        if (r < nf) {
            const float yf = ry[F0 + r];
#pragma unroll
            for (int n = 0; n < RN; ++n) {
                const int c = cb + tx + n * TX;
                if (c < ng8) {
                    const int at = r * pitch + c;
                    const float dy = yf - cy[G0 + c];
                    P[at] = au[m][n];
                    P[plane + at] = av[m][n];
                    P[2 * plane + at] = ay[m][n] - 0.5f * (dy * dy);
                }
            }
        }
    }
}

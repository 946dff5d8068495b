/* Per-frame cross products of one tile (host: stmcl/engine/opencl_kernels.py:FrameProductsKernel).
 *
 * For row frames f = F0 + r and column frames g = G0 + c:
 *   P[0][r][c] = Σ_k w_k (ux_f ux_g + uz_f uz_g)     (feeds θ's denominator)
 *   P[1][r][c] = Σ_k w_k (ux_f uz_g − uz_f ux_g)     (feeds θ's numerator)
 *   P[2][r][c] = Σ_k w_k  v_f  v_g − ½ (y_f − y_g)²  (vertical, with the centroid heights' term;
 *                                                      y_f − y_g per pair: no cancellation)
 * ry / cy: centroid heights per (extended) frame, cy padded like the column features.
 * P starts at P + poff (the host leaves margins for window_slide's out-of-tile lanes).
 * Row features are frame-major and already multiplied by w_k: rux[f*J + k].
 * Column features are joint-major: cux[k*cstride + g], with cstride ≥ (last g) + 8 so that
 * 8 consecutive columns always load as one float8 (the host pads the arrays).
 * Each work-item owns 8 consecutive columns (c0 = 8·gid0, a multiple of 8 ≤ pitch − 8) and
 * ROWS consecutive rows: 3·ROWS float8 accumulators in registers (AVX2: 16 ymm registers,
 * so ROWS = 4 leaves room for the three column vectors).
 * upper ≠ 0: blocks whose every frame pair has f > g are left unwritten (see below).
 */
#ifndef ROWS
#define ROWS 4
#endif
#if ROWS != 4
#error "frame_products: the macros below are written out for ROWS = 4 (host: FrameProductsKernel.ROWS)"
#endif

#define ACC_DECL(m) float8 pu##m = (float8)(0.0f), pv##m = (float8)(0.0f), py##m = (float8)(0.0f);
#define ACC_STEP(m) { \
        const float fx = px##m[k], fz = pz##m[k], fy = py_##m[k]; \
        pu##m = fx * gx + pu##m; pu##m = fz * gz + pu##m; \
        pv##m = fx * gz + pv##m; pv##m = pv##m - fz * gx; \
        py##m = fy * gy + py##m; }
#define ACC_STORE(m) if (r0 + m < nf) { \
        const int at = (r0 + m) * pitch + c0; \
        const float8 dy = ry[F0 + r0 + m] - gh; py##m = py##m - 0.5f * (dy * dy); \
        ST8(pu##m, P + at); ST8(pv##m, P + plane + at); ST8(py##m, P + 2 * plane + at); }
/* row pointers (indexing rux[fo + k] made LLVM keep the four row offsets in one vector of
 * 64-bit integers and extract them on every k: ~7 extra instructions per joint) */
#define ROW_OFF(m) const int fo##m = IMIN(F0 + r0 + m, F0 + nf - 1) * joints; \
        __global const float *px##m = rux + fo##m, *pz##m = ruz + fo##m, *py_##m = rv + fo##m;

__kernel void frame_products(__global const float *rux, __global const float *ruz, __global const float *rv,
                             __global const float *ry, __global const float *cux, __global const float *cuz,
                             __global const float *cv, __global const float *cy,
                             const int joints, const int F0, const int nf, const int G0, const int ng,
                             const int cstride, const int pitch, const int upper, __global float *P, const int poff)
{
    const int c0 = get_global_id(0) * 8;
    const int r0 = get_global_id(1) * ROWS;
    if (c0 >= ng || r0 >= nf) return;
    /* upper: a symmetric tile whose strictly-lower pairs the host mirrors; frames f > g are
     * read only by window pairs i > j (starts increase with i), so skip blocks below the diagonal */
    if (upper && F0 + r0 > G0 + c0 + 7) return;
    ROW_OFF(0) ROW_OFF(1) ROW_OFF(2) ROW_OFF(3)
    ACC_DECL(0) ACC_DECL(1) ACC_DECL(2) ACC_DECL(3)
    const int g = G0 + c0;
    for (int k = 0; k < joints; ++k) {
        const float8 gx = LD8(cux + k * cstride + g);
        const float8 gz = LD8(cuz + k * cstride + g);
        const float8 gy = LD8(cv + k * cstride + g);
        ACC_STEP(0) ACC_STEP(1) ACC_STEP(2) ACC_STEP(3)
    }
    const int plane = nf * pitch;
    const float8 gh = LD8(cy + g);
    P += poff;
    ACC_STORE(0) ACC_STORE(1) ACC_STORE(2) ACC_STORE(3)
}

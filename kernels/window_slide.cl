/* Windowed distances of one tile for uniform time weights (w_t = w for every t), as sliding
 * diagonal sums (host: stmcl/engine/opencl_kernels.py:WindowSlideKernel; same result as window_distance.cl).
 *
 * With one weight, a_ij = w [Σ_t P0(f_i + t, g_j + t) + A_ij] (b, c likewise, P2 carrying the
 * height term), and along a diagonal (i + 1, j + 1) of one clip pair (consecutive extended
 * starts) the P sums slide: add the pair entering, subtract the pair leaving.
 * The centroid terms A_ij = Σ_t dx_i,t dx_j,t + dz_i,t dz_j,t, B_ij = Σ_t dx_i,t dz_j,t − dz_i,t dx_j,t
 * (complex: A + iB = Σ_t conj(d_i,t) d_j,t with d = dx + i dz) slide through quantities that are
 * all relative to the window's own centroid (no cancellation of absolute positions):
 *   (A + iB)(i + 1, j + 1) = (A + iB)(i, j) + conj(E_i) E_j − conj(L_i) L_j − T conj(δ_i) δ_j
 * with L_i = d_i,0 (first frame), E_i = m(frame after the window) − centroid_i, δ_i = centroid_{i+1} − centroid_i.
 *
 * Anchors make every value independent of the tiling and of where the clips lie in the corpus (bit
 * for bit): a pair (i, j) restarts (direct T-term sum) when i starts a strip — i − s ≡ 0 (mod R),
 * s the first window of i's clip —, when j is the first window of its clip, or j = 0; otherwise it
 * slides from (i − 1, j − 1). So float32 drift is bounded by R steps, and each pair's value is a
 * function of the two clips and the frames' places in them alone (a clip added before them changes
 * no bit: what lets `stmcl match --update` reuse old distances). ``strips`` lists every strip's
 * first row (the host's, from the extended starts) and then the row count; the tile's strips are
 * strips[s0 …]. The host computes P from row ra = strips[s0] and column ca = max(0, c0 − R + 1).
 * Work-item: a strip of ≤ R rows sb … (one clip's, sb = strips[s0 + gid1]) and, at step k (row sb + k), the 8
 * columns c0 + a + k … + 7 (a parallelogram along the diagonal; a = 8·gid0 − 8·AL may be negative
 * to cover the tile's left columns). Rows before r0 and lanes outside [c0, c0 + nc) are computed
 * (anchor history, or on extrapolated addresses: P and the column arrays have margins) but never
 * stored. Fast path (most strips): all the strip's lanes stay in one column clip (rows may start a clip:
 * every lane restarts there); otherwise each step decides per lane (slide, or restart and select).
 * Row data: re (extended starts), rdx/rdz window-major [i*T + t], rw[i*8 + k] =
 * (S, Ex, Ez, Lx, Lz, T·δx, T·δz, 0). Column data cw[k*cstride + OFF + j]: rows 0 S, 1 Ex, 2 Ez,
 * 3 Lx, 4 Lz, 5 δx, 6 δz, 7 … 7+T−1 dx_t, 7+T … 7+2T−1 dz_t; ce[OFF + j].
 * upper ≠ 0: strips whose every pair has i > j (i − j is constant along a lane) are skipped.
 */
#ifndef R
#define R 16
#endif
#ifndef AL
#define AL ((R + 6) / 8)
#endif
#ifndef OFF
#define OFF 32
#endif

/* One slide step (both paths: the same operations in the same order, so a pair's value does not
 * depend on which path computed it). pin/pout: P planes entering/leaving; q: the lower row's rw;
 * cj: column data of the lower windows (cw + column of lane 0 at the previous step). */
#define SLIDE_P(pin0, pin1, pin2, pout0, pout1, pout2) \
        s0v += (pin0) - (pout0); s1v += (pin1) - (pout1); s2v += (pin2) - (pout2);
#define SLIDE_DX(q, cj) { \
        const float ex = (q)[1], ez = (q)[2], lx = (q)[3], lz = (q)[4], tx = (q)[5], tz = (q)[6]; \
        const float8 cex = LD8((cj) + cstride), cez = LD8((cj) + 2 * cstride); \
        const float8 clx = LD8((cj) + 3 * cstride), clz = LD8((cj) + 4 * cstride); \
        const float8 cdx = LD8((cj) + 5 * cstride), cdz = LD8((cj) + 6 * cstride); \
        ac += (ex * cex + ez * cez) - (lx * clx + lz * clz) - (tx * cdx + tz * cdz); \
        bc += (ex * cez - ez * cex) - (lx * clz - lz * clx) - (tx * cdz - tz * cdx); }
/* direct centroid sums of row i, lanes at column jc … jc + 7 */
#define DIRECT_DX(i, jc) { \
        ac = (float8)(0.0f); bc = (float8)(0.0f); \
        for (int t = 0; t < T; ++t) { \
            const float xi = rdx[(i) * T + t], zi = rdz[(i) * T + t]; \
            const float8 xj = LD8(cw + (7 + t) * cstride + (jc)), zj = LD8(cw + (7 + T + t) * cstride + (jc)); \
            ac = xi * xj + ac; ac = zi * zj + ac; \
            bc = xi * zj + bc; bc = bc - zi * xj; } }
#define STORE_MASKED(d, out, lo, hi) \
        if ((lo) == 0 && (hi) == 7) { ST8(d, out); } else { \
            if ((lo) <= 0 && 0 <= (hi)) (out)[0] = (d).s0; \
            if ((lo) <= 1 && 1 <= (hi)) (out)[1] = (d).s1; \
            if ((lo) <= 2 && 2 <= (hi)) (out)[2] = (d).s2; \
            if ((lo) <= 3 && 3 <= (hi)) (out)[3] = (d).s3; \
            if ((lo) <= 4 && 4 <= (hi)) (out)[4] = (d).s4; \
            if ((lo) <= 5 && 5 <= (hi)) (out)[5] = (d).s5; \
            if ((lo) <= 6 && 6 <= (hi)) (out)[6] = (d).s6; \
            if (7 <= (hi)) (out)[7] = (d).s7; }

__kernel void window_slide(__global const float *P, const int poff, const int nf, const int pitch,
                           __global const int *re, __global const float *rdx, __global const float *rdz,
                           __global const float *rw,
                           __global const int *ce, __global const float *cw, const int cstride,
                           const int T, const float w,
                           const int r0, const int nr, __global const int *strips, const int s0, const int F0,
                           const int c0, const int nc, const int ca, const int G0,
                           __global float *D, const int dpitch, const int upper)
{
    const int a = (int)get_global_id(0) * 8 - 8 * AL;   /* lane 0's column at step 0, tile-relative */
    const int s = s0 + (int)get_global_id(1);
    const int sb = strips[s];                            /* the strip's first row (absolute) */
    if (sb >= r0 + nr || a >= nc) return;
    const int ns = IMIN(strips[s + 1], r0 + nr) - sb;
    if (a + ns + 6 < 0) return;
    if (upper && sb > c0 + a + 7) return;                /* i − j = sb − (c0 + a) − lane on every step */
    const int plane = nf * pitch;
    const int kst = IMAX(0, r0 - sb);                    /* first stored step (rows < r0: anchors only) */
    const int j0 = c0 + a;
    const int jmax = c0 + nc - 1;
    P += poff;
    ce += OFF;
    cw += OFF;
    float8 s0v = (float8)(0.0f), s1v = (float8)(0.0f), s2v = (float8)(0.0f);
    float8 ac = (float8)(0.0f), bc = (float8)(0.0f);
    float8 es[R], xs[R];
    if (j0 >= 0 && ce[j0 + ns + 6] - ce[j0] == ns + 6) {
        /* fast path (most strips): all lanes in one column clip, lanes contiguous in P; every step slides,
         * except the first and a row that starts a clip (restart: the slow path's operations with every lane
         * restarting, so values are the same as there) */
        __global const float *pa, *ps, *q, *cj;
        const int step = pitch + 1;
#define RESTART(i, jc) { \
            const int fi = re[i] - F0, g = ce[jc] - G0; \
            DIRECT_DX(i, jc) \
            s0v = (float8)(0.0f); s1v = (float8)(0.0f); s2v = (float8)(0.0f); \
            for (int t = 0; t < T; ++t) { \
                __global const float *p = P + (fi + t) * pitch + g + t; \
                s0v += LD8(p); s1v += LD8(p + plane); s2v += LD8(p + 2 * plane); \
            } \
            pa = P + (fi + T) * pitch + g + T;   /* entering pair of the next step */ \
            ps = P + fi * pitch + g;             /* leaving pair of the next step */ \
            q = rw + (i) * 8; cj = cw + (jc); }
        RESTART(sb, j0)
        int en = re[sb];
        for (int k = 0; ; ++k) {
            const float8 av = w * (s0v + ac), bv = w * (s1v + bc), cv = w * s2v;
            es[k] = q[0] + LD8(cj) - 2.0f * cv;
            xs[k] = av * av + bv * bv;
            if (k + 1 >= ns) break;
            const int en1 = re[sb + k + 1];
            if (en1 - en != 1) {
                RESTART(sb + k + 1, j0 + k + 1)
            } else {
                SLIDE_P(LD8(pa), LD8(pa + plane), LD8(pa + 2 * plane), LD8(ps), LD8(ps + plane), LD8(ps + 2 * plane))
                SLIDE_DX(q, cj)
                pa += step; ps += step; q += 8; cj += 1;
            }
            en = en1;
        }
#undef RESTART
    } else {
        for (int k = 0; k < ns; ++k) {
            const int i = sb + k, jc = j0 + k;
            const int fi = re[i] - F0;
            const int rowr = k == 0 || re[i] - re[i - 1] != 1;
            int8 m;   /* lanes that restart: a row or column anchor (first window of a clip, or column ≤ 0) */
#define LR(s, l) m.s = rowr || jc + l < 1 || ce[jc + l] - ce[jc + l - 1] != 1 ? -1 : 0;
            LR(s0, 0) LR(s1, 1) LR(s2, 2) LR(s3, 3) LR(s4, 4) LR(s5, 5) LR(s6, 6) LR(s7, 7)
#undef LR
            /* P columns of the lanes (clamped into the tile's P for the gathers) */
            int8 g;
#define GL(s, l) g.s = ce[IMIN(IMAX(jc + l, ca), jmax)] - G0;
            GL(s0, 0) GL(s1, 1) GL(s2, 2) GL(s3, 3) GL(s4, 4) GL(s5, 5) GL(s6, 6) GL(s7, 7)
#undef GL
            const int contig = jc >= ca && jc + 7 <= jmax && g.s7 - g.s0 == 7;
            const int anyr = any(m), allr = all(m);
            float8 d0v = s0v, d1v = s1v, d2v = s2v, dac = ac, dbc = bc;
            if (!allr) {   /* slide every lane (restarting lanes are replaced below) */
                if (contig) {
                    __global const float *pa = P + (fi + T - 1) * pitch + g.s0 + T - 1;
                    __global const float *ps = P + (fi - 1) * pitch + g.s0 - 1;
                    SLIDE_P(LD8(pa), LD8(pa + plane), LD8(pa + 2 * plane), LD8(ps), LD8(ps + plane), LD8(ps + 2 * plane))
                } else {
                    const int8 ia = (int8)((fi + T - 1) * pitch + T - 1) + g, is = (int8)((fi - 1) * pitch - 1) + g;
                    SLIDE_P(GATHER8(P, ia), GATHER8(P + plane, ia), GATHER8(P + 2 * plane, ia),
                            GATHER8(P, is), GATHER8(P + plane, is), GATHER8(P + 2 * plane, is))
                }
                SLIDE_DX(rw + (i - 1) * 8, cw + jc - 1)
                d0v = s0v; d1v = s1v; d2v = s2v; dac = ac; dbc = bc;
            }
            if (anyr) {    /* direct sums */
                DIRECT_DX(i, jc)
                s0v = (float8)(0.0f); s1v = (float8)(0.0f); s2v = (float8)(0.0f);
                if (contig) {
                    for (int t = 0; t < T; ++t) {
                        __global const float *p = P + (fi + t) * pitch + g.s0 + t;
                        s0v += LD8(p); s1v += LD8(p + plane); s2v += LD8(p + 2 * plane);
                    }
                } else {
                    for (int t = 0; t < T; ++t) {
                        const int8 at = (int8)((fi + t) * pitch + t) + g;
                        s0v += GATHER8(P, at); s1v += GATHER8(P + plane, at); s2v += GATHER8(P + 2 * plane, at);
                    }
                }
                s0v = m ? s0v : d0v; s1v = m ? s1v : d1v; s2v = m ? s2v : d2v;
                ac = m ? ac : dac; bc = m ? bc : dbc;
            }
            const float8 av = w * (s0v + ac), bv = w * (s1v + bc), cv = w * s2v;
            es[k] = rw[i * 8] + LD8(cw + jc) - 2.0f * cv;
            xs[k] = av * av + bv * bv;
        }
    }
    /* sqrt is an out-of-line call in PoCL 3.0 (every live vector spilled around it): keep
     * S_i + S_j − 2c and a² + b² per step, take the square roots here */
    for (int k = kst; k < ns; ++k) {
        const int col = a + k;
        const int lo = IMAX(0, -col), hi = IMIN(7, nc - 1 - col);
        if (lo > hi) continue;
        const float8 d0 = es[k] - 2.0f * sqrt(xs[k]);
        const float8 d = d0 > 0.0f ? d0 : (float8)(0.0f);
        __global float *out = D + (sb + k - r0) * dpitch + col;
        STORE_MASKED(d, out, lo, hi)
    }
}

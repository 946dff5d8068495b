/* What the match stage keeps of one distance tile, computed where the tile is
 * (host: stmcl/engine/opencl_kernels.py:TileScanKernels; definitions: stmcl/engine/minima.py, the host
 * version these kernels are tested against).
 *
 * D is the tile's buffer: rows r0 … r0 + nr − 1, columns c0 … c0 + nc − 1 (absolute corpus frames),
 * row pitch dpitch. The tile's core (cr0 … cr1 − 1) × (cc0 … cc1 − 1) lies inside it with a halo of
 * one frame wherever the corpus has one, so every neighbour test of a core element reads the tile.
 *
 * mirror_lower: in a symmetric tile, copy each pair (i, j) with i < j that the tile holds both ways
 *   onto (j, i) — the value a consumer sees does not depend on the tiling (Engine._mirror_lower).
 * tile_minima: the match candidates of the core, in the view D (view row = tile row) and, off the
 *   diagonal, in Dᵀ (the lower triangle's rows, read from the upper tile); appended as
 *   (row, column, D bits) triples at an atomic counter (order not defined: the host sorts).
 *   row mode ("row"): D < T, strictly below the left neighbour, not above the right one
 *   (neighbours in the same clip of the column only); 2d mode: Kovar's 8-neighbourhood inside
 *   the clip-pair block, earlier neighbours (raster order) strictly, later ones not above.
 *   Inside a frame's own clip, |i − j| ≥ min_gap (≥ 1).
 * tile_pool: the core min-pooled by factor p over absolute frame groups (g = frame / p); cell
 *   (gr − cr0 / p, gc − cc0 / p) of out (row pitch opitch).
 */

#ifndef ROWS
#define ROWS 16
#endif

__kernel void mirror_lower(__global float *D, const int dpitch, const int ro, const int co, const int n)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= n || y >= n || y <= x) return;
    D[(ro + y) * dpitch + co + x] = D[(ro + x) * dpitch + co + y];
}

/* the view's value at (i, j), absolute frames: D itself, or (transpose) Dᵀ */
#define AT(i, j) (transpose ? D[((j) - r0) * dpitch + ((i) - c0)] : D[((i) - r0) * dpitch + ((j) - c0)])

/* Is view element (i, j), of value v < T, a candidate? (the rules of the file comment) */
static int candidate(__global const float *D, const int dpitch, const int r0, const int c0, const int transpose,
                     const int i, const int j, const float v, __global const int *clip, const int frames,
                     const int min_gap, const int mode2d)
{
    const int ci = clip[i], cj = clip[j];
    if (ci == cj && abs(i - j) < min_gap) return 0;
    const int left = j > 0 && clip[j - 1] == cj, right = j + 1 < frames && clip[j + 1] == cj;
    if (left && !(v < AT(i, j - 1))) return 0;
    if (right && !(v <= AT(i, j + 1))) return 0;
    if (mode2d) {
        const int up = i > 0 && clip[i - 1] == ci, down = i + 1 < frames && clip[i + 1] == ci;
        if (up) {
            if (!(v < AT(i - 1, j))) return 0;
            if (left && !(v < AT(i - 1, j - 1))) return 0;
            if (right && !(v < AT(i - 1, j + 1))) return 0;
        }
        if (down) {
            if (!(v <= AT(i + 1, j))) return 0;
            if (left && !(v <= AT(i + 1, j - 1))) return 0;
            if (right && !(v <= AT(i + 1, j + 1))) return 0;
        }
    }
    return 1;
}

static void append(__global int *out, const int capacity, __global int *count, const int i, const int j,
                   const float v)
{
    const int at = atomic_inc(count);
    if (at < capacity) {
        out[3 * at] = i;
        out[3 * at + 1] = j;
        out[3 * at + 2] = as_int(v);
    }
}

/* Each work-item: 8 consecutive core columns j0 … j0 + 7 × ROWS core rows. Most elements are not below
 * T: one float8 compare per row finds the few lanes to test. Every element is tested in the view D (as
 * row i, column j) and, off the diagonal (both ≠ 0), in Dᵀ (as row j, column i). */
__kernel void tile_minima(__global const float *D, const int dpitch, const int r0, const int c0,
                          const int cr0, const int cr1, const int cc0, const int cc1, const int both,
                          __global const int *clip, const int frames, const float threshold, const int min_gap,
                          const int mode2d, __global int *out, const int capacity, __global int *count)
{
    const int j0 = cc0 + 8 * (int)get_global_id(0), ia = cr0 + ROWS * (int)get_global_id(1);
    if (j0 >= cc1 || ia >= cr1) return;
    const int ib = min(ia + ROWS, cr1), lanes = min(8, cc1 - j0);
    const int8 bit = (int8)(1, 2, 4, 8, 16, 32, 64, 128);
    for (int i = ia; i < ib; ++i) {
        __global const float *row = D + (i - r0) * dpitch + (j0 - c0);
        int hits = 0;
        if (lanes == 8) {
            const float8 v = LD8(row);
            const int8 m = (v < threshold) & bit;
            hits = m.s0 | m.s1 | m.s2 | m.s3 | m.s4 | m.s5 | m.s6 | m.s7;
        } else {
            for (int l = 0; l < lanes; ++l) hits |= row[l] < threshold ? 1 << l : 0;
        }
        for (int l = 0; hits; ++l, hits >>= 1) {
            if (!(hits & 1)) continue;
            const float v = row[l];
            const int j = j0 + l;
            if (candidate(D, dpitch, r0, c0, 0, i, j, v, clip, frames, min_gap, mode2d))
                append(out, capacity, count, i, j, v);
            if (both && candidate(D, dpitch, r0, c0, 1, j, i, v, clip, frames, min_gap, mode2d))
                append(out, capacity, count, j, i, v);
        }
    }
}

__kernel void tile_pool(__global const float *D, const int dpitch, const int r0, const int c0,
                        const int cr0, const int cr1, const int cc0, const int cc1, const int p,
                        __global float *out, const int opitch)
{
    const int x = get_global_id(0), y = get_global_id(1);
    const int gr = cr0 / p + y, gc = cc0 / p + x;
    const int i0 = max(cr0, gr * p), i1 = min(cr1, gr * p + p);
    const int j0 = max(cc0, gc * p), j1 = min(cc1, gc * p + p);
    if (i0 >= i1 || j0 >= j1) return;
    float m = INFINITY;
    for (int i = i0; i < i1; ++i)
        for (int j = j0; j < j1; ++j)
            m = fmin(m, D[(i - r0) * dpitch + (j - c0)]);
    out[y * opitch + x] = m;
}

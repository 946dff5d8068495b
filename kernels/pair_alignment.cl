/* Distance and alignment (θ, x0, z0) for a list of pairs, straight from per-frame features
 * (host: stmcl/engine/opencl_kernels.py:PairAlignmentKernel). One work-item per pair; the same
 * formulas as window_distance.cl, with the per-frame products summed here over joints.
 * Frame features are frame-major, one float4 (ux, uz, v, 0) per joint: q[f*J + k] (one load for the
 * three); window data window-major: frame[i*T + t]. pair_alignment8 (the CPU kernel) takes 8 pairs per
 * work-item, one per float8 lane, with every lane's operations those of pair_alignment (the GPU kernel).
 */
#define PAIR_PARAMS \
    __global const float4 *aq, __global const int *aframe, __global const float *adx, __global const float *adz, \
    __global const float *amy, __global const float *aself, __global const float *axbar, __global const float *azbar, \
    __global const float4 *bq, __global const int *bframe, __global const float *bdx, __global const float *bdz, \
    __global const float *bmy, __global const float *bself, __global const float *bxbar, __global const float *bzbar, \
    __constant float *wt, const int T, __constant float *wj, const int J, \
    __global const int *rows, __global const int *cols, const int npairs, __global float *out

__kernel void pair_alignment(PAIR_PARAMS)
{
    const int n = get_global_id(0);
    if (n >= npairs) return;
    const int i = rows[n], j = cols[n];
    float a = 0.0f, b = 0.0f, c = 0.0f;
    for (int t = 0; t < T; ++t) {
        const int f = aframe[i * T + t], g = bframe[j * T + t];
        float pu = 0.0f, pv = 0.0f, py = 0.0f;
        for (int k = 0; k < J; ++k) {
            const float4 p = aq[f * J + k], q = bq[g * J + k];
            const float fx = p.x, fz = p.y, fy = p.z, gx = q.x, gz = q.y, gy = q.z;
            pu = fma(wj[k], fma(fx, gx, fz * gz), pu);
            pv = fma(wj[k], fma(fx, gz, -fz * gx), pv);
            py = fma(wj[k], fy * gy, py);
        }
        const float dxi = adx[i * T + t], dzi = adz[i * T + t];
        const float dxj = bdx[j * T + t], dzj = bdz[j * T + t];
        const float dmy = amy[i * T + t] - bmy[j * T + t];
        a = fma(wt[t], pu + fma(dxi, dxj, dzi * dzj), a);
        b = fma(wt[t], pv + fma(dxi, dzj, -dzi * dxj), b);
        c = fma(wt[t], py - 0.5f * dmy * dmy, c);
    }
    const float theta = atan2(b, a);
    const float cs = cos(theta), sn = sin(theta);
    out[4 * n + 0] = fmax(aself[i] + bself[j] - 2.0f * c - 2.0f * sqrt(fma(a, a, b * b)), 0.0f);
    out[4 * n + 1] = theta;
    out[4 * n + 2] = axbar[i] - bxbar[j] * cs - bzbar[j] * sn;
    out[4 * n + 3] = azbar[i] + bxbar[j] * sn - bzbar[j] * cs;
}
/* 8 pairs per work-item (lane l: pair 8n + l), each lane pair_alignment's operations in its order */
__kernel void pair_alignment8(PAIR_PARAMS)
{
    const int n0 = get_global_id(0) * 8;
    if (n0 >= npairs) return;
    int8 i, j;
    i.s0 = rows[min(n0 + 0, npairs - 1)]; i.s1 = rows[min(n0 + 1, npairs - 1)]; i.s2 = rows[min(n0 + 2, npairs - 1)];
    i.s3 = rows[min(n0 + 3, npairs - 1)]; i.s4 = rows[min(n0 + 4, npairs - 1)]; i.s5 = rows[min(n0 + 5, npairs - 1)];
    i.s6 = rows[min(n0 + 6, npairs - 1)]; i.s7 = rows[min(n0 + 7, npairs - 1)];
    j.s0 = cols[min(n0 + 0, npairs - 1)]; j.s1 = cols[min(n0 + 1, npairs - 1)]; j.s2 = cols[min(n0 + 2, npairs - 1)];
    j.s3 = cols[min(n0 + 3, npairs - 1)]; j.s4 = cols[min(n0 + 4, npairs - 1)]; j.s5 = cols[min(n0 + 5, npairs - 1)];
    j.s6 = cols[min(n0 + 6, npairs - 1)]; j.s7 = cols[min(n0 + 7, npairs - 1)];
    float8 a = (float8)(0.0f), b = (float8)(0.0f), c = (float8)(0.0f);
    for (int t = 0; t < T; ++t) {
        const int8 it = i * T + t, jt = j * T + t;
        const int8 f = GATHER8I(aframe, it) * J, g = GATHER8I(bframe, jt) * J;
        float8 pu = (float8)(0.0f), pv = (float8)(0.0f), py = (float8)(0.0f);
        for (int k = 0; k < J; ++k) {
            const int8 fk = f + k, gk = g + k;
            const float4 f0 = aq[fk.s0], f1 = aq[fk.s1], f2 = aq[fk.s2], f3 = aq[fk.s3];
            const float4 f4 = aq[fk.s4], f5 = aq[fk.s5], f6 = aq[fk.s6], f7 = aq[fk.s7];
            const float4 g0 = bq[gk.s0], g1 = bq[gk.s1], g2 = bq[gk.s2], g3 = bq[gk.s3];
            const float4 g4 = bq[gk.s4], g5 = bq[gk.s5], g6 = bq[gk.s6], g7 = bq[gk.s7];
            const float8 fx = (float8)(f0.x, f1.x, f2.x, f3.x, f4.x, f5.x, f6.x, f7.x);
            const float8 fz = (float8)(f0.y, f1.y, f2.y, f3.y, f4.y, f5.y, f6.y, f7.y);
            const float8 fy = (float8)(f0.z, f1.z, f2.z, f3.z, f4.z, f5.z, f6.z, f7.z);
            const float8 gx = (float8)(g0.x, g1.x, g2.x, g3.x, g4.x, g5.x, g6.x, g7.x);
            const float8 gz = (float8)(g0.y, g1.y, g2.y, g3.y, g4.y, g5.y, g6.y, g7.y);
            const float8 gy = (float8)(g0.z, g1.z, g2.z, g3.z, g4.z, g5.z, g6.z, g7.z);
            const float w = wj[k];
            pu = fma((float8)(w), fma(fx, gx, fz * gz), pu);
            pv = fma((float8)(w), fma(fx, gz, -fz * gx), pv);
            py = fma((float8)(w), fy * gy, py);
        }
        const float8 dxi = GATHER8(adx, it), dzi = GATHER8(adz, it);
        const float8 dxj = GATHER8(bdx, jt), dzj = GATHER8(bdz, jt);
        const float8 dmy = GATHER8(amy, it) - GATHER8(bmy, jt);
        const float8 w = (float8)(wt[t]);
        a = fma(w, pu + fma(dxi, dxj, dzi * dzj), a);
        b = fma(w, pv + fma(dxi, dzj, -dzi * dxj), b);
        c = fma(w, py - 0.5f * dmy * dmy, c);
    }
    /* θ lane by lane: the vector atan2/cos/sin of PoCL's library round differently from the scalar ones */
    float8 theta, cs, sn;
#define TRIG(s) theta.s = atan2(b.s, a.s); cs.s = cos(theta.s); sn.s = sin(theta.s);
    TRIG(s0) TRIG(s1) TRIG(s2) TRIG(s3) TRIG(s4) TRIG(s5) TRIG(s6) TRIG(s7)
    const float8 d = fmax(GATHER8(aself, i) + GATHER8(bself, j) - 2.0f * c - 2.0f * sqrt(fma(a, a, b * b)), 0.0f);
    const float8 x0 = GATHER8(axbar, i) - GATHER8(bxbar, j) * cs - GATHER8(bzbar, j) * sn;
    const float8 z0 = GATHER8(azbar, i) + GATHER8(bxbar, j) * sn - GATHER8(bzbar, j) * cs;
#define PUT(l, s) if (n0 + l < npairs) { out[4 * (n0 + l)] = d.s; out[4 * (n0 + l) + 1] = theta.s; \
                                          out[4 * (n0 + l) + 2] = x0.s; out[4 * (n0 + l) + 3] = z0.s; }
    PUT(0, s0) PUT(1, s1) PUT(2, s2) PUT(3, s3) PUT(4, s4) PUT(5, s5) PUT(6, s6) PUT(7, s7)
}

/* Distance and alignment (θ, x0, z0) for a list of pairs, straight from per-frame features
 * (host: stmcl/engine/opencl.py:PairAlignmentKernel). One work-item per pair; the same
 * formulas as window_distance.cl, with the per-frame products summed here over joints.
 * Features are frame-major: ux[f*J + k]; window data window-major: frame[i*T + t].
 */
__kernel void pair_alignment(__global const float *aux, __global const float *auz, __global const float *av,
                             __global const int *aframe, __global const float *adx, __global const float *adz,
                             __global const float *amy, __global const float *aself,
                             __global const float *axbar, __global const float *azbar,
                             __global const float *bux, __global const float *buz, __global const float *bv,
                             __global const int *bframe, __global const float *bdx, __global const float *bdz,
                             __global const float *bmy, __global const float *bself,
                             __global const float *bxbar, __global const float *bzbar,
                             __constant float *wt, const int T, __constant float *wj, const int J,
                             __global const int *rows, __global const int *cols, const int npairs,
                             __global float *out)
{
    const int n = get_global_id(0);
    if (n >= npairs) return;
    const int i = rows[n], j = cols[n];
    float a = 0.0f, b = 0.0f, c = 0.0f;
    for (int t = 0; t < T; ++t) {
        const int f = aframe[i * T + t], g = bframe[j * T + t];
        float pu = 0.0f, pv = 0.0f, py = 0.0f;
        for (int k = 0; k < J; ++k) {
            const float fx = aux[f * J + k], fz = auz[f * J + k], fy = av[f * J + k];
            const float gx = bux[g * J + k], gz = buz[g * J + k], gy = bv[g * J + k];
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

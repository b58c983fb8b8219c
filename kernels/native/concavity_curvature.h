// concavity_curvature.h: the body of a wp.func_native snippet (kernels/concavity.py; see the comment above _CURVATURE_NATIVE there).
typedef decltype(fx) S;
const int B = 64;
const int height = zs.shape[1], width = zs.shape[2];
const int c0 = blk * B;
const int nc = width - c0 < B ? width - c0 : B;
const S zero = S(0.0), half = S(0.5), two = S(2.0), quarter = S(0.25);
S gx[3][B + 2], gy[3][B + 2], gz[3][B + 2];
wp::uint8 go[3][B + 2];
for (int k = 0; k < 3; ++k) {
    const int rr = r + k - 1;
    const bool rin = rr >= 0 && rr < height;
    const int rc = rr < 0 ? 0 : (rr >= height ? height - 1 : rr);
    const S* zrow = (const S*)((const char*)zs.data + n * zs.strides[0] + rc * zs.strides[1]);
    const wp::uint8* orow = (const wp::uint8*)((const char*)ok.data + n * ok.strides[0] + rc * ok.strides[1]);
    const S yk = (S(rr) - cy) / fy;
    for (int i = 0; i < nc + 2; ++i) {  // image column c0 - 1 + i
        const int cc = c0 - 1 + i;
        const int ci = cc < 0 ? 0 : (cc >= width ? width - 1 : cc);
        const S d = zrow[ci];
        const bool good = rin & (cc >= 0) & (cc < width) & (orow[ci] != 0);
        const S xd = (S(cc) - cx) / fx * d, yd = yk * d;
        gx[k][i] = good ? xd : zero;
        gy[k][i] = good ? yd : zero;
        gz[k][i] = good ? d : zero;
        go[k][i] = good ? wp::uint8(1) : wp::uint8(0);
    }
}
S* dst = (S*)((char*)out.data + n * out.strides[0] + r * out.strides[1]) + c0;
const S undefined = nan_undefined != 0 ? S(NAN) : zero;
for (int j = 0; j < nc; ++j) {
    const S p0 = gx[1][j + 1], p1 = gy[1][j + 1], p2 = gz[1][j + 1];
    const S pu0 = (gx[1][j + 2] - gx[1][j]) * half, pu1 = (gy[1][j + 2] - gy[1][j]) * half;
    const S pu2 = (gz[1][j + 2] - gz[1][j]) * half;
    const S pv0 = (gx[2][j + 1] - gx[0][j + 1]) * half, pv1 = (gy[2][j + 1] - gy[0][j + 1]) * half;
    const S pv2 = (gz[2][j + 1] - gz[0][j + 1]) * half;
    const S puu0 = gx[1][j + 2] - p0 * two + gx[1][j], puu1 = gy[1][j + 2] - p1 * two + gy[1][j];
    const S puu2 = gz[1][j + 2] - p2 * two + gz[1][j];
    const S pvv0 = gx[2][j + 1] - p0 * two + gx[0][j + 1], pvv1 = gy[2][j + 1] - p1 * two + gy[0][j + 1];
    const S pvv2 = gz[2][j + 1] - p2 * two + gz[0][j + 1];
    const S puv0 = (gx[2][j + 2] - gx[2][j] - gx[0][j + 2] + gx[0][j]) * quarter;
    const S puv1 = (gy[2][j + 2] - gy[2][j] - gy[0][j + 2] + gy[0][j]) * quarter;
    const S puv2 = (gz[2][j + 2] - gz[2][j] - gz[0][j + 2] + gz[0][j]) * quarter;
    S n0 = pu1 * pv2 - pu2 * pv1, n1 = pu2 * pv0 - pu0 * pv2, n2 = pu0 * pv1 - pu1 * pv0;  // wp::cross
    const S nn = wp::sqrt((n0 * n0 + n1 * n1) + n2 * n2);
    const bool pos = nn > zero;
    const S q0 = n0 / nn, q1 = n1 / nn, q2 = n2 / nn;
    n0 = pos ? q0 : n0; n1 = pos ? q1 : n1; n2 = pos ? q2 : n2;
    const bool flip = (n0 * p0 + n1 * p1) + n2 * p2 > zero;
    n0 = flip ? -n0 : n0; n1 = flip ? -n1 : n1; n2 = flip ? -n2 : n2;
    const S e = (pu0 * pu0 + pu1 * pu1) + pu2 * pu2;
    const S f = (pu0 * pv0 + pu1 * pv1) + pu2 * pv2;
    const S g = (pv0 * pv0 + pv1 * pv1) + pv2 * pv2;
    const S l_ = (puu0 * n0 + puu1 * n1) + puu2 * n2;
    const S m = (puv0 * n0 + puv1 * n1) + puv2 * n2;
    const S nn2 = (pvv0 * n0 + pvv1 * n1) + pvv2 * n2;
    const S det = e * g - f * f;
    const bool all = (go[0][j] & go[0][j + 1] & go[0][j + 2] & go[1][j] & go[1][j + 1] & go[1][j + 2] & go[2][j]
                      & go[2][j + 1] & go[2][j + 2]) != 0;
    const S value = (e * nn2 - two * f * m + g * l_) / (two * det);
    dst[j] = (pos & (det > zero) & all) ? value : undefined;
}

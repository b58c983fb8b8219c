// concavity_smooth_cols.h: the body of a wp.func_native snippet (kernels/concavity.py; see the comment above _SMOOTH_COLS_NATIVE there).
typedef decltype(min_weight) S;
const int B = 64;
const int width = a0.shape[2];
const int rad = k0.shape[0] / 2;
const int c0 = blk * B;
const int nc = width - c0 < B ? width - c0 : B;
const S zero = S(0.0);
S s00[B], s10[B], s01[B], s20[B], s02[B], s11[B], z00[B], z10[B], z01[B];
for (int j = 0; j < B; ++j) {
    s00[j] = zero; s10[j] = zero; s01[j] = zero; s20[j] = zero; s02[j] = zero; s11[j] = zero;
    z00[j] = zero; z10[j] = zero; z01[j] = zero;
}
const S* K0 = (const S*)k0.data;
const S* K1 = (const S*)k1.data;
const S* K2 = (const S*)k2.data;
const S* q0 = (const S*)((const char*)a0.data + n * a0.strides[0] + r * a0.strides[1]);
const S* q1 = (const S*)((const char*)a1.data + n * a1.strides[0] + r * a1.strides[1]);
const S* q2 = (const S*)((const char*)a2.data + n * a2.strides[0] + r * a2.strides[1]);
const S* g0 = (const S*)((const char*)b0.data + n * b0.strides[0] + r * b0.strides[1]);
const S* g1 = (const S*)((const char*)b1.data + n * b1.strides[0] + r * b1.strides[1]);
for (int t = -rad; t <= rad; ++t) {
    const int o = c0 + t;  // column of lane j: o + j, inside the image for jlo <= j < jhi
    const int jlo = o < 0 ? -o : 0;
    const int jhi = width - o < nc ? width - o : nc;
    const S w0 = K0[t + rad], w1 = K1[t + rad], w2 = K2[t + rad];
    for (int j = jlo; j < jhi; ++j) {
        const S p0 = q0[o + j], p1 = q1[o + j], p2 = q2[o + j], u0 = g0[o + j], u1 = g1[o + j];
        s00[j] = s00[j] + w0 * p0;
        s10[j] = s10[j] + w1 * p0;
        s01[j] = s01[j] + w0 * p1;
        s20[j] = s20[j] + w2 * p0;
        s02[j] = s02[j] + w0 * p2;
        s11[j] = s11[j] + w1 * p1;
        z00[j] = z00[j] + w0 * u0;
        z10[j] = z10[j] + w1 * u0;
        z01[j] = z01[j] + w0 * u1;
    }
}
S* zrow = (S*)((char*)zs.data + n * zs.strides[0] + r * zs.strides[1]) + c0;
wp::uint8* okrow = (wp::uint8*)((char*)ok.data + n * ok.strides[0] + r * ok.strides[1]) + c0;
for (int j = 0; j < nc; ++j) {
    const S det = s00[j] * (s20[j] * s02[j] - s11[j] * s11[j]) - s10[j] * (s10[j] * s02[j] - s11[j] * s01[j])
        + s01[j] * (s10[j] * s11[j] - s20[j] * s01[j]);
    const S det_a = z00[j] * (s20[j] * s02[j] - s11[j] * s11[j]) - s10[j] * (z10[j] * s02[j] - s11[j] * z01[j])
        + s01[j] * (z10[j] * s11[j] - s20[j] * z01[j]);
    if (s00[j] >= min_weight && det > det_min) {
        zrow[j] = det_a / det + zc;
        okrow[j] = wp::uint8(1);
    } else {
        zrow[j] = zero;
        okrow[j] = wp::uint8(0);
    }
}

// concavity_moments_rows.h: the body of a wp.func_native snippet (kernels/concavity.py; see the comment above _MOMENTS_ROWS_NATIVE there).
typedef decltype(zero) S;
const int B = 64;
const int height = vw.shape[1], width = vw.shape[2];
const int rad = k0.shape[0] / 2;
const int c0 = blk * B;
const int nc = width - c0 < B ? width - c0 : B;
S s0[B], s1[B], s2[B], t0[B], t1[B];
for (int j = 0; j < B; ++j) { s0[j] = zero; s1[j] = zero; s2[j] = zero; t0[j] = zero; t1[j] = zero; }
const S* K0 = (const S*)k0.data;
const S* K1 = (const S*)k1.data;
const S* K2 = (const S*)k2.data;
for (int t = -rad; t <= rad; ++t) {
    const int rr = r + t;
    if (rr < 0 || rr >= height) continue;
    const S* v = (const S*)((const char*)vw.data + n * vw.strides[0] + rr * vw.strides[1]) + c0;
    const S* u = (const S*)((const char*)vz.data + n * vz.strides[0] + rr * vz.strides[1]) + c0;
    const S w0 = K0[t + rad], w1 = K1[t + rad], w2 = K2[t + rad];
    for (int j = 0; j < nc; ++j) {
        s0[j] = s0[j] + w0 * v[j];
        s1[j] = s1[j] + w1 * v[j];
        s2[j] = s2[j] + w2 * v[j];
        t0[j] = t0[j] + w0 * u[j];
        t1[j] = t1[j] + w1 * u[j];
    }
}
S* o0 = (S*)((char*)a0.data + n * a0.strides[0] + r * a0.strides[1]) + c0;
S* o1 = (S*)((char*)a1.data + n * a1.strides[0] + r * a1.strides[1]) + c0;
S* o2 = (S*)((char*)a2.data + n * a2.strides[0] + r * a2.strides[1]) + c0;
S* p0 = (S*)((char*)b0.data + n * b0.strides[0] + r * b0.strides[1]) + c0;
S* p1 = (S*)((char*)b1.data + n * b1.strides[0] + r * b1.strides[1]) + c0;
for (int j = 0; j < nc; ++j) { o0[j] = s0[j]; o1[j] = s1[j]; o2[j] = s2[j]; p0[j] = t0[j]; p1[j] = t1[j]; }

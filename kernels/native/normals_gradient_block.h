// normals_gradient_block.h: the body of a wp.func_native snippet after normals_block_prelude.h (kernels/normals.py; see the comment above _GRADIENT_BLOCK_NATIVE there).
const S zero = S(0.0);
S ux[B], uy[B], uz[B], vx[B], vy[B], vz[B], zc[B], fz[B];
const char* base = (const char*)planes.data + n * planes.strides[0];
const S* zrow0 = (const S*)(base + 6 * planes.strides[1] + r * planes.strides[2]) + c0;
for (int j = 0; j < B; ++j) {
    ux[j] = zero; uy[j] = zero; uz[j] = zero; vx[j] = zero; vy[j] = zero; vz[j] = zero;
    zc[j] = j < nc ? zrow0[j] : zero;
    fz[j] = factor * zc[j];
}
const int r0 = r - half_window > 0 ? r - half_window : 0;
const int r1 = r + half_window + 1 < height ? r + half_window + 1 : height;
for (int rr = r0; rr < r1; ++rr) {
    const S* q[7];
    for (int k = 0; k < 7; ++k) q[k] = (const S*)(base + k * planes.strides[1] + rr * planes.strides[2]);
    const S *qux = q[0], *quy = q[1], *quz = q[2], *qvx = q[3], *qvy = q[4], *qvz = q[5], *qz = q[6];
    const wp::uint8* orow = (const wp::uint8*)((const char*)ok_d.data + n * ok_d.strides[0] + rr * ok_d.strides[1]);
    const int adr = rr - r < 0 ? r - rr : rr - r;
    for (int dc = -half_window; dc <= half_window; ++dc) {
        const int o = c0 + dc;  // column of lane j: o + j, inside the image for jlo <= j < jhi
        const int jlo = o < 0 ? -o : 0;
        const int jhi = width - o < nc ? width - o : nc;
        const int adc = dc < 0 ? -dc : dc;
        const S dist = S(adr > adc ? adr : adc);
        const bool centre = rr == r && dc == 0;
        for (int j = jlo; j < jhi; ++j) {
            const int cc = o + j;
            // Loaded unconditionally (a select of two values, not a conditional load): no masked memory ops.
            const S a0 = qux[cc], a1 = quy[cc], a2 = quz[cc], b0 = qvx[cc], b1 = qvy[cc], b2 = qvz[cc];
            const bool take = (orow[cc] != 0) & (centre | (wp::abs(qz[cc] - zc[j]) <= fz[j] * dist));
            ux[j] = ux[j] + (take ? a0 : zero);
            uy[j] = uy[j] + (take ? a1 : zero);
            uz[j] = uz[j] + (take ? a2 : zero);
            vx[j] = vx[j] + (take ? b0 : zero);
            vy[j] = vy[j] + (take ? b1 : zero);
            vz[j] = vz[j] + (take ? b2 : zero);
        }
    }
}
const wp::uint8* crow = (const wp::uint8*)((const char*)valid.data + n * valid.strides[0] + r * valid.strides[1]) + c0;
const V* prow = (const V*)((const char*)points.data + n * points.strides[0] + r * points.strides[1]) + c0;
V* out = (V*)((char*)normals.data + n * normals.strides[0] + r * normals.strides[1]) + c0;
const S nan = S(NAN);
for (int j = 0; j < nc; ++j) {
    const V w = wp::cross(V(ux[j], uy[j], uz[j]), V(vx[j], vy[j], vz[j]));
    const S norm = wp::sqrt((w[0] * w[0] + w[1] * w[1]) + w[2] * w[2]);
    if (crow[j] == 0 || !(norm > zero)) {
        out[j] = V(nan, nan, nan);
        continue;
    }
    V u(w[0] / norm, w[1] / norm, w[2] / norm);
    const V p = prow[j];
    if ((u[0] * p[0] + u[1] * p[1]) + u[2] * p[2] > zero) u = -u;
    out[j] = u;
}

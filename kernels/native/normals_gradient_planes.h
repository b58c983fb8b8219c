// normals_gradient_planes.h: the body of a wp.func_native snippet after normals_block_prelude.h (kernels/normals.py; see the comment above _GRADIENT_PLANES_NATIVE there).
const S half = S(0.5), zero = S(0.0);
const V vzero(zero);
const char* pbase = (const char*)points.data + n * points.strides[0];
const char* vbase = (const char*)valid.data + n * valid.strides[0];
const V* prow = (const V*)(pbase + r * points.strides[1]);
const V* pn = r > 0 ? (const V*)(pbase + (r - 1) * points.strides[1]) : nullptr;
const V* ps = r + 1 < height ? (const V*)(pbase + (r + 1) * points.strides[1]) : nullptr;
const wp::uint8* vrow = (const wp::uint8*)(vbase + r * valid.strides[1]);
const wp::uint8* vn = r > 0 ? (const wp::uint8*)(vbase + (r - 1) * valid.strides[1]) : nullptr;
const wp::uint8* vs = r + 1 < height ? (const wp::uint8*)(vbase + (r + 1) * valid.strides[1]) : nullptr;
S* pl[7];
for (int k = 0; k < 7; ++k)
    pl[k] = (S*)((char*)planes.data + n * planes.strides[0] + k * planes.strides[1] + r * planes.strides[2]);
wp::uint8* okrow = (wp::uint8*)((char*)ok_d.data + n * ok_d.strides[0] + r * ok_d.strides[1]);
for (int c = c0; c < c0 + nc; ++c) {
    const V p = prow[c];
    const V pe = c + 1 < width ? prow[c + 1] : vzero;
    const V pw = c > 0 ? prow[c - 1] : vzero;
    const V pss = ps ? ps[c] : vzero;
    const V pnn = pn ? pn[c] : vzero;
    const V u = (pe - pw) * half;
    const V v = (pss - pnn) * half;
    pl[0][c] = u[0]; pl[1][c] = u[1]; pl[2][c] = u[2];
    pl[3][c] = v[0]; pl[4][c] = v[1]; pl[5][c] = v[2];
    pl[6][c] = p[2];
    const S z = p[2];
    const S fz = factor * z * S(1);
    bool good = vrow[c] != 0 && c + 1 < width && c > 0 && ps && pn;
    good = good && vrow[c + 1] != 0 && wp::abs(pe[2] - z) <= fz;
    good = good && vrow[c - 1] != 0 && wp::abs(pw[2] - z) <= fz;
    good = good && vs[c] != 0 && wp::abs(pss[2] - z) <= fz;
    good = good && vn[c] != 0 && wp::abs(pnn[2] - z) <= fz;
    okrow[c] = good ? wp::uint8(1) : wp::uint8(0);
}

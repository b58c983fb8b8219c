// soft_rect_native: soft votes of a rectangle enter or leave (as hard_rect.h): counts +- the
// fixed-point weight, Q from the fixed-point c log c of the new and the old count (cached per bin
// in fcache, or recomputed where cached is 0). The loop of soft_rect, on raw pointers.
long long ds = 0, d1 = 0, d2 = 0;
if (ya < yb) {
    const long long* wv = wq.data;
    long long* cnt = counts.data + hb;
    long long* fc = fcache.data + hb;
    const long long sg = sign;
    WJ_RECT_BEGIN
            const long long m = wv[v];
            if (m != 0) {
                const int b = cp[v];
                const long long old = cnt[b];
                const long long nw = old + sg * m;
                cnt[b] = nw;
                const double c = double(nw) * inv_cunit;
                const long long fn = c > 1.0e-9 ? (long long)(c * flog(c) * unit) : 0;
                long long fo = 0;
                if (cached != 0) {
                    fo = fc[b];
                    fc[b] = fn;
                } else {
                    const double co = double(old) * inv_cunit;
                    fo = co > 1.0e-9 ? (long long)(co * flog(co) * unit) : 0;
                }
                if (b < split) d1 += fn - fo; else d2 += fn - fo;
            }
    WJ_RECT_END
}
acc.data[slot] = ds * sign;
acc.data[slot + 1] = d1;
acc.data[slot + 2] = d2;

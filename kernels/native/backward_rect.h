// backward_rect_native: votes of a rectangle enter (sign 1) or leave (-1) in the backward pass;
// each touched bin's running integral is brought up to date and recorded into the vote's cotangent.
// Returns dS. The loop of backward_rect (its docstring has the bin state), on raw pointers.
int ds = 0;
if (ya < yb) {
    const long long* wv = wq.data;
    double* st = state.data;
    double* aw = adj_w.data;
    const double sg = double(sign);
    const long long sgi = sign;
    WJ_RECT_BEGIN
            const int b = cp[v];
            double* s4 = st + 4 * (hb + b);
            const double tv = s4[2] + s4[1] * (gp - s4[3]);
            wp::atomic_add(aw + v, sg * tv);
            s4[2] = tv;
            s4[3] = gp;
            const long long m = wv[v];
            if (m != 0) {
                const double cnt = s4[0] + double(sgi * m);
                s4[0] = cnt;
                const double c = cnt * inv_cunit;
                s4[1] = c > 1.0e-9 ? flog(c) + 1.0 : 0.0;
            }
    WJ_RECT_END
}
return ds * sign;

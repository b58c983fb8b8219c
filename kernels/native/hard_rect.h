// hard_rect_native: hard votes of a rectangle enter (sign 1) or leave (-1) thread histogram hb
// (int32 counts; qtable the fixed-point c log c of a count). (dS, dQ1, dQ2) go to acc[slot ..
// slot + 2]: a native function returns one value. The loop of hard_rect, on raw pointers.
long long ds = 0, d1 = 0, d2 = 0;
if (ya < yb) {
    int* cnt = counts.data + hb;
    const long long* qt = qtable.data;
    WJ_RECT_BEGIN
            const int b = cp[v];
            int* q = cnt + b;
            const int old = *q;
            const int nw = old + sign;
            *q = nw;
            const long long dq = qt[nw] - qt[old];
            if (b < split) d1 += dq; else d2 += dq;
    WJ_RECT_END
}
acc.data[slot] = ds * sign;
acc.data[slot + 1] = d1;
acc.data[slot + 2] = d2;

// The loops over one rectangle of votes entering or leaving the window: image columns xa..xb-1
// (image column c0 + x), rows ya..yb-1, each column one contiguous run of its vote list (prefix
// counts: column_votes_kernel). The statements between WJ_RECT_BEGIN and WJ_RECT_END run once per
// vote slot v (its bin cp[v]); ds counts the voting pixels. The caller checks ya < yb.
#define WJ_RECT_BEGIN                                        \
    const int* pf = prefix.data;                             \
    const int* cp = codes.data;                              \
    for (int x = xa; x < xb; ++x) {                          \
        const int col = c0 + x;                              \
        const int a = pf[col * (height + 1) + ya];           \
        const int e = pf[col * (height + 1) + yb];           \
        ds += e - a;                                         \
        const int vb = col * height * k_slots;               \
        const int v1 = vb + e * k_slots;                     \
        for (int v = vb + a * k_slots; v < v1; ++v) {
#define WJ_RECT_END                                          \
        }                                                    \
    }

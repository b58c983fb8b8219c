// block_backward_native: cotangents of the vote weights, one output row and one chunk of bins a
// thread block (CUDA). Preceded by fast_log.h, block_config.h and
// block_task.cuh (the task and its column vote ranges).
//
// The lazy per-bin integral of the thread kernels' backward (T_b = tsum + (log c_b + 1)(Gp - gplast)),
// shared by the block: a step runs in micro-steps of up to bd * kBlockHold vote slots, each in two
// phases split by a barrier: (A) every slot reads its bin's state (nothing is written), brings T_b up
// to date and records it (+ at entry, - at exit) into the vote's cotangent; (B) every slot writes the
// bin's new tsum and gplast (all slots of a bin computed the same values from the same state) and adds
// its weight to the count. The counts, tsum and gplast (8 bytes each) of 64 x 64 bins exceed a block's
// 48 kB of static shared memory, so a task is one output row and one chunk of chunk_bins <=
// kBlockBackwardBins bins (slots of other bins are skipped). Gradients equal the thread kernels' to
// rounding (float64 sums in another order).
//
// Without __CUDA_ARCH__ the same code runs one block a task with its lanes one after another, its
// shared state and the lanes' held slots in the CPU scratch: the CPU tests of this kernel's logic.
#if defined(__CUDA_ARCH__)
    __shared__ long long cnt[kBlockBackwardBins];
    __shared__ double isum[kBlockBackwardBins];
    __shared__ double glast[kBlockBackwardBins];
    int h_lb[kBlockHold];
    double h_ib[kBlockHold];
    long long h_m[kBlockHold];
#define HIX(k) (k)
#else
    long long* cnt = scratch.data;
    double* isum = dscratch.data;
    double* glast = dscratch.data + kBlockBackwardBins;
    int* h_lb = hold_i.data;  // the lanes' held slots, lane-major
    double* h_ib = hold_d.data;
    long long* h_m = hold_l.data;
#define HIX(k) (lane * kBlockHold + (k))
#endif

    const int R = kBlockHold;
    // Add m to bin lb's count (atomically on CUDA).
    auto add_count = [&](int lb, long long m) {
#if defined(__CUDA_ARCH__)
        atomicAdd((unsigned long long*)(cnt + lb), (unsigned long long)m);
#else
        cnt[lb] += m;
#endif
    };
    // T_b of bin lb at running sum g: tsum + (log c_b + 1)(g - gplast).
    auto t_now = [&](int lb, double g) {
        const double c = double(cnt[lb]) * inv_cunit;
        const double lc = c > 1.0e-9 ? flog(c) + 1.0 : 0.0;
        return isum[lb] + lc * (g - glast[lb]);
    };

    const int b0 = chunk * chunk_bins;
    const int nbc = n_codes - b0 < chunk_bins ? n_codes - b0 : chunk_bins;
    double* aw = adj_w.data;
    for (int lane = lane0; lane < lane1; ++lane)
        for (int i = lane; i < nbc; i += bd) {
            cnt[i] = 0;
            isum[i] = 0.0;
            glast[i] = 0.0;
        }

    sync_block();

    int total = 0;
    double gp = 0.0;
    int cl = 0, cr = 0;
    const size_t obase = (size_t)row * n_cols_out;
    bool fresh = true;  // nothing has entered yet: every T_b is 0 and gp = 0
    for (int ox = 0; ox < n_cols_out; ++ox) {
        int nl, nr;
        if (!step_window(ox, nl, nr, cl, cr, total, [](int, int) {})) break;
        const double gval = gradd.data[obase + ox];
        const int lx1 = nl < cr ? nl : cr;  // leaving: [cl, lx1); entering: [ex0, nr)
        const int ex0 = cr > nl ? cr : nl;
        int ds = 0;
        int touched = 0;  // vote slots leaving or entering: the same in every thread of the block
        for (int xc = cl; xc < lx1; ++xc) {
            const int d = colr[2 * xc + 1] - colr[2 * xc];
            ds -= d;
            touched += d * k_slots;
        }
        for (int xc = ex0; xc < nr; ++xc) {
            const int d = colr[2 * xc + 1] - colr[2 * xc];
            ds += d;
            touched += d * k_slots;
        }
        if (touched > 0 && fresh) {
            // the first votes of the row, into an empty state at gp = 0: every T_b is 0, so they
            // record nothing on entry; only the counts change
            int off = 0;
            for (int xc = ex0; xc < nr; ++xc)
                deal_column(xc, off, [&](int v) {
                    const int lb = cp[v] - b0;
                    const long long m = wv[v];
                    if (lb < 0 || lb >= nbc || m == 0) return;
                    add_count(lb, m);
                });

            sync_block();

            fresh = false;
        } else if (touched > 0) {
            for (int f0 = 0; f0 < touched; f0 += bd * R) {
                // phase A: read the state, record T_b into the cotangents, hold (bin, T_b, weight)
                for (int lane = lane0; lane < lane1; ++lane) {
                    for (int k = 0; k < R; ++k) {
                        h_lb[HIX(k)] = -1;
                        int f = f0 + lane + k * bd;  // this slot's place in the step's runs
                        if (f >= touched) continue;
                        int v = -1;
                        double sg = -1.0;
                        for (int xc = cl; xc < lx1 && v < 0; ++xc) {
                            const int len = (colr[2 * xc + 1] - colr[2 * xc]) * k_slots;
                            if (f < len) v = (c0 + xc) * height * k_slots + colr[2 * xc] * k_slots + f;
                            else f -= len;
                        }
                        for (int xc = ex0; xc < nr && v < 0; ++xc) {
                            const int len = (colr[2 * xc + 1] - colr[2 * xc]) * k_slots;
                            sg = 1.0;
                            if (f < len) v = (c0 + xc) * height * k_slots + colr[2 * xc] * k_slots + f;
                            else f -= len;
                        }
                        const int lb = cp[v] - b0;
                        if (lb < 0 || lb >= nbc) continue;
                        const double tv = t_now(lb, gp);
#if defined(__CUDA_ARCH__)
                        atomicAdd(aw + v, sg * tv);
#else
                        aw[v] += sg * tv;
#endif
                        h_lb[HIX(k)] = lb;
                        h_ib[HIX(k)] = tv;
                        h_m[HIX(k)] = (sg > 0.0 ? 1 : -1) * wv[v];
                    }
                }

                sync_block();

                // phase B: the bins' new state (equal values from every slot of a bin) and counts
                for (int lane = lane0; lane < lane1; ++lane) {
                    for (int k = 0; k < R; ++k) {
                        const int lb = h_lb[HIX(k)];
                        if (lb < 0) continue;
                        isum[lb] = h_ib[HIX(k)];
                        glast[lb] = gp;
                        const long long m = h_m[HIX(k)];
                        if (m != 0) add_count(lb, m);
                    }
                }

                sync_block();

            }
        }
        cl = nl;
        cr = nr;
        total += ds;
        if (total > 0) gp = gp + gval / (double(total) * log_base);
    }
    // the last window's votes leave: - T_b at exit (reads only)
    {
        int off = 0;
        for (int xc = cl; xc < cr; ++xc)
            deal_column(xc, off, [&](int v) {
                const int lb = cp[v] - b0;
                if (lb < 0 || lb >= nbc) return;
                const double tv = t_now(lb, gp);
#if defined(__CUDA_ARCH__)
                atomicAdd(aw + v, -tv);
#else
                aw[v] -= tv;
#endif
            });
    }
#undef HIX

    sync_block();

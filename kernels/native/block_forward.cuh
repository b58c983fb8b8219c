// block_forward_native: window sums (S, Q) of hard or soft votes, one output row of one image a
// thread block (CUDA), its histogram in shared memory. Preceded by fast_log.h, block_config.h and
// block_task.cuh (the task and its column vote ranges).
//
// A task is one output row: the block loads the vote ranges of every image column over the row's
// window rows (prefix counts, into shared memory colr), then slides its window along the row; at
// each step its threads share the votes leaving and entering (one contiguous run of the column vote
// lists per image column, dealt round-robin so every thread gets its turn). Each update is an atomic
// add on the shared count that returns the old count, so f(new) - f(old) (f the fixed-point c log c,
// as the thread kernels) is known at once. A step's differences telescope per bin whatever order the
// atomics take, so its dQ is exact; a warp reduction and one shared accumulator give it to thread 0,
// which stores the window's (S, Q) after one __syncthreads (the accumulators rotate through three
// slots, so one barrier a step suffices; steps with no vote leaving or entering take none);
// sums_map_kernel turns the sums into the map with the thread kernels' entropy_value. Hard and soft,
// joint and marginal, any stride; the map is bit-identical to the thread kernels' (both exact).
//
// Without __CUDA_ARCH__ the same code runs one block a task with its lanes one after another (lane0
// .. lane1), its shared state in the CPU scratch: the CPU tests of this kernel's logic.
#if defined(__CUDA_ARCH__)
    __shared__ long long hist[kBlockBins];
    __shared__ long long accs[6];
#else
    long long* hist = scratch.data;  // one block at a time: Warp's CPU launches are serial
    long long accs[6];
#endif

    int* h32 = (int*)hist;
    const long long* qt = qtable.data;
    const int n_words = soft ? n_codes : (n_codes + 1) / 2;
    for (int lane = lane0; lane < lane1; ++lane)
        for (int i = lane; i < n_words; i += bd) hist[i] = 0;
    if (lane0 == 0)
        for (int i = 0; i < 6; ++i) accs[i] = 0;

    sync_block();

    int phase = 0;
    int total = 0;
    long long q1 = 0, q2 = 0;
    int cl = 0, cr = 0;
    const size_t obase = (size_t)row * n_cols_out;
    for (int ox = 0; ox < n_cols_out; ++ox) {
        int nl, nr;
        const bool more = step_window(ox, nl, nr, cl, cr, total, [&](int o0, int o1) {
            for (int lane = lane0; lane < lane1; ++lane)  // the steps jumped over keep S = Q = 0
                for (int i = o0 + lane; i < o1; i += bd) {
                    sums.data[obase + i] = 0;
                    qs1.data[obase + i] = 0;
                    if (marginal) qs2.data[obase + i] = 0;
                }
        });
        if (!more) break;
        long long d1 = 0, d2 = 0;
        int ds = 0;
        int touched = 0;  // vote slots leaving or entering: the same in every thread of the block
        int off = 0;
        for (int pass = 0; pass < 2; ++pass) {
            const int xa = pass ? (cr > nl ? cr : nl) : cl;
            const int xb = pass ? nr : (nl < cr ? nl : cr);
            const int sg = pass ? 1 : -1;
            for (int xc = xa; xc < xb; ++xc) {
                ds += sg * (colr[2 * xc + 1] - colr[2 * xc]);
                touched += (colr[2 * xc + 1] - colr[2 * xc]) * k_slots;
                deal_column(xc, off, [&](int v) {
                    const int b = cp[v];
                    long long df = 0;
                    if (soft) {
                        const long long m = sg * wv[v];
                        if (m == 0) return;
#if defined(__CUDA_ARCH__)
                        const long long old = (long long)atomicAdd((unsigned long long*)(hist + b),
                                                                   (unsigned long long)m);
#else
                        const long long old = hist[b];
                        hist[b] = old + m;
#endif
                        const long long nw = old + m;
                        const double cn = double(nw) * inv_cunit;
                        const double co = double(old) * inv_cunit;
                        const long long fn = cn > 1.0e-9 ? (long long)(cn * flog(cn) * unit) : 0;
                        const long long fo = co > 1.0e-9 ? (long long)(co * flog(co) * unit) : 0;
                        df = fn - fo;
                    } else {
#if defined(__CUDA_ARCH__)
                        const int old = atomicAdd(h32 + b, sg);
#else
                        const int old = h32[b];
                        h32[b] = old + sg;
#endif
                        df = qt[old + sg] - qt[old];
                    }
                    if (b < split) d1 += df; else d2 += df;
                });
            }
        }
        cl = nl;
        cr = nr;
        total += ds;
        if (touched > 0) {
#if defined(__CUDA_ARCH__)
            for (int o = 16; o > 0; o >>= 1) {
                d1 += __shfl_down_sync(0xffffffffu, d1, o);
                d2 += __shfl_down_sync(0xffffffffu, d2, o);
            }
            if ((lane0 & 31) == 0) {
                if (d1 != 0) atomicAdd((unsigned long long*)(accs + 2 * phase), (unsigned long long)d1);
                if (d2 != 0) atomicAdd((unsigned long long*)(accs + 2 * phase + 1), (unsigned long long)d2);
            }
            __syncthreads();
            if (lane0 == 0) {
                q1 += accs[2 * phase];
                q2 += accs[2 * phase + 1];
                const int z = (phase + 2) % 3;  // read a step ago; written again only after the next barrier
                accs[2 * z] = 0;
                accs[2 * z + 1] = 0;
            }
            phase = (phase + 1) % 3;
#else
            q1 += d1;
            q2 += d2;
#endif
        }
        if (lane0 == 0) {
            sums.data[obase + ox] = total;
            qs1.data[obase + ox] = q1;
            if (marginal) qs2.data[obase + ox] = q2;
        }
    }

    sync_block();

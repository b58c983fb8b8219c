// The block kernels' task: one output row `oy` of image `n` (and, backward, one chunk of bins), its
// window rows [nt, nb), and the vote range of every image column over them (colr[2 x], colr[2 x + 1],
// from the prefix counts), loaded by the block's lanes. CUDA: lane0 is this thread's lane; without
// __CUDA_ARCH__ one thread runs every lane, lane0 .. lane1 - 1, one after another. Then the steps both
// block kernels take along the row, as lambdas (inlined).
#if defined(__CUDA_ARCH__)
    __shared__ unsigned short colr[2 * kBlockMaxCols];
    const int lane0 = tid % bd;
    const int lane1 = lane0 + 1;
    const int task = tid / bd;
#else
    unsigned short* colr = (unsigned short*)colscr.data;
    const int lane0 = 0;
    const int lane1 = bd;
    const int task = tid;
#endif
    const int* pf = prefix.data;
    const int* cp = codes.data;
    const long long* wv = wq.data;
    const int row = task / n_chunks;
    const int chunk = task - row * n_chunks;
    const int n = row / n_rows_out;
    const int oy = row - n * n_rows_out;
    const int y = oy * stride;
    const int nt = y - radius > 0 ? y - radius : 0;
    const int nb = y + radius + 1 < height ? y + radius + 1 : height;
    const int c0 = n * width;
    for (int lane = lane0; lane < lane1; ++lane)
        for (int x = lane; x < width; x += bd) {
            colr[2 * x] = (unsigned short)pf[(c0 + x) * (height + 1) + nt];
            colr[2 * x + 1] = (unsigned short)pf[(c0 + x) * (height + 1) + nb];
        }

    // A barrier of the block's threads (CUDA; without __CUDA_ARCH__ the lanes run in turn: none needed).
    auto sync_block = [&]() {
#if defined(__CUDA_ARCH__)
        __syncthreads();
#endif
    };
    // Step ox's window columns [nl, nr). A window holding no vote (total 0) jumps to the first step whose
    // window reaches a column with votes (found from the column ranges), skipped(ox, ox1) told of the
    // steps jumped over, and enters whole (cl = cr = 0). False when no step is left.
    auto step_window = [&](int& ox, int& nl, int& nr, int& cl, int& cr, int total, auto&& skipped) {
        int x = ox * stride;
        nl = x - radius > 0 ? x - radius : 0;
        nr = x + radius + 1 < width ? x + radius + 1 : width;
        if (total != 0) return true;
        int q = cr > nl ? cr : nl;
        while (q < width && colr[2 * q + 1] == colr[2 * q]) ++q;
        int ox1 = n_cols_out;
        if (q < width) ox1 = q - radius <= 0 ? 0 : (q - radius + stride - 1) / stride;
        if (ox1 > n_cols_out) ox1 = n_cols_out;
        if (ox1 <= ox) return true;
        skipped(ox, ox1);
        ox = ox1;
        if (ox >= n_cols_out) return false;
        x = ox * stride;
        nl = x - radius > 0 ? x - radius : 0;
        nr = x + radius + 1 < width ? x + radius + 1 : width;
        cl = 0;
        cr = 0;
        return true;
    };
    // Image column xc's vote slots (one contiguous run of its vote list), dealt round-robin over the
    // block's lanes from where the last run stopped (off, updated): body(v) for every slot v.
    auto deal_column = [&](int xc, int& off, auto&& body) {
        const int a = colr[2 * xc];
        const int e = colr[2 * xc + 1];
        if (e == a) return;
        const int s0 = (c0 + xc) * height * k_slots + a * k_slots;
        const int len = (e - a) * k_slots;
        for (int lane = lane0; lane < lane1; ++lane) {
            int i = lane - off;
            if (i < 0) i += bd;
            for (; i < len; i += bd) body(s0 + i);
        }
        off = (off + len) % bd;
    };

// The block kernels' task: one output row `oy` of image `n` (and, backward, one chunk of bins), its
// window rows [nt, nb), and the vote range of every image column over them (colr[2 x], colr[2 x + 1],
// from the prefix counts), loaded by the block's lanes. CUDA: lane0 is this thread's lane; without
// __CUDA_ARCH__ one thread runs every lane, lane0 .. lane1 - 1, one after another.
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

// Sizes of the block-shared kernels (block_forward.cuh, block_backward.cuh); kernels/entropy_engine.py
// reads these lines to size the CPU scratch and to decide where the block kernels apply.
constexpr int kBlockBins = 4104;          // int64 counts of the forward's shared histogram (64 x 64 + 1 bins)
constexpr int kBlockBackwardBins = 1400;  // bins of a backward task's shared state
constexpr int kBlockMaxCols = 1280;       // image columns whose vote ranges a block keeps (two uint16 each)
constexpr int kBlockHold = 2;             // vote slots a thread holds through a backward micro-step (registers)

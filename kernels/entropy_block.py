"""Entropy stage, Warp: the block-shared sliding kernels (CUDA's default where they apply).

The thread kernels (entropy_engine) give every thread a histogram of its own in global memory: on CUDA
each update is a scattered read-modify-write of device memory, a warp's 32 threads walk 32 different
tiles, and the scratch is far beyond the L2 cache. These kernels give a histogram to a whole thread
block instead, in shared memory, one output row a task (kernels/native/block_forward.cuh and
block_backward.cuh say how). The same C++ runs on the CPU one block at a time with its threads one
after another: the CPU tests of their logic (WarpEntropyConfig.block_forward / block_backward).
"""
from typing import Any

from ._runtime import native_source, wp
from .entropy_engine import SOFT, Window, entropy_value, native_constants

wp.set_module_options({"enable_backward": False, "fuse_fp": False})

_SIZES = native_constants("block_config.h")
BLOCK_BINS = _SIZES["kBlockBins"]  # int64 counts of the forward's shared histogram
BLOCK_BACKWARD_BINS = _SIZES["kBlockBackwardBins"]  # bins of a backward task's shared state
BLOCK_MAX_COLS = _SIZES["kBlockMaxCols"]  # image columns whose vote ranges a block keeps
BLOCK_HOLD = _SIZES["kBlockHold"]  # vote slots a thread holds through a backward micro-step


@wp.func_native(native_source("fast_log.h", "block_config.h", "block_task.cuh", "block_forward.cuh"))
def block_forward_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                         wq: wp.array(dtype=wp.int64), qtable: wp.array(dtype=wp.int64),
                         scratch: wp.array(dtype=wp.int64), colscr: wp.array(dtype=wp.int32),
                         sums: wp.array(dtype=wp.int32), qs1: wp.array(dtype=wp.int64), qs2: wp.array(dtype=wp.int64),
                         tid: int, bd: int, n_chunks: int, soft: int, marginal: int, split: int, n_codes: int,
                         height: int, width: int, k_slots: int, radius: int, stride: int, n_rows_out: int,
                         n_cols_out: int, inv_cunit: wp.float64, unit: wp.float64): ...


@wp.func_native(native_source("fast_log.h", "block_config.h", "block_task.cuh", "block_backward.cuh"))
def block_backward_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                          wq: wp.array(dtype=wp.int64), gradd: wp.array(dtype=wp.float64),
                          adj_w: wp.array(dtype=wp.float64), scratch: wp.array(dtype=wp.int64),
                          dscratch: wp.array(dtype=wp.float64), colscr: wp.array(dtype=wp.int32),
                          hold_i: wp.array(dtype=wp.int32), hold_d: wp.array(dtype=wp.float64),
                          hold_l: wp.array(dtype=wp.int64), tid: int, bd: int, n_chunks: int, chunk_bins: int,
                          n_codes: int, height: int, width: int, k_slots: int, radius: int, stride: int,
                          n_rows_out: int, n_cols_out: int, inv_cunit: wp.float64, log_base: wp.float64): ...


@wp.struct
class BlockScratch:
    """The block kernels' arrays besides the Window: CUDA keeps its state in shared memory, so the
    scratch arrays are of size 1 there; on the CPU they hold one block's state (and its lanes' held
    slots), reused by the serial tasks."""
    scratch: wp.array(dtype=wp.int64)
    dscratch: wp.array(dtype=wp.float64)
    colscr: wp.array(dtype=wp.int32)
    hold_i: wp.array(dtype=wp.int32)
    hold_d: wp.array(dtype=wp.float64)
    hold_l: wp.array(dtype=wp.int64)
    sums: wp.array(dtype=wp.int32)
    qs1: wp.array(dtype=wp.int64)
    qs2: wp.array(dtype=wp.int64)
    gradd: wp.array(dtype=wp.float64)


@wp.kernel
def block_forward_kernel(h: Window, s: BlockScratch, radius: int, stride: int, marginal: int, n_codes: int,
                         n_rows_out: int, n_cols_out: int, bd: int):
    """Window sums (S, Q) of hard or soft votes, one output row a thread block (see above): CUDA,
    bd threads a task; on the CPU one task a thread, its block's threads emulated one by one."""
    tid = wp.tid()
    block_forward_native(h.prefix, h.codes, h.wq, h.qtable, s.scratch, s.colscr, s.sums, s.qs1, s.qs2, tid, bd, 1,
                         int(h.mode == SOFT), marginal, h.split, n_codes, h.height, h.width, h.k_slots, radius, stride,
                         n_rows_out, n_cols_out, h.inv_cunit, h.unit)


@wp.kernel
def block_backward_kernel(h: Window, s: BlockScratch, radius: int, stride: int, n_codes: int, n_chunks: int,
                          chunk_bins: int, n_rows_out: int, n_cols_out: int, bd: int, log_base: wp.float64):
    """Cotangents of the vote weights (h.adj_w), one output row and one chunk of bins a thread block."""
    tid = wp.tid()
    block_backward_native(h.prefix, h.codes, h.wq, s.gradd, h.adj_w, s.scratch, s.dscratch, s.colscr, s.hold_i,
                          s.hold_d, s.hold_l, tid, bd, n_chunks, chunk_bins, n_codes, h.height, h.width,
                          h.k_slots, radius, stride, n_rows_out, n_cols_out, h.inv_cunit, log_base)


@wp.kernel
def sums_map_kernel(sums: wp.array(dtype=wp.int32), qs1: wp.array(dtype=wp.int64), qs2: wp.array(dtype=wp.int64),
                    logs: wp.array(dtype=wp.float64), unit: wp.float64, marginal: int, log_base: wp.float64,
                    out: wp.array3d(dtype=Any)):
    """The map from the block kernel's window sums, by the thread kernels' entropy_value."""
    n, r, c = wp.tid()
    i = (n * out.shape[1] + r) * out.shape[2] + c
    q2 = wp.float64(0.0)
    if marginal != 0:
        q2 = wp.float64(qs2[i]) / unit
    out[n, r, c] = out.dtype(entropy_value(sums[i], logs, wp.float64(qs1[i]) / unit, q2, marginal, log_base))


@wp.kernel
def grad_f64_kernel(grad: wp.array3d(dtype=Any), gradd: wp.array(dtype=wp.float64)):
    """The map's cotangent as a flat float64 array (the block backward's input)."""
    n, r, c = wp.tid()
    gradd[(n * grad.shape[1] + r) * grad.shape[2] + c] = wp.float64(grad[n, r, c])


for _t in (wp.float32, wp.float64):
    _f3 = wp.array3d(dtype=_t)
    _i1 = wp.array(dtype=wp.int32)
    _l1 = wp.array(dtype=wp.int64)
    _d1 = wp.array(dtype=wp.float64)
    wp.overload(sums_map_kernel, [_i1, _l1, _l1, _d1, wp.float64, int, wp.float64, _f3])
    wp.overload(grad_f64_kernel, [_f3, _d1])

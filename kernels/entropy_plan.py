"""Entropy stage, Warp: the implementation choices (WarpEntropyConfig) and the launch plans they give."""
import dataclasses
import functools
import math

import numpy as np

from . import _runtime as rt
from .entropy_block import BLOCK_BACKWARD_BINS, BLOCK_BINS, BLOCK_MAX_COLS
from .entropy_engine import BACKWARD, SOFT


@dataclasses.dataclass(frozen=True)
class WarpEntropyConfig:
    """How the Warp entropy runs on a device; `default_config(device)` gives each device's choice.

    Frozen and hashable: a static argument of the jitted functions. Every choice leaves the map
    unchanged (bit-identical on the CPU; on CUDA up to the last ulp of its log) and the gradients equal
    to float64 rounding.

    Attributes:
      native_loops: the thread kernels' innermost loops in C++ on raw pointers (kernels/native/*_rect.h)
        rather than in Warp's language. CPU: on (`python benchmarks/scales.py --sections targets --backends warp --warp-config
        '{"native_loops": false}'` against the default);
        CUDA keeps the Warp-language loops, not yet measured against them there.
      soft_cache: the soft forward keeps c log c of every bin (one log an update, twice the scratch)
        instead of recomputing it (two logs). CPU: on; CUDA: off, where scratch memory is the limit
        (`python benchmarks/scales.py --device gpu --sections targets --warp-config '{"soft_cache": true}'`).
      block_forward, block_backward: the block-shared kernels (entropy_block) where they apply (bins,
        width and height within their shared arrays; use_block). CUDA: on (`python benchmarks/scales.py
        --device gpu`); on the CPU they run their CUDA logic one thread at a time, for tests only.
      block_dim: threads of a block of the block kernels (the module's block_dim, so no second
        compilation on CUDA); on the CPU the number of threads emulated.
      block_backward_chunk: bins of one backward block task (<= BLOCK_BACKWARD_BINS; tests cut finer).
      cuda_tiles, cuda_backward_tiles: (rows, cols) of output pixels a thread kernel's task slides
        over on CUDA, largest first: the first giving at least cuda_min_tasks tasks is used (small
        batches need smaller tiles for parallelism, at the cost of more window rebuilds); the
        backward, with more state a bin and more work an update, takes shorter tiles
        (`python benchmarks/scales.py --device gpu --sections targets --grad --warp-config
        '{"cuda_backward_tiles": [[8, 32], [4, 16], [2, 8]]}'`).
      scratch_bytes, scratch_share: CUDA histogram scratch of one launch (threads x bins x bytes a bin)
        at most scratch_bytes and scratch_share of the device's memory: more threads hide more of the
        latency of their scattered updates (`python benchmarks/scales.py --device gpu --sections targets --warp-config
        '{"scratch_bytes": 1610612736}'`).
      cpu_tiles_per_band: CPU tiles (of whole output rows) per row band (_runtime.cpu_threads() bands
        run at once, of about equal estimated cost): finer tiles balance better where the votes lie
        unevenly over the rows; a tile's first window costs a window of updates, so tiles stay large.
      cpu_tile_rebuild_share: ... but no tile so short that rebuilding its first window (window^2
        updates) costs more than this share of sliding it (2 window W updates a row).
      cpu_threads: CPU row bands a pass is cut into and launched at once (None: _runtime's
        Config.cpu_threads, the machine's cores); never changes a map (the tests compare 1, 2 and 3).
      plan: (tile_rows, tile_cols, threads) forced on every device instead of the rules above, or None:
        the CUDA layout on the CPU in tests (many tiles, threads sharing tasks).
    """
    native_loops: bool
    soft_cache: bool
    block_forward: bool
    block_backward: bool
    block_dim: int = 256
    block_backward_chunk: int = BLOCK_BACKWARD_BINS
    cuda_tiles: tuple = ((8, 32), (4, 16), (2, 8))
    cuda_backward_tiles: tuple = ((4, 32), (4, 16), (2, 8))
    cuda_min_tasks: int = 4096
    scratch_bytes: int = 6 * 2**30
    scratch_share: float = 0.125
    cpu_tiles_per_band: int = 64
    cpu_tile_rebuild_share: float = 0.02
    cpu_threads: int | None = None
    plan: tuple | None = None

    def __post_init__(self):
        if self.cpu_threads is not None and (not isinstance(self.cpu_threads, int) or self.cpu_threads < 1):
            raise ValueError(f"cpu_threads must be None or an integer >= 1, got {self.cpu_threads!r}.")

    def threads(self):
        """CPU row bands of a pass: cpu_threads, or _runtime's default."""
        return self.cpu_threads or rt.cpu_threads()


@functools.cache
def _default_config(is_cpu):
    return WarpEntropyConfig(native_loops=is_cpu, soft_cache=is_cpu, block_forward=not is_cpu,
                             block_backward=not is_cpu)


def default_config(device):
    """The WarpEntropyConfig of a Warp device (or its name): the CPU's, or CUDA's for any GPU."""
    return _default_config(bool(rt.wp.get_device(device).is_cpu))


def use_block(config, mode, n_codes, width=0, height=0):
    """Whether a pass of `mode` over n_codes bins of [.., height, width] images runs the block kernels:
    if the config says so, within BLOCK_BINS (hard counts take half the room; the backward cuts any
    number of bins into chunks), BLOCK_MAX_COLS columns and 65535 rows."""
    if not (config.block_backward if mode == BACKWARD else config.block_forward):
        return False
    if width > BLOCK_MAX_COLS or height > 65535:
        return False
    return mode == BACKWARD or n_codes <= (BLOCK_BINS if mode == SOFT else 2 * BLOCK_BINS)


def _plan(config, device, n_images, n_rows_out, n_cols_out, n_codes, bytes_per_code, window=1, width=None,
          backward=False):
    """(tile_rows, tile_cols, tasks, threads) of one thread-kernel launch (WarpEntropyConfig says why).

    CPU: Warp runs the threads of a launch one after another, so one thread, and tiles of whole
    rows: the whole image, or about cpu_tiles_per_band tiles per CPU thread (_bands groups them), none
    shorter than cpu_tile_rebuild_share allows for this window and image width unless that would
    leave fewer than 4 tiles a thread. CUDA: tiles from cuda_tiles (cuda_backward_tiles for the
    backward) and as many threads as tasks while the scratch fits.
    """
    def count(tr, tc):
        return n_images * -(-n_rows_out // tr) * -(-n_cols_out // tc)

    if config.plan is not None:
        tr, tc, threads = config.plan
    elif device.is_cpu:
        p = min(config.threads(), n_rows_out)
        tiles = 1 if p == 1 else p * config.cpu_tiles_per_band
        min_rows = math.ceil(window / (2 * config.cpu_tile_rebuild_share * (width or n_cols_out)))
        min_rows = min(min_rows, -(-n_rows_out // (4 * p)))  # small frames: still 4 tiles a band
        tr, tc, threads = min(n_rows_out, max(1, -(-n_rows_out // tiles), min_rows)), n_cols_out, 1
    else:
        tiles = config.cuda_backward_tiles if backward else config.cuda_tiles
        tr, tc = next((t for t in tiles if count(*t) >= config.cuda_min_tasks), tiles[-1])
        threads = None
    tasks = count(tr, tc)
    if threads is None:
        cap = config.scratch_bytes
        total = getattr(device, "total_memory", 0) or 0
        if total:
            cap = min(cap, int(config.scratch_share * total))
        threads = cap // (n_codes * bytes_per_code)
    return tr, tc, tasks, max(1, min(threads, tasks))


def _band_costs(ok, k_slots, window, stride, tile_rows, tile_cols, n_rows_out, n_cols_out):
    """Estimated cost of each task (a tile of whole output rows; task order of tile_of): every vote
    of the window's rows enters and leaves once along an output row (k_slots updates each), plus a
    few updates' worth per output pixel whose window holds a vote (skip_empty jumps over the rest).
    None for tiles narrower than a row (the CUDA plans, which _bands does not split)."""
    if tile_cols < n_cols_out:
        return None
    v = ok.numpy().reshape(ok.shape[0], ok.shape[1], -1).sum(axis=2, dtype=np.int64)  # votes per image row
    n, h = v.shape
    c = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(v, axis=1)], axis=1)
    y = np.arange(n_rows_out) * stride
    r = window // 2
    rows = c[:, np.minimum(y + r + 1, h)] - c[:, np.maximum(y - r, 0)]  # votes in each output row's window rows
    cost = 2 * k_slots * rows + 4 * n_cols_out * (rows > 0) + n_cols_out // 8
    n_tr = -(-n_rows_out // tile_rows)
    pad = np.zeros((n, n_tr * tile_rows), np.int64)
    pad[:, :n_rows_out] = cost
    return pad.reshape(n, n_tr, tile_rows).sum(axis=2).ravel()


def _bands(device, tasks, threads, costs=None, cpu_threads=None):
    """Task ranges [(task0, task1)] of the launches of one pass: on CPU (single-threaded launches)
    up to cpu_threads (None: _runtime's default) contiguous ranges of about equal cost, run at once; otherwise one
    launch. costs: per-task costs, or a callable giving them (or None), called only when the pass is
    split; without costs, equal counts of tasks."""
    p = cpu_threads or rt.cpu_threads()
    if not device.is_cpu or threads != 1 or p == 1 or tasks == 1:
        return [(0, tasks)]
    p = min(p, tasks)
    if callable(costs):
        costs = costs()
    if costs is None or len(costs) != tasks or costs.sum() <= 0:
        edges = [tasks * i // p for i in range(p + 1)]
    else:
        cum = np.concatenate([[0.0], np.cumsum(costs, dtype=np.float64)])  # cost of tasks [0, e)
        goal = cum[-1] * np.arange(1, p) / p
        cuts = np.clip(np.searchsorted(cum, goal), 1, tasks)  # cum[cut - 1] < goal <= cum[cut]
        cuts = np.where(cum[cuts] - goal > goal - cum[cuts - 1], cuts - 1, cuts)  # the nearer edge
        edges = [0] + [int(e) for e in np.clip(cuts, 1, tasks - 1)] + [tasks]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]

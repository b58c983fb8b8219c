"""Histograms/entropy stage, Warp: votes -> sliding-window histogram -> Shannon entropy map.

Mirrors reference/entropy.py (docs/conventions.md has the angles, bins and window semantics). The
public face of the Warp engine:

* entropy_votes: `column_votes_kernel` lists every image column's votes in row order, with a prefix
  count per row, so the votes of any run of rows of a column are one contiguous run.
* entropy_engine: `walk_kernel(mode)`, the sliding window of the thread kernels, one walk for every
  vote policy (hard, soft, backward; joint or marginal; polar cap), with O(1) updates of the window's
  S and Q per vote entering or leaving. CPU: one thread per launch (Warp's CPU launches are serial),
  the frame cut into row bands of about equal estimated cost launched from Python threads
  (_runtime.cpu_threads()); CUDA: small tiles, one thread each, where the block kernels do not apply.
* entropy_block: the block-shared kernels, one histogram a thread block in shared memory, one output
  row a task (CUDA's default where they apply).
* entropy_plan: `WarpEntropyConfig`, every implementation choice, with `default_config(device)`.

The public functions take `config=None` (default_config of the inputs' device).
"""
import functools
import math

import numpy as np

from . import _runtime as rt
from . import angles as ang
from ._runtime import FLOATS, check_jax_device, eager_cached, is_jax, jax_callable, resolve_device, to_warp, wp
from .entropy_block import BLOCK_BACKWARD_BINS, BLOCK_BINS, BLOCK_HOLD, BLOCK_MAX_COLS  # noqa: F401 (tests)
from .entropy_block import BlockScratch, block_backward_kernel, block_forward_kernel, grad_f64_kernel, sums_map_kernel
from .entropy_engine import BACKWARD, HARD, SOFT, Window, logs_kernel, q_unit, qtable_kernel, walk_kernel
from .entropy_plan import WarpEntropyConfig, _band_costs, _bands, _plan, default_config, use_block  # noqa: F401
from .entropy_votes import column_votes_kernel, count_unit, soft_chain_kernel

__all__ = ["WarpEntropyConfig", "angle_entropy", "column_votes", "default_config", "entropy_map",
           "entropy_map_backward"]


def _run_bands(device, bands, launch):
    """launch(band index, task0, task1) for every band; concurrently (CPU row bands) when several."""
    if len(bands) > 1:
        for name in ("entropy_votes", "entropy_engine", "entropy_block"):  # compile once, before the threads race
            wp.load_module(f"wrinkle_jax.kernels.{name}", device=device)
    rt.run_concurrently(device, [(lambda i=i, b=b: launch(i, *b)) for i, b in enumerate(bands)])


def _layout(shape, bins, voting, joint, polar_cap, stride):
    n, h, w = shape
    k, n_codes, split = ang.vote_layout(bins, voting, joint, polar_cap)
    return k, n_codes, split, -(-h // stride), -(-w // stride)


def _vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap):
    dtype = np.float64 if inc.dtype == wp.float64 else np.float32
    bn = ang.binning(dtype, bins, inclination_range, polar_cap)
    return [inc, az, ok, bn, int(bins[0]), int(bins[1]), int(bool(joint)), int(polar_cap > 0)]


def column_votes(inc, az, ok, *, window, bins, voting, joint, inclination_range, polar_cap):
    """(prefix, codes, weights) of column_votes_kernel for [N, H, W] wp.arrays; weights is None for
    hard votes, else int64 multiples of 1 / count_unit(window)."""
    dev = inc.device
    n, h, w = inc.shape
    k, _, _ = ang.vote_layout(bins, voting, joint, polar_cap)
    soft = voting != "hard"
    prefix = wp.empty(n * w * (h + 1), dtype=wp.int32, device=dev)
    codes = wp.empty(max(n * w * h * k, 1), dtype=wp.int32, device=dev)
    wq = wp.empty(max(n * w * h * k, 1) if soft else 1, dtype=wp.int64, device=dev)
    rt.launch_cols(column_votes_kernel, (n, h, w),
                   _vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap)
                   + [int(soft), k, wp.float64(count_unit(window))],
                   [prefix, codes, wq], dev)
    return prefix, codes, (wq if soft else None)


def _window(dev, config, mode, votes, k, n_codes, split, h, w, window, threads, cached=0):
    """A Window struct for one band of a pass, with its zeroed scratch; votes = column_votes(...)."""
    prefix, codes, wq = votes
    win = Window()
    size = n_codes * threads
    one = lambda dt: wp.zeros(1, dtype=dt, device=dev)  # noqa: E731
    zeros = lambda dt, used: wp.zeros(size, dtype=dt, device=dev) if used and size else one(dt)  # noqa: E731
    win.prefix, win.codes = prefix, codes
    win.wq = wq if wq is not None else one(wp.int64)
    win.qtable = one(wp.int64)
    win.logs = one(wp.float64)
    win.counts32 = zeros(wp.int32, mode == HARD)
    win.counts = zeros(wp.int64, mode == SOFT)
    win.fcache = zeros(wp.int64, mode == SOFT and cached)
    win.bstate = wp.zeros(4 * size, dtype=wp.float64, device=dev) if mode == BACKWARD and size else one(wp.float64)
    win.adj_w = wp.zeros(codes.shape, dtype=wp.float64, device=dev) if mode == BACKWARD else one(wp.float64)
    win.native = int(config.native_loops)
    win.acc = (wp.zeros(3 * threads, dtype=wp.int64, device=dev) if win.native and mode != BACKWARD and threads
               else one(wp.int64))
    win.mode, win.cached, win.height, win.width, win.k_slots, win.split = mode, int(cached), h, w, k, split
    win.t_stride = n_codes
    win.unit = wp.float64(q_unit(window))
    win.inv_cunit = wp.float64(1.0 / count_unit(window))
    return win


def _block_scratch(dev, config, mode, size, marginal):
    """BlockScratch of one block pass over `size` output pixels: the window sums (forward) or the
    float64 cotangent (backward), and on the CPU one block's state."""
    s = BlockScratch()
    cpu, fwd = dev.is_cpu, mode != BACKWARD
    one = lambda dt: wp.zeros(1, dtype=dt, device=dev)  # noqa: E731
    s.scratch = wp.zeros(BLOCK_BINS if fwd else BLOCK_BACKWARD_BINS, dtype=wp.int64, device=dev) if cpu \
        else one(wp.int64)
    s.dscratch = wp.zeros(2 * BLOCK_BACKWARD_BINS, dtype=wp.float64, device=dev) if cpu and not fwd \
        else one(wp.float64)
    s.colscr = wp.zeros(BLOCK_MAX_COLS, dtype=wp.int32, device=dev) if cpu else one(wp.int32)
    hold = config.block_dim * BLOCK_HOLD if cpu and not fwd else 1
    s.hold_i = wp.zeros(hold, dtype=wp.int32, device=dev)
    s.hold_d = wp.zeros(hold, dtype=wp.float64, device=dev)
    s.hold_l = wp.zeros(hold, dtype=wp.int64, device=dev)
    s.sums = wp.empty(size, dtype=wp.int32, device=dev) if fwd else one(wp.int32)
    s.qs1 = wp.empty(size, dtype=wp.int64, device=dev) if fwd else one(wp.int64)
    s.qs2 = wp.empty(size, dtype=wp.int64, device=dev) if fwd and marginal else one(wp.int64)
    s.gradd = wp.empty(size, dtype=wp.float64, device=dev) if not fwd else one(wp.float64)
    return s


def _tables(dev, window, unit, hard):
    """logs[s] = log s for s <= window^2 (logs_kernel), and for hard votes the c log c table (qtable_kernel)."""
    logs = wp.empty(window * window + 1, dtype=wp.float64, device=dev)
    wp.launch(logs_kernel, dim=logs.shape, outputs=[logs], device=dev)
    qtable = None
    if hard:
        qtable = wp.empty(window * window + 1, dtype=wp.int64, device=dev)
        wp.launch(qtable_kernel, dim=qtable.shape, inputs=[unit], outputs=[qtable], device=dev)
    return logs, qtable


def _block_pass(dev, config, mode, grad, out, votes, layout, shape, *, window, base, stride, joint):
    """A pass by the block kernels: the forward into out (block_forward_kernel, sums_map_kernel) or
    the backward from grad (block_backward_kernel; the Window's adj_w). One output row of one image
    (and, backward, one chunk of bins) a task: a thread block of config.block_dim threads on CUDA, one
    thread emulating them on the CPU."""
    k, n_codes, split, ho, wo = layout
    n, h, w = shape
    win = _window(dev, config, mode, votes, k, n_codes, split, h, w, window, 0)
    marginal = 0 if joint else 1
    s = _block_scratch(dev, config, mode, max(n * ho * wo, 1), marginal)
    log_base = wp.float64(math.log(base))
    bd = config.block_dim
    if not dev.is_cpu and (bd % 32 or not 32 <= bd <= 1024):  # the CPU emulates any number of lanes (tests)
        raise ValueError(f"block_dim must be a multiple of 32 from 32 to 1024 on CUDA (whole warps: the block "
                         f"kernels' warp reductions shuffle over the full warp), got {bd}.")
    per_task = 1 if dev.is_cpu else bd
    if mode == BACKWARD:
        chunk = min(config.block_backward_chunk, BLOCK_BACKWARD_BINS)
        n_chunks = -(-n_codes // chunk)
        wp.launch(grad_f64_kernel, dim=grad.shape, inputs=[grad], outputs=[s.gradd], device=dev)
        wp.launch(block_backward_kernel, dim=n * ho * n_chunks * per_task,
                  inputs=[win, s, window // 2, stride, n_codes, n_chunks, chunk, ho, wo, bd, log_base], device=dev,
                  block_dim=bd)
        return [win]
    logs, qtable = _tables(dev, window, win.unit, mode == HARD)
    if qtable is not None:
        win.qtable = qtable
    wp.launch(block_forward_kernel, dim=n * ho * per_task,
              inputs=[win, s, window // 2, stride, marginal, n_codes, ho, wo, bd], device=dev, block_dim=bd)
    wp.launch(sums_map_kernel, dim=out.shape, inputs=[s.sums, s.qs1, s.qs2, logs, win.unit, marginal, log_base],
              outputs=[out], device=dev)
    return [win]


def _sliding(dev, config, mode, ok, grad, out, votes, shape, *, window, bins, voting, joint, base, stride,
             polar_cap):
    """One sliding pass (forward into out, or backward from grad); returns the Window structs."""
    layout = _layout(shape, bins, voting, joint, polar_cap, stride)
    k, n_codes, split, ho, wo = layout
    n, h, w = shape
    if use_block(config, mode, n_codes, w, h):
        return _block_pass(dev, config, mode, grad, out, votes, layout, shape, window=window, base=base,
                           stride=stride, joint=joint)
    cached = int(config.soft_cache)
    bytes_per_code = {HARD: 4, SOFT: 16 if cached else 8, BACKWARD: 32}[mode]
    tr, tc, tasks, threads = _plan(config, dev, n, ho, wo, n_codes, bytes_per_code, window, w,
                                   backward=mode == BACKWARD)
    bands = _bands(dev, tasks, threads, lambda: _band_costs(ok, k, window, stride, tr, tc, ho, wo),
                   config.threads())
    wins = [_window(dev, config, mode, votes, k, n_codes, split, h, w, window, threads, cached) for _ in bands]
    logs, qtable = _tables(dev, window, wins[0].unit, mode == HARD)
    for win in wins:
        win.logs = logs
        if qtable is not None:
            win.qtable = qtable
    marginal = 0 if joint else 1
    log_base = wp.float64(math.log(base))
    kernel = walk_kernel(int(mode))
    target = grad if mode == BACKWARD else out

    def launch(i, task0, task1):
        wp.launch(kernel, dim=threads,
                  inputs=[wins[i], window // 2, stride, marginal, tr, tc, task0, task1, threads, log_base, target],
                  device=dev)

    _run_bands(dev, bands, launch)
    return wins


def entropy_map(inc, az, ok, *, window, bins, voting, joint, base, stride, inclination_range, polar_cap,
                out=None, config: WarpEntropyConfig | None = None):
    """Entropy map of [N, H, W] wp.arrays (angles, uint8 validity) -> [N, ceil(H/s), ceil(W/s)].

    config: how it runs (None: default_config of the arrays' device)."""
    dev = inc.device
    config = default_config(dev) if config is None else config
    _, _, _, ho, wo = _layout(inc.shape, bins, voting, joint, polar_cap, stride)
    if out is None:
        out = wp.empty((inc.shape[0], ho, wo), dtype=inc.dtype, device=dev)
    votes = column_votes(inc, az, ok, window=window, bins=bins, voting=voting, joint=joint,
                         inclination_range=inclination_range, polar_cap=polar_cap)
    _sliding(dev, config, HARD if voting == "hard" else SOFT, ok, out, out, votes, inc.shape, window=window,
             bins=bins, voting=voting, joint=joint, base=base, stride=stride, polar_cap=polar_cap)
    return out


def entropy_map_backward(inc, az, ok, grad, *, window, bins, voting, joint, base, stride, inclination_range,
                         polar_cap, adj_inc=None, adj_az=None, config: WarpEntropyConfig | None = None):
    """Cotangents of the angles of a soft-voted entropy map, given the map's cotangent `grad`.

    config: how it runs (None: default_config of the arrays' device)."""
    dev = inc.device
    config = default_config(dev) if config is None else config
    k = ang.vote_layout(bins, voting, joint, polar_cap)[0]
    if adj_inc is None:
        adj_inc = wp.empty(inc.shape, dtype=inc.dtype, device=dev)
        adj_az = wp.empty(inc.shape, dtype=inc.dtype, device=dev)
    votes = column_votes(inc, az, ok, window=window, bins=bins, voting=voting, joint=joint,
                         inclination_range=inclination_range, polar_cap=polar_cap)
    # Bands run at once share the pixels of their boundary rows: one cotangent buffer each, summed.
    wins = _sliding(dev, config, BACKWARD, ok, grad, grad, votes, inc.shape, window=window, bins=bins,
                    voting=voting, joint=joint, base=base, stride=stride, polar_cap=polar_cap)
    adj_w = wins[0].adj_w
    if len(wins) > 1:
        acc = adj_w.numpy()  # CPU arrays: a view of the same memory
        for win in wins[1:]:
            acc += win.adj_w.numpy()
    n_phi = bins[0]
    lo, hi = inclination_range
    du_dinc = n_phi / (hi - lo)
    wp.launch(soft_chain_kernel, dim=inc.shape,
              inputs=_vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap)
              + [wp.float64(du_dinc), wp.float64(bins[1] / (2 * math.pi)), wp.float64(-du_dinc), k, votes[0],
                 adj_w],
              outputs=[adj_inc, adj_az], device=dev)
    return adj_inc, adj_az


def _opts_key(opts):
    return tuple(sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in opts.items()))


def _entropy_jax_fn(dtype, opts, config: WarpEntropyConfig | None = None):
    """A jax.custom_vjp function (inc, az, ok) -> entropy map for [N, H, W] inputs of `dtype`."""
    return _jax_fn(np.dtype(dtype), _opts_key(opts), config)


@functools.cache
def _jax_fn(dtype, opts_key, config):
    import jax
    import jax.numpy as jnp

    opts = dict(opts_key)
    scalar = FLOATS[dtype][0]
    f3 = wp.array3d(dtype=scalar)
    u8 = wp.array3d(dtype=wp.uint8)
    stride = opts["stride"]

    def angle_entropy_ffi(inc: f3, az: f3, ok: u8, out: f3):
        entropy_map(inc, az, ok, out=out, config=config, **opts)

    def angle_entropy_backward_ffi(inc: f3, az: f3, ok: u8, grad: f3, adj_inc: f3, adj_az: f3):
        entropy_map_backward(inc, az, ok, grad, adj_inc=adj_inc, adj_az=adj_az, config=config, **opts)

    forward = jax_callable(angle_entropy_ffi)
    backward = jax_callable(angle_entropy_backward_ffi, num_outputs=2)

    @jax.custom_vjp
    def entropy_fn(inc, az, ok):
        n, h, w = inc.shape
        return forward(inc, az, ok, output_dims=(n, -(-h // stride), -(-w // stride)))[0]

    def fwd(inc, az, ok):
        return entropy_fn(inc, az, ok), (inc, az, ok)

    def bwd(res, g):
        inc, az, ok = res
        if opts["voting"] == "hard":  # piecewise constant in the angles
            return jnp.zeros_like(inc), jnp.zeros_like(az), None
        adj_inc, adj_az = backward(inc, az, ok, g.astype(inc.dtype), output_dims=inc.shape)
        return adj_inc, adj_az, None

    entropy_fn.defvjp(fwd, bwd)
    return eager_cached(entropy_fn)


def angle_entropy(inclination, azimuth, *, valid=None, window, bins, voting, joint, base, stride,
                  inclination_range, polar_cap, device=None, config: WarpEntropyConfig | None = None):
    """Local entropy of the normal-angle distribution (see wrinkle_jax.angle_entropy).

    Options arrive validated and normalised by wrinkle_jax._src.api (bins a pair, base a float,
    inclination_range a pair, polar_cap radians). Pixels with a NaN angle or valid False cast no
    vote; a window without votes has entropy 0.

    Args:
      inclination, azimuth: [H, W] or [N, H, W] angles (radians), NumPy or JAX.
      valid: optional [H, W] or [N, H, W] bool.
      device: Warp device for NumPy inputs ("cpu" if None); JAX inputs run where they live.
      config: how the Warp kernels run (None: default_config of the device they run on).

    Returns:
      [..., ceil(H / stride), ceil(W / stride)] entropy in units of log(base), in the angles' float
      type (float64 stays float64, others float32); NumPy or JAX like the input. For JAX input the
      map is differentiable in the angles (zero gradient for hard votes).
    """
    opts = dict(window=int(window), bins=(int(bins[0]), int(bins[1])), voting=voting, joint=bool(joint),
                base=float(base), stride=int(stride),
                inclination_range=(float(inclination_range[0]), float(inclination_range[1])),
                polar_cap=float(polar_cap))
    jax_input = is_jax(inclination, azimuth, valid)
    if jax_input:
        check_jax_device(device)
    inc, az, ok, dt, single = rt.angle_inputs(inclination, azimuth, valid, jax_input)
    if jax_input:
        import jax.numpy as jnp

        out = _entropy_jax_fn(dt, opts, config)(inc, az, ok.astype(jnp.uint8))
        return out[0] if single else out
    dev = resolve_device(device)
    out = entropy_map(to_warp(inc, dt, dev), to_warp(az, dt, dev), to_warp(ok, np.uint8, dev), config=config, **opts)
    out = out.numpy()
    return out[0] if single else out

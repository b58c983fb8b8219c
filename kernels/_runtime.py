"""Host-side plumbing shared by the Warp stages: import guard, devices, dtypes, the JAX bridge, launches.

Every stage module runs its kernels through the same two doors: NumPy arrays go to a Warp device
(`device=`, default "cpu") and come back as NumPy; JAX arrays go through `wp.jax_callable`, so the
kernels run inside `jax.jit` on the device the arrays live on. Stage code only ever sees `wp.array`s.
Each stage makes its JAX function once per dtype and option tuple (a `functools.cache` factory)
from `jax_callable` and one of two backward patterns: `differentiable` + `stage_vjp` (the VJP of
the JAX stage the kernel mirrors) or `angles_vjp` (a Warp backward kernel to the angles).
`Config` says how the kernels run (CPU threads, native loops); it is passed explicitly.

Batches: every kernel takes an explicit leading batch axis ([N, H, W]). A single image is run as a
batch of one. Under `jax.vmap` the FFI call's "broadcast_all" rule gives every input the vmapped
axis in front, and Warp folds leading axes into the first declared one, so a vmap over [N, H, W]
images arrives as one [B * N, H, W] launch; stencils never cross images.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import os
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src import verbosity
from wrinkle_jax._src.optional import require

wp = require("warp", "warp", "backend='warp'")


def apply_verbosity():
    """Warp's log level follows wrinkle_jax's verbosity (`wrinkle_jax.kernels.set_verbose`): its info
    messages (the banner at init, "Module ... load on device ... took ... ms") only when verbose.

    A level the user set stricter than Warp's default info level (warnings, errors) or looser (debug)
    is kept; only the default info level is raised to warnings. Warnings and errors always show.
    """
    if not hasattr(wp.config, "log_level"):  # warp < 1.10: quiet / verbose flags
        wp.config.quiet = not verbosity.is_verbose()
        return
    if verbosity.is_verbose():
        if wp.config.log_level == wp.LOG_WARNING and _state["lowered"]:
            wp.config.log_level = wp.LOG_INFO
        _state["lowered"] = False
    elif wp.config.log_level == wp.LOG_INFO:
        wp.config.log_level = wp.LOG_WARNING
        _state["lowered"] = True


_state = {"lowered": False, "announced": set()}
apply_verbosity()
wp.init()


def _cached(module, device) -> bool:
    """True when Warp's kernel cache holds a binary of `module` (its current hash) for `device`'s kind.
    CPU launches load a block_dim=1 variant, explicit module loads the module's default: either counts."""
    suffixes = (".o",) if device.is_cpu else (".cubin", ".ptx")
    for block_dim in ((1, None) if device.is_cpu else (None,)):
        folder = os.path.join(wp.config.kernel_cache_dir, module.get_module_identifier(block_dim))
        try:
            if any(f.endswith(suffixes) for f in os.listdir(folder)):
                return True
        except OSError:
            continue
    return False


def cold_modules(device) -> list[str]:
    """The imported wrinkle_jax.kernels modules with kernels but no cached binary for `device`'s kind:
    the ones Warp will compile (rather than load) on their first launch there."""
    names = []
    for name in sorted(n for n in list(sys.modules) if n.startswith("wrinkle_jax.kernels.")):
        module = wp.get_module(name)
        if module.kernels and not _cached(module, device):
            names.append(name)
    return names


def announce_compile(device) -> None:
    """Once per device kind and process: one line on stderr when kernels will be compiled, not loaded."""
    kind = "cpu" if device.is_cpu else "cuda"
    if kind in _state["announced"]:
        return
    _state["announced"].add(kind)
    if cold_modules(device):
        print(f"wrinkle-jax: compiling Warp kernels for the first run on {kind} (about 30-90 s, once; cached "
              f"afterwards in {wp.config.kernel_cache_dir})", file=sys.stderr, flush=True)

# Float types a kernel is instantiated for: (numpy dtype, Warp scalar, Warp vec3).
FLOATS = {
    np.dtype(np.float32): (wp.float32, wp.vec3f),
    np.dtype(np.float64): (wp.float64, wp.vec3d),
}


def float_dtype(dtype) -> np.dtype:
    """The float type a stage computes in: float64 stays, everything else (float16, ...) is float32."""
    dt = np.dtype(dtype)
    return dt if dt == np.float64 else np.dtype(np.float32)


def is_jax(*arrays) -> bool:
    """True when any argument is a JAX array or tracer (then the stage runs through the FFI bridge)."""
    return any(isinstance(a, jax.Array) for a in arrays if a is not None)


def resolve_device(device):
    """Warp device for NumPy inputs: None -> "cpu"; "cuda" -> "cuda:0"; else one of wp.get_devices()."""
    if isinstance(device, type(wp.get_device("cpu"))):
        announce_compile(device)
        return device
    if device is None:
        announce_compile(wp.get_device("cpu"))
        return wp.get_device("cpu")
    names = [str(d) for d in wp.get_devices()]
    if isinstance(device, str):
        name = "cuda:0" if device == "cuda" else device
        if name in names:
            announce_compile(wp.get_device(name))
            return wp.get_device(name)
    raise ValueError(
        f"device must be one of {names} (the Warp devices of this machine) or None for 'cpu', got "
        f"{device!r}. For JAX inputs leave device=None: the kernels run where the arrays live."
    )


def check_jax_device(device):
    announce_compile(wp.get_device("cuda:0" if jax.default_backend() == "gpu" and wp.is_cuda_available() else "cpu"))
    if device is not None:
        raise ValueError(
            f"device={device!r} applies to NumPy inputs only; JAX arrays run on the device they live on "
            f"(move them with jax.device_put)."
        )


def angle_inputs(inclination, azimuth, valid, jax_input):
    """The angle stages' inputs as (inc, az, ok, dt, single): batched [N, H, W] angles and vote mask
    (finite angles and `valid`), the stage's float type and whether the input was one [H, W] image.
    JAX input comes back as JAX arrays cast to dt; NumPy input as NumPy arrays (to_warp casts them)."""
    if jax_input:
        dt = float_dtype(jnp.result_type(inclination.dtype, azimuth.dtype))
        inc, az, xp = jnp.asarray(inclination).astype(dt), jnp.asarray(azimuth).astype(dt), jnp
    else:
        inc, az, xp = np.asarray(inclination), np.asarray(azimuth), np
        dt = float_dtype(np.result_type(inc.dtype, az.dtype))
    ok = xp.isfinite(inc) & xp.isfinite(az)
    if valid is not None:
        ok = ok & xp.broadcast_to(xp.asarray(valid).astype(bool), inc.shape)
    single = inc.ndim == 2
    if single:
        inc, az, ok = inc[None], az[None], ok[None]
    return inc, az, ok, dt, single


def to_warp(a, dtype, device, wp_dtype=None):
    """NumPy array -> contiguous wp.array on `device` (inner vector axis folded into wp_dtype)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return wp.array(a, dtype=wp_dtype or wp.dtype_from_numpy(a.dtype), device=device)


def jax_callable(func, num_outputs=1):
    """wp.jax_callable with the settings every stage uses.

    graph_mode NONE: the callables allocate their scratch (histograms) with wp.zeros on the call's
    stream, which must not happen inside a CUDA graph that JAX would capture and replay.
    vmap_method "broadcast_all": see the module docstring (batches fold into the batch axis).
    """
    if hasattr(wp, "jax_callable"):  # else warp < 1.10
        return wp.jax_callable(func, num_outputs=num_outputs, graph_mode=wp.JaxCallableGraphMode.NONE,
                               vmap_method="broadcast_all")
    from warp.jax_experimental.ffi import jax_callable as _jc

    try:
        from warp.jax_experimental.ffi import GraphMode

        return _jc(func, num_outputs=num_outputs, graph_mode=GraphMode.NONE, vmap_method="broadcast_all")
    except ImportError:
        return _jc(func, num_outputs=num_outputs, graph_compatible=False, vmap_method="broadcast_all")




# ------------------------------------------------------------------------------------ the JAX side


def differentiable(forward, backward, save=None):
    """jax.custom_vjp of `forward`, whose VJP is backward(saved, cotangent) -> one cotangent (or None)
    per argument; saved = save(args, out), or the arguments when save is None."""
    fn = jax.custom_vjp(forward)

    def fwd(*args):
        out = fn(*args)
        return out, (args if save is None else save(args, out))

    fn.defvjp(fwd, backward)
    return eager_cached(fn)


def eager_cached(fn):
    """`fn` under jax.jit. Called eagerly (select_grasp's stages on device arrays), a jax_callable's
    ffi_call is traced and compiled again at every call, per kernel; a jit around the cached function
    compiles once per shape. Inside a caller's jit it inlines."""
    return jax.jit(fn)


def stage_vjp(stage):
    """jax.jit of (x, ct, *rest) -> the cotangent of x of stage(x, *rest).

    `stage` is the pure-JAX stage (wrinkle_jax._src.jax_impl) that a Warp kernel mirrors; its VJP,
    evaluated at the same inputs, is that kernel's backward pass. Jitted because run op by op, as
    jax.grad outside a jit would, it takes seconds per call."""
    return jax.jit(lambda x, ct, *rest: jax.vjp(lambda v: stage(v, *rest), x)[1](ct)[0])


def angles_vjp(forward, backward, out_dims, hard):
    """custom_vjp (inc, az, ok, *rest) -> map of a Warp forward `forward` (a jax_callable) whose
    backward is the Warp kernel `backward` (inc, az, ok, *rest, cotangent) -> (adj_inc, adj_az).

    Hard votes are piecewise constant in the angles: zero cotangents, `backward` not called. ok
    (uint8) gets none, the other inputs `rest` (a depth that picks layers) zero."""
    def run(inc, az, ok, *rest):
        return forward(inc, az, ok, *rest, output_dims=out_dims(inc.shape))[0]

    def vjp(res, g):
        inc, az, ok, *rest = res
        zeros = tuple(jnp.zeros_like(r) for r in rest)
        if hard:
            return (jnp.zeros_like(inc), jnp.zeros_like(az), None) + zeros
        adj_inc, adj_az = backward(inc, az, ok, *rest, g.astype(inc.dtype), output_dims=inc.shape)
        return (adj_inc, adj_az, None) + zeros

    return differentiable(run, vjp)


# ------------------------------------------------------------------------------------ launches


@dataclasses.dataclass(frozen=True)
class Config:
    """How the Warp stages run on the host; no field changes a result (the tests compare them).

    Attributes:
      cpu_threads: CPU only. Warp runs the threads of one launch one after another, on one core; the
        heavy stages (normals, entropy) cut a frame into this many row bands and launch them at
        once from Python threads (Warp's ctypes call releases the GIL). Default: the machine's
        cores, at most 8.
      native_loops: where the kernels run their inner loops as wp.func_native C++ snippets, which
        are bit-identical to the Warp-language loops beside them and faster on the CPU (see
        `python benchmarks/scales.py --sections targets --backends warp` with the Config changed): "cpu" (the default), "all"
        or "none" (the Warp-language loops everywhere). CUDA keeps the Warp-language loops by
        default until the native ones win a GPU benchmark.
    """

    cpu_threads: int = min(os.cpu_count() or 1, 8)
    native_loops: str = "cpu"

    def __post_init__(self):
        if not (isinstance(self.cpu_threads, int) and self.cpu_threads >= 1):
            raise ValueError(f"cpu_threads must be an int >= 1, got {self.cpu_threads!r}")
        if self.native_loops not in ("cpu", "all", "none"):
            raise ValueError(f"native_loops must be 'cpu', 'all' or 'none', got {self.native_loops!r}")


DEFAULT = Config()


def cpu_threads(config=DEFAULT):
    """Row bands a CPU pass is cut into (Config.cpu_threads)."""
    return config.cpu_threads


def native_loops(device, config=DEFAULT):
    """1 if the kernels launched on `device` run their native inner loops, else 0."""
    return int(config.native_loops == "all" or (config.native_loops == "cpu" and device.is_cpu))


NATIVE_DIR = pathlib.Path(__file__).parent / "native"


def native_source(*names):
    """The C++ of kernels/native/<names>, in order, as one wp.func_native body (the files include nothing)."""
    return "".join((NATIVE_DIR / name).read_text() for name in names)


@functools.cache
def _pool(workers):
    """One thread pool per band count, kept for the process (its threads wait idle between passes)."""
    return concurrent.futures.ThreadPoolExecutor(max_workers=workers)


def run_concurrently(device, calls):
    """Run the zero-argument callables (kernel launches) at once from a thread pool; waits for all."""
    if len(calls) == 1:
        calls[0]()
        return
    pool = _pool(len(calls))
    for f in [pool.submit(c) for c in calls]:
        f.result()


def _launch_split(kernel, shape, axis, inputs, outputs, device, config):
    """wp.launch of a kernel over `shape` whose last input is an offset along `axis` (tid + offset =
    image index). On CPU that axis is cut into config.cpu_threads bands launched at once; elsewhere
    one launch."""
    size = shape[axis]
    p = min(config.cpu_threads, size) if device.is_cpu else 1
    if p == 1:
        wp.launch(kernel, dim=shape, inputs=list(inputs) + [0], outputs=outputs, device=device)
        return
    kernel.module.load(device)  # compile once, not in every thread
    edges = [size * i // p for i in range(p + 1)]

    def dim(a, b):
        return tuple(b - a if i == axis else d for i, d in enumerate(shape))

    run_concurrently(device, [
        (lambda a=a, b=b: wp.launch(kernel, dim=dim(a, b), inputs=list(inputs) + [a], outputs=outputs, device=device))
        for a, b in zip(edges[:-1], edges[1:]) if b > a])


def launch_rows(kernel, shape, inputs, outputs, device, config=DEFAULT):
    """wp.launch of a per-pixel kernel over [N, H, W] whose last input is a row offset (tid row + offset
    = image row). On CPU the rows are cut into config.cpu_threads bands launched at once."""
    _launch_split(kernel, shape, 1, inputs, outputs, device, config)


def launch_cols(kernel, shape, inputs, outputs, device, config=DEFAULT):
    """wp.launch over (N, W) for images [N, H, W] of a per-column kernel whose last input is a column
    offset (tid column + offset = image column); on CPU cut into config.cpu_threads column bands."""
    _launch_split(kernel, (shape[0], shape[2]), 1, inputs, outputs, device, config)

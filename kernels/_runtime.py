"""Host-side plumbing shared by the Warp stages: import guard, devices, dtypes, the JAX bridge.

Every stage module runs its kernels through the same two doors: NumPy arrays go to a Warp device
(`device=`, default "cpu") and come back as NumPy; JAX arrays go through `wp.jax_callable`, so the
kernels run inside `jax.jit` on the device the arrays live on. Stage code only ever sees `wp.array`s.

Batches: every kernel takes an explicit leading batch axis ([N, H, W]). A single image is run as a
batch of one. Under `jax.vmap` the FFI call's "broadcast_all" rule gives every input the vmapped
axis in front, and Warp folds leading axes into the first declared one, so a vmap over [N, H, W]
images arrives as one [B * N, H, W] launch; stencils never cross images.
"""
from __future__ import annotations

import os
import sys

import numpy as np

try:
    import warp as wp
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(f"backend='warp' needs NVIDIA Warp: pip install warp-lang ({e})") from None

wp.init()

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
    jax = sys.modules.get("jax")
    return jax is not None and any(isinstance(a, jax.Array) for a in arrays if a is not None)


def resolve_device(device):
    """Warp device for NumPy inputs: None -> "cpu"; "cuda" -> "cuda:0"; else one of wp.get_devices()."""
    if isinstance(device, type(wp.get_device("cpu"))):
        return device
    if device is None:
        return wp.get_device("cpu")
    names = [str(d) for d in wp.get_devices()]
    if isinstance(device, str):
        name = "cuda:0" if device == "cuda" else device
        if name in names:
            return wp.get_device(name)
    raise ValueError(
        f"device must be one of {names} (the Warp devices of this machine) or None for 'cpu', got "
        f"{device!r}. For JAX inputs leave device=None: the kernels run where the arrays live."
    )


def check_jax_device(device):
    if device is not None:
        raise ValueError(
            f"device={device!r} applies to NumPy inputs only; JAX arrays run on the device they live on "
            f"(move them with jax.device_put)."
        )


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
    if hasattr(wp, "jax_callable"):
        return wp.jax_callable(func, num_outputs=num_outputs, graph_mode=wp.JaxCallableGraphMode.NONE,
                               vmap_method="broadcast_all")
    from warp.jax_experimental.ffi import jax_callable as _jc  # warp < 1.10

    try:
        from warp.jax_experimental.ffi import GraphMode

        return _jc(func, num_outputs=num_outputs, graph_mode=GraphMode.NONE, vmap_method="broadcast_all")
    except ImportError:
        return _jc(func, num_outputs=num_outputs, graph_compatible=False, vmap_method="broadcast_all")


def as_batch(x, ndim_image):
    """Add a leading batch axis of one when x has only the image's axes; returns (x, was_single)."""
    if x.ndim == ndim_image:
        return x[None], True
    return x, False


_JITTED = {}


def jitted(fn, static_argnums):
    """jax.jit(fn) made once: the JAX-stage VJPs of the backward passes would otherwise run op by op
    (seconds per call) when jax.grad is called outside a jit."""
    key = (fn, static_argnums)
    if key not in _JITTED:
        import jax

        _JITTED[key] = jax.jit(fn, static_argnums=static_argnums)
    return _JITTED[key]


# CPU: Warp runs the threads of a launch one after another, on one core. The heavy stages (normals,
# entropy) cut a frame into up to CPU_THREADS row bands and launch them at once from Python threads
# (Warp's ctypes call releases the GIL). None: all cores, at most 8.
CPU_THREADS = None
_POOL = None


def cpu_threads():
    return max(1, CPU_THREADS or min(os.cpu_count() or 1, 8))


# Native inner loops (wp.func_native C++ snippets, bit-identical to the Warp-language loops they
# stand beside; kernels/entropy.py and kernels/normals.py say why): "cpu" (the default: measured
# there), "all", or "none" (the Warp-language loops everywhere). Environment variable
# WRINKLE_JAX_NATIVE_LOOPS. CUDA keeps the Warp-language loops until the native ones are measured on
# a GPU (benchmarks/device_session.sh bench times both).
NATIVE_LOOPS = os.environ.get("WRINKLE_JAX_NATIVE_LOOPS", "cpu")


def native_loops(device):
    """1 if the kernels launched on `device` run their native inner loops, else 0."""
    if NATIVE_LOOPS not in ("cpu", "all", "none"):
        raise ValueError(f"NATIVE_LOOPS (or WRINKLE_JAX_NATIVE_LOOPS) must be 'cpu', 'all' or 'none', got "
                         f"{NATIVE_LOOPS!r}; unset it for the default 'cpu'")
    return int(NATIVE_LOOPS == "all" or (NATIVE_LOOPS == "cpu" and device.is_cpu))


def run_concurrently(device, calls):
    """Run the zero-argument callables (kernel launches) at once from a thread pool; waits for all."""
    global _POOL
    if len(calls) == 1:
        calls[0]()
        return
    import concurrent.futures

    if _POOL is None or _POOL._max_workers < len(calls):
        _POOL = concurrent.futures.ThreadPoolExecutor(max_workers=len(calls))
    for f in [_POOL.submit(c) for c in calls]:
        f.result()


def _launch_split(kernel, shape, axis, inputs, outputs, device):
    """wp.launch of a kernel over `shape` whose last input is an offset along `axis` (tid + offset =
    image index). On CPU that axis is cut into cpu_threads() bands launched at once; elsewhere one launch."""
    size = shape[axis]
    p = min(cpu_threads(), size) if device.is_cpu else 1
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


def launch_rows(kernel, shape, inputs, outputs, device):
    """wp.launch of a per-pixel kernel over [N, H, W] whose last input is a row offset (tid row + offset
    = image row). On CPU the rows are cut into cpu_threads() bands launched at once; elsewhere one launch."""
    _launch_split(kernel, shape, 1, inputs, outputs, device)


def launch_cols(kernel, shape, inputs, outputs, device):
    """wp.launch over (N, W) for images [N, H, W] of a per-column kernel whose last input is a column
    offset (tid column + offset = image column); on CPU cut into cpu_threads() column bands at once."""
    _launch_split(kernel, (shape[0], shape[2]), 1, inputs, outputs, device)

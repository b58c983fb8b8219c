"""One dispatch for every public function: a stage composition run with NumPy, or jitted for JAX.

A core is written once as `core(xp, *arrays, **static)`; `run` calls it with NumPy, or through
`jitted(core, names)`, one `jax.jit` per core and set of static option names (the option records
are hashable, so each distinct value compiles once). Jitting the composition matters in eager use:
op-by-op dispatch of the chunked entropy scan is far slower than one compiled call; inside a
caller's jit the compositions inline.
"""
from __future__ import annotations

import dataclasses
import functools
import importlib

import numpy as np


@functools.cache
def jitted(core, static_names: tuple[str, ...]):
    """core(jax.numpy, *arrays, **static) under jax.jit, its keyword options static."""
    import jax
    import jax.numpy as jnp

    return jax.jit(functools.partial(core, jnp), static_argnames=static_names)


def run(core, backend: str, arrays, **static):
    """core on the NumPy ("numpy") or JAX ("jax") arrays, None entries passed through."""
    if backend == "jax":
        import jax.numpy as jnp

        arrays = [None if a is None else jnp.asarray(a) for a in arrays]
        return jitted(core, tuple(sorted(static)))(*arrays, **static)
    return core(np, *[None if a is None else np.asarray(a) for a in arrays], **static)


def batched(fn_single, xp, is_batch: bool, args):
    """fn_single on one image, or on every image of a batch: jax.vmap for JAX, a loop for NumPy."""
    if not is_batch:
        return fn_single(*args)
    if xp is not np:
        import jax

        return jax.vmap(fn_single)(*args)
    outs = [fn_single(*[a[i] for a in args]) for i in range(args[0].shape[0])]
    if isinstance(outs[0], tuple):
        return tuple(np.stack(o) for o in zip(*outs))
    return np.stack(outs)


def warp_kernels(module: str | None = None):
    """The Warp package (or one stage module of it), imported only now: importing wrinkle_jax never
    imports Warp."""
    try:
        from wrinkle_jax import kernels
    except ImportError as e:  # pragma: no cover - depends on the environment
        if "wrinkle-jax[warp]" in str(e):  # Warp itself is missing: kernels/_runtime.py said so
            raise
        raise ImportError(f"backend='warp' could not load its kernels: {e}") from e
    return kernels if module is None else importlib.import_module(f"wrinkle_jax.kernels.{module}")


def stage_modules(xp):
    """The stage modules of one backend by stage name: reference/ for NumPy, jax_impl/ for JAX."""
    import types

    if xp is np:
        from .reference import angles, camera, concavity, continuity, descriptors, graspability, multiscale
    else:
        from .jax_impl import angles, camera, concavity, continuity, descriptors, graspability, multiscale
    return types.SimpleNamespace(angles=angles, camera=camera, concavity=concavity, continuity=continuity,
                                 descriptors=descriptors, graspability=graspability, multiscale=multiscale)


def warp_placement(default_backend: str | None = None, cuda: bool | None = None) -> str:
    """Where the "warp" backend of every public function runs its kernels: the one decision site.

    "jax" when JAX's default backend is a GPU and Warp sees CUDA: the arrays go to JAX's default device
    (`warp_inputs`) and the kernels run there through their JAX path, on the device the "jax" backend
    uses. Otherwise "numpy": the kernels' NumPy path on Warp's CPU. Both paths run the same launches
    (row bands from threads on the CPU); on the CPU the JAX-callable path only adds the FFI call and
    its copies, so it is kept for the GPU, where it saves the transfers to and from the host.
    Every backend="warp" call moves its inputs with `warp_inputs` (`warp_frame` for a validated Frame).

    Args:
      default_backend: JAX's default backend name ("cpu", "gpu", ...); None asks `jax.default_backend()`.
      cuda: whether Warp sees a CUDA device; None asks Warp (only when default_backend is "gpu").
    """
    if default_backend is None:
        import jax

        default_backend = jax.default_backend()
    if default_backend != "gpu":
        return "numpy"
    if cuda is None:
        cuda = bool(warp_kernels("_runtime").wp.is_cuda_available())
    return "jax" if cuda else "numpy"


def _moved(placement: str, arrays):
    """The arrays as the Warp kernels of `placement` take them: JAX arrays on JAX's default device for "jax",
    NumPy for "numpy" (a JAX tracer stays as it is); None passes through."""
    from .validation import is_tracer

    if placement == "jax":
        import jax.numpy as jnp

        return tuple(None if a is None else jnp.asarray(a) for a in arrays)
    return tuple(None if a is None or is_tracer(a) else np.asarray(a) for a in arrays)


def warp_inputs(placement: str | None, *arrays, follow: bool = True):
    """The inputs of a backend="warp" call, moved to where `placement` runs the Warp kernels: the one mover.

    Args:
      placement: "jax" or "numpy" (see `warp_placement`); None decides it now (`warp_placement()`).
      arrays: the call's arrays (None entries pass through).
      follow: True for the public functions: JAX inputs run where they live (below). False for
        `select_grasp` and `graspability`, whose validated frame the placement alone places: every array
        goes to JAX's default device for "jax" and to NumPy for "numpy", whatever it was (a JAX tracer
        stays as it is), and back is the conversion to NumPy for "jax".

    Returns:
      (arrays, back). With follow, "jax" and host inputs only (NumPy, none of them a JAX array), the arrays as
      JAX arrays on JAX's default device, and back(out) the kernels' output (an array or a tuple of arrays) as
      NumPy again: NumPy in, NumPy out. Otherwise the arrays as given and back the identity: JAX inputs run
      where they live, under jit, vmap and grad as before; NumPy inputs inside a caller's jax.jit trace run
      on Warp's CPU at trace time, as constants; a host array whose dtype JAX narrows (float64 without
      jax_enable_x64) is computed in float32 on the device, as the "jax" backend computes it, and its
      floating outputs come back in the input's dtype.
    """
    import jax

    placement = warp_placement() if placement is None else placement
    if placement not in ("jax", "numpy"):
        raise ValueError(f"placement must be 'jax' or 'numpy' (see warp_placement), got {placement!r}.")
    if not follow:
        return _moved(placement, arrays), (_to_host if placement == "jax" else _same)
    present = [a for a in arrays if a is not None]
    if placement == "numpy" or any(isinstance(a, jax.Array) for a in present):
        return arrays, _same
    # JAX without x64 narrows float64 on the way to the device, as the "jax" backend and select_grasp do:
    # the kernels compute in float32 there and the outputs come back in the input's float dtype.
    wide = [d for d in {np.asarray(a).dtype for a in present}
            if np.issubdtype(d, np.floating) and jax.dtypes.canonicalize_dtype(d) != d]
    back = functools.partial(_to_host, dtype=max(wide, key=lambda d: d.itemsize)) if wide else _to_host
    from .validation import is_tracer

    moved = _moved("jax", arrays)
    if any(is_tracer(a) for a in moved):
        return arrays, _same  # inside a caller's trace: the kernels' host path, at trace time
    return moved, back


def warp_frame(frame, placement: str | None, follow: bool = True):
    """(frame, back): `warp_inputs` of a validated Frame's depth and mask for backend "warp" (its user mask;
    `follow` as there); any other backend's frame as it is, with back the identity."""
    if frame.backend != "warp":
        return frame, _same
    (depth, mask), back = warp_inputs(placement, frame.depth, frame.user_mask, follow=follow)
    return dataclasses.replace(frame, depth=depth, mask=mask), back


def _same(out):
    return out


def _to_host(out, dtype=None):
    """Kernel outputs (an array, a tuple or a NamedTuple of them) as writeable NumPy arrays; floating ones in
    `dtype` where given (the input's, which JAX narrowed on the way to the device)."""
    if isinstance(out, tuple):
        parts = [_to_host(o, dtype) for o in out]
        return type(out)(*parts) if hasattr(out, "_fields") else tuple(parts)
    a = np.array(out)
    return a.astype(dtype) if dtype is not None and np.issubdtype(a.dtype, np.floating) else a

"""The batched path of a sweep: wrinkledness maps of a batch [N, H, W] split across local JAX devices,
then the grasp picked per frame on the host by select_grasp's own candidates step (`pick_grasp`).
"""
from __future__ import annotations

import functools
import time

import numpy as np

from .sweep_grasp import _failed, _judge, _result, cloth_mask, pick_grasp
from .sweep_table import OWN_KEYS

# select_grasp's defaults for the options the batched path reads (kept equal by tests/test_sweep.py).
_PICK_DEFAULTS = dict(top_k=5, nms_radius=None, window=33, stride=1, margin=3)
_SHARDABLE_OPTS = ("window", "bins", "voting", "joint", "stride", "polar_cap", "normal_method", "normal_window")


def shardable(setting) -> bool:
    """Settings the batched, sharded path computes: the plain wrinkledness on JAX or Warp."""
    extra = set(setting) - set(OWN_KEYS) - set(_SHARDABLE_OPTS) - set(_PICK_DEFAULTS) - {"strategy", "backend"}
    return (setting.get("strategy") == "wrinkledness" and setting.get("backend") in ("jax", "warp")
            and setting.get("continuity") is None and not extra)


def local_devices(devices=None):
    """None or "all": every local JAX device; an int n: the first n; or a list of jax devices."""
    import jax

    devs = jax.local_devices()
    if devices is None or devices == "all":
        return list(devs)
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(devs):
            raise ValueError(f"devices={devices}: this process has {len(devs)} local devices ({devs}).")
        return list(devs[: int(devices)])
    devices = list(devices)
    if not devices:
        raise ValueError("devices is empty; pass None for all local devices.")
    return devices


@functools.cache
def _sharded_fn(devs: tuple, backend: str, intr, opts: tuple):
    """The jitted, sharded map for one device set, backend, camera and option set; and its sharding."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    from .api import wrinkledness

    mesh = Mesh(np.array(devs), ("frames",))
    sharding = NamedSharding(mesh, P("frames"))
    kw = dict(opts)

    def block(dd, mm):
        return wrinkledness(dd, mask=mm, intrinsics=intr, backend=backend, **kw)

    try:
        mapped = jax.shard_map(block, mesh=mesh, in_specs=(P("frames"), P("frames")), out_specs=P("frames"),
                               check_vma=False)
    except (AttributeError, TypeError):  # pragma: no cover - older JAX
        from jax.experimental.shard_map import shard_map

        mapped = shard_map(block, mesh=mesh, in_specs=(P("frames"), P("frames")), out_specs=P("frames"),
                           check_rep=False)
    return jax.jit(mapped, in_shardings=(sharding, sharding), out_shardings=sharding), sharding


def sharded_wrinkledness(depth, *, mask=None, intrinsics=None, devices=None, backend="jax", **opts):
    """wrinkledness of a batch [N, H, W] with its frames split across local devices.

    `jax.jit` with a `NamedSharding` over a 1-D mesh ("frames") places block k of the batch on device k;
    `jax.shard_map` computes each block where it lives (no collective: frames are independent), with the
    JAX kernels or, for backend="warp", Warp's FFI kernels on that device. N is padded to a multiple of
    the device count by repeating the last frame; the padding is dropped from the result.

    Args:
      depth: [N, H, W] float metres or uint16 mm (NumPy). mask: [N, H, W] bool or None.
      intrinsics: one camera for the whole batch. devices: see `local_devices`.
      backend: "jax" or "warp". opts: `wrinkledness` options (window, bins, voting, joint, stride, ...).
    Returns:
      [N, H', W'] NumPy array, the same values as `wrinkledness(depth, backend=backend, ...)`.
    """
    import jax

    from .reference.camera import depth_to_metres

    if backend not in ("jax", "warp"):
        raise ValueError(f"sharded_wrinkledness runs backend 'jax' or 'warp', got {backend!r}.")
    depth = np.asarray(depth)
    if depth.ndim != 3:
        raise ValueError(f"depth must be a batch [N, H, W], got shape {depth.shape}.")
    # Metres on the host, as the NumPy paths convert them: on the device XLA rewrites uint16 / 1000 as a
    # multiplication by 0.001, one ulp apart, which moves hard votes across bin edges
    # (tests/test_sweep.py compares the sharded Warp maps of uint16 depth with the NumPy input path).
    depth = depth_to_metres(depth)[0]
    mask = np.ones(depth.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), depth.shape)
    devs = local_devices(devices)
    n, d = depth.shape[0], len(devs)
    pad = (-n) % d
    if pad:
        depth = np.concatenate([depth, np.repeat(depth[-1:], pad, 0)])
        mask = np.concatenate([mask, np.repeat(mask[-1:], pad, 0)])
    intr = None if intrinsics is None else tuple(float(x) for x in intrinsics)
    key = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in opts.items()))  # bins=[a, b]
    fn, sharding = _sharded_fn(tuple(devs), backend, intr, key)
    out = fn(jax.device_put(depth, sharding), jax.device_put(mask, sharding))
    return np.asarray(out)[:n]


def _batch_masks(items, source, intrinsics, cache):
    """Each frame's cloth mask for a mask source, with its (wall, CPU) time and its error, if any.

    Computed once per frame and source: `cache` keeps them across the settings of a chunk.
    """
    masks, seg_t, errors = [], [], {}
    for i, it in enumerate(items):
        key = (it.scene_id, source)
        if key not in cache:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                m, err = cloth_mask(it, source, intrinsics=intrinsics), None
            except ValueError as e:
                m, err = None, str(e)
            cache[key] = (m, err, (time.perf_counter() - t0, time.process_time() - c0))
        m, err, ts = cache[key]
        if err is not None:
            errors[i] = err
        masks.append(np.ones(np.shape(it.depth), bool) if m is None else m)
        seg_t.append(ts)
    return masks, seg_t, errors


def _batched_rows(items, setting, devices, masks_cache=None):
    """Rows for one shardable setting on a batch of items: masks on the host, maps sharded, picks.

    time_s of a row = its frame's segmentation time (measured once per frame and mask source, cached in
    masks_cache across the settings of a chunk) + the sharded maps' time over the batch's frames + its
    pick time: the same work select_grasp times on the per-scene path.
    """
    opts = {k: setting[k] for k in _SHARDABLE_OPTS if k in setting}
    pick = {k: setting.get(k, dflt) for k, dflt in _PICK_DEFAULTS.items()}
    intr = [tuple(float(x) for x in it.intrinsics) for it in items]
    if len(set(intr)) != 1 or len({np.shape(it.depth) for it in items}) != 1:
        raise ValueError("a batch needs frames of one shape and one camera; group the scene set by camera.")
    masks, seg_t, errors = _batch_masks(items, setting.get("mask", "rgb"), intr[0],
                                        {} if masks_cache is None else masks_cache)
    depth = np.stack([np.asarray(it.depth) for it in items])
    t0, c0 = time.perf_counter(), time.process_time()
    maps = sharded_wrinkledness(depth, mask=np.stack(masks), intrinsics=intr[0], devices=devices,
                                backend=setting["backend"], **opts)
    t_map, c_map = (time.perf_counter() - t0) / len(items), (time.process_time() - c0) / len(items)
    rows = []
    for i, it in enumerate(items):
        t0, c0 = time.perf_counter(), time.process_time()
        if i in errors:
            r = _failed(errors[i])
        else:
            try:
                r = _result(*pick_grasp(maps[i], it.depth, masks[i], intr[0], **pick))
            except ValueError as e:
                r = _failed(str(e))
        r["time_s"] = seg_t[i][0] + t_map + (time.perf_counter() - t0)
        r["cpu_s"] = seg_t[i][1] + c_map + (time.process_time() - c0)
        if r["row"] is not None:
            r.update(_judge(it, (r["row"], r["col"])))
        rows.append(r)
    return rows

"""One row's grasp: `select_grasp` on a scene with a setting, timed and judged; and the same choice from a
precomputed wrinkledness map (`pick_grasp`, the batched path), through `grasp.candidates` as
`select_grasp` picks its own.
"""
from __future__ import annotations

import time

import numpy as np

from .sweep_table import OWN_KEYS


def _mask_for(item, source):
    """The cloth mask select_grasp would use for this mask source (None: let select_grasp segment)."""
    if source == "true":
        if item.mask is None:
            raise ValueError(f"scene {item.scene_id} has no ground-truth mask; use mask='rgb' or 'depth'.")
        return np.asarray(item.mask, bool)
    return None


def _grasp_kwargs(item, setting):
    source = setting.get("mask", "rgb")
    kw = {k: v for k, v in setting.items() if k not in OWN_KEYS}
    kw["intrinsics"] = item.intrinsics
    if source == "rgb":
        if item.rgb is None:
            raise ValueError(f"scene {item.scene_id} has no rgb image; use mask='true' or 'depth'.")
        kw["rgb"] = item.rgb
    elif source == "true":
        kw["mask"] = _mask_for(item, source)
    return kw


def _judge(item, pixel):
    j = dict(item.judge(tuple(int(p) for p in pixel)))
    return {"success": bool(j["success"]), "distance_px": float(j["distance_px"]),
            "distance_m": float(j.get("distance_m", float("nan")))}


def _failed(message):
    return {"row": None, "col": None, "x": None, "y": None, "z": None, "score": None, "success": False,
            "distance_px": float("nan"), "distance_m": float("nan"), "error": message}


def _result(pixel, point, score):
    """The grasp columns of a row that found one (the judgement is added by `_judge`)."""
    return {"row": pixel[0], "col": pixel[1], "x": point[0], "y": point[1], "z": point[2], "score": score,
            "error": None}


def grasp_one(item, setting) -> dict:
    """select_grasp on one scene with one setting, timed and judged: the result columns of one row."""
    from .grasp import select_grasp

    kw = _grasp_kwargs(item, setting)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        g, err = select_grasp(item.depth, **kw), None
    except ValueError as e:  # no cloth found, no candidate inside the mask: a failed grasp
        g, err = None, str(e)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    out = _failed(err) if g is None else _result(g.pixel, g.point, g.score)
    out.update(time_s=dt, cpu_s=dc)
    if g is not None:
        out.update(_judge(item, g.pixel))
    return out


def cloth_mask(item, source, depth_m=None, intrinsics=None):
    """The cloth mask as select_grasp computes it for a mask source ("rgb", "true", "depth")."""
    from . import segmentation
    from . import validation as v
    from .reference.camera import depth_to_metres

    if source == "true":
        return _mask_for(item, source)
    if depth_m is None:
        z, valid = depth_to_metres(np.asarray(item.depth))
        depth_m = np.where(valid, z, np.nan)
    if source == "rgb":
        return np.asarray(segmentation.segment_cloth_rgb(np.asarray(item.rgb), depth=depth_m)).astype(bool)
    intr = v.check_intrinsics(item.intrinsics if intrinsics is None else intrinsics, depth_m.shape)
    return np.asarray(segmentation.segment_cloth_depth(depth_m, intr)).astype(bool)



def pick_grasp(wmap, depth, mask, intrinsics, *, stride=1, margin=3, top_k=5, nms_radius=None, window=33):
    """select_grasp's choice for strategy "wrinkledness" from a precomputed map (the batched path).

    The candidates step is select_grasp's own (`grasp.candidates`: the margin inside the mask, the
    stride grid, non-maximum suppression, the 3-D point).

    Args:
      wmap: [H', W'] wrinkledness on the stride grid. depth: [H, W]. mask: [H, W] bool cloth mask.
      intrinsics: Intrinsics or (fx, fy, cx, cy). stride, margin, top_k, window: as in select_grasp;
      nms_radius: None = window, as in select_grasp.
    Returns:
      (pixel (row, col), point (x, y, z), score).
    Raises:
      ValueError: the mask is empty or holds no candidate.
    """
    from . import validation as v
    from .grasp import candidates
    from .reference.camera import depth_to_metres, depth_to_points

    intr = v.check_intrinsics(intrinsics, np.shape(depth))
    z, valid = depth_to_metres(np.asarray(depth))
    points = depth_to_points(z, valid, intr)
    best = candidates(np.asarray(wmap, np.float64), mask=np.asarray(mask, bool), points=points, valid=valid,
                      stride=stride, margin=margin, top_k=top_k,
                      nms_radius=window if nms_radius is None else nms_radius)[0]
    return (int(best.pixel[0]), int(best.pixel[1])), best.point, float(best.score)

"""Scene sets of a sweep: items that render lazily, and their judges of a chosen pixel.

A scene item holds a depth frame, its colour image, camera, cloth mask and a judge (pixel -> success and
distance to the nearest graspable place); `sample_scene_items` and `cloth_scene_items` build them for the
procedural sample scenes and for simulated towels.
"""
from __future__ import annotations

import hashlib
import json
from typing import Callable

import numpy as np


def _sha12(*parts) -> str:
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()[:12]


class SceneItem:
    """One scene of a sweep: a depth frame, its colour image, camera, cloth mask and a judge.

    The data can be given directly or made on first access by `factory` (a callable returning a dict
    with keys depth, rgb, intrinsics, mask, judge), so a sweep that resumes does not re-render scenes
    it has finished; `release()` drops the data again.

    Attributes:
      scene_id: unique name of the scene in its set.
      depth: [H, W] float metres or uint16 millimetres (0 / NaN = hole).
      rgb: [H, W, 3] uint8 or None.
      intrinsics: Intrinsics or (fx, fy, cx, cy).
      mask: [H, W] bool ground-truth cloth mask (or None).
      judge: callable pixel (row, col) -> dict(success=bool, distance_px=float, distance_m=float).
      fingerprint: what fully determines the scene's data (e.g. the towel's vertices and the render
        options), JSON-able or arrays; a resumed sweep keys its rows by its hash, so a lazily made scene
        need not be made again to know that its rows are done. None: the hash of the data itself.
      shape: the frame's (H, W) when known without making the scene (else read from depth).
    """

    def __init__(self, scene_id: str, *, factory: Callable[[], dict] | None = None, fingerprint=None,
                 shape=None, **data):
        if factory is None and "depth" not in data:
            raise ValueError("SceneItem needs either factory= or depth= (with rgb, intrinsics, mask, judge).")
        self.scene_id = str(scene_id)
        self._factory = factory
        self._data = dict(data) if data else None
        self._fingerprint = fingerprint
        self._shape = None if shape is None else tuple(int(n) for n in shape)
        self._hash = None

    @property
    def frame_shape(self) -> tuple:
        """(H, W) of the depth frame."""
        return self._shape if self._shape is not None else tuple(np.shape(self.depth)[:2])

    @property
    def content_hash(self) -> str:
        """12 hex digits of sha1 over the fingerprint (or over depth, rgb, mask and intrinsics)."""
        if self._hash is None:
            if self._fingerprint is not None:
                parts = self._fingerprint if isinstance(self._fingerprint, (list, tuple)) else [self._fingerprint]
            else:
                parts = [np.asarray(self.depth)] + [
                    np.asarray(x) if x is not None else None for x in (self.rgb, self.mask)] + [
                    None if self.intrinsics is None else
                    [float(v) for v in np.ravel(np.asarray(tuple(self.intrinsics), np.float64))]]
            self._hash = _sha12("scene", *parts)
        return self._hash

    def _get(self, key):
        if self._data is None:
            self._data = dict(self._factory())
        return self._data.get(key)

    depth = property(lambda self: self._get("depth"))
    rgb = property(lambda self: self._get("rgb"))
    intrinsics = property(lambda self: self._get("intrinsics"))
    mask = property(lambda self: self._get("mask"))
    judge = property(lambda self: self._get("judge"))

    def release(self):
        if self._factory is not None:
            self._data = None

    def __repr__(self):
        return f"SceneItem({self.scene_id!r})"


# The features of each procedural sample scene a three-finger hand can close on (scenes.Scene.features).
SAMPLE_GRASPABLE = {
    "default": ("ridges", "corner_wrinkle"),
    "center_wrinkle": ("peak",),
    "corner_wrinkle": ("corner_wrinkle",),
    "high_flat": ("wrinkle",),
    "two_layers": ("wrinkles",),
    "concave": ("wrinkle",),
}


def _feature_points(features, keys):
    pts = []
    for k in keys:
        f = features[k]
        if len(f) == 2 and all(isinstance(x, (int, np.integer)) for x in f):
            pts.append(tuple(int(x) for x in f))
        else:
            pts.extend(tuple(int(x) for x in p) for p in f)
    return np.asarray(pts, dtype=np.float64)


def feature_judge(points, *, tolerance_px, metres_per_px):
    """A judge for scenes whose graspable places are known points: success within tolerance_px."""
    points = np.asarray(points, np.float64).reshape(-1, 2)

    def judge(pixel):
        d = float(np.min(np.hypot(points[:, 0] - pixel[0], points[:, 1] - pixel[1])))
        return {"success": bool(d <= tolerance_px), "distance_px": d, "distance_m": d * metres_per_px}

    return judge


def sample_scene_items(names=None, seeds=range(4), *, shape=(240, 320), tolerance_px=None, noise=True):
    """The procedural sample scenes (`wrinkle_jax.sample_scene`) as sweep items, rendered lazily.

    Their ground truth is a set of feature points (`SAMPLE_GRASPABLE`: ridge peaks, the wrinkle of the
    paper's experiments), not a per-pixel label: a grasp succeeds within `tolerance_px` of one (None =
    12 px at 320 columns, scaled with the width), and `distance_m` is the pixel distance times the
    metres per pixel at the table's depth.
    """
    from .scenes import SCENE_NAMES, sample_scene

    names = SCENE_NAMES if names is None else tuple(names)
    tol = 12.0 * shape[1] / 320 if tolerance_px is None else float(tolerance_px)
    items = []
    for name in names:
        for seed in seeds:
            def factory(name=name, seed=int(seed)):
                sc = sample_scene(name, seed=seed, shape=tuple(shape), noise=noise)
                z = sc.depth[sc.depth > 0]
                mpp = float(np.median(z)) / 1000.0 / float(sc.intrinsics[0])
                judge = feature_judge(_feature_points(sc.features, SAMPLE_GRASPABLE[name]), tolerance_px=tol,
                                      metres_per_px=mpp)
                return dict(depth=sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, mask=sc.mask, judge=judge,
                            features=sc.features)
            fp = ["sample", name, int(seed), list(shape), bool(noise), tol]
            items.append(SceneItem(f"{name}-{int(seed)}", factory=factory, fingerprint=fp, shape=shape))
    return items


def cloth_scene_items(states, *, shape=(240, 320), noise=True, hand=None, camera_height=0.75):
    """Simulated towels (ClothState, e.g. `load_scene_set()`) as sweep items: rendered (`cloth.render`)
    and labelled (`cloth.labels.grasp_labels`) on first access, judged by `cloth.labels.judge`.

    The Kinect noise of scene i is seeded with the state's seed, so every re-render is the same frame.
    """
    def make(state):
        from .cloth import labels as lab
        from .cloth import render as ren

        sc = ren.render(state, shape=tuple(shape), camera_height=camera_height, noise=noise, seed=int(state.seed))
        labels = lab.grasp_labels(sc) if hand is None else lab.grasp_labels(sc, hand=hand)
        return dict(depth=sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, mask=sc.cloth_mask,
                    judge=lambda px: lab.judge(labels, px), rendered=sc, labels=labels)

    items = []
    for i, st in enumerate(states):
        sid = st.scene_id or f"state{i}"
        fp = ["cloth", np.asarray(st.vertices), list(st.grid_shape), int(st.seed), sid, list(shape), repr(noise),
              float(camera_height), repr(hand)]
        items.append(SceneItem(sid, factory=lambda st=st: make(st), fingerprint=fp, shape=shape))
    return items

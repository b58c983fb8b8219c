"""Public loader of scene sets: simulated towels rendered to depth, colour, camera and grasp labels.

A scene set file (`benchmarks/make_scenes.py`, `cloth.save_states`) stores settled towel meshes, not
images; `load_scene_set` reads one and renders each scene (Warp ray casting, `cloth.render`) with its
grasp labels (`cloth.labels.grasp_labels`) on first access, at the resolution asked for. The scenes
are the sweep's items too, so `sweep.run_sweep(load_scene_set(...), ...)` takes them as they are.
"""
from __future__ import annotations

import zipfile
from collections.abc import Sequence
from pathlib import Path

from .sweep_scenes import SceneItem

DEFAULT_SHAPE = (240, 320)


class StoredScene(SceneItem):
    """One scene of a scene set, rendered on first access of any field (`release()` frees it).

    Attributes:
      scene_id: the scene's name in its set; seed: its simulation (and render noise) seed.
      state: the `cloth.ClothState` (mesh) it renders.
      depth: [H, W] float32 metres, 0 at holes (Kinect-like noise unless noise=False).
      rgb: [H, W, 3] uint8, registered to depth.
      intrinsics: `Intrinsics(fx, fy, cx, cy)` in pixels of this resolution.
      mask: [H, W] bool ground-truth cloth mask.
      labels: `GraspLabels` ([H, W] graspable, ridge_height, width, layers, world_points, ...).
      rendered: the `RenderedScene` (true depth, normals, camera pose, ...).
      judge: pixel (row, col) -> dict(success, distance_px, distance_m), as the sweep scores grasps.
    """

    def __init__(self, item: SceneItem, state):
        super().__init__(item.scene_id, factory=item._factory)
        self.state = state
        self.seed = int(state.seed)

    labels = property(lambda self: self._get("labels"))
    rendered = property(lambda self: self._get("rendered"))

    def __repr__(self):
        return f"StoredScene({self.scene_id!r}, seed={self.seed})"


class SceneSet(Sequence):
    """The scenes of one scene set (a sequence of `StoredScene`, in the file's seed order).

    Attributes: source (the name or path given), path (the file read), shape (H, W of the renders),
    states (the towels' `ClothState` list).
    """

    def __init__(self, source, path: Path, states, scenes, shape):
        self.source, self.path, self.states, self.shape = source, path, list(states), tuple(shape)
        self._scenes = list(scenes)

    def __len__(self):
        return len(self._scenes)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return SceneSet(self.source, self.path, self.states[i], self._scenes[i], self.shape)
        return self._scenes[i]

    def __repr__(self):
        return f"SceneSet({str(self.path)!r}, {len(self)} scenes at {self.shape[0]}x{self.shape[1]})"


def _resolve(source) -> Path:
    from .cloth.sceneset import available_scene_sets, scene_set_path

    if isinstance(source, (str, Path)) and (str(source).endswith(".npz") or Path(source).exists()):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"no scene set file at {path}; make one with "
                                    f"`python benchmarks/make_scenes.py --out {path}`, or give a stored set's name "
                                    f"({', '.join(available_scene_sets()) or 'none stored'}).")
        return path
    if not isinstance(source, str):
        raise TypeError(f"load_scene_set takes a scene set name or a path to its .npz, got {type(source).__name__}.")
    path = scene_set_path(source)
    if not path.is_file():
        raise FileNotFoundError(f"no stored scene set {source!r} (stored: {', '.join(available_scene_sets()) or 'none'}),"
                                f" and no file of that name; give a path to an .npz of benchmarks/make_scenes.py.")
    return path


def load_scene_set(source="default", *, shape=DEFAULT_SHAPE, noise=True, hand=None,
                   camera_height: float = 0.75) -> SceneSet:
    """The scenes of a scene set, rendered lazily to depth, RGB, intrinsics, cloth mask and grasp labels.

    Args:
      source: a stored set's name ("default", "p48", "p48s8", ...; `cloth.available_scene_sets()`) or a
        path to a scene set .npz (`benchmarks/make_scenes.py --out`, `cloth.save_states`).
      shape: (H, W) of the rendered frames (the intrinsics are the Kinect v1's at that resolution).
      noise: Kinect-like depth noise and holes, seeded per scene (each re-render is the same frame).
      hand: the `cloth.Hand` the labels are computed for (None = the default hand).
      camera_height: metres above the table, looking down.

    Returns:
      a `SceneSet`: a sequence of `StoredScene` with .depth, .rgb, .intrinsics, .mask, .labels,
      .judge, .state, .scene_id and .seed. Rendering needs Warp (`pip install 'wrinkle-jax[warp]'`).

    >>> scenes = load_scene_set("p48s8", shape=(60, 80))      # doctest: +SKIP
    >>> s = scenes[0]; s.depth.shape, s.labels.graspable.mean()  # doctest: +SKIP
    """
    from .cloth.state import load_states
    from .sweep_scenes import cloth_scene_items

    if (not isinstance(shape, (tuple, list)) or len(shape) != 2
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 8 for n in shape)):
        raise ValueError(f"shape must be (H, W), two integers of at least 8 pixels, e.g. (240, 320); got {shape!r}.")
    path = _resolve(source)
    try:
        states = load_states(path)
    except (KeyError, ValueError, OSError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path} is not a scene set file (an .npz with offsets, centre, grid_shape and meta, as "
                         f"benchmarks/make_scenes.py writes): {type(e).__name__}: {e}") from None
    kw = {} if hand is None else {"hand": hand}
    items = cloth_scene_items(states, shape=tuple(shape), noise=noise, camera_height=camera_height, **kw)
    return SceneSet(source, path, states, [StoredScene(it, st) for it, st in zip(items, states)], shape)

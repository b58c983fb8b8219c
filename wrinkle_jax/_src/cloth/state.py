"""The mesh state of one settled towel: the format every cloth stage shares.

World frame: metres, z up, the table top is the plane z = 0, the towel lies roughly centred on x = y = 0.
A towel is a regular grid of particles, row-major over `grid_shape`; its triangles follow from the grid
(`grid_faces`), so a stored scene needs only its vertices, its grid shape, and the seed and config that
made it (so it can be re-simulated, and re-rendered on demand).
"""
from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np


@dataclasses.dataclass(frozen=True)
class ClothState:
    """One towel at rest on the table.

    Attributes:
        vertices: [V, 3] float32 particle positions in metres (world frame, table at z = 0, z up),
            row-major over `grid_shape`.
        grid_shape: (rows, cols) particles per side; V = rows * cols.
        seed: the seed that made it.
        config: everything else that made it (towel size, mass, stiffness, drop kind, steps, ...);
            JSON-serialisable.
        scene_id: a short unique name, e.g. "s0042".
    """

    vertices: np.ndarray
    grid_shape: tuple[int, int]
    seed: int = 0
    config: dict = dataclasses.field(default_factory=dict)
    scene_id: str = ""

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=np.float32)
        rows, cols = (int(n) for n in self.grid_shape)
        if rows < 2 or cols < 2:
            raise ValueError(f"grid_shape must be at least (2, 2), got {self.grid_shape}.")
        if v.shape != (rows * cols, 3):
            raise ValueError(
                f"vertices must have shape [rows*cols, 3] = [{rows * cols}, 3] for grid_shape "
                f"{(rows, cols)}, got {v.shape}."
            )
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices contain NaN or inf; a settled towel has finite positions.")
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "grid_shape", (rows, cols))

    @property
    def faces(self) -> np.ndarray:
        """[F, 3] int32 triangles, counter-clockwise seen from +z for an unfolded towel."""
        return grid_faces(*self.grid_shape)

    @property
    def grid(self) -> np.ndarray:
        """[rows, cols, 3] view of the vertices."""
        return self.vertices.reshape(*self.grid_shape, 3)


def grid_faces(rows: int, cols: int) -> np.ndarray:
    """[2 (rows-1) (cols-1), 3] int32 triangles of a row-major particle grid."""
    idx = np.arange(rows * cols, dtype=np.int32).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    # rows grow along +y, cols along +x: (a, b, d) and (a, d, c) are counter-clockwise from +z.
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)


def heightfield_state(height, *, size=(0.4, 0.4), grid_shape=(48, 48), seed=0, scene_id="hf",
                      config=None) -> ClothState:
    """A towel draped over a height field, no physics: for tests and constructed scenes.

    Args:
        height: callable (x, y) -> z in metres (arrays in, array out), evaluated on the grid.
        size: (x extent, y extent) of the towel in metres, centred on the origin.
        grid_shape: (rows, cols) particles.
    """
    rows, cols = grid_shape
    x = np.linspace(-size[0] / 2, size[0] / 2, cols)
    y = np.linspace(-size[1] / 2, size[1] / 2, rows)
    xx, yy = np.meshgrid(x, y)
    zz = np.broadcast_to(np.asarray(height(xx, yy), dtype=np.float64), xx.shape)
    v = np.stack([xx, yy, zz], -1).reshape(-1, 3)
    cfg = {"kind": "heightfield", "size": list(size)}
    cfg.update(config or {})
    return ClothState(v, (rows, cols), seed=seed, config=cfg, scene_id=scene_id)


# Stored centres lie on this grid (metres, a power of two): a towel's float16 offsets plus such a centre
# add exactly in float32 (for |x| < 1 m), so a loaded state re-encodes to the very same bytes.
_CENTRE_STEP = 2.0 ** -6


def decode_towels(offsets, centre):
    """[..., V, 3] float32 vertices of stored float16 offsets and float32 centres ([..., 3])."""
    return np.asarray(offsets).astype(np.float32) + np.asarray(centre, np.float32)[..., None, :]


def encode_towel(vertices):
    """(float16 offsets [V, 3], float32 centre [3]) of one towel's float32 vertices.

    The centre is the vertices' mean rounded to _CENTRE_STEP; of that grid point and its neighbours the
    one that decodes back to exactly `vertices` is taken (there is one whenever `vertices` were read by
    load_states from a file written so, |x| < 1 m), so load -> save -> load changes no bit. Otherwise the
    rounded mean (error: float16's, ~1e-4 m). Files from before the grid re-encode once; merge them with
    merge_state_files, which copies.
    """
    v = np.asarray(vertices, np.float32)
    base = np.round(v.astype(np.float64).mean(axis=0) / _CENTRE_STEP)

    def at(d):
        centre = ((base + d) * _CENTRE_STEP).astype(np.float32)
        return (v.astype(np.float64) - centre).astype(np.float16), centre

    for d in sorted(itertools.product((-1, 0, 1), repeat=3), key=lambda d: sum(map(abs, d))):  # (0, 0, 0) first
        offsets, centre = at(d)
        if np.array_equal(decode_towels(offsets, centre), v):
            return offsets, centre
    return at((0, 0, 0))


def write_npz(path, offsets, centre, grid_shape, meta) -> Path:
    from ..atomic import save_npz  # a kill or a full disk leaves the old file, never a broken one

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_npz(path, offsets=np.asarray(offsets, np.float16), centre=np.asarray(centre, np.float32),
             grid_shape=np.asarray(grid_shape, np.int32), meta=np.asarray(json.dumps(meta)))
    return path


def read_npz(path):
    """The stored arrays of a file written by save_states: (offsets, centre, grid_shape, meta)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no scene file at {path}; generate it with benchmarks/make_scenes.py.")
    with np.load(path, allow_pickle=False) as f:
        meta = json.loads(str(f["meta"]))
        if isinstance(meta, dict):  # a file of ClothScenes (scene.save_scenes): towels of many grids
            return f["offsets"], f["centre"], np.asarray(f["grid_shape"]), meta
        return f["offsets"], f["centre"], tuple(int(n) for n in f["grid_shape"]), meta


def _states_file(path):
    """read_npz of a file of states (save_states), with a clear error for a file of scenes."""
    offsets, centre, grid_shape, meta = read_npz(path)
    if isinstance(meta, dict):
        raise ValueError(f"{path} holds ClothScenes ({meta.get('format')}), not single towels; read it with "
                         f"wrinkle_jax._src.cloth.scene.load_scenes.")
    return offsets, centre, grid_shape, meta


def save_states(states, path) -> Path:
    """Write states to one compressed .npz (float16 offsets from a centre near each towel's mean, ~1e-4 m
    error; states read by `load_states` are written back bit for bit).

    float16 keeps a 40 cm towel to about 0.1 mm, well under the Kinect's depth step at 0.7 m (~1 mm).
    """
    states = list(states)
    if not states:
        raise ValueError("save_states needs at least one state.")
    shapes = {s.grid_shape for s in states}
    if len(shapes) != 1:
        raise ValueError(f"all states in one file must share grid_shape, got {sorted(shapes)}.")
    enc = [encode_towel(s.vertices) for s in states]
    meta = [{"seed": int(s.seed), "config": s.config, "scene_id": s.scene_id} for s in states]
    return write_npz(path, np.stack([o for o, _ in enc]), np.stack([c for _, c in enc]), states[0].grid_shape, meta)


def merge_state_files(paths, out) -> Path:
    """One file of the states of the files at `paths` (written by save_states), in seed order (stable),
    by copying their stored arrays: no state is decoded and re-encoded, so every one keeps its bits
    whatever wrote it (files from before the centre grid included). Reads every input before writing,
    so `out` may be one of `paths`."""
    parts = [_states_file(p) for p in paths]
    if not parts:
        raise ValueError("merge_state_files needs at least one file.")
    shapes = {g for _, _, g, _ in parts}
    if len(shapes) != 1:
        raise ValueError(f"all files to merge must share grid_shape, got {sorted(shapes)} in {list(paths)}.")
    offsets = np.concatenate([o for o, _, _, _ in parts])
    centre = np.concatenate([c for _, c, _, _ in parts])
    meta = [m for _, _, _, ms in parts for m in ms]
    order = sorted(range(len(meta)), key=lambda i: meta[i]["seed"])
    return write_npz(out, offsets[order], centre[order], shapes.pop(), [meta[i] for i in order])


def load_states(path) -> list[ClothState]:
    """Read states written by `save_states`."""
    offsets, centre, grid_shape, meta = _states_file(path)
    verts = decode_towels(offsets, centre)
    return [ClothState(verts[i], grid_shape, seed=m["seed"], config=m["config"], scene_id=m["scene_id"])
            for i, m in enumerate(meta)]

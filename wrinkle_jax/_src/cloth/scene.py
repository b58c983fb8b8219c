"""A scene on the table: one or more towels and the rigid obstacles they lie on.

The harder scene families (towels over a box or a bump, piles of towels) need more than one mesh and
something under the cloth that is not the table. A `ClothScene` holds them; every cloth stage that
takes a `ClothState` (one towel on a bare table) also takes a `ClothScene` (`as_scene` turns the one into
the other), so the stored single-towel sets keep working unchanged.

World frame as in `state.py`: metres, z up, the table top is z = 0.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from wrinkle_jax._src.cloth.state import (ClothState, decode_towels, encode_towel, load_states, read_npz,
                                          write_npz)

SCENES_FORMAT = "cloth_scenes/1"

OBSTACLE_KINDS = ("box", "bump")


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A static rigid shape standing on the table (it does not move; the cloth lies on it).

    Attributes:
        kind: "box" (a cuboid resting on the table) or "bump" (a spherical cap rising from the table).
        centre: (x, y) of its centre on the table [m].
        size: box: full extents (sx, sy, sz) [m]; bump: (base radius, base radius, height) [m], the cap of
            the sphere through the base circle and the apex at that height.
        yaw: rotation about z [rad] (boxes).
    """

    kind: str
    centre: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self):
        if self.kind not in OBSTACLE_KINDS:
            raise ValueError(f"Obstacle.kind must be one of {OBSTACLE_KINDS}, got {self.kind!r}.")
        c = tuple(float(v) for v in self.centre)
        s = tuple(float(v) for v in self.size)
        if len(c) != 2 or len(s) != 3:
            raise ValueError(f"Obstacle needs centre (x, y) and size (sx, sy, sz), got {self.centre!r}, {self.size!r}.")
        if not all(math.isfinite(v) for v in c + s + (float(self.yaw),)) or min(s) <= 0:
            raise ValueError(f"Obstacle centre, size and yaw must be finite and sizes > 0 m, got {c}, {s}, {self.yaw}.")
        if self.kind == "bump" and s[2] > s[0]:
            raise ValueError(f"a bump is at most a half sphere: height {s[2]} m must not exceed its radius {s[0]} m.")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "size", s)
        object.__setattr__(self, "yaw", float(self.yaw))

    @property
    def height(self) -> float:
        return self.size[2]

    def sphere(self) -> tuple[tuple[float, float, float], float]:
        """A bump's sphere: (centre (x, y, z), radius); the centre lies below the table."""
        r, h = self.size[0], self.size[2]
        radius = (r * r + h * h) / (2 * h)
        return (self.centre[0], self.centre[1], h - radius), radius

    def height_at(self, x, y) -> np.ndarray:
        """Top surface height above the table at world (x, y) [m]; 0 where the obstacle is not."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        dx, dy = x - self.centre[0], y - self.centre[1]
        if self.kind == "box":
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            u, v = c * dx + s * dy, -s * dx + c * dy
            inside = (np.abs(u) <= self.size[0] / 2) & (np.abs(v) <= self.size[1] / 2)
            return np.where(inside, self.size[2], 0.0)
        (_, _, cz), radius = self.sphere()
        d2 = dx * dx + dy * dy
        return np.where(d2 < self.size[0] ** 2, cz + np.sqrt(np.maximum(radius * radius - d2, 0.0)), 0.0).clip(0.0)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "centre": list(self.centre), "size": list(self.size), "yaw": self.yaw}

    def add_to_builder(self, builder, wp, offset=(0.0, 0.0, 0.0)):
        """Add it to a newton ModelBuilder as a static shape shifted by `offset`: a box standing on the
        table, or a bump as the sphere through its cap, sunk into the table so only the cap shows."""
        if self.kind == "box":
            half = self.yaw / 2
            xform = wp.transform(wp.vec3(self.centre[0] + offset[0], self.centre[1] + offset[1], self.size[2] / 2),
                                 wp.quat(0.0, 0.0, math.sin(half), math.cos(half)))
            return builder.add_shape_box(-1, xform=xform, hx=self.size[0] / 2, hy=self.size[1] / 2,
                                         hz=self.size[2] / 2)
        (cx, cy, cz), radius = self.sphere()
        xform = wp.transform(wp.vec3(cx + offset[0], cy + offset[1], cz), wp.quat_identity())
        return builder.add_shape_sphere(-1, xform=xform, radius=radius)

    def contains(self, points, margin: float = 0.0) -> np.ndarray:
        """[N] bool: the points [N, 3] lie inside the obstacle by more than `margin` [m] below its top."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        top = self.height_at(p[:, 0], p[:, 1])
        return (top > 0) & (p[:, 2] < top - margin)

    def mesh(self, segments: int = 48) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Its visible surface as a triangle mesh: (points [V, 3], faces [F, 3] int32, normals [V, 3]),
        float32 world frame; box: the five faces above the table, flat-shaded; bump: the cap, smooth."""
        if self.kind == "box":
            return self._box_mesh()
        (cx, cy, cz), radius = self.sphere()
        top = math.acos(min(1.0, max(-1.0, -cz / radius)))  # polar angle of the base circle
        rings = max(4, segments // 4)
        theta = np.linspace(0.0, top, rings + 1)[1:]
        phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
        tt, pp = np.meshgrid(theta, phi, indexing="ij")
        dirs = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], -1).reshape(-1, 3)
        normals = np.concatenate([[[0.0, 0.0, 1.0]], dirs])
        points = np.array([cx, cy, cz]) + radius * normals
        faces = [(0, 1 + j, 1 + (j + 1) % segments) for j in range(segments)]
        for i in range(rings - 1):
            for j in range(segments):
                a, b = 1 + i * segments + j, 1 + i * segments + (j + 1) % segments
                faces += [(a, a + segments, b + segments), (a, b + segments, b)]
        return points.astype(np.float32), np.asarray(faces, np.int32), normals.astype(np.float32)

    def _box_mesh(self):
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        hx, hy, hz = (v / 2 for v in self.size)
        quads = [((0, 0, 1), [(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]),
                 ((1, 0, 0), [(1, -1, -1), (1, 1, -1), (1, 1, 1), (1, -1, 1)]),
                 ((-1, 0, 0), [(-1, 1, -1), (-1, -1, -1), (-1, -1, 1), (-1, 1, 1)]),
                 ((0, 1, 0), [(1, 1, -1), (-1, 1, -1), (-1, 1, 1), (1, 1, 1)]),
                 ((0, -1, 0), [(-1, -1, -1), (1, -1, -1), (1, -1, 1), (-1, -1, 1)])]
        points, normals, faces = [], [], []
        for n, corners in quads:
            k = len(points)
            points += [rot @ (np.array(q) * (hx, hy, hz)) + (*self.centre, hz) for q in corners]
            normals += [rot @ np.array(n, float)] * 4
            faces += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
        return (np.asarray(points, np.float32), np.asarray(faces, np.int32), np.asarray(normals, np.float32))

    @classmethod
    def from_dict(cls, d: dict) -> "Obstacle":
        return cls(d["kind"], tuple(d["centre"]), tuple(d["size"]), float(d.get("yaw", 0.0)))


@dataclasses.dataclass(frozen=True)
class ClothScene:
    """Towels (each a `ClothState`, world frame) and obstacles on one table.

    Attributes:
        towels: one or more towels; in a pile they overlap and touch.
        obstacles: rigid shapes under the cloth (may be empty).
        family: the scene family that made it (e.g. "plateau", "pile"; "" for a plain towel).
        seed: the seed that made the scene.
        scene_id: a short unique name.
        config: what made it besides the towels' own configs (JSON-serialisable).
    """

    towels: tuple[ClothState, ...]
    obstacles: tuple[Obstacle, ...] = ()
    family: str = ""
    seed: int = 0
    scene_id: str = ""
    config: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        towels = tuple(self.towels) if not isinstance(self.towels, ClothState) else (self.towels,)
        if not towels or not all(isinstance(t, ClothState) for t in towels):
            raise ValueError(f"ClothScene.towels must be one or more ClothState, got {self.towels!r:.80}.")
        obstacles = tuple(self.obstacles)
        if not all(isinstance(o, Obstacle) for o in obstacles):
            raise ValueError("ClothScene.obstacles must be Obstacle records (Obstacle.from_dict reads a dict).")
        object.__setattr__(self, "towels", towels)
        object.__setattr__(self, "obstacles", obstacles)

    @property
    def towel(self) -> ClothState:
        """The first towel (the only one outside piles)."""
        return self.towels[0]

    @property
    def vertices(self) -> np.ndarray:
        """[sum V, 3] every towel's vertices, towels in order (the particle order of a simulated scene)."""
        return np.concatenate([t.vertices for t in self.towels])

    def particles_inside_obstacles(self, margin: float = 0.001) -> int:
        """How many towel particles lie inside an obstacle by more than `margin` [m]."""
        v = self.vertices
        return int(sum(np.count_nonzero(o.contains(v, margin)) for o in self.obstacles))

    def support_height(self, x, y) -> np.ndarray:
        """Height of what the cloth rests on at (x, y): the tallest obstacle there, else the table (0)."""
        h = np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)
        for o in self.obstacles:
            h = np.maximum(h, o.height_at(x, y))
        return h


def as_scene(scene) -> ClothScene:
    """A `ClothScene` from a `ClothScene` (itself) or a `ClothState` (that towel on a bare table)."""
    if isinstance(scene, ClothScene):
        return scene
    if isinstance(scene, ClothState):
        return ClothScene((scene,), (), family=str(scene.config.get("family", "")), seed=scene.seed,
                          scene_id=scene.scene_id)
    raise ValueError(f"expected a ClothState or a ClothScene, got {type(scene).__name__}.")


def save_scenes(scenes, path):
    """Write ClothScenes to one compressed .npz: every towel's float16 offsets from a centre (as
    `state.save_states`, ~1e-4 m; towels of any grid), the family, seed, config and obstacles of each
    scene in the JSON metadata. `load_scenes` reads it back (and reads files of `save_states` too)."""
    scenes = [as_scene(s) for s in scenes]
    if not scenes:
        raise ValueError("save_scenes needs at least one scene.")
    towels = [t for sc in scenes for t in sc.towels]
    enc = [encode_towel(t.vertices) for t in towels]
    meta = {"format": SCENES_FORMAT, "scenes": [
        {"seed": int(sc.seed), "scene_id": sc.scene_id, "family": sc.family, "config": sc.config,
         "obstacles": [o.to_dict() for o in sc.obstacles],
         "towels": [{"seed": int(t.seed), "scene_id": t.scene_id, "config": t.config} for t in sc.towels]}
        for sc in scenes]}
    return write_npz(path, np.concatenate([o for o, _ in enc]), np.stack([c for _, c in enc]),
                     np.asarray([t.grid_shape for t in towels], np.int32), meta)


def load_scenes(path) -> list[ClothScene]:
    """The scenes of a file of `save_scenes`, or of `state.save_states` (each towel a one-towel scene)."""
    offsets, centre, grid_shape, meta = read_npz(path)
    if not isinstance(meta, dict):
        return [as_scene(s) for s in load_states(path)]
    if meta.get("format") != SCENES_FORMAT:
        raise ValueError(f"{path}: unknown scene file format {meta.get('format')!r}, expected {SCENES_FORMAT!r}.")
    shapes = np.asarray(grid_shape, np.int64).reshape(-1, 2)
    ends = np.cumsum(shapes[:, 0] * shapes[:, 1])
    if len(shapes) != len(centre) or ends[-1] != len(offsets):
        raise ValueError(f"{path}: {len(offsets)} stored vertices do not match the towels' grids {shapes.tolist()}.")
    towels, out = iter(range(len(shapes))), []
    for m in meta["scenes"]:
        ts = []
        for t in m["towels"]:
            i = next(towels)
            v = decode_towels(offsets[ends[i] - shapes[i].prod():ends[i]], centre[i])
            ts.append(ClothState(v, tuple(shapes[i]), seed=t["seed"], config=t["config"], scene_id=t["scene_id"]))
        out.append(ClothScene(tuple(ts), tuple(Obstacle.from_dict(o) for o in m["obstacles"]), family=m["family"],
                              seed=m["seed"], scene_id=m["scene_id"], config=m["config"]))
    return out


__all__ = ["OBSTACLE_KINDS", "SCENES_FORMAT", "ClothScene", "Obstacle", "as_scene", "load_scenes", "save_scenes"]

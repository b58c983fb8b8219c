"""Harder scene families: towels over obstacles, piles, crumpled drops, large cloths of other materials.

Each family (`FAMILIES`) draws a scene from its seed: the start poses of its towels, the obstacles
under them and the towels' materials; `simulate_scenes` settles many scenes at once with the one
simulator (`sim.DropSimulator`: a scene per slot, its towels touching each other and its obstacles,
slots side by side on one table) and returns `ClothScene`s (towels in order, each row-major, in the
scene's frame: obstacles stay where they were placed). Seeds: each family has its own block, split
into a training range and a held-out test range (`FamilySpec.train_seeds`, `test_seeds`); the blocks
of the families do not overlap, so a seed names one scene of one family.

- plateau: a towel, unfolded and nearly flat (pushed together to 92-100 %), dropped over a box (14-26 cm a side, 4-10 cm high) or a bump (a
  spherical cap, 9-15 cm base radius, 4-8 cm high, the sphere sunk into the table); its highest part
  is a broad flat plateau on the obstacle and the folds are where it drapes down, lower.
- pile: two or three folded towels (as the default set's) dropped at once, offset 6-14 cm from each
  other in the plane, each raised until it is 1-3 cm above the towels under it, so they partly overlap
  and touch.
- crumpled: a towel hanging under a pinch (a cone of 12-30 degrees half-angle, its slack in radial
  pleats, twisted by up to 180 degrees from the pinch to the far edge), released 10-30 cm above the
  table.
- large_material: a 60 x 80 cm cloth of a material drawn per scene (folded and buckled as the
  default set's towels): bending rigidity log-uniform in 5e-6 .. 5e-4 N m (KES-FB2 bending rigidity of
  apparel fabrics spans about 0.05 to 5 gf cm^2/cm, light shirting to heavy terry and denim: Kawabata,
  The Standardization and Analysis of Hand Evaluation, 1980; 1 gf cm^2/cm = 9.8e-5 N m), areal density
  0.15-0.60 kg/m^2 (shirting ~150 g/m^2 to heavy terry ~600 g/m^2), StVK stiffness log-uniform in
  5e2 .. 5e3 N/m (a knit stretches under its own weight, a woven cotton hardly).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .scene import ClothScene, Obstacle
from .sim import TowelConfig, flat_towel, initial_pose, rotation

__all__ = ["FAMILIES", "FamilySpec", "family_config", "family_of_seed", "make_scene", "scene_build_args",
           "scene_poses", "simulate_scenes", "towel_crossings"]


@dataclasses.dataclass(frozen=True)
class FamilySpec:
    """One scene family: its parameter ranges and seed ranges (train, and held out for tests)."""

    name: str
    description: str
    params: dict
    train_seeds: range
    test_seeds: range

    @property
    def seeds(self) -> range:
        return range(self.train_seeds.start, self.test_seeds.stop)

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "params": self.params,
                "train_seeds": [self.train_seeds.start, self.train_seeds.stop],
                "test_seeds": [self.test_seeds.start, self.test_seeds.stop]}


def _spec(name, block, description, params):
    base = 100_000 * block
    return FamilySpec(name, description, params, range(base, base + 80_000), range(base + 80_000, base + 100_000))


FAMILIES = {s.name: s for s in (
    _spec("plateau", 1, "a towel dropped over a box or a bump: a flat plateau on top, folds lower",
          {"box_prob": 0.6, "box_side": [0.14, 0.26], "box_height": [0.04, 0.10], "bump_radius": [0.09, 0.15],
           "bump_height": [0.04, 0.08], "obstacle_offset": 0.03, "towel_offset": 0.05, "folds": [0],
           "compression": [0.92, 1.0], "drop_height": [0.01, 0.04], "tilt_deg": 5.0}),
    _spec("pile", 2, "two or three folded towels, offset and stacked, partly overlapping",
          {"towels": [2, 3], "offset": [0.06, 0.14], "gap": [0.01, 0.03], "tilt_deg": 5.0}),
    _spec("crumpled", 3, "a towel hanging under a pinch, twisted, dropped from 10-30 cm",
          {"cone_half_angle_deg": [12.0, 30.0], "twist_deg": [0.0, 180.0], "drop_height": [0.10, 0.30],
           "corner_pinch_prob": 0.3, "tilt_deg": 20.0}),
    _spec("large_material", 4, "a 60 x 80 cm cloth of a material drawn per scene",
          {"size": [0.60, 0.80], "bending_rigidity": [5e-6, 5e-4], "areal_density": [0.15, 0.60],
           "stretch_stiffness": [5e2, 5e3], "tilt_deg": 8.0}),
)}


def family_of_seed(seed: int) -> str:
    """The family whose seed block holds `seed`."""
    for spec in FAMILIES.values():
        if int(seed) in spec.seeds:
            return spec.name
    raise ValueError(f"seed {seed} is in no family's block ({ {k: [v.seeds.start, v.seeds.stop] for k, v in FAMILIES.items()} }).")


def _check_family(family, seed=None) -> FamilySpec:
    if family not in FAMILIES:
        raise ValueError(f"unknown scene family {family!r}; families: {sorted(FAMILIES)}.")
    spec = FAMILIES[family]
    if seed is not None and int(seed) not in spec.seeds:
        raise ValueError(f"seed {seed} is outside family {family!r}'s seeds {spec.seeds.start}..{spec.seeds.stop - 1} "
                         f"(train {spec.train_seeds.start}.., held-out test {spec.test_seeds.start}..).")
    return spec


def family_config(family: str, particles: int | None = None, **overrides) -> TowelConfig:
    """The TowelConfig every scene of `family` shares (grid, time step, rest rules); `particles`: per side
    (the short side of a rectangle; the long side keeps the cell square)."""
    _check_family(family)
    kw = {}
    if family == "large_material":
        sx, sy = FAMILIES[family].params["size"]
        n = particles or TowelConfig().particles
        kw = {"size": sx, "size_y": sy, "particles": n, "particles_y": int(round((n - 1) * sy / sx)) + 1}
    elif particles:
        kw["particles"] = particles
    if family == "crumpled":
        kw["max_frames"] = 600  # the fall from up to 30 cm plus the hanging length comes first
    return TowelConfig(**{**kw, **overrides})


def _lift(p, z_min):
    p = p.copy()
    p[:, 2] += z_min - p[:, 2].min()
    return p


def _plateau(rng, cfg, prm):
    off = rng.uniform(-prm["obstacle_offset"], prm["obstacle_offset"], 2)
    if rng.random() < prm["box_prob"]:
        obs = Obstacle("box", tuple(off), (*rng.uniform(*prm["box_side"], 2), rng.uniform(*prm["box_height"])),
                       float(rng.uniform(0, math.pi)))
    else:
        r = rng.uniform(*prm["bump_radius"])
        obs = Obstacle("bump", tuple(off), (r, r, min(r, rng.uniform(*prm["bump_height"]))))
    towel_cfg = dataclasses.replace(cfg, folds=tuple(prm["folds"]), compression=tuple(prm["compression"]),
                                    tilt_deg=prm["tilt_deg"])
    p, info = initial_pose(int(rng.integers(2**31)), towel_cfg)
    p[:, :2] += rng.uniform(-prm["towel_offset"], prm["towel_offset"], 2)
    p = _lift(p, obs.height + cfg.particle_radius + rng.uniform(*prm["drop_height"]))
    return [p], (obs,), [info], {"obstacle": obs.to_dict()}


def _pile(rng, cfg, prm):
    k = int(rng.integers(prm["towels"][0], prm["towels"][1] + 1))
    poses, infos, centre = [], [], np.zeros(2)
    towel_cfg = dataclasses.replace(cfg, tilt_deg=prm["tilt_deg"])
    for j in range(k):
        p, info = initial_pose(int(rng.integers(2**31)), towel_cfg)
        if j:
            ang = rng.uniform(0, 2 * math.pi)
            centre = centre + rng.uniform(*prm["offset"]) * np.array([math.cos(ang), math.sin(ang)])
        p[:, :2] += centre
        if j:
            p[:, 2] += _clearance(np.concatenate(poses), p, rng.uniform(*prm["gap"]), 3 * cfg.cell)
        info["centre"] = [float(v) for v in centre]
        poses.append(p)
        infos.append(info)
    shift = np.mean([p[:, :2].mean(0) for p in poses], 0)
    for p in poses:
        p[:, :2] -= shift
    return poses, (), infos, {"towels": k}


def _clearance(below, p, gap, reach):
    """How far to raise the towel p so that each of its particles is at least `gap` above every particle
    of `below` within `reach` horizontally (0 where none is near): the towels fall onto each other from
    just above, not through each other."""
    from scipy.spatial import cKDTree

    near = cKDTree(below[:, :2]).query_ball_point(p[:, :2], reach)
    need = [below[idx, 2].max() + gap - z for idx, z in zip(near, p[:, 2]) if idx]
    return max(0.0, max(need, default=0.0))


def _pinch_pose(rng, cfg, prm):
    """A towel hanging under a pinch: a cone about the vertical through the pinched particle, the
    circumference it lacks taken up by radial pleats (so cloth lengths are about kept and no two
    surfaces cross: each particle keeps its own polar angle about the pinch), twisted with distance."""
    p = flat_towel(cfg)
    rows, cols = cfg.grid_shape
    if rng.random() < prm["corner_pinch_prob"]:
        pin = int(rng.choice([0, cols - 1, (rows - 1) * cols, rows * cols - 1]))
    else:
        r0, c0 = (int(rng.integers(round(0.1 * (n - 1)), round(0.9 * (n - 1)) + 1)) for n in (rows, cols))
        pin = r0 * cols + c0
    d = p[:, :2] - p[pin, :2]
    r = np.linalg.norm(d, axis=1)
    theta = np.arctan2(d[:, 1], d[:, 0])
    alpha = math.radians(rng.uniform(*prm["cone_half_angle_deg"]))
    pleats = int(math.ceil(math.sqrt(2) / math.tan(alpha))) + int(rng.integers(1, 3))
    rho0 = r * math.sin(alpha)
    amp = np.minimum(r * math.cos(alpha) * math.sqrt(2) / pleats, 0.85 * rho0)
    twist = math.radians(rng.uniform(*prm["twist_deg"])) * rng.choice([-1, 1])
    phi = theta + twist * r / max(r.max(), 1e-9)
    rho = rho0 + amp * np.sin(pleats * theta + rng.uniform(0, 2 * math.pi))
    q = np.stack([rho * np.cos(phi), rho * np.sin(phi), -r * math.cos(alpha)], 1)
    tilt = math.radians(rng.uniform(0, prm["tilt_deg"]))
    q = q @ rotation([*rng.normal(size=2), 0.0], tilt).T
    q[:, :2] -= q[:, :2].mean(0)
    drop = float(rng.uniform(*prm["drop_height"]))
    info = {"pinch": pin, "cone_half_angle": alpha, "pleats": pleats, "twist": twist, "tilt": tilt,
            "drop_height": drop}
    return [_lift(q, cfg.particle_radius + drop)], (), [info], {}


def _large(rng, cfg, prm):
    lo = {k: prm[k][0] for k in ("bending_rigidity", "stretch_stiffness")}
    hi = {k: prm[k][1] for k in lo}
    mat = {k: float(math.exp(rng.uniform(math.log(lo[k]), math.log(hi[k])))) for k in lo}
    mat["areal_density"] = float(rng.uniform(*prm["areal_density"]))
    p, info = initial_pose(int(rng.integers(2**31)), dataclasses.replace(cfg, tilt_deg=prm["tilt_deg"]))
    return [p], (), [info], {"material": mat}


_POSES = {"plateau": _plateau, "pile": _pile, "crumpled": _pinch_pose, "large_material": _large}


def scene_poses(family: str, seed: int, cfg: TowelConfig):
    """The start of a scene: (towel poses [V, 3] in order, obstacles, per-towel TowelConfigs (their
    materials), per-towel pose records, the scene's parameters), all drawn from `seed`."""
    spec = _check_family(family, seed)
    rng = np.random.default_rng([int(seed), 35])
    poses, obstacles, infos, params = _POSES[family](rng, cfg, spec.params)
    mat = dataclasses.replace(cfg, **params.get("material", {}))
    return poses, obstacles, [mat] * len(poses), infos, params


def _scene(family, seed, towels, mats, infos, obstacles, params, rec, cfg):
    scene_id = f"{family[:2]}{seed}"
    states = tuple(
        _towel_state(v, m, info, seed, f"{scene_id}_t{j}") for j, (v, m, info) in enumerate(zip(towels, mats, infos)))
    sc = ClothScene(states, obstacles, family=family, seed=int(seed), scene_id=scene_id,
                    config={"params": params, "sim": rec, "towel_config": cfg.to_dict()})
    below = int(sum(np.count_nonzero(t.vertices[:, 2] < 0) for t in states))
    sc.config["sim"].update(below_table=below, inside_obstacle=sc.particles_inside_obstacles(),
                            towel_crossings=towel_crossings(sc))
    return sc


def towel_crossings(scene: ClothScene) -> int:
    """How many pairs of triangles of different towels of `scene` intersect (0 for one towel): towels
    that rest on each other touch, towels that passed through each other cross. The triangles are the simulated ones (newton's
    `add_cloth_grid` splits each cell along its (0,1)-(1,0) diagonal; the other diagonal would put a
    coarse bent cell millimetres elsewhere, about the gap between resting towels)."""
    from scipy.spatial import cKDTree

    tris = [_grid_triangles(t.vertices, t.grid_shape) for t in scene.towels]
    pairs = 0
    for a in range(len(tris)):
        for b in range(a + 1, len(tris)):
            ta, tb = tris[a], tris[b]
            ca, cb = ta.mean(1), tb.mean(1)
            reach = max(np.linalg.norm(t - c[:, None], axis=-1).max() for t, c in ((ta, ca), (tb, cb)))
            near = cKDTree(ca).sparse_distance_matrix(cKDTree(cb), 2 * reach, output_type="ndarray")
            i, j = near["i"], near["j"]
            keep = np.all((ta.min(1)[i] <= tb.max(1)[j]) & (tb.min(1)[j] <= ta.max(1)[i]), axis=1)  # boxes meet
            pairs += int(np.count_nonzero(_tri_tri_intersect(ta[i[keep]], tb[j[keep]])))
    return pairs


def _grid_triangles(v, grid_shape) -> np.ndarray:
    """[2 (rows-1)(cols-1), 3, 3] triangles of a row-major grid of vertices."""
    rows, cols = grid_shape
    g = np.asarray(v, np.float64).reshape(rows, cols, 3)
    p00, p01, p10, p11 = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    return np.concatenate([np.stack([p00, p01, p10], -2).reshape(-1, 3, 3),
                           np.stack([p01, p11, p10], -2).reshape(-1, 3, 3)])


def _segments_hit(p0, p1, tri) -> np.ndarray:
    """Whether segment p0-p1 crosses triangle tri (Moller-Trumbore), batched over the first axis."""
    d, e1, e2 = p1 - p0, tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - tri[:, 0]
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    w = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    return ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0) & (t <= 1)


def _tri_tri_intersect(ta, tb) -> np.ndarray:
    """Whether triangles ta[i] and tb[i] intersect: an edge of one crosses the other (non-coplanar)."""
    hit = np.zeros(len(ta), bool)
    for x, y in ((ta, tb), (tb, ta)):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            hit |= _segments_hit(x[:, i], x[:, j], y)
    return hit


def _towel_state(v, mat, info, seed, scene_id):
    from .state import ClothState

    config = {"kind": "newton_scene", **mat.to_dict(), "pose": info}
    return ClothState(v, mat.grid_shape, seed=int(seed), config=config, scene_id=scene_id)


def simulate_scenes(family: str, seeds, *, particles: int | None = None, batch: int = 16, device=None,
                    capture=None, verbose=False, cfg: TowelConfig | None = None) -> list[ClothScene]:
    """Simulate the scenes of `family` at `seeds` (in that order), `batch` scenes per newton model.

    Scenes with the same number of towels share a model (a pile of 2 and one of 3 do not); each
    batch's model is built for its scenes' obstacles and materials. capture None: CUDA graph capture on
    a CUDA device only.
    """
    from .sim import DropSimulator

    _check_family(family)
    seeds = [int(s) for s in seeds]
    cfg = cfg or family_config(family, particles)
    starts = {s: scene_poses(family, s, cfg) for s in seeds}
    if capture is None:
        capture = str(device or "cpu").startswith("cuda")
    out = {}
    groups = {}
    for s in seeds:
        groups.setdefault(len(starts[s][0]), []).append(s)
    spacing = 1.5 * max(cfg.extent) + 0.5  # room for a pile's offsets and a crumpled towel's spread
    for k, group in groups.items():
        for i in range(0, len(group), int(batch)):
            chunk = group[i:i + int(batch)]
            sim = DropSimulator(len(chunk), cfg, device=device, spacing=spacing, capture=capture,
                                towels_per_slot=k, obstacles=[starts[s][1] for s in chunk],
                                materials=[m for s in chunk for m in starts[s][2]])
            towels, records = sim.run_slots([starts[s][0] for s in chunk], verbose=verbose)
            for s, tw, rec in zip(chunk, towels, records):
                poses, obstacles, mats, infos, params = starts[s]
                out[s] = _scene(family, s, tw, mats, infos, obstacles, params, rec, cfg)
    return [out[s] for s in seeds]


def scene_build_args(scene: ClothScene) -> dict:
    """`sim.build_model`'s arguments for a stored scene in one slot, its towels where they lie: poses,
    cfg (the family's shared config; a one-towel scene without one: its towel's), towels_per_slot,
    obstacles and materials (each towel's own config), e.g. for the gripper or to settle it further."""
    towels = [TowelConfig.from_dict(t.config) for t in scene.towels]
    shared = scene.config.get("towel_config")
    cfg = TowelConfig.from_dict(shared) if shared else towels[0]
    return {"poses": [np.asarray(t.vertices, np.float64) for t in scene.towels], "cfg": cfg,
            "towels_per_slot": len(scene.towels), "obstacles": [scene.obstacles], "materials": towels}


def make_scene(family: str, seed: int, **kw) -> ClothScene:
    """One scene of `family` from `seed` (simulated; keyword arguments as `simulate_scenes`)."""
    return simulate_scenes(family, [seed], batch=1, **kw)[0]

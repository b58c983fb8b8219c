"""Towels dropped onto a table and settled with newton's VBD cloth solver (self-contact on).

One scene: a flat towel is folded once or twice (in half along a random line, or across a corner) with a
loose rounded hinge and a gap between the layers, pushed together in the plane by a random amount with
the slack taken up as smooth random buckles (as a hand pushes a towel together), turned and tilted at
random, and released a few centimetres above the table. newton then settles it: gravity, stretch and
bending of the cloth, self-contact between layers, friction on the table, until every towel is at
rest (max speed under `rest_speed` for `rest_frames` frames, or 99 % of the particles moved less than
`rest_motion` net over those frames) or `max_frames` have passed; the record of each scene says which.
Many towels share one model, spaced apart on one big table, so one simulation
settles a whole batch (they never touch); `DropSimulator` builds that model once and re-uses it, and
`DropSimulator.resume` goes on from stored states (benchmarks/settle_check.py: the stored towels are
settled in shape, not at rest; docs/scenes.md says how much they still move). A slot may also hold a
whole scene (several towels that touch, static obstacles, per-towel materials: `build_model`,
`DropSimulator.run_slots`; families.py draws such scenes).

Cost: about linear in particles x frames x substeps; `python benchmarks/make_scenes.py` reports the wall
time of a run, docs/scenes.md the costs measured on this project's machines.

Material (a mid-weight cotton hand towel; `TowelConfig` holds the numbers):
- 0.40 x 0.40 m, 0.45 kg/m^2 (bath and hand towels are sold at 400-600 g/m^2), 2.5 mm particle radius
  (a terry towel is ~5 mm thick).
- bending rigidity 5e-5 N m (Kawabata B of heavy cotton, ~0.5 gf cm^2/cm), i.e. a bending length
  (B / (rho g))^(1/3) of ~2.2 cm: folds stay round, a few centimetres high, as a towel's do.
- membrane (StVK Lame) stiffness 2e3 N/m: nearly inextensible under its own weight (< 0.1 % strain).
- table friction 0.8 (cotton on wood/laminate), self friction 0.5.

The table is the plane z = 0. Particle centres rest one particle radius above it; `settle_scenes`
checks that none ends below z = 0.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np

from wrinkle_jax._src.cloth.newton_modules import forward_only_newton
from wrinkle_jax._src.cloth.state import ClothState
from wrinkle_jax._src.cloth.towel_builder import add_towels


@dataclasses.dataclass(frozen=True)
class TowelConfig:
    """Everything that makes a scene besides its seed (stored in each ClothState.config)."""

    size: float = 0.40                 # towel edge [m] (along x, the grid's columns)
    particles: int = 48                # particles per side (along x)
    size_y: float | None = None        # a rectangular towel's extent along y (rows) [m]; None: square
    particles_y: int | None = None     # particles along y (rows); None: `particles`
    areal_density: float = 0.45        # [kg/m^2]
    bending_rigidity: float = 5e-5     # [N m]; hinge stiffness = B / cell size
    bending_damping: float = 1e-6
    stretch_stiffness: float = 2e3     # StVK mu = lambda [N/m]
    stretch_damping: float = 1e-2
    particle_radius: float = 0.0025    # [m]; half the towel's thickness
    self_contact_margin: float = 0.003  # self-contact interaction distance [m]
    table_friction: float = 0.8
    self_friction: float = 0.5
    friction_epsilon: float = 1e-2     # [m/s]; newton's smoothed Coulomb friction is viscous below this
                                       # slip speed (newton's default; smaller values do not stop the
                                       # creep, docs/scenes.md)
    contact_ke: float = 1e4
    contact_kd: float = 1e-2
    fps: int = 60
    substeps: int = 8                  # even (graph capture swaps two states per substep); with fewer, a
                                       # falling particle moves more than its radius per substep and may
                                       # sink below the table (docs/scenes.md)
    iterations: int = 5
    max_frames: int = 480              # eight simulated seconds at fps; the rest rules stop a batch earlier
    min_frames: int = 60
    rest_speed: float = 0.02           # [m/s]; at rest when every particle is slower ...
    rest_frames: int = 10              # ... for this many frames in a row,
    rest_motion: float = 5e-4          # [m] or when the net displacement of the particles over the
    rest_quantile: float = 0.99        # last rest_frames frames is under rest_motion at this quantile
                                       # (0.5 mm: under the Kinect's depth step at 0.7 m; rest_motion 0:
                                       # off, the speed rule only). Not the largest (quantile 1): the
                                       # solver keeps a few particles jumping (docs/scenes.md)
    take_at_rest: bool = True          # keep each towel as it was when it first came to rest (False: all
                                       # at the batch's end, when the last one rests, as the stored sets)
    # initial pose
    folds: tuple = (1, 2)              # number of folds drawn from these
    corner_fold_prob: float = 0.4
    fold_gap: tuple = (0.008, 0.03)    # gap between layers at the hinge [m]
    compression: tuple = (0.65, 0.95)  # in-plane scale after pushing together, per axis
    buckle_wavelength: tuple = (0.05, 0.15)  # [m]
    tilt_deg: float = 15.0
    drop_height: tuple = (0.005, 0.04)  # lowest particle above the table at release [m]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict, **overrides) -> "TowelConfig":
        """The config back from `to_dict` or from a scene's `ClothState.config` (whose other keys, such
        as "pose" and "sim", are not part of the material and are skipped); lists become tuples. A field
        added after a config was written takes the value that config's scenes were made with
        (`ADDED_LATER`), not today's default, so a stored scene re-simulates as it was made."""
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in cls.__dataclass_fields__}
        kw = {**{k: v for k, v in ADDED_LATER.items() if k not in kw}, **kw}
        kw.update(overrides)
        return cls(**kw)

    @property
    def cell(self) -> float:
        """Particle spacing along x (columns) [m]."""
        return self.size / (self.particles - 1)

    @property
    def cell_y(self) -> float:
        """Particle spacing along y (rows) [m]."""
        return self.extent[1] / (self.grid_shape[0] - 1)

    @property
    def extent(self) -> tuple[float, float]:
        """(x, y) size of the flat towel [m]."""
        return (self.size, self.size if self.size_y is None else self.size_y)

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the particle grid (rows along y)."""
        return (self.particles if self.particles_y is None else self.particles_y, self.particles)

    @property
    def n_particles(self) -> int:
        return self.grid_shape[0] * self.grid_shape[1]


# TowelConfig fields newer than some stored configs, with the value those configs' scenes were made with
ADDED_LATER = {
    "friction_epsilon": 1e-2,  # newton's SolverVBD default, which configs without the field ran with
    "rest_motion": 0.0,        # configs without it had the speed rule only
    "rest_quantile": 0.99,     # (with it; no effect while rest_motion is 0)
    "take_at_rest": False,     # before it, every towel of a batch was kept at the batch's last frame
    "size_y": None,            # before rectangles every towel was square
    "particles_y": None,
}


def rest_rule_defaults() -> dict:
    """Today's net-motion rest rule (TowelConfig's defaults of the fields ADDED_LATER turns off for
    configs made before it), to judge or settle on a scene made before the rule."""
    d = TowelConfig()
    return {k: getattr(d, k) for k in ("rest_motion", "rest_quantile", "take_at_rest")}


def at_rest_by_motion(net: np.ndarray, cfg: TowelConfig) -> np.ndarray:
    """The net-motion rest rule: `net` [towels, particles] each particle's net displacement over the last
    `rest_frames` frames; a towel is at rest when its `rest_quantile` quantile is under `rest_motion`."""
    return np.quantile(np.asarray(net), cfg.rest_quantile, axis=-1) < cfg.rest_motion


def flat_towel(cfg: TowelConfig) -> np.ndarray:
    """[rows*cols, 3] flat towel centred on the origin, row-major, rows along +y (as ClothState)."""
    (rows, cols), (sx, sy) = cfg.grid_shape, cfg.extent
    xx, yy = np.meshgrid(np.linspace(-sx / 2, sx / 2, cols), np.linspace(-sy / 2, sy / 2, rows))
    return np.stack([xx, yy, np.zeros_like(xx)], -1).reshape(-1, 3)


def fold(points: np.ndarray, origin, direction, gap: float) -> np.ndarray:
    """Fold the points on the side `direction` points to over the line through `origin`, onto the top.

    The folded part wraps round a horizontal axis above the current stack, each point at its own radius
    (lowest layer outermost), so layers never cross; the topmost hinge has radius gap / 2, and arc length
    along the wrap is kept for the bottom layer.
    """
    n = np.asarray(direction, float)[:2]
    n = n / np.linalg.norm(n)
    d = (points[:, :2] - np.asarray(origin, float)[:2]) @ n
    z = points[:, 2]
    axis_z = z.max() + gap / 2
    radius = axis_z - z
    out = points.copy()
    sel = d > 0
    s, r = d[sel], radius[sel]
    theta = np.minimum(s / r, np.pi)
    along = np.where(s < np.pi * r, r * np.sin(theta), -(s - np.pi * r))
    height = np.where(s < np.pi * r, axis_z - r * np.cos(theta), axis_z + r)
    out[sel, :2] += (along - s)[:, None] * n
    out[sel, 2] = height
    return out


def _smooth_field(rng, xy, wavelength, modes=6):
    """A zero-mean random smooth scalar field on points xy [N, 2], unit RMS."""
    f = np.zeros(len(xy))
    for _ in range(modes):
        k = 2 * np.pi / (wavelength * rng.uniform(0.7, 1.4))
        ang = rng.uniform(0, 2 * np.pi)
        f += rng.normal() * np.cos(k * (xy @ np.array([np.cos(ang), np.sin(ang)])) + rng.uniform(0, 2 * np.pi))
    return f / max(np.sqrt(np.mean(f ** 2)), 1e-12)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def initial_pose(seed: int, cfg: TowelConfig = TowelConfig()) -> tuple[np.ndarray, dict]:
    """The seeded pose a towel is released from: [V, 3] positions and a JSON-able description."""
    rng = np.random.default_rng(seed)
    p = flat_towel(cfg)
    half = min(cfg.extent) / 2
    info = {"folds": []}
    for _ in range(int(rng.choice(cfg.folds))):
        gap = float(rng.uniform(*cfg.fold_gap))
        centre = p[:, :2].mean(0)
        if rng.random() < cfg.corner_fold_prob:
            # across a corner of the current footprint: the particle farthest along a random diagonal
            ang = rng.uniform(0, 2 * np.pi)
            n = np.array([np.cos(ang), np.sin(ang)])
            reach = (p[:, :2] - centre) @ n
            origin = centre + n * reach.max() * rng.uniform(0.2, 0.6)
            kind = "corner"
        else:
            ang = rng.uniform(0, 2 * np.pi)
            n = np.array([np.cos(ang), np.sin(ang)])
            origin = centre + n * rng.uniform(-0.15, 0.15) * half
            kind = "half"
        p = fold(p, origin, n, gap)
        info["folds"].append({"kind": kind, "origin": [float(v) for v in origin],
                              "direction": [float(v) for v in n], "gap": gap})
    # push together in the plane; the slack goes into smooth buckles of about the right amplitude
    centre = p[:, :2].mean(0)
    cx, cy = rng.uniform(*cfg.compression, size=2)
    lam = float(rng.uniform(*cfg.buckle_wavelength))
    p[:, 0] = centre[0] + (p[:, 0] - centre[0]) * cx
    p[:, 1] = centre[1] + (p[:, 1] - centre[1]) * cy
    slack = 1 / min(cx, cy) - 1
    amp = 2 * math.sqrt(slack) / (2 * np.pi / lam) * rng.uniform(0.7, 1.2)
    p[:, 2] += amp * _smooth_field(rng, p[:, :2], lam)
    # random turn about z, small tilt, random offset within a few cm, released just above the table
    yaw = rng.uniform(0, 2 * np.pi)
    tilt_axis = np.array([*rng.normal(size=2), 0.0])
    tilt = math.radians(rng.uniform(0, cfg.tilt_deg))
    rot = rotation(tilt_axis, tilt) @ rotation([0, 0, 1], yaw)
    p = (p - np.r_[centre, 0]) @ rot.T
    drop = float(rng.uniform(*cfg.drop_height))
    p[:, 2] += drop + cfg.particle_radius - p[:, 2].min()
    p[:, :2] -= p[:, :2].mean(0)
    info.update(compression=[float(cx), float(cy)], buckle_wavelength=lam, buckle_amplitude=float(amp),
                yaw=float(yaw), tilt=float(tilt), drop_height=drop)
    return p, info


def _import_newton():
    from ..optional import require

    wp = require("warp", "sim", "cloth simulation")
    from ...kernels import _runtime  # noqa: F401  (Warp initialised quiet unless set_verbose)

    return require("newton", "sim", "cloth simulation"), wp


def collision_pipeline(model, **kw):
    """newton.CollisionPipeline for `model`, with the same contacts on newton 1.8 and 1.9+: 1.9 asks for
    `include_static_kinematic_pairs` (omitting it is deprecated, its default will turn to False) and
    True keeps 1.8's static-kinematic contacts (a kinematic gripper against the table)."""
    import inspect

    newton, _ = _import_newton()
    if "include_static_kinematic_pairs" in inspect.signature(newton.CollisionPipeline).parameters:
        kw.setdefault("include_static_kinematic_pairs", True)
    return newton.CollisionPipeline(model, **kw)


def build_model(poses: list[np.ndarray], cfg: TowelConfig, *, spacing: float, device=None, finalize=True,
                towels_per_slot: int = 1, obstacles=None, materials=None):
    """One newton model: every pose a towel, towel i shifted by offsets[i] on one table (z = 0).

    Towels come in slots of `towels_per_slot` (a scene: its towels touch each other; slots lie
    `spacing` apart and never touch), in order, each towel row-major over `cfg.grid_shape`.
    `obstacles[s]`: the static `Obstacle`s of slot s (boxes; bumps as spheres sunk into the table),
    in the slot's frame. `materials[i]`: towel i's TowelConfig for its mass, stretch and bending (its
    grid must be cfg's); None: cfg for every towel.

    Returns (model, offsets, first particle index per towel), or (builder, offsets) with finalize=False
    (to add more, e.g. the gripper's bodies; call `builder.finalize()` and set the model's
    soft_contact_* as here).
    """
    newton, wp = _import_newton()
    k = int(towels_per_slot)
    if k < 1 or len(poses) % k:
        raise ValueError(f"build_model needs whole slots of towels_per_slot = {towels_per_slot} towels, "
                         f"got {len(poses)} poses.")
    slots = len(poses) // k
    materials = [cfg] * len(poses) if materials is None else list(materials)
    if len(materials) != len(poses) or any(m.grid_shape != cfg.grid_shape for m in materials):
        raise ValueError(f"materials must be one TowelConfig per pose ({len(poses)}), each with the grid "
                         f"{cfg.grid_shape} of cfg.")
    builder = newton.ModelBuilder()
    builder.default_shape_cfg.mu = cfg.table_friction
    builder.default_shape_cfg.ke = cfg.contact_ke
    builder.default_shape_cfg.kd = cfg.contact_kd
    side = math.ceil(math.sqrt(slots))
    slot_offsets = np.array([[(i % side - (side - 1) / 2) * spacing, (i // side - (side - 1) / 2) * spacing, 0.0]
                             for i in range(slots)]).reshape(-1, 3)
    offsets = np.repeat(slot_offsets, k, axis=0)
    starts = add_towels(builder, poses, offsets, cfg, materials, newton, wp)  # one towel built, copied
    for off, obs in zip(slot_offsets, obstacles or ()):
        for o in obs:
            o.add_to_builder(builder, wp, off)
    builder.color(include_bending=True)
    builder.add_ground_plane()
    if not finalize:
        return builder, offsets
    model = builder.finalize(device=device)
    model.soft_contact_ke = cfg.contact_ke
    model.soft_contact_kd = cfg.contact_kd
    model.soft_contact_mu = cfg.self_friction
    return model, offsets, starts


class DropSimulator:
    """`slots` towels in one newton model, built and (on request) graph-captured once, re-used per batch.

    All towels share the flat rest shape, so a new batch only needs new start positions: `run(seeds)`
    writes them, zeroes velocities and steps until every towel is at rest (or `cfg.max_frames`).

    A slot may hold a whole scene (`towels_per_slot` towels that touch, the slot's `obstacles`, per-towel
    `materials`, as `build_model` takes them); `run_slots` drops given poses and keeps each slot when
    all its towels are at rest (the rules below over the slot's particles together).
    """

    def __init__(self, slots: int, cfg: TowelConfig = TowelConfig(), *, device=None, spacing=None,
                 capture=True, towels_per_slot: int = 1, obstacles=None, materials=None):
        newton, wp = _import_newton()
        if capture and cfg.substeps % 2:
            raise ValueError(f"graph capture needs an even number of substeps (the two states swap each "
                             f"substep), got {cfg.substeps}; pass capture=False or an even count.")
        self.cfg, self.slots, self.device = cfg, int(slots), device
        self.towels_per_slot = int(towels_per_slot)
        self.slot_particles = self.towels_per_slot * cfg.n_particles
        self.spacing = spacing or 1.5 * max(cfg.extent) + 0.2
        flat = flat_towel(cfg)
        with wp.ScopedDevice(device):
            self.model, self.offsets, _ = build_model(
                [flat] * (self.slots * self.towels_per_slot), cfg, spacing=self.spacing,
                towels_per_slot=self.towels_per_slot, obstacles=obstacles, materials=materials)
            pipeline = collision_pipeline(self.model, soft_contact_gap=cfg.particle_radius)
            self.solver = newton.solvers.SolverVBD(
                self.model, iterations=cfg.iterations, particle_enable_self_contact=True,
                particle_self_contact_margin=cfg.self_contact_margin,
                particle_self_contact_gap=cfg.self_contact_margin,
                friction_epsilon=cfg.friction_epsilon, collision_pipeline=pipeline)
            forward_only_newton(wp)
            self.s0, self.s1, self.control = self.model.state(), self.model.state(), self.model.control()
        self.dt = 1.0 / (cfg.fps * cfg.substeps)
        self.capture, self.graph = capture, None

    def _frame(self):
        for _ in range(self.cfg.substeps):
            self.s0.clear_forces()
            self.solver.step(self.s0, self.s1, self.control, None, self.dt)
            self.s0, self.s1 = self.s1, self.s0

    def _set(self, poses):
        q = np.concatenate([p + off for p, off in zip(poses, self.offsets)]).astype(np.float32)
        for st in (self.s0, self.s1):
            st.particle_q.assign(q)
            st.particle_qd.zero_()
        if self.towels_per_slot > 1:
            # newton only refits the self-contact BVH it built at the model's flat towels, where a slot's
            # towels coincide: refitted to a pile, its nodes pair triangles a pile offset apart and every
            # query wades through them. One towel's tree stays good as it folds, and is kept (as before).
            self.solver.rebuild_bvh(self.s0)

    def _step(self):
        """One frame: the captured graph if there is one, else the substeps."""
        _, wp = _import_newton()
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            self._frame()

    def _ensure_graph(self):
        """Capture one frame as a CUDA graph (first call, when `capture`); returns frames it ran (0 or 1)."""
        _, wp = _import_newton()
        if not (self.capture and self.graph is None):
            return 0
        self._frame()  # the first frame runs outside capture (allocations, first launches)
        with wp.ScopedCapture() as cap:
            self._frame()  # records, does not run; even substeps leave s0 where it was
        self.graph = cap.graph
        return 1

    def _stored_poses(self, states, what):
        """The stored states as start poses for every slot (spare slots repeat the first), checked."""
        states = list(states)
        n, n_per = len(states), self.cfg.n_particles
        if self.towels_per_slot != 1:
            raise ValueError(f"{what} takes one towel per slot; this simulator has {self.towels_per_slot}.")
        if not 1 <= n <= self.slots:
            raise ValueError(f"{what} takes 1 to {self.slots} states (the simulator's slots), got {n}.")
        for st in states:
            if st.vertices.shape != (n_per, 3):
                raise ValueError(f"scene {st.scene_id}: {st.vertices.shape[0]} vertices, this simulator's "
                                 f"towels have {n_per} ({self.cfg.grid_shape}); build it with that "
                                 f"scene's TowelConfig (TowelConfig.from_dict(state.config)).")
        poses = [np.asarray(st.vertices, np.float64) for st in states]
        return states, poses + [poses[0]] * (self.slots - n)

    def resume(self, states, frames: int) -> tuple[np.ndarray, np.ndarray]:
        """Go on simulating stored towels from their vertices, at zero velocity, for `frames` frames.

        The continuation check of a stored set (benchmarks/settle_check.py): does a towel that is
        settled in shape still move if simulated longer? Returns (positions, speeds): the positions
        of every frame, float64 [frames + 1, len(states), particles, 3] (index 0: the stored
        vertices), in each towel's frame (the model's offsets removed; not re-centred), and the max
        particle speed of every frame, [frames + 1, len(states)] (0 at index 0).
        """
        _, wp = _import_newton()
        if int(frames) != frames or frames < 0:
            raise ValueError(f"resume needs a whole number of frames >= 0, got {frames!r}.")
        frames = int(frames)
        states, poses = self._stored_poses(states, "resume")
        n, n_per = len(states), self.cfg.n_particles
        offsets = np.stack(self.offsets[:n])[:, None, :]
        q_all = np.empty((frames + 1, n, n_per, 3))
        speed = np.zeros((frames + 1, n))
        q_all[0] = np.stack(poses[:n])
        with wp.ScopedDevice(self.device):
            self._set(poses)
            done = self._ensure_graph()
            for f in range(1, frames + 1):
                if f > done:
                    self._step()
                q_all[f] = self.s0.particle_q.numpy()[: n * n_per].reshape(n, n_per, 3) - offsets
                qd = self.s0.particle_qd.numpy()[: n * n_per].reshape(n, n_per, 3)
                speed[f] = np.linalg.norm(qd, axis=-1).max(1)
        return q_all, speed

    def _record(self, i, frames, q, speed, net, rest_run, still) -> dict:
        """Towel i's positions (its model offset still in) and sim record at this frame."""
        at_speed = bool(rest_run[i] >= self.cfg.rest_frames)
        return {"q": q[i].copy(), "frames": int(frames), "max_speed": float(speed[i]),
                "at_rest": at_speed or bool(still[i]), "at_rest_speed": at_speed, "at_rest_motion": bool(still[i]),
                "net_motion_m": float(np.max(net[i])), "net_motion_p99_m": float(np.percentile(net[i], 99)),
                "net_motion_median_m": float(np.median(net[i]))}

    def run(self, seeds, *, verbose=False, scene_prefix="s") -> list[ClothState]:
        """Drop one towel per seed (slots beyond them idle) and settle; one ClothState per seed.

        With `cfg.take_at_rest` each towel is kept as it was at the first frame (from `min_frames`) at
        which it was at rest by either rule, and the batch ends once every towel is kept (or at
        `max_frames`, where the rest are kept as they are); so a towel's scene does not depend on the
        towels beside it (bit for bit in the same slot; another slot is another place on the table, so
        other rounding). Its record's `frames` is that frame, `batch_frames` how long the batch ran.
        """
        cfg = self.cfg
        seeds = [int(s) for s in seeds]
        if self.towels_per_slot != 1:
            raise ValueError(f"run drops one towel per slot; this simulator has {self.towels_per_slot} "
                             f"(use run_slots).")
        if not 1 <= len(seeds) <= self.slots:
            raise ValueError(f"run takes 1 to {self.slots} seeds (the simulator's slots), got {len(seeds)}.")
        poses, infos = zip(*(initial_pose(s, cfg) for s in seeds))
        poses = list(poses) + [poses[0]] * (self.slots - len(seeds))  # spare slots repeat a pose, unused
        records, extra = self._until_rest(poses, len(seeds), verbose)
        states = []
        for i, (seed, info, rec) in enumerate(zip(seeds, infos, records)):
            v = self._vertices(i, rec)
            config = {"kind": "newton_drop", **cfg.to_dict(), "pose": info, "sim": {**rec, **extra}}
            states.append(ClothState(v, cfg.grid_shape, seed=seed, config=config,
                                     scene_id=f"{scene_prefix}{seed:04d}"))
        return states

    def run_slots(self, poses, *, verbose=False) -> tuple[list[list[np.ndarray]], list[dict]]:
        """Drop the given start poses (poses[s]: slot s's `towels_per_slot` [V, 3] arrays in the slot's
        frame; slots beyond them idle) and settle as `run` does, a slot kept when all its towels are
        at rest. Returns (per slot its towels' float32 vertices in the slot's frame, not re-centred, so
        they stay where the slot's obstacles are; per slot its sim record)."""
        k, n = self.towels_per_slot, len(poses)
        if not 1 <= n <= self.slots or any(len(p) != k for p in poses):
            raise ValueError(f"run_slots takes 1 to {self.slots} slots of {k} poses each, got "
                             f"{[len(p) for p in poses]}.")
        flat = [np.asarray(q, np.float64) for p in list(poses) + [poses[0]] * (self.slots - n) for q in p]
        if any(q.shape != (self.cfg.n_particles, 3) for q in flat):
            raise ValueError(f"every pose must be [{self.cfg.n_particles}, 3] (grid {self.cfg.grid_shape}).")
        records, extra = self._until_rest(flat, n, verbose)
        out = []
        for s, rec in enumerate(records):
            q = rec.pop("q").astype(np.float64).reshape(k, self.cfg.n_particles, 3) - self.offsets[s * k]
            out.append([t.astype(np.float32) for t in q])
            rec.update(extra)
        return out, records

    def settle(self, states, *, verbose=False) -> list[ClothState]:
        """Go on from stored towels (at zero velocity) until each is at rest by this simulator's rules.

        For sets made before the net-motion rule (their configs: rest_motion 0, a fixed number of
        frames): build the simulator with the scene's config and the rule, e.g.
        `TowelConfig.from_dict(state.config, **rest_rule_defaults(), min_frames=11)`
        (`benchmarks/make_scenes.py --resettle SET` does). Each returned state keeps its seed, scene id
        and config (`sim` stays the drop's record, so the scene still re-simulates as it was dropped),
        plus `settle`: the continuation's record as `run` writes it, and the config fields the
        simulator had that differ from the scene's own (`overrides`).
        """
        states, poses = self._stored_poses(states, "settle")
        records, extra = self._until_rest(poses, len(states), verbose)
        out = []
        for i, (st, rec) in enumerate(zip(states, records)):
            v = self._vertices(i, rec)
            own = TowelConfig.from_dict(st.config).to_dict()
            overrides = {k: x for k, x in self.cfg.to_dict().items() if own.get(k) != x}
            config = {**st.config, "settle": {**rec, **extra, "overrides": overrides}}
            out.append(ClothState(v, st.grid_shape, seed=st.seed, config=config, scene_id=st.scene_id))
        return out

    def _vertices(self, i, rec):
        """Towel i's kept positions (popped from its record) in its own frame, re-centred on x = y = 0."""
        v = rec.pop("q").astype(np.float64) - self.offsets[i]
        v[:, :2] -= v[:, :2].mean(0)
        return v.astype(np.float32)

    def _until_rest(self, poses, n, verbose):
        """Simulate from `poses` (every slot) until the first n towels are at rest (see `run`) or
        max_frames; returns one record per towel (with its positions under "q") and the batch's fields."""
        newton, wp = _import_newton()
        cfg = self.cfg
        n_per = self.slot_particles
        t0 = time.perf_counter()
        with wp.ScopedDevice(self.device):
            self._set(poses)
            done = self._ensure_graph()
            rest_run, still = np.zeros(n, int), np.zeros(n, bool)
            frames, speed, trace = 0, np.full(n, np.inf), []
            recent = collections.deque(maxlen=cfg.rest_frames + 1)  # positions of the last frames
            net = np.full((n, n_per), np.nan)
            taken = {}  # towel -> its record at the first frame at rest (take_at_rest)
            for frames in range(1, cfg.max_frames + 1):
                if frames > done:
                    self._step()
                qd = self.s0.particle_qd.numpy()[: n * n_per].reshape(n, n_per, 3)
                speed = np.linalg.norm(qd, axis=-1).max(1)
                rest_run = np.where(speed < cfg.rest_speed, rest_run + 1, 0)
                recent.append(self.s0.particle_q.numpy()[: n * n_per].reshape(n, n_per, 3).copy())  # CPU: a view
                if len(recent) > 1:
                    # net motion over the last rest_frames frames (fewer at first): creep shows here, the
                    # solver's velocity spikes (which keep max_speed up) hardly (docs/scenes.md)
                    net = np.linalg.norm(recent[-1] - recent[0], axis=-1)
                    if len(recent) > cfg.rest_frames:
                        still = at_rest_by_motion(net, cfg)
                rest = (rest_run >= cfg.rest_frames) | still
                if frames % 10 == 0:
                    trace.append(speed)
                if cfg.take_at_rest and frames >= cfg.min_frames:
                    for i in map(int, np.flatnonzero(rest)):
                        if i not in taken:
                            taken[i] = self._record(i, frames, recent[-1], speed, net, rest_run, still)
                if verbose and frames % 20 == 0:
                    sp = np.linalg.norm(qd, axis=-1)
                    k = int(np.argmax(sp.max(1)))
                    j = int(np.argmax(sp[k]))
                    r, c = divmod(j % cfg.n_particles, cfg.particles)
                    print(f"  rms {np.sqrt(np.mean(sp ** 2, 1)).max():.4f} p99 {np.percentile(sp, 99, axis=1).max():.4f}"
                          f" fastest: towel {k} particle ({r},{c}) z {self.s0.particle_q.numpy()[k * n_per + j, 2]:.4f}")
                    print(f"frame {frames}: max speed {speed.max():.4f} m/s, at rest now {np.sum(rest)}/{n}, "
                          f"taken {len(taken)}  ({time.perf_counter() - t0:.1f} s)", flush=True)
                if frames >= cfg.min_frames and (len(taken) == n if cfg.take_at_rest else np.all(rest)):
                    break
        wall = time.perf_counter() - t0
        records = []
        for i in range(n):
            rec = taken.get(i) or self._record(i, frames, recent[-1], speed, net, rest_run, still)
            rec["max_speed_every_10_frames"] = [round(float(t[i]), 4) for t in trace[: rec["frames"] // 10]]
            records.append(rec)
        extra = {"batch_frames": frames, "net_motion_frames": len(recent) - 1, "batch": n,
                 "device": str(wp.get_device(self.device)), "wall_s": round(wall, 2),
                 "newton": newton.__version__, "warp": wp.__version__}
        return records, extra


def settle_scenes(seeds, cfg: TowelConfig = TowelConfig(), *, device=None, spacing=None, verbose=False,
                  scene_prefix="s", capture=True) -> list[ClothState]:
    """Drop one towel per seed (all in one newton model) and run until all are at rest.

    Returns one ClothState per seed, re-centred on x = y = 0, with the pose and the simulation record
    (frames simulated, final max speed, whether it came to rest) in its config.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("settle_scenes needs at least one seed.")
    sim = DropSimulator(len(seeds), cfg, device=device, spacing=spacing, capture=capture)
    return sim.run(seeds, verbose=verbose, scene_prefix=scene_prefix)

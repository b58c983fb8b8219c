"""Kinematic hands in newton: descend, close, lift and hold at a point of a scene of settled towels.

The physical check of the geometric grasp label (`labels.py`) and the engine of the physics judge
(`judge.py`). Two hands (`Gripper.hand`):

* "three_finger" (the paper's hand, as `labels.Hand`): three vertical fingers (capsules, 6 mm radius,
  rubber friction) 120 degrees apart on a circle of radius opening / 2 around the grasp point, closing
  radially towards it.
* "parallel_jaw": two flat pads (boxes `pad_width` wide across the closing direction, two finger radii
  thick, `finger_length` long) opposite each other at opening / 2, closing along the direction
  `rotation`.

The hand's axis may be tilted from the vertical (`tilt` towards the azimuth `tilt_azimuth`) and turned
about itself (`rotation`, the yaw); it comes down along its axis and lifts vertically. Its path,
prescribed (kinematic: the cloth cannot push it back):

1. descend: fingertips from `approach` above the cloth along the axis to `depth` below the top surface
   at the point, but no part of a finger, anywhere along the close, nearer than one cloth thickness (2
   particle radii) plus `tip_clearance` (1 mm) to the table or an obstacle (the cloth lies on them and
   drapes down their sides): the hand stops above cloth that lies flat on its support. (The fingers are
   kinematic, so a fingertip pressed into cloth on a rigid support meets the penalty contact's full
   stiffness, a force no real, force-limited hand applies; its friction then drags flat cloth into a
   bunch that the closing fingers carry off.) The hand is rigid: where an obstacle beside the point
   would hold the fingers more than `reach_tolerance` above the grip they would take without it, the
   approach is replanned (`reach.py`): the hand turned about its axis and its axis tilted up to
   `reach_tilt` (25 degrees), the pose nearest the given one that reaches its grip clear of the
   obstacle, coming down along its axis; where none does the grasp is "unreachable" and is not
   simulated (its cloth stays as it lies; the judge's verdict says so).
2. close: the fingers move in to `closed_radius` from the axis (their surfaces 1.5 mm from it);
3. lift: up by `lift` (10 cm); 4. hold for `t_hold` (the judge's hand holds a second, `judge.JUDGE_GRIPPER`);
5. optionally (`judge_lift`) on up by that much more, for the judgement of how much of the towel is
   off the table (`judge.py` says why).

Towels start from their settled states (flat rest shape) with the material of the drop (TowelConfig
from the first towel's config; every towel of a call must share it and its grid shape, square or
not). Many grasps share one model: each grasp gets its own copy of its
scene (towels and obstacles, as static newton shapes: a box on the table, a bump as a sphere sunk into
it) and its own hand, spaced apart on one table. Particle order of one grasp: its scene's towels in
order, each row-major. `run_grasps` returns the particle positions at the end of the lift, the hold
and the judgement lift; `simulate_grasps` reduces them to the lifted share of one towel.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from wrinkle_jax._src.cloth.contact_filter import ring_filters
from wrinkle_jax._src.cloth.reach import _reach
from wrinkle_jax._src.cloth.scene import ClothScene, as_scene
from wrinkle_jax._src.cloth.newton_modules import forward_only_newton
from wrinkle_jax._src.cloth.sim import TowelConfig, _import_newton, build_model, collision_pipeline
from wrinkle_jax._src.cloth.state import ClothState

HANDS = ("three_finger", "parallel_jaw")


@dataclasses.dataclass(frozen=True)
class Gripper:
    """Geometry and path of a kinematic hand (metres, seconds, radians)."""

    hand: str = "three_finger"     # or "parallel_jaw"
    opening: float = 0.07          # fingertip circle diameter (jaw: pad gap) when open (labels.Hand.opening)
    finger_radius: float = 0.006   # capsule radius; a pad is twice this thick (labels.Hand.finger_radius)
    finger_length: float = 0.08    # tip to top (labels.Hand.finger_length)
    pad_width: float = 0.02        # parallel jaw: pad extent across the closing direction
    closed_radius: float = 0.0075  # finger (pad) axis distance from the hand's axis when closed
    depth: float = 0.015           # fingertips this far below the top surface at the point
    min_tip_height: float | None = None  # ... but the lowest tip never lower than this above the
                                         # support; None: one cloth thickness + tip_clearance
    tip_clearance: float = 0.001   # with one cloth thickness: labels.Hand.tip_floor
    approach: float = 0.03         # fingertips start this far (along the axis) above the grip height
    lift: float = 0.10
    rotation: float = 0.0          # yaw: the first finger's (the jaw's closing) direction
    tilt: float = 0.0              # hand axis from the vertical
    tilt_azimuth: float = 0.0      # direction the axis leans towards (its top end)
    friction: float = 1.0
    friction_epsilon: float | None = None  # the solver's friction smoothing [m/s]; None: the towel's
    hold_friction_epsilon: float | None = None  # ... switched to this once the hand is closed (lift and
                                                # hold); None: friction_epsilon throughout
    t_descend: float = 0.3
    t_close: float = 0.3
    t_lift: float = 0.4
    t_hold: float = 0.3            # the judge's hand: a second (judge.JUDGE_GRIPPER)
    judge_lift: float | None = 0.0  # rise after the hold for the judgement; 0: none; None: the towel's
                                    # (longer) edge less `lift` (judge.py)
    t_judge: float = 0.8           # time for that rise (the last quarter of it at rest); the judge's hand
                                   # rises at the lift's mean speed (a faster rise shook a fold loose)
    min_lifted: float = 0.02       # simulate_grasps: share of particles risen > lift / 2 for success
    reach_tilt: float | None = math.radians(25)  # an approach an obstacle blocks is replanned with the
                                   # axis tilted up to this (and turned); None: every pose as given
    reach_tolerance: float = 0.003  # blocked: an obstacle holds the fingers this much above their grip

    def __post_init__(self):
        if self.hand not in HANDS:
            raise ValueError(f"Gripper.hand must be one of {HANDS}, got {self.hand!r}.")
        for name in ("opening", "finger_radius", "finger_length", "pad_width", "closed_radius", "lift",
                     "t_descend", "t_close", "t_lift"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Gripper.{name} must be a finite number > 0, got {v!r}.")
        for name in ("friction_epsilon", "hold_friction_epsilon"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"Gripper.{name} must be None or a finite speed > 0 [m/s], got {v!r}.")
        if self.reach_tilt is not None and not (0 <= self.reach_tilt < math.pi / 4):
            raise ValueError(f"Gripper.reach_tilt must be None or in [0, 45) degrees [rad], got {self.reach_tilt!r}.")
        if not (math.isfinite(self.reach_tolerance) and self.reach_tolerance >= 0):
            raise ValueError(f"Gripper.reach_tolerance must be a finite length >= 0 [m], got {self.reach_tolerance!r}.")
        if not (0 <= self.t_hold and 0 <= self.t_judge and abs(self.tilt) < math.pi / 4):
            raise ValueError(f"Gripper needs t_hold, t_judge >= 0 and |tilt| < 45 degrees, got "
                             f"{self.t_hold}, {self.t_judge}, {self.tilt}.")

    @property
    def n_fingers(self) -> int:
        return 3 if self.hand == "three_finger" else 2

    @property
    def duration(self) -> float:
        return self.t_descend + self.t_close + self.t_lift + self.t_hold + (self.t_judge if self.judge_lift != 0 else 0.0)

    def phase_ends(self) -> dict:
        """Times [s] at which the lift, the hold and the judgement lift end."""
        t_lift = self.t_descend + self.t_close + self.t_lift
        return {"lift": t_lift, "hold": t_lift + self.t_hold, "judge": self.duration}


def top_height(scene, x: float, y: float, radius: float | None = None) -> float:
    """Height of the top cloth surface near (x, y) over all towels of a scene (or one ClothState): the
    highest particle within `radius` (1.5 cells); the support height there if no particle is near."""
    scene = as_scene(scene)
    best = None
    for st in scene.towels:
        v = st.vertices
        cell = float(np.median(np.linalg.norm(np.diff(st.grid, axis=1), axis=-1)))
        near = np.hypot(v[:, 0] - x, v[:, 1] - y) < (radius or 1.5 * cell)
        if near.any():
            h = float(v[near, 2].max())
            best = h if best is None else max(best, h)
    return float(scene.support_height(x, y)) if best is None else best


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def hand_path(g: Gripper, t: float, judge_lift: float = 0.0):
    """(share of the approach still to go along the axis, vertical rise [m], finger radius [m]) at t."""
    t1, t2 = g.t_descend, g.t_descend + g.t_close
    t3 = t2 + g.t_lift
    t4 = t3 + g.t_hold
    r_open = g.opening / 2
    if t < t1:
        return 1.0 - float(_smooth(t / t1)), 0.0, r_open
    if t < t2:
        return 0.0, 0.0, r_open + (g.closed_radius - r_open) * float(_smooth((t - t1) / g.t_close))
    rise = g.lift * float(_smooth((t - t2) / g.t_lift))
    if judge_lift and t > t4:
        rise += judge_lift * float(_smooth((t - t4) / (0.75 * g.t_judge)))
    return 0.0, rise, g.closed_radius


@dataclasses.dataclass(frozen=True)
class HandPose:
    """Where one grasp goes: the point and the hand's yaw and tilt (overriding the Gripper's)."""

    x: float
    y: float
    rotation: float = 0.0
    tilt: float = 0.0
    tilt_azimuth: float = 0.0

    def frame(self) -> np.ndarray:
        """[3, 3] rotation of the hand frame (its z is the hand's axis, pointing up)."""
        from scipy.spatial.transform import Rotation

        axis = np.array([-math.sin(self.tilt_azimuth), math.cos(self.tilt_azimuth), 0.0])
        return Rotation.from_rotvec(axis * self.tilt).as_matrix()


def _finger_layout(g: Gripper, pose: HandPose):
    """(unit closing directions [F, 3] in the hand frame, finger orientation quaternions [F, 4] x y z w)."""
    from scipy.spatial.transform import Rotation

    frame = Rotation.from_matrix(pose.frame())
    step = 2 * np.pi / g.n_fingers
    angles = pose.rotation + step * np.arange(g.n_fingers)
    dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
    quats = [(frame * Rotation.from_rotvec([0.0, 0.0, a])).as_quat() for a in angles]
    return dirs, np.array(quats)


def _lowest_tip(g: Gripper, pose: HandPose, r: float) -> float:
    """Height of the hand's lowest point below its origin (the fingertips' centre on the axis) at
    finger radius r: <= 0 (0 for the vertical hand)."""
    frame = pose.frame()
    dirs, _ = _finger_layout(g, pose)
    lowest = 0.0
    for d in dirs:
        side = np.array([-d[1], d[0], 0.0])
        if g.hand == "three_finger":  # the tip hemisphere: its centre, then one radius down
            pts = [r * d + [0, 0, g.finger_radius]]
            lowest = min(lowest, min((frame @ p)[2] for p in pts) - g.finger_radius)
            continue
        for a in (-1, 1):
            for b in (-1, 1):
                p = (r + a * g.finger_radius) * d + b * g.pad_width / 2 * side
                lowest = min(lowest, (frame @ p)[2])
    return float(lowest)


# The TowelConfig fields one grasp model takes from its first towel (grid, material, solver): towels that
# differ in one of these cannot share a model (family_eval groups scenes by them).
MODEL_KEYS = ("size", "size_y", "particles", "particles_y", "areal_density", "bending_rigidity",
              "bending_damping", "stretch_stiffness", "stretch_damping", "particle_radius",
              "self_contact_margin", "table_friction", "self_friction", "friction_epsilon", "contact_ke",
              "contact_kd", "fps", "substeps", "iterations")


def _grasp_config(state: ClothState, substeps=None, iterations=None, friction_epsilon=None) -> TowelConfig:
    """A towel's material from its config, its grid from its own grid_shape (rows along y; a rectangle
    keeps its two extents), with the solver overrides."""
    rows, cols = state.grid_shape
    kw = {"particles": cols, "particles_y": None if rows == cols else rows}
    if friction_epsilon:
        kw["friction_epsilon"] = friction_epsilon
    size = state.config.get("size")
    if isinstance(size, (list, tuple)):  # constructed states store (x extent, y extent)
        kw["size"] = float(size[0])
        kw["size_y"] = None if float(size[1]) == float(size[0]) else float(size[1])
    if substeps:
        kw["substeps"] = substeps
    if iterations:
        kw["iterations"] = iterations
    return TowelConfig.from_dict(state.config, **kw)


def _check_scenes(scenes, poses, g: Gripper):
    """Scenes as ClothScenes and points as HandPoses (a plain (x, y) takes the Gripper's yaw and tilt)."""
    scenes = [as_scene(s) for s in scenes]
    poses = [p if isinstance(p, HandPose) else HandPose(*map(float, p[:2]), g.rotation, g.tilt, g.tilt_azimuth)
             for p in poses]
    if not scenes or len(scenes) != len(poses):
        raise ValueError(f"a grasp needs one point per scene, got {len(scenes)} scenes and {len(poses)} points.")
    shapes = sorted({t.grid_shape for s in scenes for t in s.towels})
    if len(shapes) != 1:
        raise ValueError(f"one newton model of grasps needs towels of one grid shape (rows, cols), got {shapes}; "
                         f"simulate the others in their own call.")
    models = {tuple(getattr(_grasp_config(t), k) for k in MODEL_KEYS) for s in scenes for t in s.towels}
    if len(models) != 1:
        raise ValueError(f"one newton model of grasps takes one material: the towels' configs differ in "
                         f"{sorted({k for i, k in enumerate(MODEL_KEYS) if len({m[i] for m in models}) > 1})}; "
                         f"simulate them in separate calls (family_eval groups scenes by these keys).")
    if not all(math.isfinite(v) for p in poses for v in (p.x, p.y, p.rotation, p.tilt, p.tilt_azimuth)):
        raise ValueError("grasp points, yaws and tilts must be finite.")
    return scenes, poses


def _offsets(scenes, spacing):
    """Each grasp's place on the shared table: a square grid `spacing` apart (None: the largest scene
    extent plus 0.4 m, so scenes and hands never meet)."""
    if spacing is None:
        ext = max(float(np.ptp(np.concatenate([t.vertices[:, :2] for t in s.towels]), axis=0).max())
                  for s in scenes)
        spacing = ext + 0.4
    side = math.ceil(math.sqrt(len(scenes)))
    return np.array([[(i % side - (side - 1) / 2) * spacing, (i // side - (side - 1) / 2) * spacing, 0.0]
                     for i in range(len(scenes))])


def _grasp_model(scenes, offsets, cfg: TowelConfig, g: Gripper, quats, times=None):
    """(model, solver): every scene's towels and obstacles at its offset, and one hand per scene; each
    grasp its own newton world (the table's plane shared), so its particles are tested only against its
    own obstacles and fingers: the contact candidates (and their buffers) grow with the grasps, not with
    their square. `times` (a dict, optional) gets the seconds of its parts: builder, finalize, filters,
    solver."""
    newton, wp = _import_newton()
    times = {} if times is None else times
    tick = time.perf_counter()
    poses = [t.vertices.astype(np.float64) + off for s, off in zip(scenes, offsets) for t in s.towels]
    builder, _ = build_model(poses, cfg, spacing=0.0, device=None, finalize=False)
    # build_model adds every towel (and the table's plane) to the global world: hand each grasp's particles
    # to its world (grasps are contiguous in particle order; the plane stays global, shape 0)
    counts = [sum(t.grid_shape[0] * t.grid_shape[1] for t in s.towels) for s in scenes]
    if sum(counts) != len(builder.particle_world):
        raise RuntimeError(f"grasp model: {len(builder.particle_world)} particles built, {sum(counts)} expected.")
    builder.particle_world[:] = np.repeat(np.arange(len(scenes)), counts).tolist()
    finger_cfg = newton.ModelBuilder.ShapeConfig(mu=g.friction, ke=cfg.contact_ke, kd=cfg.contact_kd)
    for i, (s, off) in enumerate(zip(scenes, offsets)):
        builder.begin_world(label=f"grasp_{i}")
        for o in s.obstacles:  # static shapes (a box on the table, a bump as a sphere sunk into it)
            o.add_to_builder(builder, wp, off)
        for k in range(g.n_fingers):
            b = builder.add_body(xform=wp.transform(wp.vec3(0.0, 0.0, 1.0), wp.quat(*quats[i, k])),
                                 is_kinematic=True, label=f"finger_{i}_{k}")
            if g.hand == "three_finger":
                builder.add_shape_capsule(b, radius=g.finger_radius, half_height=g.finger_length / 2 - g.finger_radius,
                                          cfg=finger_cfg)
            else:
                builder.add_shape_box(b, hx=g.finger_radius, hy=g.pad_width / 2, hz=g.finger_length / 2,
                                      cfg=finger_cfg)
        builder.end_world()
    times["builder"], tick = time.perf_counter() - tick, time.perf_counter()
    model = builder.finalize()
    times["finalize"], tick = time.perf_counter() - tick, time.perf_counter()
    model.soft_contact_ke = cfg.contact_ke
    model.soft_contact_kd = cfg.contact_kd
    model.soft_contact_mu = cfg.self_friction
    # soft-contact capacity: a feature (particle, edge, face) meets only its own grasp's obstacles and
    # fingers and the table, so that many records are the most (newton's default with the worlds)
    towels = sum(len(s.towels) for s in scenes)
    per_towel = (model.particle_count + model.edge_count + model.tri_count) // towels
    soft_max = per_towel * sum(len(s.towels) * (1 + len(s.obstacles) + g.n_fingers) for s in scenes)
    # full-surface contact: the fingers meet the cloth's faces and edges, not only its particles, which
    # lie farther apart than a finger is thick
    pipeline = collision_pipeline(model, soft_contact_gap=cfg.particle_radius, soft_contact_max=soft_max,
                                  enable_rigid_soft_full_surface_contact=True)
    # newton's self-contact filter of topological neighbours (threshold 2), built once for one towel and
    # copied to the others (its own build runs in Python over every edge of the model)
    vertex_filter, edge_filter = ring_filters(model, towels)
    times["filters"], tick = time.perf_counter() - tick, time.perf_counter()
    solver = newton.solvers.SolverVBD(
        model, iterations=cfg.iterations, particle_enable_self_contact=True,
        particle_self_contact_margin=cfg.self_contact_margin,
        particle_self_contact_gap=cfg.self_contact_margin,
        particle_topological_contact_filter_threshold=0,
        particle_external_vertex_contact_filtering_map=vertex_filter,
        particle_external_edge_contact_filtering_map=edge_filter,
        friction_epsilon=cfg.friction_epsilon, integrate_with_external_rigid_solver=True,
        collision_pipeline=pipeline)
    forward_only_newton(wp)
    times["solver"] = time.perf_counter() - tick
    return model, solver


def plan_grasps(scenes, points, gripper: Gripper = Gripper(), cfg: TowelConfig | None = None) -> list[dict]:
    """Plan one grasp per (scene, point) without simulating it: the approach (`reach.py`: pose, grip
    height, support, reach, reach_gap), requested, top, hand frame, finger layout and the judgement
    lift, as `run_grasps` returns them (without towels and offset); `run_grasps(..., plans=)` takes
    them. cfg: the grasp model's TowelConfig (None: the one `run_grasps` makes from the first towel;
    the plan takes its particle radius and extent)."""
    scenes, poses = _check_scenes(scenes, points, gripper)
    if cfg is None:
        cfg = _grasp_config(scenes[0].towel, friction_epsilon=gripper.friction_epsilon)
    return _plan(scenes, poses, gripper, cfg)


def _plan(scenes, poses, g: Gripper, cfg: TowelConfig):
    """Per grasp (checked scenes, HandPoses): `plan_grasps`."""
    floor_above = g.min_tip_height if g.min_tip_height is not None else 2 * cfg.particle_radius + g.tip_clearance
    plans = []
    for s, given in zip(scenes, poses):
        top = top_height(s, given.x, given.y)
        r = _reach(s, g, given, top, floor_above)
        p = r["pose"]
        dirs, quats = _finger_layout(g, p)
        frame = p.frame()
        judge_lift = max(max(cfg.extent) - g.lift, 0.0) if g.judge_lift is None else float(g.judge_lift)
        plans.append({**r, "requested": given, "top": top,
                      "approach": max(top + g.approach - r["tip_grip"], g.approach), "frame": frame,
                      "dirs": dirs @ frame.T, "quats": quats, "judge_lift": judge_lift})
    return plans


def _finger_poses(g: Gripper, t, plans, offsets):
    """[fingers of all grasps, 7] body poses (position, quaternion x y z w) at time t."""
    q = np.zeros((len(plans), g.n_fingers, 7), np.float32)
    for i, (pl, off) in enumerate(zip(plans, offsets)):
        along, rise, r = hand_path(g, t, pl["judge_lift"])
        frame = pl["frame"]
        origin = np.array([pl["pose"].x, pl["pose"].y, pl["tip_grip"]]) + off
        origin = origin + along * pl["approach"] * frame[:, 2] + [0.0, 0.0, rise]
        q[i, :, :3] = origin + r * pl["dirs"] + frame[:, 2] * g.finger_length / 2
        q[i, :, 3:] = pl["quats"]
    return q.reshape(-1, 7)


def _phase_steps(g: Gripper, dt: float, n_steps: int) -> list[tuple[str, int]]:
    """(phase, its last step) of the hand's path in order: descend, close, lift, hold[, judge]."""
    ends = {"descend": g.t_descend, "close": g.t_descend + g.t_close, **g.phase_ends()}
    if g.judge_lift == 0:
        ends.pop("judge")
    return [(name, min(n_steps, int(round(t / dt)))) for name, t in ends.items()]


def print_progress(event: dict) -> None:
    """The `progress` callback of `verbose=True`: one line per model built, first step and phase."""
    kind = event["event"]
    if kind == "model":
        parts = ", ".join(f"{k} {v:.1f}" for k, v in event["parts"].items())
        line = (f"grasp model: {event['grasps']} grasps ({event['unreachable']} unreachable, not simulated), "
                f"{event['particles']} particles, built in {event['seconds']:.1f} s ({parts})")
    elif kind == "first_step":
        line = (f"grasp first step: {event['seconds']:.1f} s (Warp compiles or loads its kernels on first use; "
                f"{event['steps']} more substeps of dt {event['dt'] * 1e3:.2f} ms to go)")
    else:
        line = (f"grasp {event['phase']}: {event['frames']:g} frames, {event['steps']} steps in "
                f"{event['seconds']:.1f} s ({event['elapsed']:.1f} s since the start)")
    print(line, flush=True)


def _run(model, solver, cfg: TowelConfig, g: Gripper, poses, snaps: dict, progress, t0):
    """Step the model along the hands' path; particle positions at each snapshot time (and "start").
    `progress` (or None) is called after the first step and at the end of each phase."""
    _, wp = _import_newton()
    s0, s1, control = model.state(), model.state(), model.control()
    dt = 1.0 / (cfg.fps * cfg.substeps)
    n_steps = int(round(g.duration * cfg.fps)) * cfg.substeps
    at = {}
    for name, t in snaps.items():
        at.setdefault(min(n_steps, int(round(t / dt))), []).append(name)
    phases = dict((end, name) for name, end in _phase_steps(g, dt, n_steps))
    # the scene came to rest under the towel's friction smoothing: descend and close under it, so the
    # cloth stays where the hand was planned; switch (if asked) once the fingers are shut
    closed_step = int(round((g.t_descend + g.t_close) / dt))
    prev = poses(0.0)
    s0.body_q.assign(prev)
    s1.body_q.assign(prev)
    out = {"start": s0.particle_q.numpy().copy()}
    tick, last = time.perf_counter(), 0
    for step in range(1, n_steps + 1):
        cur = poses(step * dt)
        qd = np.zeros((len(cur), 6), np.float32)
        qd[:, :3] = (cur[:, :3] - prev[:, :3]) / dt  # (linear, angular) spatial velocity
        s1.body_q.assign(cur)
        s1.body_qd.assign(qd)
        if step == closed_step + 1 and g.hold_friction_epsilon is not None:
            solver.friction_epsilon = g.hold_friction_epsilon
        s0.clear_forces()
        solver.step(s0, s1, control, None, dt)
        s0, s1 = s1, s0
        prev = cur
        for name in at.get(step, ()):
            out[name] = s0.particle_q.numpy().copy()
        if progress is not None and (step == 1 or step in phases):
            wp.synchronize_device()  # launches are asynchronous on a GPU: time what ran
            now = time.perf_counter()
            if step == 1:
                progress({"event": "first_step", "seconds": now - tick, "steps": n_steps - 1, "dt": dt})
            if step in phases:
                progress({"event": "phase", "phase": phases[step], "steps": step - last,
                          "frames": round((step - last) / cfg.substeps, 2), "seconds": now - tick, "elapsed": now - t0,
                          "first_step": last == 0})
                tick, last = now, step
    return out


def run_grasps(scenes, points, gripper: Gripper = Gripper(), *, device=None, spacing=None, substeps=None,
               iterations=None, verbose=False, plans=None, progress=None) -> dict:
    """Simulate one grasp per (scene, point) in one newton model; the raw outcome.

    Args:
        scenes: ClothScenes (or ClothStates); all towels of one grid shape (square or not) and material.
        points: per scene a HandPose (its own yaw and tilt) or a world point (x, y) (the Gripper's).
        gripper: the hand and its path.
        plans: optional, per grasp its plan from `plan_grasps` for these points and this gripper (the
            grasps are then not planned again); None: planned here.
        progress: optional, called with a dict when the model is built ("event": "model": grasps,
            unreachable, particles, seconds, parts), after the first step ("first_step": seconds, with
            Warp's kernel compilation or load) and at the end of each phase of the path ("phase": phase,
            frames, steps, seconds, elapsed since the call); verbose=True: `print_progress`.

    Returns:
        {"grasps": per grasp the plan (pose: the one grasped with, requested: the one given, reach: "as
        given", "replanned" or "unreachable", reach_gap, top, support, tip_grip, frame, judge_lift,
        towels: particle index ranges of its towels in the snapshots) and "offset"; "snapshots":
        {"start", "lift", "hold"[, "judge"]}: each a list, per grasp its particles [P, 3] in its scene's
        own frame (an unreachable grasp's: its scene as it lies, not simulated); "config": the
        TowelConfig; "wall_s"}.
    """
    _, wp = _import_newton()
    scenes, points = _check_scenes(scenes, points, gripper)
    cfg = _grasp_config(scenes[0].towel, substeps, iterations, gripper.friction_epsilon)
    t0 = time.perf_counter()
    if plans is None:
        plans = _plan(scenes, points, gripper, cfg)
    elif len(plans) != len(points) or any(pl["requested"] != p for pl, p in zip(plans, points)):
        raise ValueError("run_grasps: `plans` must be plan_grasps' plans of these points, one per point, in order; "
                         "pass plans=None to plan them here.")
    else:
        plans = [dict(pl) for pl in plans]  # run_grasps adds each grasp's towels and offset to its own copy
    offsets = _offsets(scenes, spacing)
    snaps = {k: v for k, v in gripper.phase_ends().items() if k != "judge" or gripper.judge_lift != 0}
    live = [i for i, pl in enumerate(plans) if pl["reach"] != "unreachable"]  # the others stay as they lie
    q, progress = {}, print_progress if verbose and progress is None else progress
    if live:
        with wp.ScopedDevice(device):
            tick, parts = time.perf_counter(), {}
            model, solver = _grasp_model([scenes[i] for i in live], offsets[live], cfg, gripper,
                                         np.stack([plans[i]["quats"] for i in live]), parts)
            if progress is not None:
                progress({"event": "model", "grasps": len(live), "unreachable": len(plans) - len(live),
                          "particles": model.particle_count, "seconds": time.perf_counter() - tick, "parts": parts})
            q = _run(model, solver, cfg, gripper,
                     lambda t: _finger_poses(gripper, t, [plans[i] for i in live], offsets[live]), snaps, progress, t0)
    first, out = 0, {k: [] for k in ("start", *snaps)}
    for i, (s, pl, off) in enumerate(zip(scenes, plans, offsets)):
        ends = np.cumsum([0] + [t.grid_shape[0] * t.grid_shape[1] for t in s.towels])
        rest = np.concatenate([t.vertices for t in s.towels]).astype(np.float64)
        for k in out:
            out[k].append(q[k][first:first + ends[-1]].astype(np.float64) - off if i in live else rest.copy())
        pl["towels"] = [(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:])]
        pl["offset"] = off
        first += int(ends[-1]) if i in live else 0
    return {"grasps": plans, "snapshots": out, "config": cfg, "wall_s": time.perf_counter() - t0}


def simulate_grasps(states, points, gripper: Gripper = Gripper(), *, device=None, spacing=0.8,
                    substeps=None, iterations=None, verbose=False, progress=None) -> list[dict]:
    """One grasp per (state or scene, point), all in one newton model; the first towel's lifted share.

    Returns:
        one dict per grasp: success (at least `min_lifted` of the first towel's particles rose more than
        lift / 2 by the end of the hold), lifted_fraction, max_rise and min_rise (m), tip_grip (m),
        top (m), point, finite.
    """
    res = run_grasps(states, points, gripper, device=device, spacing=spacing, substeps=substeps,
                     iterations=iterations, verbose=verbose, progress=progress)
    out = []
    for i, pl in enumerate(res["grasps"]):
        a, b = pl["towels"][0]
        q = res["snapshots"]["hold"][i]
        rise = q[a:b, 2] - res["snapshots"]["start"][i][a:b, 2]
        frac = float(np.mean(rise > gripper.lift / 2))
        sc = as_scene(states[i])
        out.append({"scene_id": sc.scene_id, "point": [pl["pose"].x, pl["pose"].y], "top": pl["top"],
                    "tip_grip": pl["tip_grip"], "lifted_fraction": frac, "max_rise": float(rise.max()),
                    "min_rise": float(rise.min()), "success": bool(frac >= gripper.min_lifted),
                    "finite": bool(np.all(np.isfinite(q))), "wall_s": round(res["wall_s"], 1)})
    return out


def simulate_grasp(state, point, gripper: Gripper = Gripper(), **kw) -> dict:
    """One grasp at world point (x, y) of a settled towel or scene; see `simulate_grasps`."""
    return simulate_grasps([state], [point], gripper, **kw)[0]

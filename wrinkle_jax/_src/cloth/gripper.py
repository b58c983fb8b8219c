"""A kinematic three-finger gripper in newton: descends, closes and lifts at a point of a settled towel.

The physical check of the geometric grasp label (`labels.py`). The hand matches `labels.Hand`: three
vertical fingers (capsules, 6 mm radius, rubber friction) 120 degrees apart on a circle of radius
opening / 2 around the grasp point. Its path, prescribed (kinematic: the cloth cannot push it back):

1. descend: fingertips from 3 cm above the cloth at the point to `depth` below the top surface there,
   but never lower than one cloth thickness (2 particle radii) plus `tip_clearance` (1 mm) above the
   table: the hand stops above the cloth that lies flat on the table. (The fingers are kinematic, so a
   fingertip pressed into cloth on the rigid table meets the penalty contact's full stiffness, a force
   no real, force-limited hand applies; its friction then drags flat cloth into a bunch that the
   closing fingers carry off: a lower floor lifts grasps the label calls ungraspable, see
   docs/scenes.md);
2. close: the fingers move radially in to 7.5 mm from the axis (their surfaces 1.5 mm from touching);
3. lift: up by `lift` (10 cm); 4. hold.

The towel starts from its settled state (ClothState vertices, flat rest shape) and is simulated with
the same material as the drop (TowelConfig from the state's config). Outcome per grasp: the share of
the towel's particles that rose more than half the lift; success when it is at least `min_lifted`
(2 %: the hand carries a fold of cloth, not a thread). Many grasps share one model (each towel with its
own hand, spaced apart), as in the drop simulation.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from wrinkle_jax._src.cloth.sim import TowelConfig, _import_newton, build_model, collision_pipeline
from wrinkle_jax._src.cloth.state import ClothState


@dataclasses.dataclass(frozen=True)
class Gripper:
    """Geometry and path of the kinematic three-finger hand (metres, seconds)."""

    opening: float = 0.07          # fingertip circle diameter when open (labels.Hand.opening)
    finger_radius: float = 0.006
    finger_length: float = 0.08    # capsule length, tip to top (labels.Hand.finger_length)
    closed_radius: float = 0.0075  # finger axis distance from the hand's axis when closed
    depth: float = 0.015           # fingertips this far below the top surface at the point
    min_tip_height: float | None = None  # ... but never lower than this above the table [m]; None: one
                                         # cloth thickness (2 particle radii) + tip_clearance
    tip_clearance: float = 0.001
    approach: float = 0.03         # fingertips start this far above the top surface
    lift: float = 0.10
    rotation: float = 0.0          # angle of the first finger [rad]
    friction: float = 1.0
    t_descend: float = 0.3
    t_close: float = 0.3
    t_lift: float = 0.4
    t_hold: float = 0.3
    min_lifted: float = 0.02       # share of particles that must rise > lift / 2 for success

    @property
    def duration(self) -> float:
        return self.t_descend + self.t_close + self.t_lift + self.t_hold


def top_height(state: ClothState, x: float, y: float, radius: float | None = None) -> float:
    """Height of the towel's top surface near (x, y): the highest particle within `radius` (1.5 cells)."""
    v = state.vertices
    cell = float(np.median(np.linalg.norm(np.diff(state.grid, axis=1), axis=-1)))
    r = radius or 1.5 * cell
    d = np.hypot(v[:, 0] - x, v[:, 1] - y)
    near = d < r
    return float(v[near, 2].max()) if near.any() else 0.0


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def hand_path(g: Gripper, t: float, tip_start: float, tip_grip: float):
    """(fingertip height, finger radius from the axis) at time t."""
    t1, t2, t3 = g.t_descend, g.t_descend + g.t_close, g.t_descend + g.t_close + g.t_lift
    r_open = g.opening / 2
    if t < t1:
        return tip_start + (tip_grip - tip_start) * _smooth(t / t1), r_open
    if t < t2:
        return tip_grip, r_open + (g.closed_radius - r_open) * _smooth((t - t1) / g.t_close)
    if t < t3:
        return tip_grip + g.lift * _smooth((t - t2) / g.t_lift), g.closed_radius
    return tip_grip + g.lift, g.closed_radius


def simulate_grasps(states, points, gripper: Gripper = Gripper(), *, device=None, spacing=0.8,
                    substeps=None, iterations=None, verbose=False) -> list[dict]:
    """Simulate one grasp per (state, point); all in one newton model.

    Args:
        states: ClothStates (one grid shape), made by the drop simulation (their config holds the
            TowelConfig) or any towel of TowelConfig's default material.
        points: [(x, y)] world grasp points, one per state.
        gripper: the hand and its path.

    Returns:
        one dict per grasp: success, lifted_fraction, max_rise (m), tip_grip (m), top (m), point.
    """
    _, wp = _import_newton()
    states, points = list(states), [tuple(map(float, p[:2])) for p in points]
    if not states or len(states) != len(points):
        raise ValueError(f"simulate_grasps needs one point per state, got {len(states)} states and "
                         f"{len(points)} points.")
    shapes = {s.grid_shape for s in states}
    if len(shapes) != 1 or shapes.pop()[0] != states[0].grid_shape[1]:
        raise ValueError("simulate_grasps needs square towels of one grid shape.")
    cfg = _grasp_config(states[0], substeps, iterations)
    t0 = time.perf_counter()
    tops = [top_height(s, *p) for s, p in zip(states, points)]
    tip_start = [h + gripper.approach for h in tops]
    floor = gripper.min_tip_height
    if floor is None:
        floor = 2 * cfg.particle_radius + gripper.tip_clearance
    tip_grip = [max(h - gripper.depth, floor) for h in tops]
    with wp.ScopedDevice(device):
        model, solver, offsets = _grasp_model(states, cfg, gripper, spacing)
        centres = np.array([[p[0] + off[0], p[1] + off[1]] for p, off in zip(points, offsets)])

        def poses(t):
            return _finger_poses(gripper, t, centres, tip_start, tip_grip)

        q, start_z = _run(model, solver, cfg, gripper, poses, verbose, t0)
    n_per = cfg.particles ** 2
    rise = (q[:, 2] - start_z).reshape(len(states), n_per)
    out = []
    for i in range(len(states)):
        frac = float(np.mean(rise[i] > gripper.lift / 2))
        out.append({"scene_id": states[i].scene_id, "point": list(points[i]), "top": tops[i],
                    "tip_grip": tip_grip[i], "lifted_fraction": frac, "max_rise": float(rise[i].max()),
                    "min_rise": float(rise[i].min()),
                    "success": bool(frac >= gripper.min_lifted), "finite": bool(np.all(np.isfinite(q))),
                    "wall_s": round(time.perf_counter() - t0, 1)})
    return out


def _grasp_config(state: ClothState, substeps, iterations) -> TowelConfig:
    """The towels' material from the (first) state's config, with the grid and solver overrides."""
    kw = {"particles": state.grid_shape[0]}
    size = state.config.get("size")
    if isinstance(size, (list, tuple)):  # constructed states store (width, height); towels are square
        kw["size"] = float(size[0])
    if substeps:
        kw["substeps"] = substeps
    if iterations:
        kw["iterations"] = iterations
    return TowelConfig.from_dict(state.config, **kw)


def _grasp_model(states, cfg: TowelConfig, gripper: Gripper, spacing):
    """(model, solver, towel offsets): the towels and three kinematic capsule fingers per towel."""
    newton, wp = _import_newton()
    half = gripper.finger_length / 2 - gripper.finger_radius  # capsule half-height of the cylinder
    builder, offsets = build_model([s.vertices.astype(np.float64) for s in states], cfg, spacing=spacing,
                                   device=None, finalize=False)
    finger_cfg = newton.ModelBuilder.ShapeConfig(mu=gripper.friction, ke=cfg.contact_ke, kd=cfg.contact_kd)
    for i in range(len(states)):
        for k in range(3):
            b = builder.add_body(xform=wp.transform(wp.vec3(0.0, 0.0, 1.0), wp.quat_identity()),
                                 is_kinematic=True, label=f"finger_{i}_{k}")
            builder.add_shape_capsule(b, radius=gripper.finger_radius, half_height=half, cfg=finger_cfg)
    model = builder.finalize()
    model.soft_contact_ke = cfg.contact_ke
    model.soft_contact_kd = cfg.contact_kd
    model.soft_contact_mu = cfg.self_friction
    # full-surface contact: the fingers meet the cloth's faces and edges, not only its particles, which
    # lie farther apart than a finger is thick
    pipeline = collision_pipeline(model, soft_contact_gap=cfg.particle_radius,
                                  enable_rigid_soft_full_surface_contact=True)
    solver = newton.solvers.SolverVBD(
        model, iterations=cfg.iterations, particle_enable_self_contact=True,
        particle_self_contact_margin=cfg.self_contact_margin,
        particle_self_contact_gap=cfg.self_contact_margin,
        friction_epsilon=cfg.friction_epsilon, integrate_with_external_rigid_solver=True,
        collision_pipeline=pipeline)
    return model, solver, offsets


def _finger_poses(g: Gripper, t, centres, tip_start, tip_grip):
    """[3 * towels, 7] body poses (position, quaternion x y z w) of every finger at time t."""
    angles = g.rotation + np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    q = np.zeros((3 * len(centres), 7), np.float32)
    q[:, 6] = 1.0  # identity quaternion (x, y, z, w); capsules stand along z
    for i in range(len(centres)):
        tip, r = hand_path(g, t, tip_start[i], tip_grip[i])
        for k in range(3):
            j = 3 * i + k
            q[j, 0] = centres[i, 0] + r * math.cos(angles[k])
            q[j, 1] = centres[i, 1] + r * math.sin(angles[k])
            q[j, 2] = tip + g.finger_length / 2
    return q


def _run(model, solver, cfg: TowelConfig, gripper: Gripper, poses, verbose, t0):
    """Step the model along the hand's path; (final particle positions, their start heights)."""
    s0, s1, control = model.state(), model.state(), model.control()
    dt = 1.0 / (cfg.fps * cfg.substeps)
    n_steps = int(round(gripper.duration * cfg.fps)) * cfg.substeps
    prev = poses(0.0)
    s0.body_q.assign(prev)
    s1.body_q.assign(prev)
    start_z = s0.particle_q.numpy()[:, 2].copy()
    for step in range(1, n_steps + 1):
        cur = poses(step * dt)
        qd = np.zeros((len(cur), 6), np.float32)
        qd[:, :3] = (cur[:, :3] - prev[:, :3]) / dt  # (linear, angular) spatial velocity
        s1.body_q.assign(cur)
        s1.body_qd.assign(qd)
        s0.clear_forces()
        solver.step(s0, s1, control, None, dt)
        s0, s1 = s1, s0
        prev = cur
        if verbose and step % (20 * cfg.substeps) == 0:
            print(f"grasp step {step}/{n_steps} ({time.perf_counter() - t0:.1f} s)", flush=True)
    return s0.particle_q.numpy(), start_z


def simulate_grasp(state: ClothState, point, gripper: Gripper = Gripper(), **kw) -> dict:
    """One grasp at world point (x, y) of a settled towel; see `simulate_grasps`."""
    return simulate_grasps([state], [point], gripper, **kw)[0]

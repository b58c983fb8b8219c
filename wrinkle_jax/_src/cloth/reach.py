"""The approach of a rigid hand beside an obstacle (the planner of `gripper.py`).

A hand is rigid: where an obstacle beside the pick would hold its fingers more than
`Gripper.reach_tolerance` above the grip they would take without it, the approach is blocked. The hand
then turns about its axis and tilts its axis (up to `Gripper.reach_tilt`) to the pose nearest the given
one that reaches its grip clear of every obstacle, coming down along its axis ("replanned"); where no
such pose exists the grasp is "unreachable" and is not simulated. docs/judge.md gives the details
(collision-free grip height, what counts as blocked, the candidates and their order).

`g` is a `gripper.Gripper` and a pose a `gripper.HandPose` (new poses are made with
`dataclasses.replace`): this module imports neither, so gripper.py imports it without a cycle.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from wrinkle_jax._src.cloth.scene import ClothScene

_REACH_TILT_STEP = math.radians(5)
_REACH_AZIMUTHS = 16
_REACH_YAWS = 8  # yaw offsets tried within the hand's symmetry (120 degrees; the jaw's 180)


def _hand_points(g, rotations, frames) -> tuple[np.ndarray, float]:
    """([C, N, 3] offsets (world axes) from the hand's origin, their radius): the fingers along the
    whole close (finger radius from open to closed) for C orientations (yaws [C], frames [C, 3, 3]).
    A capsule is the centres of its spheres along the axis (radius: the finger's); a pad is its box's
    corners, edges and faces on a grid (thickness x width x length; radius 0)."""
    fr, length, n = g.finger_radius, g.finger_length, g.n_fingers
    radii = np.linspace(g.closed_radius, g.opening / 2, 8)
    heights = np.array([0.0, 0.01, 0.02, 0.035, 0.05, length])  # along the finger from its tip
    ang = np.asarray(rotations, float)[:, None] + 2 * np.pi / n * np.arange(n)
    d = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)  # [C, F, 3]
    side = np.stack([-np.sin(ang), np.cos(ang), np.zeros_like(ang)], -1)
    up = np.array([0.0, 0.0, 1.0])
    if g.hand == "three_finger":  # [C, F, radius, height, 3]
        h = np.clip(heights, fr, length - fr)[:, None] * up
        local, radius = radii[None, None, :, None, None] * d[:, :, None, None, :] + h[None, None, None], fr
    else:  # [C, F, radius, thickness, width, height, 3]
        r = radii[:, None] + np.array([-fr, 0.0, fr])
        b = np.linspace(-1, 1, 5) * g.pad_width / 2
        local = (r[None, None, :, :, None, None, None] * d[:, :, None, None, None, None, :]
                 + b[None, None, None, None, :, None, None] * side[:, :, None, None, None, None, :]
                 + (heights[:, None] * up)[None, None, None, None, None])
        radius = 0.0
    local = local.reshape(len(ang), -1, 3)
    return np.einsum("cij,cnj->cni", np.asarray(frames, float), local), radius


def _clear_height(scene: ClothScene, x, y, radius: float) -> np.ndarray:
    """The lowest height of the centre of a ball of `radius` at (x, y) that keeps it off the table and
    out of every obstacle (the caller adds the cloth's thickness to the radius): over a box's top, its
    rounded edge, and a bump's sphere grown by the radius."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    z = np.full(np.broadcast(x, y).shape, radius)
    for o in scene.obstacles:
        if o.kind == "box":
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            dx, dy = x - o.centre[0], y - o.centre[1]
            u = np.maximum(np.abs(c * dx + s * dy) - o.size[0] / 2, 0.0)
            v = np.maximum(np.abs(-s * dx + c * dy) - o.size[1] / 2, 0.0)
            h2, top, reach = u * u + v * v, o.size[2], radius
        else:
            (cx, cy, top), big = o.sphere()
            h2, reach = (x - cx) ** 2 + (y - cy) ** 2, big + radius
        z = np.where(h2 < reach * reach, np.maximum(z, top + np.sqrt(np.maximum(reach * reach - h2, 0.0))), z)
    return z


def _reach_heights(scene: ClothScene, g, x, y, rotations, frames, top, floor_above):
    """Per hand orientation (yaws [C], frames [C, 3, 3]) at (x, y): (the lowest collision-free grip
    height, the grip height were no support higher than the one at the pick (the obstacles beside it
    taken away), the highest support under the hand) [C] each.

    Collision-free: the fingers along the whole close keep one cloth thickness + clearance
    (`floor_above`) off the table and every obstacle; never lower than `depth` below the top cloth."""
    pts, radius = _hand_points(g, rotations, frames)
    px, py = x + pts[..., 0], y + pts[..., 1]
    sup = scene.support_height(px, py)
    local = float(scene.support_height(x, y))  # what the cloth at the pick lies on (or hangs beside)
    low = top - g.depth
    free = np.maximum(low, np.max(_clear_height(scene, px, py, radius + floor_above) - pts[..., 2], axis=1))
    want = np.maximum(low, np.max(np.minimum(sup, local) + radius + floor_above - pts[..., 2], axis=1))
    return free, want, np.max(sup, axis=1)


def _reach_candidates(g, p) -> list:
    """The approaches tried when the given one is blocked: the given axis turned to yaws within the hand's
    symmetry, the upright axis at those yaws, and the axis tilted from the vertical up to `reach_tilt`
    (steps of 5 degrees) towards 16 azimuths."""
    yaws = p.rotation + (2 * np.pi / g.n_fingers) / _REACH_YAWS * np.arange(_REACH_YAWS)
    tilts = np.arange(_REACH_TILT_STEP, g.reach_tilt + 1e-9, _REACH_TILT_STEP)
    az = 2 * np.pi / _REACH_AZIMUTHS * np.arange(_REACH_AZIMUTHS)
    out = [dataclasses.replace(p, rotation=float(w)) for w in yaws]
    if p.tilt:
        out += [dataclasses.replace(p, rotation=float(w), tilt=0.0, tilt_azimuth=0.0) for w in yaws]
    out += [dataclasses.replace(p, rotation=float(w), tilt=float(t), tilt_azimuth=float(a))
            for t in tilts for a in az for w in yaws]
    return out


def _descent_clear(scene: ClothScene, g, pose, grip: float, top: float, floor_above) -> bool:
    """Whether the open hand comes down along its (tilted) axis to `grip` clear of the table and obstacles."""
    pts, radius = _hand_points(g, [pose.rotation], pose.frame()[None])
    axis = pose.frame()[:, 2]
    along = max(top + g.approach - grip, g.approach)
    for f in (0.25, 0.5, 1.0):
        o = np.array([pose.x, pose.y, grip]) + f * along * axis
        need = _clear_height(scene, o[0] + pts[0, :, 0], o[1] + pts[0, :, 1], radius + floor_above)
        if np.any(o[2] + pts[0, :, 2] < need - 1e-9):
            return False
    return True


def _reach(scene: ClothScene, g, p, top: float, floor_above: float) -> dict:
    """The approach a rigid hand takes to grasp at p: the given pose where no obstacle beside the pick
    holds its fingers more than `reach_tolerance` above the grip it would have without them ("as
    given"); else the free approach nearest to it ("replanned": the least change of the axis, then the
    least lift, then the least turn), the open hand coming down along the axis clear of every support;
    else "unreachable" (the given pose, stopped on the obstacle)."""
    free, want, sup = _reach_heights(scene, g, p.x, p.y, [p.rotation], p.frame()[None], top, floor_above)
    given = dict(pose=p, tip_grip=float(free[0]), support=float(sup[0]), reach_gap=float(free[0] - want[0]))
    if g.reach_tilt is None or given["reach_gap"] <= g.reach_tolerance:
        return dict(given, reach="as given")
    cands = _reach_candidates(g, p)
    frames = np.stack([c.frame() for c in cands])
    free, want, sup = _reach_heights(scene, g, p.x, p.y, [c.rotation for c in cands], frames, top, floor_above)
    gap = free - want
    angle = np.degrees(np.arccos(np.clip(frames[:, :, 2] @ p.frame()[:, 2], -1.0, 1.0)))
    step = 2 * np.pi / g.n_fingers
    turn = np.abs((np.array([c.rotation for c in cands]) - p.rotation + step / 2) % step - step / 2)
    for k in np.lexsort((turn, gap, np.round(angle, 3))):
        if gap[k] > g.reach_tolerance:
            continue
        if _descent_clear(scene, g, cands[k], float(free[k]), top, floor_above):
            return dict(pose=cands[k], tip_grip=float(free[k]), support=float(sup[k]), reach_gap=float(gap[k]),
                        reach="replanned")
    return dict(given, reach="unreachable")

"""Grasp success judged by physics: a simulated hand grasps, lifts 10 cm and holds a second.

`judge_grasps(scenes, points, hand)` simulates one grasp per (scene, point) with a kinematic hand in
newton (`gripper.py`: the paper's three fingers or a parallel jaw; it descends at the point to 1.5 cm
below the top cloth, no part of its fingers nearer than one cloth thickness + 1 mm to the support
under it, closes, lifts 10 cm, holds one second; optionally rises on, below), and says per grasp
whether it succeeded and why (`reason`). The hand is rigid: where an obstacle beside the pick would
hold its fingers up, the approach is turned and tilted (up to `Gripper.reach_tilt`, 25 degrees) to
one that reaches the cloth clear of it (`reach` "replanned"); where none does, the grasp is
"unreachable", a failure that is not simulated (gripper.py). Success is one layer of one towel lifted and held (`held`, one towel lifted, one
layer pinched; and, when `JudgeCriteria.min_off_table` is set, that share of the towel off the
table), measured so:

* **held**: at the end of the hold cloth is still in the closed hand (particles inside the hand's
  closed volume, grown by `hand_margin`) and its towel is still lifted (at least `min_lifted` of its
  particles risen more than lift / 2): it did not slip out while held. (The share kept from the start
  of the hold is reported, `held_share`, not judged: the lifted cloth swings and stretches after the
  lift stops, which changes the count of particles past lift / 2 without any slip.)
* **towels lifted**: the towels with at least `min_lifted` (2 %) of their particles risen more than
  lift / 2 at the end of the hold. More than one is a failure (the paper's fourth case: a second towel
  came along).
* **layers pinched**: the particles in the closed hand, grouped by their positions in the towel's
  rest grid (the flat towel: geodesic distance on the cloth), linked when at most `layer_link`
  (3 cm, and never less than a grid cell's diagonal: grid neighbours are one piece of cloth) apart
  there; each group of each towel is one layer. A fold's crest gathered by the fingers is one
  connected piece of cloth (one layer folded); the two layers of a flat two-layer fold, pinched
  together, lie far apart in the rest grid (mirror images across the hinge) while touching in space:
  two groups, two layers. More than one is a failure.
* **off the table** (reported; judged only when `min_off_table` is set): the share of the held towel's
  particles more than `off_height` (1 cm) above the support under them, at the end of the hold and,
  with `Gripper.judge_lift`, after a further rise. The issue asks for "most of its particles off the
  table", which a 10 cm lift cannot give a 40 cm towel held at one point: only the cloth within about
  the lift's distance of the hand hangs free (measured on held grasps: 0.37-0.48 of a 40 cm towel,
  0.57 of a 30 cm one; docs/judge.md). A robot test would lift the cloth clear and look whether it
  hangs from the hand, so the hand can rise on by the towel's edge less the lift (`judge_lift=None`:
  held at a corner, the cloth within one edge length of it is pi / 4 of the towel, more than half).
  In this simulation that rise shook held folds loose (the closed fingers hold a fold by a few
  particles), so by default the verdict is the issue's grasp, held through the hold, and the share is
  reported.

`stability(scenes, points, hand)` runs each grasp and its perturbations in the same newton model: the
point moved by +-`shift` (2 mm) along x and along y, the hand's axis tilted by `tilt_deg` (10 degrees)
towards +x, +y, -x and -y (the robot's approach direction), and the hand turned about its axis by
+-`yaw_deg` (10 degrees): ten perturbed grasps per point. It reports, per point, the nominal verdict,
each perturbed verdict and the share of them that agree with the nominal one.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from wrinkle_jax._src.cloth.gripper import HANDS, Gripper, HandPose, plan_grasps, run_grasps
from wrinkle_jax._src.cloth.scene import as_scene

__all__ = ["JudgeCriteria", "judge_grasps", "stability", "perturbations", "JUDGE_GRIPPER"]

# The grasp: 10 cm lift, a second's hold.
# newton's friction is viscous below friction_epsilon (1 cm/s by default): under that smoothing a held
# fold creeps out between the fingers within the hold, which a rubber fingertip's static friction does
# not allow; at 1 mm/s it stays (docs/judge.md). But the scenes came to rest at 1 cm/s: starting the
# grasp at 1 mm/s unsettles them (a crumpled peak sagged 1.6 cm before the fingers shut, below the
# fingertips: an empty hand in 23 of 24 pilot grasps, tools/judge_diag.py). So the hand descends and
# closes under the scene's own smoothing and switches to 1 mm/s once closed.
# A judgement lift (judge_lift=None: 0.3 m for a 40 cm towel) is there to be asked for; its t_judge
# rises at the lift's mean speed.
JUDGE_GRIPPER = Gripper(t_hold=1.0, judge_lift=0.0, t_judge=1.6, friction_epsilon=None,
                        hold_friction_epsilon=1e-3)


@dataclasses.dataclass(frozen=True)
class JudgeCriteria:
    """Thresholds of the physics verdict (lengths in metres; see the module docstring)."""

    min_lifted: float = 0.02      # share of a towel's particles risen > lift / 2: that towel is lifted
    hand_margin: float = 0.01     # the closed hand's volume grown by this to find the cloth in it
    layer_link: float = 0.03      # rest-grid distance that links pinched particles into one layer (at
                                  # least a cell's diagonal: on coarser grids diagonal neighbours are linked)
    off_height: float = 0.01      # a particle this far above its support is off the table
    min_off_table: float | None = None  # if set: share of the held towel off the table at the end
                                        # (after the judgement lift, if any) needed for success


def _in_hand(q, g: Gripper, plan, rise: float, margin: float) -> np.ndarray:
    """Particles inside the closed hand (grown by margin) whose fingertips have risen by `rise`."""
    origin = np.array([plan["pose"].x, plan["pose"].y, plan["tip_grip"] + rise])
    local = (q - origin) @ plan["frame"]  # hand-frame coordinates (z along the axis)
    along = (local[:, 2] > -margin) & (local[:, 2] < g.finger_length)
    reach = g.closed_radius + g.finger_radius + margin
    if g.hand == "three_finger":
        return along & (np.hypot(local[:, 0], local[:, 1]) < reach)
    d = plan["dirs"][0] @ plan["frame"]  # the closing direction in the hand frame
    u = local[:, :2] @ d[:2]
    v = local[:, :2] @ np.array([-d[1], d[0]])
    return along & (np.abs(u) < reach) & (np.abs(v) < g.pad_width / 2 + margin)


def _groups(rest_xy: np.ndarray, link: float) -> np.ndarray:
    """Group label of each rest-grid point; points at most `link` apart share one (connected components)."""
    if len(rest_xy) == 0:
        return np.zeros(0, int)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(rest_xy).query_pairs(link, output_type="ndarray")
    n = len(rest_xy)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _layers(rest_xy: np.ndarray, link: float) -> int:
    """How many groups `_groups` makes of the rest-grid points."""
    return int(len(np.unique(_groups(rest_xy, link))))


def _rest_grid(grid_shape, extent) -> np.ndarray:
    """[rows * cols, 2] flat rest positions of a towel's particles (row-major, rows along y) for its
    (x, y) extent (a number: square)."""
    rows, cols = grid_shape
    sx, sy = (extent, extent) if np.isscalar(extent) else extent
    yy, xx = np.meshgrid(np.linspace(0, sy, rows), np.linspace(0, sx, cols), indexing="ij")
    return np.stack([xx, yy], -1).reshape(-1, 2)


def _verdict(scene, plan, snaps, i, g: Gripper, crit: JudgeCriteria, cfg) -> dict:
    """The verdict of grasp i from its snapshots."""
    start, lift, hold = snaps["start"][i], snaps["lift"][i], snaps["hold"][i]
    final = snaps["judge"][i] if "judge" in snaps else hold
    rest = _rest_grid(scene.towel.grid_shape, cfg.extent)
    (rows, cols), (sx, sy) = scene.towel.grid_shape, cfg.extent
    link = max(crit.layer_link, 1.001 * math.hypot(sx / (cols - 1), sy / (rows - 1)))
    in_lift = _in_hand(lift, g, plan, g.lift, crit.hand_margin)
    in_hold = _in_hand(hold, g, plan, g.lift, crit.hand_margin)
    above = final[:, 2] - scene.support_height(final[:, 0], final[:, 1])
    off, sunk = above > crit.off_height, above < -cfg.particle_radius  # sunk: through an obstacle
    off_hold = hold[:, 2] - scene.support_height(hold[:, 0], hold[:, 1]) > crit.off_height
    towels = []
    for a, b in plan["towels"]:
        share_lift = float(np.mean(lift[a:b, 2] - start[a:b, 2] > g.lift / 2))
        share_hold = float(np.mean(hold[a:b, 2] - start[a:b, 2] > g.lift / 2))
        towels.append({"lifted_share_lift": share_lift, "lifted_share_hold": share_hold,
                       "in_hand": int(in_hold[a:b].sum()),
                       "layers": _layers(rest[in_hold[a:b]], link),
                       "in_hand_rest_xy": [[round(float(c), 3) for c in xy] for xy in rest[in_hold[a:b]]],
                       "off_table_share": float(np.mean(off[a:b])),
                       "off_table_share_at_hold": float(np.mean(off_hold[a:b])),
                       "below_support_share": float(np.mean(sunk[a:b]))})
    lifted = [k for k, t in enumerate(towels) if t["lifted_share_hold"] >= crit.min_lifted]
    main = max(range(len(towels)), key=lambda k: (towels[k]["in_hand"], towels[k]["lifted_share_hold"]))
    t = towels[main]
    held = bool(t["in_hand"] > 0 and t["lifted_share_hold"] >= crit.min_lifted)
    layers = sum(x["layers"] for x in towels)
    reasons = {"held": held, "towels_lifted": len(lifted), "layers_pinched": layers,
               "lifted_share": t["lifted_share_hold"],
               "held_share": t["lifted_share_hold"] / t["lifted_share_lift"] if t["lifted_share_lift"] else 0.0,
               "off_table_share": t["off_table_share"],
               "off_table_share_at_hold": t["off_table_share_at_hold"], "in_hand_at_lift": int(in_lift.sum()), "in_hand_at_hold_end": int(in_hold.sum())}
    off_ok = crit.min_off_table is None or t["off_table_share"] >= crit.min_off_table
    success = bool(held and len(lifted) == 1 and layers == 1 and off_ok)
    pose, asked = plan["pose"], plan["requested"]
    return {"success": success, "reason": _reason(plan, reasons, off_ok), **reasons, "towel": main, "towels": towels,
            "reach": plan["reach"], "reach_gap": plan["reach_gap"],
            "requested": [asked.x, asked.y, asked.rotation, asked.tilt, asked.tilt_azimuth],
            "point": [pose.x, pose.y], "rotation": pose.rotation, "tilt": pose.tilt,
            "tilt_azimuth": pose.tilt_azimuth, "top": plan["top"], "support": plan["support"],
            "tip_grip": plan["tip_grip"], "judge_lift": plan["judge_lift"],
            "finite": bool(np.all(np.isfinite(final)))}


def _reason(plan, r: dict, off_ok: bool) -> str | None:
    """Why a grasp failed (None: it succeeded), the first that applies."""
    if plan["reach"] == "unreachable":
        return "unreachable"  # no collision-free approach within the hand's tilt: not simulated
    if not r["held"]:
        if r["in_hand_at_lift"] == 0:
            return "empty hand"
        return "dropped" if r["in_hand_at_hold_end"] == 0 else "not lifted"
    if r["towels_lifted"] > 1:
        return "two towels"
    if r["layers_pinched"] > 1:
        return "two layers"
    return None if off_ok else "not off the table"


def _gripper(hand: str, gripper: Gripper | None) -> Gripper:
    if hand not in HANDS:
        raise ValueError(f"hand must be one of {HANDS}, got {hand!r}.")
    return dataclasses.replace(gripper or JUDGE_GRIPPER, hand=hand)


def judge_grasps(scenes, points, hand: str = "three_finger", *, gripper: Gripper | None = None,
                 criteria: JudgeCriteria = JudgeCriteria(), device=None, substeps=None, iterations=None,
                 spacing=None, verbose=False, plans=None, progress=None) -> list[dict]:
    """Simulate one grasp per (scene, point), all in one newton model, and judge each.

    Args:
        scenes: ClothScenes or ClothStates (towels of one grid shape, square or not, and material).
        points: per scene a world point (x, y) [m] or a `gripper.HandPose` (point, yaw, tilt).
        hand: "three_finger" (the paper's hand) or "parallel_jaw".
        gripper: the hand's geometry and path (default `JUDGE_GRIPPER`: the issue's grasp); its `hand`
            is replaced by `hand`.
        criteria: the thresholds of the verdict.
        device, substeps, iterations: newton's device and solver overrides (default: the towel's config).
        plans: optional, `gripper.plan_grasps`' plans of these points with this hand (not planned again).
        verbose, progress: the simulation's progress, printed (`gripper.print_progress`) or to a
            callback (`gripper.run_grasps`).

    Returns:
        per grasp: success; reason (None, "unreachable", "empty hand", "dropped", "not lifted", "two
        towels", "two layers", "not off the table"); the reasons (held, towels_lifted, layers_pinched,
        lifted_share: the held towel's share risen > lift / 2 at the end of the hold,
        off_table_share_at_hold and off_table_share at the end, particles in the hand); per towel the
        same numbers ("towels"); the approach (reach: "as given", "replanned" or "unreachable";
        reach_gap: how far the obstacles hold the fingers above their grip; requested: the given x, y,
        rotation, tilt, tilt_azimuth; point, rotation, tilt, tilt_azimuth: the pose grasped with), top,
        support and grip height; finite.
    """
    g = _gripper(hand, gripper)
    scenes = [as_scene(s) for s in scenes]
    res = run_grasps(scenes, points, g, device=device, spacing=spacing, substeps=substeps,
                     iterations=iterations, verbose=verbose, plans=plans, progress=progress)
    out = [_verdict(s, pl, res["snapshots"], i, g, criteria, res["config"])
           for i, (s, pl) in enumerate(zip(scenes, res["grasps"]))]
    for o in out:
        o["hand"] = hand
        o["wall_s"] = round(res["wall_s"], 2)
    return out


def _lean(p: HandPose, angle: float, azimuth: float) -> HandPose:
    """p with its axis leant `angle` further towards `azimuth` (from the vertical: that tilt)."""
    from scipy.spatial.transform import Rotation

    axis = p.frame()[:, 2]
    about = np.cross(axis, [math.cos(azimuth), math.sin(azimuth), 0.0])  # the axis's top moves towards azimuth
    axis = Rotation.from_rotvec(about / np.linalg.norm(about) * angle).apply(axis)
    tilt = math.acos(min(1.0, float(axis[2])))
    return dataclasses.replace(p, tilt=tilt, tilt_azimuth=math.atan2(axis[1], axis[0]) if tilt > 1e-12 else 0.0)


def perturbations(point, *, shift=0.002, tilt_deg=10.0, yaw_deg=10.0) -> list[tuple[str, HandPose]]:
    """The nominal grasp and its perturbations as (name, HandPose); a zero amount leaves its kind out.
    A tilt leans the nominal axis `tilt_deg` further towards +x, +y, -x, -y (a vertical one: by that)."""
    p = point if isinstance(point, HandPose) else HandPose(float(point[0]), float(point[1]))
    out = [("nominal", p)]
    if shift:
        for name, dx, dy in (("x+", 1, 0), ("x-", -1, 0), ("y+", 0, 1), ("y-", 0, -1)):
            out.append((f"shift {name}", dataclasses.replace(p, x=p.x + dx * shift, y=p.y + dy * shift)))
    if tilt_deg:
        for k, name in enumerate(("+x", "+y", "-x", "-y")):
            out.append((f"tilt {name}", _lean(p, math.radians(tilt_deg), k * math.pi / 2)))
    if yaw_deg:
        for sign in (1, -1):
            out.append((f"yaw {'+' if sign > 0 else '-'}", dataclasses.replace(
                p, rotation=p.rotation + sign * math.radians(yaw_deg))))
    return out


def stability(scenes, points, hand: str = "three_finger", *, shift=0.002, tilt_deg=10.0, yaw_deg=10.0,
              **kw) -> dict:
    """Judge each grasp and its perturbations (`perturbations`) in one newton model. Where an obstacle
    makes the hand replan its approach (gripper.py), the perturbations are of the replanned pose (the
    nominal verdict keeps `reach` and `requested` of the point given); each perturbed pose is planned
    in its turn (an obstacle may replan it, or make it unreachable). Every grasp is planned once: the
    nominal one's plan is the simulation's.

    Returns:
        {"points": per point {nominal: the verdict, perturbed: [{name, success, reason, reach, pose
        (x, y, rotation, tilt, tilt_azimuth grasped with), held, towels_lifted, layers_pinched,
        off_table_share}], agreement: share of perturbed verdicts equal to the nominal one},
        "agreement": that share over all points' perturbations, "grasps": how many were simulated}.
    """
    scenes = [as_scene(s) for s in scenes]
    if len(scenes) != len(points):
        raise ValueError(f"stability needs one point per scene, got {len(scenes)} scenes and {len(points)} points.")
    # perturb the approach the hand takes (replanned beside an obstacle), not the one asked for
    g = _gripper(hand, kw.get("gripper"))
    plans = plan_grasps(scenes, points, g)
    sets = [perturbations(pl["pose"], shift=shift, tilt_deg=tilt_deg, yaw_deg=yaw_deg) for pl in plans]
    pert = [(s, pose) for s, ps in zip(scenes, sets) for _, pose in ps[1:]]
    moved = iter(plan_grasps(*zip(*pert), g) if pert else [])
    flat_scenes = [s for s, ps in zip(scenes, sets) for _ in ps]
    flat_plans = [p for pl, ps in zip(plans, sets) for p in [pl] + [next(moved) for _ in ps[1:]]]
    # the nominal grasp is simulated with its own plan: its verdict keeps `reach` and `requested` as asked
    verdicts = iter(judge_grasps(flat_scenes, [p["requested"] for p in flat_plans], hand, plans=flat_plans, **kw))
    rows, agree, total = [], 0, 0
    for ps in sets:
        vs = [next(verdicts) for _ in ps]
        nominal = vs[0]
        pert = [{"name": name, "success": v["success"], "reason": v["reason"], "reach": v["reach"],
                 "pose": v["point"] + [v["rotation"], v["tilt"], v["tilt_azimuth"]], "held": v["held"],
                 "towels_lifted": v["towels_lifted"], "layers_pinched": v["layers_pinched"],
                 "off_table_share": v["off_table_share"]}
                for (name, _), v in zip(ps[1:], vs[1:])]
        same = sum(p["success"] == nominal["success"] for p in pert)
        agree, total = agree + same, total + len(pert)
        rows.append({"nominal": nominal, "perturbed": pert, "agreement": same / len(pert) if pert else float("nan")})
    return {"points": rows, "agreement": agree / total if total else float("nan"), "grasps": len(flat_plans),
            "shift": shift, "tilt_deg": tilt_deg, "yaw_deg": yaw_deg}

"""The rigid hand's approach beside an obstacle (cloth/reach.py `_reach`): turned and tilted clear of
it, or unreachable."""
import dataclasses
import math

import numpy as np
import pytest

from wrinkle_jax._src.cloth import gripper as gr
from wrinkle_jax._src.cloth import judge as jd
from wrinkle_jax._src.cloth import reach as rc
from wrinkle_jax._src.cloth.scene import ClothScene, Obstacle
from wrinkle_jax._src.cloth.state import heightfield_state

EDGE = -0.02  # the box's edge (x) beside the pick at the origin


def _beside_box(box_height, crest=0.045, edge=EDGE, n=31, size=0.3):
    """A towel with a crest (a fold) `crest` high at x = 0, and a box on the table for x < edge whose
    top the towel covers."""
    box = Obstacle("box", (edge - 0.05, 0.0), (0.1, 0.3, box_height))

    def height(x, y):
        fold = 0.0025 + (crest - 0.0025) * np.exp(-(x / 0.012) ** 2)
        return np.where(x < edge, box_height + 0.0025, fold) + 0 * y
    towel = heightfield_state(height, size=(size, size), grid_shape=(n, n), scene_id="beside")
    return ClothScene((towel,), (box,)), box


def _plan(scene, g, pose=(0.0, 0.0)):
    cfg = gr._grasp_config(scene.towel, None, None)
    pose = pose if isinstance(pose, gr.HandPose) else gr.HandPose(*pose)
    (plan,) = gr._plan([scene], [pose], g, cfg)
    return plan, 2 * cfg.particle_radius + g.tip_clearance


def _finger_surface(g, plan):
    """[N, 3] world points on the fingers' surfaces along the close, made from the plan the simulation
    drives the fingers by (its origin, closing directions and axis, as `_finger_poses`), not from the
    planner's own probe points: capsules sampled along the axis and around, pads as boxes."""
    origin = np.array([plan["pose"].x, plan["pose"].y, plan["tip_grip"]])
    axis = plan["frame"][:, 2]
    fr, length = g.finger_radius, g.finger_length
    rng = np.random.default_rng(0)
    out = []
    for r in np.linspace(g.closed_radius, g.opening / 2, 9):
        for d in plan["dirs"]:
            side = np.cross(axis, d)
            if g.hand == "three_finger":  # points of the capsule: centres on the axis plus a unit ball's surface
                s = np.linspace(fr, length - fr, 40)
                u = rng.normal(size=(400, 3))
                u /= np.linalg.norm(u, axis=1, keepdims=True)
                c = origin + r * d + s[:, None] * axis
                out.append((c[:, None, :] + fr * u[None]).reshape(-1, 3))
            else:
                a, b, h = np.meshgrid(np.linspace(-fr, fr, 5), np.linspace(-g.pad_width / 2, g.pad_width / 2, 9),
                                      np.linspace(0, length, 40), indexing="ij")
                out.append(origin + (r + a.reshape(-1, 1)) * d + b.reshape(-1, 1) * side + h.reshape(-1, 1) * axis)
    return np.concatenate(out)


def test_run_grasps_takes_the_plans_of_its_points_only():
    # plan_grasps' plans go to run_grasps unchanged (an unreachable grasp: no model is built); plans of
    # other points are refused.
    pytest.importorskip("newton")
    tall, _ = _beside_box(0.06, edge=-0.015, n=9, size=0.2)
    plans = gr.plan_grasps([tall], [(0.0, 0.0)], jd.JUDGE_GRIPPER)
    res = gr.run_grasps([tall], [(0.0, 0.0)], jd.JUDGE_GRIPPER, device="cpu", plans=plans)
    assert res["grasps"][0]["reach"] == "unreachable" and res["grasps"][0] is not plans[0] and "towels" not in plans[0]
    assert {k: v for k, v in res["grasps"][0].items() if k not in ("towels", "offset")} == plans[0]
    with pytest.raises(ValueError, match="plans of these points"):
        gr.run_grasps([tall], [(0.001, 0.0)], jd.JUDGE_GRIPPER, device="cpu", plans=plans)


@pytest.mark.parametrize("hand", gr.HANDS)
def test_a_fold_beside_a_box_is_reached_clear_of_the_box(hand):
    # A 4.5 cm fold 2 cm from a 3 cm box: the vertical hand at its given yaw has fingers over the box's
    # edge, so it stops with them on the box (above its top), a centimetre short of its grip; the
    # replanned approach reaches the grip 1.5 cm below the crest with no finger in the box along the
    # whole close.
    scene, box = _beside_box(0.03)
    g = gr.Gripper(hand=hand)
    blocked, floor = _plan(scene, dataclasses.replace(g, reach_tilt=None))
    assert blocked["reach"] == "as given" and blocked["tip_grip"] > 0.03
    assert blocked["reach_gap"] > g.reach_tolerance
    plan, _ = _plan(scene, g)
    assert plan["reach"] == "replanned" and plan["requested"] == gr.HandPose(0.0, 0.0)
    assert plan["tip_grip"] <= plan["top"] - g.depth + g.reach_tolerance
    assert plan["pose"].tilt <= g.reach_tilt + 1e-12
    # the box and the cloth on it (the fingers keep one cloth thickness + 1 mm above its top)
    covered = Obstacle("box", box.centre, box.size[:2] + (box.height + floor - 1e-9,))
    pts = _finger_surface(g, plan)
    assert not covered.contains(pts).any()
    assert np.all(pts[:, 2] > -1e-9)  # nor in the table
    # the given pose let down to the same grip would press into the box's cloth (the test can fail)
    forced = dict(blocked, tip_grip=plan["tip_grip"])
    assert covered.contains(_finger_surface(g, forced)).any()


def test_a_fold_against_a_tall_box_is_unreachable_and_not_simulated(monkeypatch):
    # The same fold 1.5 cm from a 6 cm box: no turn or tilt up to 25 degrees keeps the open fingers out
    # of the box 1.5 cm below the crest; the verdict says so without a simulation.
    pytest.importorskip("newton")
    scene, box = _beside_box(0.06, edge=-0.015)
    g = jd.JUDGE_GRIPPER
    plan, _ = _plan(scene, g)
    assert plan["reach"] == "unreachable" and plan["reach_gap"] > g.reach_tolerance
    assert plan["pose"] == gr.HandPose(0.0, 0.0) and plan["tip_grip"] >= 0.06
    assert not box.contains(_finger_surface(g, plan)).any()  # where it stops, it stops clear of the box

    def no_model(*a, **kw):
        raise AssertionError("an unreachable grasp was simulated")
    monkeypatch.setattr(gr, "_grasp_model", no_model)
    (v,) = jd.judge_grasps([scene], [(0.0, 0.0)], device="cpu")
    assert v["reason"] == "unreachable" and not v["success"] and not v["held"]
    assert v["reach"] == "unreachable" and v["towels_lifted"] == 0 and v["in_hand_at_hold_end"] == 0


def test_unreachable_and_simulated_grasps_share_one_call():
    # One unreachable grasp and one on a plain fold in one call: only the second is in the model; each
    # grasp's snapshots are its own scene's particles.
    pytest.importorskip("newton")
    tall, _ = _beside_box(0.06, edge=-0.015, n=9, size=0.2)
    free, _ = _beside_box(0.06, edge=-0.015, n=9, size=0.2)
    free = ClothScene(free.towels)  # the same cloth, no box
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.02, t_close=0.02, t_lift=0.02, t_hold=0.0)
    res = gr.run_grasps([tall, free], [(0.0, 0.0), (0.0, 0.0)], g, device="cpu", substeps=1)
    assert [p["reach"] for p in res["grasps"]] == ["unreachable", "as given"]
    for k in res["snapshots"]:
        np.testing.assert_allclose(res["snapshots"][k][0], tall.towel.vertices, atol=1e-6)
    np.testing.assert_allclose(res["snapshots"]["start"][1], free.towel.vertices, atol=1e-6)
    assert np.all(np.isfinite(res["snapshots"]["hold"][1]))


@pytest.mark.parametrize("hand", gr.HANDS)
@pytest.mark.parametrize("tilt", [0.0, math.radians(10)])
def test_grasps_away_from_obstacles_keep_their_pose_and_floor(hand, tilt):
    # On a flat towel on the table (a box 20 cm away) the plan is the pose as given, its lowest
    # fingertip one cloth thickness + 1 mm above the table, as without the reach rule.
    towel = heightfield_state(lambda x, y: 0.0025 + 0 * x, size=(0.3, 0.3), grid_shape=(16, 16))
    scene = ClothScene((towel,), (Obstacle("box", (0.25, 0.0), (0.1, 0.1, 0.05)),))
    g = gr.Gripper(hand=hand)
    pose = gr.HandPose(0.0, 0.0, rotation=0.4, tilt=tilt, tilt_azimuth=1.0)
    plan, floor = _plan(scene, g, pose)
    assert plan["reach"] == "as given" and plan["pose"] == pose and plan["reach_gap"] == pytest.approx(0, abs=1e-12)
    lowest = min(gr._lowest_tip(g, pose, g.opening / 2), gr._lowest_tip(g, pose, g.closed_radius))
    assert plan["tip_grip"] + lowest == pytest.approx(floor)
    assert plan["support"] == 0.0
    same, _ = _plan(scene, dataclasses.replace(g, reach_tilt=None), pose)
    assert same["tip_grip"] == plan["tip_grip"] and same["pose"] == plan["pose"]


def test_reach_settings_are_checked():
    for bad in (-0.1, math.radians(45), float("nan")):
        with pytest.raises(ValueError, match="reach_tilt must be None or in"):
            gr.Gripper(reach_tilt=bad)
    for bad in (-1e-3, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="reach_tolerance must be a finite length"):
            gr.Gripper(reach_tolerance=bad)


def test_a_tilt_perturbation_leans_the_replanned_axis_further():
    p = gr.HandPose(0.0, 0.0, rotation=0.3, tilt=math.radians(20), tilt_azimuth=0.0)
    tilted = dict(jd.perturbations(p, shift=0, tilt_deg=10, yaw_deg=0))
    assert math.degrees(tilted["tilt +x"].tilt) == pytest.approx(30)
    assert math.degrees(tilted["tilt -x"].tilt) == pytest.approx(10)
    for name, q in tilted.items():
        if name != "nominal":
            angle = math.degrees(math.acos(np.clip(q.frame()[:, 2] @ p.frame()[:, 2], -1, 1)))
            assert angle == pytest.approx(10) and q.rotation == p.rotation


def test_stability_perturbs_the_replanned_approach(monkeypatch):
    # A fold beside a box (9 x 9 towel, a quick path): the nominal grasp is replanned, and its shifts
    # and yaws are of the replanned pose, not of the vertical one asked for. Each grasp is planned once
    # (the nominal one's plan is the one simulated).
    pytest.importorskip("newton")
    scene, _ = _beside_box(0.03, n=9, size=0.2)
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.02, t_close=0.02, t_lift=0.02, t_hold=0.0)
    plan, _ = _plan(scene, g)
    assert plan["reach"] == "replanned"
    want = plan["pose"]
    planned = []

    def counted(scene, g, p, *a):
        planned.append(p)
        return rc._reach(scene, g, p, *a)
    monkeypatch.setattr(gr, "_reach", counted)
    rep = jd.stability([scene], [(0.0, 0.0)], gripper=g, device="cpu", substeps=1, tilt_deg=0)
    assert len(planned) == rep["grasps"] == 7 and planned[0] == gr.HandPose(0.0, 0.0)
    (row,) = rep["points"]
    nominal = row["nominal"]
    assert nominal["reach"] == "replanned" and nominal["requested"] == [0.0, 0.0, 0.0, 0.0, 0.0]
    assert [nominal["rotation"], nominal["tilt"], nominal["tilt_azimuth"]] == [want.rotation, want.tilt, want.tilt_azimuth]
    for p in row["perturbed"]:
        x, y, rotation, tilt, azimuth = p["pose"]
        if p["reach"] != "as given":
            continue  # a perturbed pose an obstacle blocks is planned anew
        if p["name"].startswith("shift"):
            assert math.hypot(x, y) == pytest.approx(0.002) and (rotation, tilt) == (want.rotation, want.tilt)
        else:
            assert abs(rotation - want.rotation) == pytest.approx(math.radians(10)) and tilt == want.tilt
    assert sum(p["reach"] == "as given" for p in row["perturbed"]) >= 3


def test_a_blocked_tilted_request_tries_its_own_axis_at_every_yaw_first():
    """The candidates of a tilted request keep its axis at each turn (a stability tilt that an obstacle
    blocks is not snapped to the vertical), then the upright axis, then the leans from the vertical."""
    g = gr.Gripper()
    p = gr.HandPose(0.01, -0.02, 0.3, math.radians(10), 1.0)
    cands = rc._reach_candidates(g, p)
    own = [c for c in cands if (c.tilt, c.tilt_azimuth) == (p.tilt, p.tilt_azimuth)]
    assert len(own) == rc._REACH_YAWS and own[0] == p and cands[:len(own)] == own
    assert sum(c.tilt == 0 for c in cands) == rc._REACH_YAWS
    assert all((c.x, c.y) == (p.x, p.y) and c.tilt <= g.reach_tilt + 1e-12 for c in cands)
    upright = rc._reach_candidates(g, gr.HandPose(0.0, 0.0))
    assert len(upright) == len(cands) - rc._REACH_YAWS  # an upright request's own axis is the vertical

"""The physics judge (cloth/judge.py) and the hands of cloth/gripper.py."""
import dataclasses
import math

import numpy as np
import pytest

from wrinkle_jax._src.cloth import gripper as gr
from wrinkle_jax._src.cloth import judge as jd
from wrinkle_jax._src.cloth.scene import ClothScene, Obstacle
from wrinkle_jax._src.cloth.state import heightfield_state


def _flat(n=8, size=0.2, z=0.0025, scene_id="flat"):
    return heightfield_state(lambda x, y: z + 0 * x, size=(size, size), grid_shape=(n, n), scene_id=scene_id)


def test_layers_are_groups_far_apart_in_the_rest_grid():
    rest = jd._rest_grid((24, 24), 0.4)
    cell = 0.4 / 23
    # a patch of neighbouring particles (a fold's crest gathered by the fingers) is one layer
    patch = (np.abs(rest[:, 0] - 0.2) < 2.5 * cell) & (np.abs(rest[:, 1] - 0.2) < 1.5 * cell)
    assert jd._layers(rest[patch], 0.03) == 1
    # the same patch and its mirror image across a hinge 8 cm away (a flat two-layer fold): two
    mirror = (np.abs(rest[:, 0] - 0.36) < 1.5 * cell) & (np.abs(rest[:, 1] - 0.2) < 1.5 * cell)
    assert jd._layers(rest[patch | mirror], 0.03) == 2
    assert jd._layers(rest[:0], 0.03) == 0


def _synthetic_verdict(raise_in_hand):
    """The verdict of a grasp whose snapshots are made by hand: two flat 8 x 8 towels of 20 cm, one on
    the other, at the origin; `raise_in_hand(towel index, start positions, the closed hand's tip height)`
    gives each towel's positions at the end of the lift and of the hold."""
    towels = [_flat(scene_id=f"t{k}", z=0.0025 + 0.005 * k) for k in range(2)]
    scene = ClothScene(tuple(towels))
    g = gr.Gripper()
    cfg = gr._grasp_config(towels[0], None, None)
    (plan,) = gr._plan([scene], [gr.HandPose(0.0, 0.0)], g, cfg)
    plan["towels"] = [(0, 64), (64, 128)]
    start = [t.vertices.astype(np.float64) for t in towels]
    hold = np.concatenate([raise_in_hand(k, q.copy(), plan["tip_grip"] + g.lift) for k, q in enumerate(start)])
    snaps = {"start": [np.concatenate(start)], "lift": [hold], "hold": [hold]}
    return jd._verdict(scene, plan, snaps, 0, g, jd.JudgeCriteria(), cfg)


def _up(which, corner=False):
    """Raise the 4 central particles of the towels `which` into the closed hand (and, with `corner`,
    three particles of the first towel's corner, far from them in the rest grid: a second layer)."""
    def f(k, q, tip):
        if k in which:
            q[np.hypot(q[:, 0], q[:, 1]) < 0.021, 2] = tip + 0.01
            if corner:
                q[[0, 1, 8]] = [[0.004, 0.0, tip + 0.01], [0.0, 0.004, tip + 0.01], [0.004, 0.004, tip + 0.02]]
        return q
    return f


def test_verdict_counts_towels_and_layers_in_the_hand():
    one = _synthetic_verdict(_up((1,)))
    assert one["success"] and one["held"] and one["towel"] == 1 and one["towels_lifted"] == 1, one
    assert one["layers_pinched"] == 1 and one["in_hand_at_hold_end"] == 4
    two = _synthetic_verdict(_up((0, 1)))  # the top towel and the one under it
    assert not two["success"] and two["towels_lifted"] == 2 and two["layers_pinched"] == 2
    layered = _synthetic_verdict(_up((0,), corner=True))
    assert not layered["success"] and layered["towels_lifted"] == 1 and layered["layers_pinched"] == 2
    none = _synthetic_verdict(_up(()))
    assert not none["success"] and not none["held"] and none["towels_lifted"] == 0


def test_perturbations_move_the_point_tilt_and_turn_the_hand():
    ps = jd.perturbations((0.1, -0.05), shift=0.002, tilt_deg=10, yaw_deg=10)
    names = [n for n, _ in ps]
    assert names[0] == "nominal" and len(ps) == 11 and len(set(names)) == 11
    nominal = ps[0][1]
    for name, p in ps[1:]:
        moved = math.hypot(p.x - nominal.x, p.y - nominal.y)
        axis = p.frame()[:, 2]
        tilt = math.degrees(math.acos(axis[2]))
        if name.startswith("shift"):
            assert moved == pytest.approx(0.002) and tilt == pytest.approx(0, abs=1e-9)
        elif name.startswith("tilt"):
            assert moved == 0 and tilt == pytest.approx(10)
            # the axis leans towards the named direction
            want = {"+x": (1, 0), "+y": (0, 1), "-x": (-1, 0), "-y": (0, -1)}[name.split()[1]]
            assert np.dot(axis[:2], want) == pytest.approx(math.sin(math.radians(10)))
        else:
            assert moved == 0 and abs(p.rotation - nominal.rotation) == pytest.approx(math.radians(10))
    assert [n for n, _ in jd.perturbations((0, 0), shift=0, tilt_deg=10, yaw_deg=0)][1:] == [
        "tilt +x", "tilt +y", "tilt -x", "tilt -y"]


@pytest.mark.parametrize("hand", gr.HANDS)
def test_fingertips_stop_above_the_support_under_the_hand(hand):
    # A towel lying on a 5 cm box: the hand stops one cloth thickness + 1 mm above the box top under
    # its fingers, not above the table; tilted, its lowest fingertip does.
    box = Obstacle("box", (0.0, 0.0), (0.3, 0.3, 0.05))
    towel = _flat(z=0.0525)
    scene = ClothScene((towel,), (box,))
    g = gr.Gripper(hand=hand)
    cfg = gr._grasp_config(towel, None, None)
    floor = 2 * cfg.particle_radius + g.tip_clearance
    for tilt in (0.0, math.radians(10)):
        pose = gr.HandPose(0.0, 0.0, tilt=tilt, tilt_azimuth=0.3)
        (plan,) = gr._plan([scene], [pose], g, cfg)
        assert plan["support"] == pytest.approx(0.05)
        lowest = min(gr._lowest_tip(g, pose, g.opening / 2), gr._lowest_tip(g, pose, g.closed_radius))
        assert (lowest < -0.003) == (tilt > 0)  # a tilted hand's far fingertip hangs lower
        assert plan["tip_grip"] + lowest == pytest.approx(0.05 + floor)
    # off the box, on the table beside it, the table is the support
    (plan,) = gr._plan([scene], [gr.HandPose(0.3, 0.3)], g, cfg)
    assert plan["support"] == 0.0


def test_judge_and_gripper_errors():
    flat = _flat()
    with pytest.raises(ValueError, match="hand must be one of"):
        jd.judge_grasps([flat], [(0, 0)], hand="suction")
    with pytest.raises(ValueError, match="Gripper.hand"):
        gr.Gripper(hand="suction")
    with pytest.raises(ValueError, match="one point per scene"):
        gr._check_scenes([flat, flat], [(0, 0)], gr.Gripper())
    with pytest.raises(ValueError, match="one grid shape"):
        gr._check_scenes([flat, _flat(n=10)], [(0, 0), (0, 0)], gr.Gripper())
    with pytest.raises(ValueError, match="finite"):
        gr._check_scenes([flat], [(float("nan"), 0)], gr.Gripper())
    with pytest.raises(ValueError, match="tilt"):
        gr.Gripper(tilt=1.0)
    with pytest.raises(ValueError, match="one point per scene"):
        jd.stability([flat], [(0, 0), (1, 1)])


def _fold(n, size, fold_x, scene_id="fold"):
    from wrinkle_jax._src.cloth.cases import folded_state

    return folded_state(lambda x, y: 0.0025 + 0 * x, fold_x=fold_x, loop_radius=0.01, size=(size, size),
                        grid_shape=(n, n), scene_id=scene_id)


def _draped(n, size=0.4, x0=-0.069, edge=0.05, base=0.0025, thick=0.005, loop=0.01, scene_id="draped"):
    """A towel lying over another's fold (`folded_state(fold_x=edge, loop_radius=loop)`): flat on its flap
    from x0, round the loop's outside one cloth thickness away, down its far side and on along the table."""
    from wrinkle_jax._src.cloth.state import ClothState

    top, r, cz = base + 2 * loop + thick, loop + thick, base + loop
    s = np.linspace(0.0, size, n)  # arc length along the towel's columns
    a1 = edge - x0
    a2, a3 = a1 + np.pi / 2 * r, a1 + np.pi / 2 * r + (cz - base)
    x = np.where(s < a1, x0 + s, np.where(s < a2, edge + r * np.sin((s - a1) / r),
                                          np.where(s < a3, edge + r, edge + r + s - a3)))
    z = np.where(s < a1, top, np.where(s < a2, cz + r * np.cos((s - a1) / r), np.where(s < a3, cz - (s - a2), base)))
    y = np.linspace(-size / 2, size / 2, n)
    v = np.stack([np.broadcast_to(x, (n, n)), np.broadcast_to(y[:, None], (n, n)), np.broadcast_to(z, (n, n))], -1)
    return ClothState(v.reshape(-1, 3), (n, n), config={"kind": "draped", "size": [size, size]}, scene_id=scene_id)


def test_judge_lifts_one_fold_takes_the_top_towel_of_a_pile_and_fails_cloth_on_a_box():
    # Real newton grasps, three of them in one model, on 16 x 16 towels of 30 cm (the stored sets' 24 x
    # 24 of 40 cm have 1.7 cm cells, these 2 cm) and a quicker path than the judge's (0.15 + 0.2 + 0.3
    # s, a 0.2 s hold: steps are the cost; benchmarks/judge_check.py runs the 1 s hold, which
    # this coarse fold does not survive, docs/judge.md). A hand on a 2 cm fold's loop
    # carries one layer of one towel clear; with a second towel draped over the fold it takes that top
    # towel alone (towels and layers counted per towel: test_verdict_counts_towels_and_layers_in_the_hand);
    # on cloth lying flat on a box it stops above the box and closes on nothing, and the box holds
    # the cloth up (it is in the model).
    pytest.importorskip("newton")
    n, size = 16, 0.3
    fold = _fold(n, size, 0.05)
    other = _draped(n, size, x0=-0.02)
    box = Obstacle("box", (0.0, 0.0), (0.36, 0.36, 0.04))
    on_box = _flat(n=n, size=size, z=0.0425, scene_id="on_box")
    scenes = [ClothScene((fold,)), ClothScene((fold, other), family="pile"), ClothScene((on_box,), (box,))]
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.15, t_close=0.2, t_lift=0.3, t_hold=0.2)
    verdicts = jd.judge_grasps(scenes, [(0.055, 0.0), (0.055, 0.0), (0.0, 0.0)], gripper=g, device="cpu",
                               substeps=4)
    one, two, flat = verdicts
    assert all(v["finite"] for v in (one, two, flat))
    assert one["success"] and one["held"] and one["towels_lifted"] == 1 and one["layers_pinched"] == 1
    assert one["off_table_share_at_hold"] > 0.3  # the held towel hangs from the hand
    assert two["success"] and two["towel"] == 1 and two["towels_lifted"] == 1 and two["layers_pinched"] == 1
    assert two["towels"][0]["lifted_share_hold"] == 0 and two["towels"][0]["in_hand"] == 0
    assert not flat["success"] and flat["towels_lifted"] == 0 and flat["in_hand_at_hold_end"] == 0
    assert flat["tip_grip"] > 0.04 and flat["towels"][0]["below_support_share"] == 0.0  # still on the box

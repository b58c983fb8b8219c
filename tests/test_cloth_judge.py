"""The physics judge (cloth/judge.py) and the hands of cloth/gripper.py."""
import dataclasses
import math

import numpy as np
import pytest

from wrinkle_jax._src.cloth import gripper as gr
from wrinkle_jax._src.cloth import judge as jd
from wrinkle_jax._src.cloth.cases import draped_state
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

    def diagonal(k, q, tip):  # two diagonal grid neighbours (2.9 cm cells: 4 cm apart, over layer_link)
        if k == 0:
            q[[27, 36], 2] = tip + 0.01
        return q
    diag = _synthetic_verdict(diagonal)
    assert diag["in_hand_at_hold_end"] == 2 and diag["layers_pinched"] == 1 and diag["success"], diag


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
    for bad in (0.0, -1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="hold_friction_epsilon must be None or a finite speed > 0"):
            gr.Gripper(hold_friction_epsilon=bad)
        with pytest.raises(ValueError, match="Gripper.friction_epsilon must be None or a finite speed > 0"):
            gr.Gripper(friction_epsilon=bad)
    stiff = _flat(scene_id="stiff")
    stiff = dataclasses.replace(stiff, config={**stiff.config, "bending_rigidity": 1e-4})
    with pytest.raises(ValueError, match=r"one material: the towels' configs differ in \['bending_rigidity'\]"):
        gr._check_scenes([flat, stiff], [(0, 0), (0, 0)], gr.Gripper())
    with pytest.raises(ValueError, match="one point per scene"):
        jd.stability([flat], [(0, 0), (1, 1)])


def _fold(n, size, fold_x, scene_id="fold"):
    """A 2 cm fold (loop radius 1 cm) at x = fold_x; n and size: a side, or (rows, cols) and (x, y)."""
    from wrinkle_jax._src.cloth.cases import folded_state

    grid, extent = ((n, n) if np.isscalar(n) else n), ((size, size) if np.isscalar(size) else size)
    return folded_state(lambda x, y: 0.0025 + 0 * x, fold_x=fold_x, loop_radius=0.01, size=extent,
                        grid_shape=grid, scene_id=scene_id)


def test_judge_lifts_one_fold_takes_the_top_towel_of_a_pile_and_fails_cloth_on_a_box():
    # Real newton grasps, in two models, on 16 x 16 towels of 30 cm (the stored sets' 24 x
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
    other = draped_state(n, size, x0=-0.02)
    box = Obstacle("box", (0.0, 0.0), (0.36, 0.36, 0.04))
    on_box = _flat(n=n, size=size, z=0.0425, scene_id="on_box")
    # The lone fold in its own model: its lifted share sits near the hold's threshold, where rounding
    # that differs with the model's other grasps decides it (0.168 alone, 0.176 beside the pile; success
    # or dropped beside both); the two others share one model.
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.15, t_close=0.2, t_lift=0.3, t_hold=0.2)
    (one,) = jd.judge_grasps([ClothScene((fold,))], [(0.055, 0.0)], gripper=g, device="cpu", substeps=4)
    two, flat = jd.judge_grasps([ClothScene((fold, other), family="pile"), ClothScene((on_box,), (box,))],
                                [(0.055, 0.0), (0.0, 0.0)], gripper=g, device="cpu", substeps=4)
    assert all(v["finite"] for v in (one, two, flat))
    assert one["success"] and one["held"] and one["towels_lifted"] == 1 and one["layers_pinched"] == 1
    assert one["off_table_share_at_hold"] > 0.3  # the held towel hangs from the hand
    assert two["success"] and two["towel"] == 1 and two["towels_lifted"] == 1 and two["layers_pinched"] == 1
    assert two["towels"][0]["lifted_share_hold"] == 0 and two["towels"][0]["in_hand"] == 0
    assert not flat["success"] and flat["towels_lifted"] == 0 and flat["in_hand_at_hold_end"] == 0
    assert flat["tip_grip"] > 0.04 and flat["towels"][0]["below_support_share"] == 0.0  # still on the box


def _rectangle_scene():
    """Two 12 x 8 towels (22 x 14 cm, 2 cm cells, 12 columns along x): a 2 cm fold at x = 2 cm (9 cm of
    cloth beyond it; with 7 cm the hand closes on nothing, as on a 12 x 12 towel) and, clear of the
    hand, a flat one beside it."""
    fold = _fold((8, 12), (0.22, 0.14), 0.02, scene_id="rect_fold")
    flat = heightfield_state(lambda x, y: 0.0025 + 0 * x, size=(0.22, 0.14), grid_shape=(8, 12), scene_id="rect_flat")
    flat = dataclasses.replace(flat, vertices=flat.vertices + np.float32([0.0, 0.2, 0.0]))
    return ClothScene((fold, flat))


@pytest.fixture(scope="module")
def rectangle_grasp():
    """A real newton grasp (the judge's hand on a quick path) on the fold of `_rectangle_scene`, with the
    solver's friction_epsilon recorded at every step and the progress events of run_grasps."""
    pytest.importorskip("newton")
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.15, t_close=0.2, t_lift=0.3, t_hold=0.2)
    seen, real = [], gr._grasp_model

    def spied(*a, **kw):
        model, solver = real(*a, **kw)
        step = solver.step

        def recorded(*args):
            seen.append(solver.friction_epsilon)
            return step(*args)
        solver.step = recorded
        return model, solver

    scene = _rectangle_scene()
    events = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(gr, "_grasp_model", spied)
        res = gr.run_grasps([scene], [(0.025, 0.0)], g, device="cpu", substeps=4, progress=events.append)
    return g, scene, res, seen, events


def test_rectangular_towels_get_their_own_grid_and_particle_ranges(rectangle_grasp):
    g, scene, res, _, _ = rectangle_grasp
    cfg = res["config"]
    assert cfg.grid_shape == (8, 12) and cfg.extent == pytest.approx((0.22, 0.14))
    (plan,) = res["grasps"]
    assert plan["towels"] == [(0, 96), (96, 192)]
    start = res["snapshots"]["start"][0]
    assert start.shape == (192, 3)
    for (a, b), towel in zip(plan["towels"], scene.towels):  # each towel's particles, row-major, in order
        np.testing.assert_allclose(start[a:b], towel.vertices, atol=1e-6)
    v = jd._verdict(scene, plan, res["snapshots"], 0, g, jd.JudgeCriteria(), cfg)
    assert v["finite"] and v["held"] and v["success"], v
    assert v["towel"] == 0 and v["towels_lifted"] == 1 and v["layers_pinched"] == 1
    assert v["towels"][1]["lifted_share_hold"] == 0 and v["towels"][1]["in_hand"] == 0
    rest = np.array(v["towels"][0]["in_hand_rest_xy"])  # the pinched cloth: the fold's loop, rest x 0.13-0.16
    assert len(rest) and np.all((rest[:, 0] > 0.10) & (rest[:, 0] < 0.19)), rest
    assert np.all(rest[:, 1] <= 0.14) and np.all(rest[:, 1] >= 0)


def test_hold_friction_smoothing_is_switched_in_once_the_hand_is_closed(rectangle_grasp):
    # The scene came to rest under the towel's friction smoothing (1 cm/s): the hand descends and closes
    # under it, and only the lift and the hold run at the hand's 1 mm/s (JUDGE_GRIPPER).
    g, _, res, seen, _ = rectangle_grasp
    cfg = res["config"]
    dt = 1.0 / (cfg.fps * cfg.substeps)
    assert cfg.friction_epsilon == 1e-2 and g.hold_friction_epsilon == 1e-3
    assert len(seen) == round(g.duration / dt)
    closed = g.t_descend + g.t_close
    step_start = np.arange(len(seen)) * dt
    seen = np.array(seen)
    assert np.all(seen[step_start < closed - dt / 2] == cfg.friction_epsilon)
    assert np.all(seen[step_start > closed - dt / 2] == g.hold_friction_epsilon)


def test_progress_reports_the_model_the_first_step_and_each_phase(rectangle_grasp, capsys):
    # the progress callback (evaluate_families --verbose prints it): the model once, the first step, then
    # one event per phase of the path, in order, whose steps add up to the simulated ones
    g, _, res, seen, events = rectangle_grasp
    cfg = res["config"]
    assert [e["event"] for e in events] == ["model", "first_step"] + ["phase"] * 4
    model = events[0]
    assert model["grasps"] == 1 and model["unreachable"] == 0 and model["particles"] == 192
    assert set(model["parts"]) == {"builder", "finalize", "filters", "solver"}
    assert 0 < sum(model["parts"].values()) <= model["seconds"]
    phases = events[2:]
    assert [e["phase"] for e in phases] == ["descend", "close", "lift", "hold"]
    assert sum(e["steps"] for e in phases) == len(seen)
    for e, t in zip(phases, (g.t_descend, g.t_close, g.t_lift, g.t_hold)):
        assert e["frames"] == pytest.approx(t * cfg.fps) and e["steps"] == round(t * cfg.fps) * cfg.substeps
        assert e["seconds"] > 0
    assert [e["first_step"] for e in phases] == [True, False, False, False]
    assert all(a["elapsed"] < b["elapsed"] for a, b in zip(phases, phases[1:]))
    for e in events:  # verbose=True prints the same events, one line each
        gr.print_progress(e)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(events) and "192 particles" in lines[0] and lines[-1].startswith("grasp hold: 12 frames")

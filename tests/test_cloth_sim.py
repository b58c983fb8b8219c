"""Cloth simulation (newton VBD) on a small towel, the seeded start poses, and the stored scene set."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wrinkle_jax._src.cloth import sceneset
from wrinkle_jax._src.cloth.sim import TowelConfig, flat_towel, fold, initial_pose
from wrinkle_jax._src.cloth import state as state_mod
from wrinkle_jax._src.cloth.state import ClothState, load_states, save_states
from wrinkle_jax._src.cloth.sim import ADDED_LATER

SMALL = TowelConfig(particles=12, max_frames=12, min_frames=12, substeps=2, iterations=3)


def test_fold_in_half_is_analytic():
    cfg = TowelConfig(particles=9, size=0.4)
    p = flat_towel(cfg)
    gap = 0.02
    out = fold(p, (0.0, 0.0), (1.0, 0.0), gap)
    r = gap / 2
    x = p[:, 0]
    flat = x <= 0
    np.testing.assert_allclose(out[flat], p[flat])
    beyond = x > np.pi * r
    # past the hinge the sheet lies flat, gap above the table, mirrored back by (x - pi r)
    np.testing.assert_allclose(out[beyond, 2], gap, atol=1e-12)
    np.testing.assert_allclose(out[beyond, 0], -(x[beyond] - np.pi * r), atol=1e-12)
    np.testing.assert_allclose(out[:, 1], p[:, 1])


def test_initial_pose_is_seeded_and_above_table():
    cfg = TowelConfig()
    a, info_a = initial_pose(5, cfg)
    b, info_b = initial_pose(5, cfg)
    c, _ = initial_pose(6, cfg)
    np.testing.assert_array_equal(a, b)
    assert info_a == info_b
    assert not np.allclose(a, c)
    assert np.all(np.isfinite(a))
    assert a[:, 2].min() >= cfg.particle_radius - 1e-12
    assert 1 <= len(info_a["folds"]) <= 2


def _edge_ratios(pose, cfg):
    n = cfg.particles
    g = pose.reshape(n, n, 3)
    e = np.concatenate([np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel(),
                        np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel()])
    return e / cfg.cell


@pytest.mark.parametrize("seed", range(6))
def test_one_fold_without_pushing_keeps_edge_lengths(seed):
    # One fold alone is an isometry away from the hinge; across the hinge an edge becomes a chord of the
    # wrap (radius >= 4 mm against a 8.5 mm cell), never longer than the cell.
    cfg = TowelConfig(folds=(1,), compression=(1.0, 1.0))
    r = _edge_ratios(initial_pose(seed, cfg)[0], cfg)
    assert r.max() <= 1.0 + 1e-9
    assert r.min() > 0.8


def test_release_pose_strain_is_bounded():
    # The second fold wraps a stack whose height varies across the first hinge, and the random buckles
    # add slope: the release pose is strained (measured: edges 0.18 to 4.3 cells over 20 seeds), which
    # the solver relaxes to rest length while settling (test_small_towel_falls_and_ends_above_table).
    cfg = TowelConfig()
    r = np.concatenate([_edge_ratios(initial_pose(s, cfg)[0], cfg) for s in range(20)])
    assert r.min() > 0.1 and r.max() < 5.0
    assert np.median(r) < 1.2


@pytest.fixture(scope="module")
def small_sim():
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.sim import DropSimulator
    return DropSimulator(2, SMALL, device="cpu")


@pytest.fixture(scope="module")
def small_drop(small_sim):
    sim = small_sim
    first = sim.run([3, 4])
    again = sim.run([3])  # the simulator resets positions and velocities between batches
    return first, again


def test_small_towel_falls_and_ends_above_table(small_drop):
    first, _ = small_drop
    for st in first:
        start, _ = initial_pose(st.seed, SMALL)
        v = st.vertices
        assert np.all(np.isfinite(v))
        assert v[:, 2].min() >= 0.0, "a particle ended under the table"
        assert v[:, 2].mean() < start[:, 2].mean() - 0.005, "the towel did not fall"
        assert st.grid_shape == (12, 12)
        assert st.config["sim"]["frames"] == SMALL.max_frames
        # net motion of the last rest_frames frames: the towel is still falling after SMALL's 12 frames,
        # so it is large, and bounded by the motion since the start
        sim = st.config["sim"]
        assert sim["net_motion_frames"] == SMALL.rest_frames
        assert 0.005 < sim["net_motion_m"] <= np.linalg.norm(v - start, axis=1).max() + 0.05
        # the cloth holds together: neighbouring particles stay about a cell apart
        g = st.grid
        d = np.linalg.norm(np.diff(g, axis=1), axis=-1)
        assert d.max() < 1.5 * SMALL.cell


def test_simulator_reuse_resets(small_drop):
    """A re-used simulator starts each batch afresh, and a towel's path does not depend on its batch-mates:
    seed 3 in slot 0 beside seed 4, then beside a spare copy of itself, bit for bit. (In another slot it
    would differ by rounding: other coordinates on the shared table, docs/scenes.md.)"""
    first, again = small_drop
    np.testing.assert_array_equal(again[0].vertices, first[0].vertices)


def test_resume_goes_on_from_stored_states(small_sim, small_drop):
    """resume restarts stored towels at zero velocity (benchmarks/settle_check.py): frame 0 is the
    stored state, and the towel goes on from there (SMALL's 12 frames leave it in the air: it falls
    on from rest, slowly at first)."""
    first, _ = small_drop
    q, speed = small_sim.resume(first[:1], 6)
    assert q.shape == (7, 1, SMALL.particles ** 2, 3) and speed.shape == (7, 1)
    np.testing.assert_array_equal(q[0, 0], first[0].vertices)
    assert np.all(np.isfinite(q))
    assert speed[0, 0] == 0 and np.all(speed[1:] > 0)
    z = q[:, 0, :, 2].mean(axis=1)
    assert np.all(np.diff(z) < 0), z  # falling
    drop = z[0] - z
    assert drop[1] < drop[6] / 6, drop  # from rest: accelerating, not a jump
    again, _ = small_sim.resume(first, 2)  # both slots, and the simulator is re-usable
    assert again.shape == (3, 2, SMALL.particles ** 2, 3)
    np.testing.assert_array_equal(again[0, 1], first[1].vertices)
    wrong = ClothState(np.zeros((16, 3), np.float32), (4, 4), seed=0, config={}, scene_id="x")
    with pytest.raises(ValueError, match="16 vertices"):
        small_sim.resume([wrong], 1)
    with pytest.raises(ValueError, match="1 to 2 states"):
        small_sim.resume(first * 2, 1)
    with pytest.raises(ValueError, match="whole number of frames"):
        small_sim.resume(first, -1)


def test_settle_goes_on_from_stored_states_until_rest(small_sim, small_drop):
    """settle: stored towels go on (as resume does) until at rest by the simulator's rules; each keeps
    its seed, id and drop record, and gains a `settle` record with the fields that differ."""
    first, _ = small_drop
    sim = small_sim
    base = sim.cfg
    try:
        # rules that cannot hold: the towels (in the air after SMALL's 12 frames) fall for max_frames,
        # exactly as resume moves them
        sim.cfg = dataclasses.replace(base, rest_speed=0.0, rest_motion=0.0, max_frames=8, min_frames=1)
        out = sim.settle(first)
        q, _ = sim.resume(first, 8)
        for i, (a, st) in enumerate(zip(out, first)):
            want = q[-1, i].copy()
            want[:, :2] -= want[:, :2].mean(0)
            np.testing.assert_allclose(a.vertices, want, atol=1e-6)
            assert (a.seed, a.scene_id, a.grid_shape) == (st.seed, st.scene_id, st.grid_shape)
            assert a.config["sim"] == st.config["sim"] and a.config["pose"] == st.config["pose"]
            rec = a.config["settle"]
            assert rec["frames"] == rec["batch_frames"] == 8 and not rec["at_rest"]
            assert rec["overrides"] == {"rest_speed": 0.0, "rest_motion": 0.0, "max_frames": 8, "min_frames": 1}
        # a rule that holds at once: kept at the first full window (rest_frames + 1 frames)
        sim.cfg = dataclasses.replace(base, rest_motion=1.0, max_frames=30, min_frames=1)
        rec = sim.settle(first[:1])[0].config["settle"]
        assert rec["frames"] == base.rest_frames + 1 and rec["at_rest_motion"]
    finally:
        sim.cfg = base
    with pytest.raises(ValueError, match="vertices"):
        sim.settle([ClothState(np.zeros((9, 3), np.float32), (3, 3), seed=0, config={}, scene_id="x")])


def test_run_stops_by_net_motion():
    """The net-motion rest rule: a run stops once 99 % of the particles moved less than `rest_motion` over
    the last `rest_frames` frames (here a 1 m bound, which the first full window after min_frames meets), and with
    the rule off (0) and the speed rule unreachable (rest_speed 0) it goes on to max_frames."""
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.sim import DropSimulator

    cfg = dataclasses.replace(SMALL, max_frames=16, min_frames=12, rest_speed=0.0, rest_motion=1.0)
    sim = DropSimulator(1, cfg, device="cpu")
    rec = sim.run([3])[0].config["sim"]
    assert rec["frames"] == cfg.min_frames
    assert rec["at_rest"] and rec["at_rest_motion"] and not rec["at_rest_speed"]
    assert 0 < rec["net_motion_p99_m"] <= rec["net_motion_m"] < cfg.rest_motion
    sim.cfg = dataclasses.replace(cfg, rest_motion=0.0)  # run-time fields only; the model is the same
    rec = sim.run([3])[0].config["sim"]
    assert rec["frames"] == cfg.max_frames
    assert not (rec["at_rest"] or rec["at_rest_motion"] or rec["at_rest_speed"])


def test_each_towel_is_kept_when_it_comes_to_rest(monkeypatch):
    """take_at_rest: a towel laid flat on the table rests at once and is kept at min_frames, while the
    towel dropped beside it is still falling and runs on to max_frames; with take_at_rest off (the
    stored sets) both are kept at the batch's end."""
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth import sim as sim_mod

    cfg = dataclasses.replace(SMALL, max_frames=18, min_frames=12, rest_motion=0.0)  # the speed rule
    real = sim_mod.initial_pose

    def pose(seed, c):
        if seed == 0:
            flat = sim_mod.flat_towel(c)
            flat[:, 2] = c.particle_radius
            return flat, {"flat": True}
        return real(seed, c)

    monkeypatch.setattr(sim_mod, "initial_pose", pose)
    sim = sim_mod.DropSimulator(2, cfg, device="cpu")
    flat, dropped = (st.config["sim"] for st in sim.run([0, 3]))
    assert flat["at_rest_speed"] and flat["frames"] == cfg.min_frames
    assert not dropped["at_rest"] and dropped["frames"] == cfg.max_frames
    assert flat["batch_frames"] == dropped["batch_frames"] == cfg.max_frames
    assert len(flat["max_speed_every_10_frames"]) == 1 and len(dropped["max_speed_every_10_frames"]) == 1
    sim.cfg = dataclasses.replace(cfg, take_at_rest=False)
    flat, dropped = (st.config["sim"] for st in sim.run([0, 3]))
    assert flat["frames"] == dropped["frames"] == cfg.max_frames and flat["at_rest"]


def test_rest_by_motion_ignores_a_few_jumping_particles():
    from wrinkle_jax._src.cloth.sim import at_rest_by_motion

    cfg = TowelConfig()
    net = np.full((3, 48 * 48), 1e-4)    # every particle crept 0.1 mm in the last rest_frames frames
    net[1, :10] = 4e-3                   # towel 1: ten particles (0.4 %) jumped 4 mm, as the solver's do
    net[2, :100] = 1e-3                  # towel 2: a flap of 100 particles (4 %) sagged 1 mm
    np.testing.assert_array_equal(at_rest_by_motion(net, cfg), [True, True, False])
    strict = dataclasses.replace(cfg, rest_quantile=1.0)
    np.testing.assert_array_equal(at_rest_by_motion(net, strict), [True, False, False])
    off = dataclasses.replace(cfg, rest_motion=0.0)  # the stored sets' value: never at rest this way
    assert not at_rest_by_motion(np.zeros((1, 4)), off).any()


def test_config_from_older_records_takes_the_values_they_were_made_with():
    cfg = TowelConfig()
    assert TowelConfig.from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in cfg.to_dict().items() if k not in ADDED_LATER}
    back = TowelConfig.from_dict(old)
    assert back.rest_motion == 0.0 and cfg.rest_motion > 0  # made before the net-motion rule: off
    assert TowelConfig.from_dict(old, rest_motion=1e-3).rest_motion == 1e-3  # overrides win
    assert {k for k in cfg.to_dict() if getattr(back, k) != getattr(cfg, k)} <= set(ADDED_LATER)


def test_sim_states_round_trip(small_drop, tmp_path):
    first, _ = small_drop
    path = save_states(first, tmp_path / "s.npz")
    back = load_states(path)
    assert [s.scene_id for s in back] == [s.scene_id for s in first]
    for a, b in zip(first, back):
        np.testing.assert_allclose(b.vertices, a.vertices, atol=2e-4)
        assert b.config == a.config and b.seed == a.seed


def _towels(seed, n=3, rows=9, cols=11):
    """Towel-like states: a wavy sheet of about 40 cm at a random place on the table."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x, y = np.meshgrid(np.linspace(-0.2, 0.2, cols), np.linspace(-0.2, 0.2, rows))
        z = 0.03 * np.abs(np.sin(7 * x + rng.uniform(0, 6))) + rng.uniform(0, 1e-3, x.shape)
        v = np.stack([x, y, z], -1).reshape(-1, 3) + [rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0]
        out.append(ClothState(v + rng.normal(0, 1e-4, v.shape), (rows, cols), seed=int(seed * 10 + i),
                              scene_id=f"t{seed}-{i}"))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_saving_loaded_states_changes_no_bit(seed, tmp_path):
    first = load_states(save_states(_towels(seed), tmp_path / "a.npz"))
    again = load_states(save_states(first, tmp_path / "b.npz"))
    for a, b in zip(first, again):
        assert a.vertices.tobytes() == b.vertices.tobytes()
    with np.load(tmp_path / "a.npz") as fa, np.load(tmp_path / "b.npz") as fb:
        assert all(np.array_equal(fa[k], fb[k]) for k in ("offsets", "centre", "grid_shape", "meta"))


def test_resaving_the_stored_set_moves_only_towels_written_before_the_centre_grid(tmp_path):
    """p48s8 holds towels written before the centre grid (centres off it) and after: a re-save keeps the
    latter's bits, re-encodes the former once (within float16's half step at 0.25 m, 6.1e-5 m), and a
    second re-save changes no bit."""
    path = sceneset.scene_set_path("p48s8")
    with np.load(path) as f:
        centre = f["centre"].astype(np.float64)
    on_grid = np.all(centre / state_mod._CENTRE_STEP == np.round(centre / state_mod._CENTRE_STEP), axis=1)
    assert 0 < on_grid.sum() < len(on_grid)
    stored = load_states(path)
    once = load_states(save_states(stored, tmp_path / "once.npz"))
    twice = load_states(save_states(once, tmp_path / "twice.npz"))
    moved = np.array([np.abs(a.vertices - b.vertices).max() for a, b in zip(stored, once)])
    assert np.all(moved[on_grid] == 0) and moved[~on_grid].max() <= 2.0 ** -14
    assert all(a.vertices.tobytes() == b.vertices.tobytes() for a, b in zip(once, twice))


def test_merge_state_files_copies_stored_states(tmp_path):
    """Merging keeps every state's bits, also of a file whose centres are off the grid (files written
    before it), sorts by seed, and may write over one of its inputs."""
    old = _towels(7)
    verts = np.stack([s.vertices for s in old]).astype(np.float64)
    centre = verts.mean(axis=1).astype(np.float32)  # the earlier encoding: exact means
    meta = [{"seed": s.seed, "config": {}, "scene_id": s.scene_id} for s in old]
    state_mod.write_npz(tmp_path / "old.npz", (verts - centre[:, None]).astype(np.float16), centre, (9, 11), meta)
    save_states(_towels(3), tmp_path / "new.npz")
    before = {s.scene_id: s.vertices.tobytes() for p in ("old", "new") for s in load_states(tmp_path / f"{p}.npz")}
    state_mod.merge_state_files([tmp_path / "old.npz", tmp_path / "new.npz"], tmp_path / "old.npz")
    merged = load_states(tmp_path / "old.npz")
    assert [s.seed for s in merged] == sorted(s.seed for s in merged) and len(merged) == 6
    assert {s.scene_id: s.vertices.tobytes() for s in merged} == before
    save_states([ClothState(np.zeros((4, 3)), (2, 2))], tmp_path / "small.npz")
    with pytest.raises(ValueError, match="grid_shape"):
        state_mod.merge_state_files([tmp_path / "small.npz", tmp_path / "new.npz"], tmp_path / "x.npz")


def _assert_same_record(got, stored, path="pose"):
    """Equal structure and keys, equal ints and strings; floats to 1e-12 relative. NumPy's cos / sin
    differ in the last bits between CPUs (an Intel Xeon gave -0.11506911882146384 where the machine that
    made the default set wrote ...381), so a rebuilt pose matches the stored one only to a few ulp."""
    assert type(got) is type(stored) or {type(got), type(stored)} <= {int, float}, path
    if isinstance(got, dict):
        assert set(got) == set(stored), path
        for k in got:
            _assert_same_record(got[k], stored[k], f"{path}.{k}")
    elif isinstance(got, (list, tuple)):
        assert len(got) == len(stored), path
        for i, (a, b) in enumerate(zip(got, stored)):
            _assert_same_record(a, b, f"{path}[{i}]")
    elif isinstance(got, float):
        assert got == pytest.approx(stored, rel=1e-12, abs=1e-15), path
    else:
        assert got == stored, path


@pytest.mark.parametrize("name, min_count, particles", [("default", 200, 24), ("p48", 30, 48), ("p48s8", 200, 48),
                                                        ("p48s8_rested", 200, 48)])
def test_stored_scene_set_is_valid(name, min_count, particles):
    states = sceneset.load_scene_set(name)
    assert len(states) >= min_count
    assert all(s.grid_shape == (particles, particles) and s.config["particles"] == particles for s in states)
    assert [s.seed for s in states] == sorted(s.seed for s in states)
    ids = [s.scene_id for s in states]
    assert len(set(ids)) == len(ids)
    shapes = {s.grid_shape for s in states}
    assert len(shapes) == 1
    rows, cols = shapes.pop()
    assert rows >= 2 and cols >= 2
    z = np.stack([s.vertices[:, 2] for s in states])
    assert np.all(np.isfinite(z))
    assert z.min() >= -2e-4, "a stored towel has a particle under the table (beyond float16 storage error)"
    for s in states[:5]:
        assert s.config["kind"] == "newton_drop"
        # re-simulatable: the stored config rebuilds the start pose
        cfg = TowelConfig.from_dict(s.config)
        # every field is the stored one, or (added after the set was made) the value it was made with
        assert set(cfg.to_dict()) - set(s.config) <= set(ADDED_LATER)
        assert cfg.to_dict() == {k: s.config.get(k, ADDED_LATER.get(k)) for k in cfg.to_dict()}
        _, info = initial_pose(s.seed, cfg)
        _assert_same_record(info, s.config["pose"])
    # the set is wrinkled: most towels stand more than 2 cm off the table somewhere
    assert np.mean(z.max(1) > 0.02) > 0.5


def test_rested_set_goes_on_from_p48s8():
    """`p48s8_rested` (make_scenes.py --resettle): every p48s8 towel (same seed, id and config) simulated
    on by today's rest rule and kept at its first frame at rest, or at the frame cap (on CPU or GPU, as
    its record says); its summary says the same, and most towels came to rest."""
    import json

    from wrinkle_jax._src.cloth.sim import rest_rule_defaults

    base = {s.seed: s for s in sceneset.load_scene_set("p48s8")}
    rested = sceneset.load_scene_set("p48s8_rested")
    rule = rest_rule_defaults()
    for r in rested:
        b = base[r.seed]
        assert r.scene_id == b.scene_id and {k: v for k, v in r.config.items() if k != "settle"} == b.config
        rec = r.config["settle"]
        made = TowelConfig.from_dict(b.config)  # the rule's fields as the drop had them, unless overridden
        assert {k: rec["overrides"].get(k, getattr(made, k)) for k in rule} == rule
        assert rec["overrides"]["min_frames"] == 11
        assert rec["frames"] <= rec["overrides"]["max_frames"]
        assert rec["at_rest"] == (rec["at_rest_motion"] or rec["at_rest_speed"])
        if rec["at_rest_motion"]:
            assert rec["net_motion_p99_m"] < rule["rest_motion"]
        if not rec["at_rest"]:
            assert rec["frames"] == rec["overrides"]["max_frames"]
        assert not np.array_equal(r.vertices, b.vertices)
        assert rec["device"] in ("cpu", "cuda:0") and rec["newton"] == b.config["sim"]["newton"]
    assert {r.seed for r in rested} == set(base)
    assert sum(r.config["settle"]["at_rest"] for r in rested) >= 0.9 * len(rested)
    summary = json.loads(sceneset.scene_set_path("p48s8_rested").with_name(
        "cloth_scenes_p48s8_rested_summary.json").read_text())
    assert [row["seed"] for row in summary["scenes"]] == [r.seed for r in rested]
    assert [row["frames"] for row in summary["scenes"]] == [r.config["settle"]["frames"] for r in rested]


def test_split_scene_set():
    states = sceneset.load_scene_set("default")
    parts = sceneset.split_scene_set(states, seed=0)
    ids = {k: {s.scene_id for s in v} for k, v in parts.items()}
    assert set(ids) == {"train", "val", "test"}
    assert not (ids["train"] & ids["val"] or ids["train"] & ids["test"] or ids["val"] & ids["test"])
    assert sum(len(v) for v in ids.values()) == len(states)
    assert abs(len(ids["test"]) - 0.2 * len(states)) <= 1
    again = sceneset.split_scene_set(list(reversed(states)), seed=0)
    assert {s.scene_id for s in again["test"]} == ids["test"]
    assert {s.scene_id for s in sceneset.split_scene_set(states, seed=1)["test"]} != ids["test"]
    with pytest.raises(ValueError, match="fractions"):
        sceneset.split_scene_set(states, fractions=(0.5, 0.5, 0.5))


def test_load_scene_set_errors():
    with pytest.raises(FileNotFoundError, match="make_scenes"):
        sceneset.load_scene_set("no_such_set")
    with pytest.raises(ValueError, match="plain"):
        sceneset.load_scene_set("../x")


def test_gripper_lifts_a_fold_and_not_flat_cloth():
    # A kinematic three-finger hand closing on the loop of a 2 cm fold carries cloth up; on the flat part
    # beside the fold it closes on nothing (the fingertips stop one cloth thickness + 1 mm above the
    # table, so friction does not drag flat cloth into a pinch). 24 x 24 particles as the stored set,
    # one model, 4 substeps (the stored sets' step; the default is 8) and a quicker path than the default
    # (0.75 s against 1.3 s: the steps are the cost) to keep it cheap; on it the fold still rises ~0.1 m
    # with ~9 % of its particles past lift / 2 (min_lifted 2 %), the flat cloth not at all.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.cases import folded_state
    from wrinkle_jax._src.cloth.gripper import Gripper, simulate_grasps

    n = 24
    fold = folded_state(lambda x, y: 0.0025 + 0 * x, fold_x=0.05, loop_radius=0.01, grid_shape=(n, n),
                        scene_id="fold")
    out = simulate_grasps([fold, fold], [(0.055, 0.0), (-0.1, 0.0)], Gripper(t_descend=0.15, t_close=0.2, t_lift=0.3, t_hold=0.1), device="cpu",
                          substeps=4)
    on_fold, beside = out
    assert all(o["finite"] for o in out)
    assert on_fold["success"] and on_fold["max_rise"] > Gripper().lift * 0.8
    assert not beside["success"] and beside["max_rise"] < 0.005


def test_load_scenes_takes_a_set_name_or_an_npz(tmp_path):
    states = sceneset.load_scene_set("p48s8")
    assert [s.scene_id for s in sceneset.load_scenes("p48s8")] == [s.scene_id for s in states]
    save_states(states[:2], tmp_path / "two.npz")
    two, again = sceneset.load_scenes(str(tmp_path / "two.npz")), load_states(tmp_path / "two.npz")
    assert [s.scene_id for s in two] == [s.scene_id for s in states[:2]]
    np.testing.assert_array_equal(two[1].vertices, again[1].vertices)
    with pytest.raises(FileNotFoundError, match="make_scenes"):
        sceneset.load_scenes("no_such_set")


def test_towels_copied_from_one_built_towel_make_the_model_of_the_one_by_one_build():
    # build_model adds towels by copying one towel per material (towel_builder.add_towels: newton's
    # add_cloth_grid costs O(n^2) over n towels of one builder). The finalized model must be the one of
    # adding each towel by add_cloth_grid: every array, two materials in turn, posed towels.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.sim import _import_newton
    from wrinkle_jax._src.cloth.towel_builder import add_towel_grid, add_towels

    newton, wp = _import_newton()
    cfg = TowelConfig(particles=6, size=0.1, particles_y=5, size_y=0.08)
    soft = dataclasses.replace(cfg, bending_rigidity=1e-5, areal_density=0.3)
    rng = np.random.default_rng(0)
    poses = [flat_towel(cfg) + rng.normal(0, 0.003, (cfg.n_particles, 3)) for _ in range(3)]
    offsets = np.array([[0.0, 0.0, 0.02], [0.3, 0.0, 0.02], [0.0, 0.3, 0.05]])
    materials = [cfg, soft, cfg]
    ref = newton.ModelBuilder()
    for pose, off, mat in zip(poses, offsets, materials):
        s = len(ref.particle_q)
        add_towel_grid(ref, cfg, mat, wp)
        for j, q in enumerate(pose + off):
            ref.particle_q[s + j] = wp.vec3(*q)
    ours = newton.ModelBuilder()
    assert add_towels(ours, poses, offsets, cfg, materials, newton, wp) == [0, 30, 60]
    assert ours.surface_label == ref.surface_label == ["surface_0", "surface_1", "surface_2"]
    for b in (ref, ours):
        b.color(include_bending=True)
    a, b = ref.finalize(device="cpu"), ours.finalize(device="cpu")
    arrays = [k for k, v in vars(a).items() if isinstance(v, wp.array)]
    assert {"particle_q", "particle_mass", "tri_indices", "tri_poses", "edge_indices", "edge_rest_angle",
            "edge_bending_properties", "tri_materials"} <= set(arrays)
    for k in arrays:
        x, y = getattr(a, k), getattr(b, k)
        assert isinstance(y, wp.array) and x.shape == y.shape and np.array_equal(x.numpy(), y.numpy()), k
    assert [g.numpy().tolist() for g in a.particle_color_groups] == [g.numpy().tolist() for g in b.particle_color_groups]
    np.testing.assert_allclose(b.particle_q.numpy()[30:60], (poses[1] + offsets[1]).astype(np.float32))
    assert not np.allclose(b.particle_mass.numpy()[:30], b.particle_mass.numpy()[30:60])  # two materials


def test_newton_modules_compile_without_adjoints_and_others_keep_theirs(small_drop):
    """forward_only_newton: after a drop every Warp module holding a newton kernel has no backward pass
    (its compile is several times faster); a module of another package keeps its own option."""
    import warp as wp
    from warp._src.context import user_modules

    from wrinkle_jax._src.cloth.newton_modules import forward_only_newton

    @wp.kernel(module="unique")
    def _not_newtons(a: wp.array(dtype=float)):
        a[wp.tid()] = 1.0

    forward_only_newton(wp)
    newtons = [m for m in user_modules.values()
               if any(k.func.__module__.startswith("newton.") for k in m.kernels.values())]
    assert len(newtons) > 5  # the solver's, the contacts', the collision pipeline's
    assert not [m.name for m in newtons if m.options["enable_backward"]]
    assert _not_newtons.module.options["enable_backward"] == wp.config.enable_backward

"""Physics-judged family evaluation (wrinkle_jax/_src/family_eval.py): pixel -> world point -> newton grasp
-> report rows; the benchmark's --families-file / --physics options."""
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wrinkle_jax._src import family_eval as fe
from wrinkle_jax._src.cloth.scene import ClothScene, save_scenes

ROOT = Path(__file__).resolve().parents[1]
SHAPE = (96, 128)  # smaller frames leave the cloth segmentation empty


def _fold_scene(n=16, size=0.3, scene_id="fold"):
    from wrinkle_jax._src.cloth.cases import folded_state

    st = folded_state(lambda x, y: 0.0025 + 0 * x, fold_x=0.05, loop_radius=0.01, size=(size, size),
                      grid_shape=(n, n), scene_id=scene_id)
    return ClothScene((st,), (), family="tiny", seed=3, scene_id=scene_id)


def _nearest_pixel(surface, xy, cloth=True):
    wp = surface["world_points"]
    d = np.hypot(wp[..., 0] - xy[0], wp[..., 1] - xy[1])
    d = np.where(np.isfinite(d) & (surface["cloth_mask"] == cloth), d, np.inf)
    return np.unravel_index(int(np.argmin(d)), d.shape)


def _row(sid, label, px, success=False):
    return dict(scene_id=sid, label=label, row=None if px is None else int(px[0]),
                col=None if px is None else int(px[1]), success=success, time_s=0.01)


def test_grasp_targets_take_the_true_surface_point_and_say_where_it_lies():
    items = fe.family_items([_fold_scene()], shape=SHAPE, noise=False)
    items[0].depth  # noqa: B018 (renders the scene)
    s = items[0].surfaces["fold"]
    on, off = _nearest_pixel(s, (0.0, 0.0)), _nearest_pixel(s, (0.2, 0.2), cloth=False)
    rows = [_row("fold", "a", on), _row("fold", "b", off), _row("fold", "c", None)]
    t = fe.grasp_targets(items, rows)
    assert t[("fold", "a")]["source"] == "cloth"
    assert t[("fold", "a")]["point"] == pytest.approx(tuple(s["world_points"][on][:2]))
    assert t[("fold", "b")]["source"] == "table" and t[("fold", "b")]["point"] is not None
    assert t[("fold", "c")] == dict(pixel=None, point=None, source="no pixel")
    assert fe.grasp_targets(items, rows, off_cloth="fail")[("fold", "b")]["point"] is None
    # the surface survives the sweep releasing the frame, and is rendered again when it is missing
    items[0].release()
    del items[0].surfaces["fold"]
    again = fe.grasp_targets(items, rows[:1])[("fold", "a")]
    assert again["point"] == t[("fold", "a")]["point"]
    with pytest.raises(ValueError, match="off_cloth must be one of"):
        fe.grasp_targets(items, rows, off_cloth="nearest")
    with pytest.raises(ValueError, match="not among the items"):
        fe.grasp_targets(items, [_row("other", "a", on)])
    with pytest.raises(ValueError, match="unique"):
        fe.family_items([_fold_scene(), _fold_scene()], shape=SHAPE)
    with pytest.raises(ValueError, match="batch must be an int"):
        fe.judge_targets([_fold_scene()], t, batch=0)


def test_physics_rows_judge_each_unique_grasp_once_in_one_model():
    # One tiny fold, two strategies chosen by the real sweep, and three grasps placed by hand: a copy of
    # highest's pixel under another name (simulated once with it), the fold's loop (the hand carries one
    # layer clear: success), the bare table (nothing to lift: failure). Real Warp render, real newton,
    # the quick path of tests/test_cloth_judge.py.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth import judge as jd
    from wrinkle_jax._src.evaluate import evaluate, strategy_settings

    scene = _fold_scene()
    items = fe.family_items([scene], shape=SHAPE, noise=False)
    settings = strategy_settings(SHAPE, backend="numpy", strategies=["highest", "centroid"])
    sweep = evaluate(items, settings, progress=False)[0]
    s = items[0].surfaces["fold"]
    high = next(r for r in sweep if r["label"] == "highest")
    sweep += [dict(high, label="copy of highest"), _row("fold", "loop", _nearest_pixel(s, (0.055, 0.0))),
              _row("fold", "table", _nearest_pixel(s, (0.25, 0.0), cloth=False))]
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.15, t_close=0.2, t_lift=0.3, t_hold=0.2)
    seen = []
    rows, info = fe.physics_rows([scene], items, sweep, gripper=g, device="cpu", substeps=4, on_model=seen.append)
    by = {r["strategy"]: r for r in rows}
    assert set(by) == {"highest", "centroid", "copy of highest", "loop", "table"}
    assert len(seen) == 1 and len(seen[0]) == info["simulated"]  # one model: its verdicts, once
    assert all("success" in v and v["seconds"] > 0 for v in seen[0].values())
    unique = {(r["row"], r["col"]) for r in sweep if r["row"] is not None}
    assert info["simulated"] == len(unique) < len(sweep)
    assert by["copy of highest"]["success_physics"] == by["highest"]["success_physics"]
    assert by["loop"]["success_physics"] is True and by["table"]["success_physics"] is False
    # resumed from the verdicts kept after the model: nothing simulated again, the same rows
    again, info2 = fe.physics_rows([scene], items, sweep, gripper=g, device="cpu", substeps=4, judged=seen[0],
                                   on_model=seen.append)
    assert again == rows and len(seen) == 1 and info2["simulated"] == info["simulated"]
    assert (info["resumed"], info2["resumed"], info2["run_s"]) == (0, info["simulated"], 0.0)
    assert info["run_s"] == pytest.approx(info["physics_s"]) and info["run_s"] > 0
    # resumed with one verdict missing: only that grasp is simulated, in a model of its own
    loop = next(r for r in sweep if r["label"] == "loop")
    part = {k: v for k, v in seen[0].items() if k != ("fold", (loop["row"], loop["col"]))}
    assert len(part) == len(seen[0]) - 1
    # a verdict of a grasp this run did not choose is passed on to on_model too (a kept file loses none)
    other = {("elsewhere", (0, 0)): dict(success=True, seconds=1.0)}
    third, info3 = fe.physics_rows([scene], items, sweep, gripper=g, device="cpu", substeps=4,
                                   judged={**part, **other}, on_model=seen.append)
    assert info3["resumed"] == len(part) and 0 < info3["run_s"] < info3["physics_s"]
    assert len(seen) == 2 and set(seen[1]) == set(seen[0]) | set(other) and third == rows
    assert seen[1][("elsewhere", (0, 0))] == other[("elsewhere", (0, 0))]
    for r, sw in zip(rows, sweep):  # the geometric label and the strategy's time ride along
        assert r["success_label"] == bool(sw["success"]) and r["seconds"] == sw["time_s"]
        assert r["family"] == "tiny"
    grasps = {gr["strategy"]: gr for gr in info["grasps"]}
    assert grasps["loop"]["held"] and grasps["loop"]["layers_pinched"] == 1
    assert grasps["table"]["source"] == "table" and grasps["loop"]["physics_seconds"] > 0


def test_stability_summary_and_table():
    grasps = [dict(family="a", strategy="s", agreement=1.0), dict(family="a", strategy="s", agreement=0.5),
              dict(family="b", strategy="s", agreement=0.9), dict(family="b", strategy="t")]
    summ = {(x["family"], x["strategy"]): x for x in fe.stability_summary(grasps)}
    assert summ[("a", "s")]["agreement"] == pytest.approx(0.75) and summ[("a", "s")]["fully_stable"] == 1
    assert summ[("all", "s")]["grasps"] == 3 and ("b", "t") not in summ
    assert "| a | s | 2 | 75 % | 1/2 |" in fe.stability_table(fe.stability_summary(grasps))
    assert "not measured" in fe.stability_table([]) and "by_kind" not in summ[("a", "s")]
    # with their perturbed verdicts: the share agreeing per kind (the first word of the name)
    pert = [dict(name="shift x+", success=True), dict(name="shift x-", success=False), dict(name="yaw +", success=False)]
    grasps += [dict(family="c", strategy="s", success_physics=False, agreement=2 / 3, perturbed=pert)]
    summ = {(x["family"], x["strategy"]): x for x in fe.stability_summary(grasps)}
    assert summ[("c", "s")]["by_kind"] == {"shift": 0.5, "yaw": 1.0}
    assert "by_kind" not in summ[("all", "s")]  # not a share over the few grasps of "all" that keep them
    table = fe.stability_table(fe.stability_summary(grasps))
    assert "| fully stable | shift | yaw |" in table and "| c | s | 1 | 67 % | 0/1 | 50 % | 100 % |" in table
    assert "| a | s | 2 | 75 % | 1/2 | - | - |" in table and "| all | s | 4 | 77 % | 1/4 | - | - |" in table
    with pytest.raises(ValueError, match="no nominal"):
        fe.stability_summary([dict(family="c", strategy="s", agreement=1.0, perturbed=pert)])


def test_cli_families_file_without_physics_and_its_errors(tmp_path):
    # --cameras: the scene seen by its sampled camera (family_items(cameras=True) at --shape); without it
    # the CLI passes cameras=None, the fixed camera of the other tests
    import json

    path = tmp_path / "tiny.npz"
    save_scenes([_fold_scene()], path)
    script = str(ROOT / "benchmarks" / "evaluate_families.py")
    done = subprocess.run([sys.executable, script, "--families-file", str(path), "--shape", "96", "128",
                           "--strategies", "highest", "centroid", "--backend", "numpy", "--out",
                           str(tmp_path / "out"), "--figure", "", "--cameras"], capture_output=True, text=True,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert "tiny" in done.stdout and "highest" in done.stdout
    text = (tmp_path / "out" / "families-rows.csv").read_text()
    assert text.count("\n") == 3 and ",tiny,highest," in text
    views = json.loads((tmp_path / "out" / "families-cameras.json").read_text())
    assert views == {"fold": dict(fe.scene_camera(_fold_scene()).to_dict(), shape=[96, 128])}
    assert (tmp_path / "out" / "families-tiny+cameras-96x128.csv").exists()
    bad = subprocess.run([sys.executable, script, "--sweep-csv", "a=b.csv", "--physics"], capture_output=True,
                         text=True, cwd=ROOT)
    assert bad.returncode == 2 and "--families-file" in bad.stderr


def test_cli_cameras_only_sweeps_the_stored_set_under_its_sampled_cameras_alone(tmp_path):
    script = str(ROOT / "benchmarks" / "evaluate_families.py")
    args = [sys.executable, script, "--sets", "p48", "--limit", "1", "--shape", "96", "128", "--strategies",
            "highest", "--backend", "numpy", "--out", str(tmp_path), "--figure", ""]
    done = subprocess.run(args + ["--cameras", "--cameras-only"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    from wrinkle_jax._src import report as rep

    families = {r["family"] for r in rep.read_rows(tmp_path / "families-rows.csv")}
    assert families == {"p48+cameras"}
    bad = subprocess.run(args + ["--cameras-only"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "give --sets and --cameras" in bad.stderr
    bad = subprocess.run(args + ["--sensor", "tof"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "give --cameras too" in bad.stderr
    bad = subprocess.run(args + ["--resume-from", "r.json"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "they need --physics" in bad.stderr  # not a silent label-only run


def test_cli_skip_and_limit_take_a_slice_of_the_scenes_with_their_own_cameras(tmp_path):
    from wrinkle_jax._src.sweep_table import read_results

    script = str(ROOT / "benchmarks" / "evaluate_families.py")
    base = [sys.executable, script, "--sets", "p48", "--shape", "96", "128", "--strategies", "highest", "--backend",
            "numpy", "--figure", "", "--cameras", "--cameras-only"]
    rows = {}
    for name, extra in (("both", ["--limit", "2"]), ("second", ["--skip", "1", "--limit", "1"])):
        done = subprocess.run(base + extra + ["--out", str(tmp_path / name)], capture_output=True, text=True, cwd=ROOT)
        assert done.returncode == 0, done.stderr
        rows[name] = [(r["scene_id"], r["scene_hash"], r["row"], r["col"])
                      for r in read_results(tmp_path / name / "families-p48+cameras-96x128.csv")]
    assert len(rows["both"]) == 2 and rows["second"] == rows["both"][1:]
    bad = subprocess.run(base + ["--skip", "-1", "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                         cwd=ROOT)
    assert bad.returncode == 2 and "--skip must be >= 0" in bad.stderr


def test_cli_skip_on_a_families_file_and_past_its_end(tmp_path):
    from wrinkle_jax._src import report as rep

    path = tmp_path / "two.npz"
    save_scenes([_fold_scene(scene_id="f0"), _fold_scene(size=0.25, scene_id="f1")], path)
    script = str(ROOT / "benchmarks" / "evaluate_families.py")
    base = [sys.executable, script, "--families-file", str(path), "--shape", "96", "128", "--strategies", "highest",
            "--backend", "numpy", "--figure", "", "--out", str(tmp_path / "out")]
    done = subprocess.run(base + ["--skip", "1"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert [r["scene_id"] for r in rep.read_rows(tmp_path / "out" / "families-rows.csv")] == ["f1"]
    done = subprocess.run(base + ["--skip", "2"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 1 and "holds no scenes from scene 3 on (--skip 2)" in done.stderr
    assert "Traceback" not in done.stderr


def test_cli_resume_refuses_verdicts_of_other_settings(tmp_path):
    import json

    path, out = tmp_path / "tiny.npz", tmp_path / "out"
    save_scenes([_fold_scene()], path)
    out.mkdir()
    (out / "families-verdicts-partial.json").write_text(json.dumps(dict(hand="parallel_jaw", stability=False,
                                                                        verdicts=[])))
    script = str(ROOT / "benchmarks" / "evaluate_families.py")
    done = subprocess.run([sys.executable, script, "--families-file", str(path), "--shape", "96", "128",
                           "--strategies", "highest", "--backend", "numpy", "--out", str(out), "--figure", "",
                           "--physics", "--resume", "--device", "cpu"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode != 0
    assert "holds verdicts of hand 'parallel_jaw'" in done.stderr and "Traceback" not in done.stderr
    (out / "families-verdicts-partial.json").unlink()  # --resume-from: a results file's key, checked the same way
    (tmp_path / "r.json").write_text(json.dumps(dict(jaw=dict(hand="parallel_jaw", grasps={}))))
    done = subprocess.run([sys.executable, script, "--families-file", str(path), "--shape", "96", "128",
                           "--strategies", "highest", "--backend", "numpy", "--out", str(out), "--figure", "",
                           "--physics", "--resume-from", f"{tmp_path / 'r.json'}:jaw", "--device", "cpu"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode != 0
    assert "holds verdicts of hand 'parallel_jaw'" in done.stderr and "Traceback" not in done.stderr


def test_load_verdicts_takes_verdicts_files_and_results_keys_of_the_same_hand(tmp_path):
    import json

    v = dict(scene_id="s0", pixel=[3, 4], success=True, seconds=2.0, reason=None)
    (tmp_path / "v.json").write_text(json.dumps(dict(hand="three_finger", stability=False, verdicts=[v])))
    got = fe.load_verdicts(tmp_path / "v.json", hand="three_finger")
    assert got == {("s0", (3, 4)): dict(success=True, seconds=2.0, reason=None)}
    grasp = dict(family="f", scene_id="s1", strategy="highest", pixel=[5, 6], label=True, physics=False,
                 reason="empty hand", towels_lifted=0, seconds=3.0)
    results = dict(hand="three_finger", grasps={"f": [grasp, dict(grasp, scene_id="s2", pixel=None),
                                                      dict(grasp, scene_id="s3", physics=None)]},
                   later=dict(hand="parallel_jaw", grasps={}, cut=dict(hand="parallel_jaw", stability=True,
                                                                        verdicts=[dict(v, agreement=0.9)])))
    (tmp_path / "r.json").write_text(json.dumps(results))
    got = fe.load_verdicts(tmp_path / "r.json", hand="three_finger")
    assert list(got) == [("s1", (5, 6))]  # no pixel, no verdict: left out
    assert got[("s1", (5, 6))]["success"] is False and got[("s1", (5, 6))]["reason"] == "empty hand"
    assert set(fe.VERDICT_FIELDS) <= set(got[("s1", (5, 6))])
    assert fe.load_verdicts(f"{tmp_path / 'r.json'}:later", hand="parallel_jaw") == {}
    cut = fe.load_verdicts(f"{tmp_path / 'r.json'}:later/cut", hand="parallel_jaw", stability=True)
    assert cut[("s0", (3, 4))]["agreement"] == 0.9
    for spec, kw, msg in [("r.json", dict(hand="parallel_jaw"), "holds verdicts of hand 'three_finger'"),
                          ("r.json:later", dict(hand="three_finger"), "holds verdicts of hand 'parallel_jaw'"),
                          ("r.json", dict(hand="three_finger", stability=True), "nominal verdicts only"),
                          ("r.json:nope", dict(hand="three_finger"), "no object under key 'nope'"),
                          ("v.json", dict(hand="three_finger", stability=True), "stability False"),
                          ("absent.json", dict(hand="three_finger"), "no file")]:
        with pytest.raises(ValueError, match=msg):
            fe.load_verdicts(f"{tmp_path / spec}", **kw)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="is not JSON"):
        fe.load_verdicts(tmp_path / "bad.json", hand="three_finger")
    (tmp_path / "short.json").write_text(json.dumps(dict(hand="three_finger", verdicts=[dict(pixel=[1, 2])])))
    with pytest.raises(ValueError, match="an entry lacks"):
        fe.load_verdicts(tmp_path / "short.json", hand="three_finger")
    (tmp_path / "n.json").write_text(json.dumps(dict(grasps={"f": [grasp]})))
    with pytest.raises(ValueError, match="does not name its hand"):
        fe.load_verdicts(tmp_path / "n.json", hand="three_finger")


def test_physics_rows_with_stability_report_the_agreement_per_strategy():
    # One grasp placed by hand with its four 2 mm shifts (tilt and yaw left out to keep it small), on the
    # bare table 10 cm from the cloth, where no shift can lift anything: all five verdicts agree.
    # (The loop's verdicts under perturbation are judge.py's to test.) An 8 x 8 towel: cloth far from
    # the hand costs steps, nothing else.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth import judge as jd

    scene = _fold_scene(n=8)
    items = fe.family_items([scene], shape=SHAPE, noise=False)
    items[0].depth  # noqa: B018 (renders the scene)
    s = items[0].surfaces["fold"]
    px = _nearest_pixel(s, (0.25, 0.0), cloth=False)
    sweep = [_row("fold", "table", px, success=True), _row("fold", "again", px)]
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.15, t_close=0.2, t_lift=0.3, t_hold=0.2)
    rows, info = fe.physics_rows([scene], items, sweep, stability=True, gripper=g, device="cpu", substeps=4,
                                 shift=0.002, tilt_deg=0, yaw_deg=0)
    assert info["simulated"] == 1 and info["stability"]
    assert [r["success_physics"] for r in rows] == [False, False] and rows[0]["success_label"] is True
    summ = {(x["family"], x["strategy"]): x for x in fe.stability_summary(info["grasps"])}
    assert summ[("tiny", "table")]["agreement"] == 1.0 and summ[("tiny", "table")]["grasps"] == 1
    assert summ[("all", "again")]["fully_stable"] == 1
    assert [p["name"] for p in info["grasps"][0]["perturbed"]] == ["shift x+", "shift x-", "shift y+", "shift y-"]


def _wave_scene(scene_id="wave"):
    """A 30 cm towel over a smooth wave (1 cm high, 15 cm long): its surface is z = _wave(x, y)."""
    from wrinkle_jax._src.cloth.state import heightfield_state

    st = heightfield_state(_wave, size=(0.3, 0.3), grid_shape=(48, 48), scene_id=scene_id)
    return ClothScene((st,), (), family="tiny", seed=7, scene_id=scene_id)


def _wave(x, y):
    return 0.012 + 0.01 * np.sin(2 * np.pi * x / 0.15) * np.cos(2 * np.pi * y / 0.2)


def test_a_tilted_camera_grasps_the_surface_point_seen_at_the_pixel():
    # Under a camera tilted 20 degrees, the grasp point of a pixel is the cloth surface point on that
    # pixel's ray (not the point below the pixel as a camera looking straight down would see it).
    from wrinkle_jax._src.cloth.cameras import Camera

    cam = Camera(height=0.7, tilt_deg=20.0, tilt_axis_deg=30.0, shape=SHAPE, sensor="kinect_v1", seed=5)
    (item,) = fe.family_items([_wave_scene()], cameras=[cam], shape=None)
    assert item.frame_shape == SHAPE and item.camera == cam.to_dict()
    r = item._get("rendered")
    rot, origin = r.camera_to_world[:3, :3], r.camera_to_world[:3, 3]
    assert np.degrees(np.arccos(-rot[2, 2])) == pytest.approx(20.0, abs=1e-6)
    s = item.surfaces["wave"]
    wp = s["world_points"][s["cloth_mask"]]
    assert len(wp) > 500 and np.max(np.abs(wp[:, 2] - _wave(wp[:, 0], wp[:, 1]))) < 1e-3
    px = _nearest_pixel(s, (0.0375, 0.0))  # on a crest of the wave
    t = fe.grasp_targets([item], [_row("wave", "a", px)])[("wave", "a")]
    p = np.asarray(s["world_points"][px], np.float64)
    assert t["source"] == "cloth" and t["point"] == pytest.approx(tuple(p[:2]))
    assert abs(p[2] - _wave(p[0], p[1])) < 1e-3
    fx, fy, cx, cy = tuple(r.intrinsics)
    ray = rot @ np.array([(px[1] - cx) / fx, (px[0] - cy) / fy, 1.0])
    off_ray = np.linalg.norm(np.cross(p - origin, ray)) / np.linalg.norm(ray)
    assert off_ray < 1e-4  # on the pixel's own ray


def test_sampled_cameras_are_fixed_by_the_scene_seed_and_held_out_for_test_scenes():
    from wrinkle_jax._src.cloth.cameras import HELD_OUT_START
    from wrinkle_jax._src.cloth.families import FAMILIES

    crumpled = FAMILIES["crumpled"]
    train = dataclasses.replace(_wave_scene("train"), family="crumpled", seed=crumpled.train_seeds.start + 4)
    test = dataclasses.replace(_wave_scene("test"), family="crumpled", seed=crumpled.test_seeds.start + 4)
    large = dataclasses.replace(_wave_scene("large"), family="large_material", seed=FAMILIES["large_material"].train_seeds.start)
    items = fe.family_items([train, test, large], cameras="sampled", shape=None)
    cams = [it.camera for it in items]
    assert cams[0]["seed"] == train.seed and cams[1]["seed"] == HELD_OUT_START + test.seed
    assert cams[2]["height"] >= 0.9  # the large cloth's cameras (cameras.FAMILY_RANGES["large"])
    assert cams == [it.camera for it in fe.family_items([train, test, large], cameras=True, shape=None)]
    assert [it.frame_shape for it in items] == [tuple(c["shape"]) for c in cams]
    assert all(set(c) == {"height", "tilt_deg", "tilt_axis_deg", "shape", "sensor", "seed"} for c in cams)
    fixed = fe.family_items([train, test], cameras=True, shape=SHAPE, held_out=True)
    assert [it.frame_shape for it in fixed] == [SHAPE, SHAPE]
    assert [it.camera["seed"] for it in fixed] == [HELD_OUT_START + train.seed, HELD_OUT_START + test.seed]
    plain = fe.family_items([train], shape=SHAPE)[0].camera
    assert plain == dict(height=0.75, tilt_deg=0.0, tilt_axis_deg=0.0, shape=list(SHAPE), sensor="kinect_v1", seed=None)
    # the view rides along into physics_rows' details (rows without a pixel: nothing to simulate)
    rows, info = fe.physics_rows([train, test], items[:2], [_row("train", "a", None), _row("test", "a", None)])
    assert [g["camera"] for g in info["grasps"]] == cams[:2] and info["simulated"] == 0
    with pytest.raises(ValueError, match="cameras must be None, True"):
        fe.family_items([train], cameras="tilted")
    with pytest.raises(ValueError, match="one Camera per scene"):
        fe.family_items([train, test], cameras=[fe.scene_camera(train)])
    with pytest.raises(ValueError, match="needs shape="):
        fe.family_items([train], shape=None)
    with pytest.raises(ValueError, match="scene seed in 0.."):
        fe.scene_camera(dataclasses.replace(train, seed=HELD_OUT_START))


def test_a_forced_sensor_keeps_each_view_but_its_sensor_and_changes_the_frame():
    from wrinkle_jax._src.cloth.families import FAMILIES

    plateau = FAMILIES["plateau"]
    scenes = [dataclasses.replace(_wave_scene(f"s{i}"), family="plateau", seed=plateau.train_seeds.start + i)
              for i in range(4)]
    own = fe.family_items(scenes, cameras=True, shape=SHAPE)
    assert {it.camera["sensor"] for it in own} == {"kinect_v1", "tof"}  # these seeds draw both
    for sensor in ("kinect_v1", "tof"):
        forced = fe.family_items(scenes, cameras=True, shape=SHAPE, sensor=sensor)
        for a, b in zip(own, forced):
            assert b.camera == dict(a.camera, sensor=sensor)  # height, tilt, shape and noise seed kept
            same = a.camera["sensor"] == sensor
            assert (a.content_hash == b.content_hash) == same  # a sweep CSV does not mix the two views
            depth_a, depth_b = (np.asarray(it.depth) for it in (a, b))
            assert np.array_equal(depth_a, depth_b, equal_nan=True) == same
    with pytest.raises(ValueError, match="sensor must be one of"):
        fe.family_items(scenes, cameras=True, shape=SHAPE, sensor="lidar")
    with pytest.raises(ValueError, match="the fixed camera"):
        fe.family_items(scenes, shape=SHAPE, sensor="tof")


def _grasp_model(scenes, points, hand="three_finger"):
    """The newton model and solver of one grasp per (scene, point), as run_grasps builds them."""
    from wrinkle_jax._src.cloth import gripper as gr

    g = gr.Gripper(hand=hand)
    scenes, poses = gr._check_scenes(scenes, points, g)
    cfg = gr._grasp_config(scenes[0].towel)
    plans = gr._plan(scenes, poses, g, cfg)
    return gr._grasp_model(scenes, gr._offsets(scenes, None), cfg, g, np.stack([p["quats"] for p in plans]))


def test_each_grasp_is_its_own_newton_world_so_contact_candidates_grow_with_the_grasps():
    # A grasp's particles, edges and faces are contact candidates of its own obstacles and fingers and of
    # the shared table only (a global model paired them with every grasp's shapes: grasps squared).
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.scene import Obstacle

    n = 6
    one = _fold_scene(n, 0.1, "one")
    two = ClothScene((one.towel, dataclasses.replace(one.towel, scene_id="b")), (Obstacle("box", (0.2, 0.0),
                     (0.05, 0.05, 0.03)),), scene_id="two")
    bump = ClothScene((one.towel,), (Obstacle("bump", (-0.2, 0.0), (0.03, 0.03, 0.02)),), scene_id="bump")
    scenes = [one, two, bump]
    model, solver = _grasp_model(scenes, [(0.0, 0.0)] * 3)
    pipe = solver.collision_pipeline
    towels, shapes = [len(s.towels) for s in scenes], [3 + len(s.obstacles) for s in scenes]
    assert model.world_count == 3
    assert model.particle_world.numpy().tolist() == sum(([i] * t * n * n for i, t in enumerate(towels)), [])
    assert model.shape_world.numpy().tolist() == [-1] + sum(([i] * s for i, s in enumerate(shapes)), [])
    per_towel = (model.particle_count + len(model.edge_indices) + len(model.tri_indices)) // sum(towels)
    assert pipe.soft_contact_pair_count == sum(t * n * n * (s + 1) for t, s in zip(towels, shapes))
    assert pipe.soft_contact_max == sum(t * per_towel * (s + 1) for t, s in zip(towels, shapes))
    everything = (model.particle_count + len(model.edge_indices) + len(model.tri_indices)) * model.shape_count
    assert pipe.soft_contact_max < everything / 2


def test_the_soft_contact_capacity_of_a_grasp_model_counts_each_grasps_own_shapes():
    # A grasp's particles, edges and faces can touch only the table and its own obstacles and fingers
    # (grasps lie far apart): the capacity counts those pairs, not every feature with every shape
    # (newton's default, which grows with the grasps squared). The judge's verdicts with it are
    # tests/test_cloth_judge.py's.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.scene import Obstacle

    n = 6
    one = _fold_scene(n, 0.1, "one")
    two = ClothScene((one.towel, dataclasses.replace(one.towel, scene_id="b")),
                     (Obstacle("box", (0.2, 0.0), (0.05, 0.05, 0.03)),), scene_id="two")
    bump = ClothScene((one.towel,), (Obstacle("bump", (-0.2, 0.0), (0.03, 0.03, 0.02)),), scene_id="bump")
    scenes = [one, two, bump]
    model, solver = _grasp_model(scenes, [(0.0, 0.0)] * 3, hand="parallel_jaw")
    towels, shapes = [len(s.towels) for s in scenes], [1 + len(s.obstacles) + 2 for s in scenes]
    assert model.shape_count == 1 + sum(s - 1 for s in shapes)  # the table, obstacles, two pads a grasp
    features = (model.particle_count + model.edge_count + model.tri_count) // sum(towels)
    assert features == n * n + 3 * (n - 1) ** 2 + 2 * (n - 1) + 2 * (n - 1) ** 2  # particles, edges, faces
    capacity = solver.collision_pipeline.soft_contact_max
    assert capacity == features * sum(t * s for t, s in zip(towels, shapes))
    assert capacity < features * sum(towels) * model.shape_count / 2


def test_a_grasp_model_too_big_for_its_device_says_lower_batch(monkeypatch):
    # A real Warp allocation that cannot succeed stands for a model too big for the device.
    pytest.importorskip("newton")
    import warp as wp

    from wrinkle_jax._src.cloth import gripper as gr

    scene = _fold_scene(6, 0.1)
    targets = {("fold", "highest"): dict(pixel=(1, 2), point=(0.0, 0.0), source="cloth")}

    def too_big(*a, **kw):
        wp.zeros((2 ** 30, 2 ** 27), dtype=wp.float32, device="cpu")

    monkeypatch.setattr(gr, "_grasp_model", too_big)
    with pytest.raises(MemoryError, match=r"1 grasps on 1 scenes .*Failed to allocate.*Lower batch \(now 3 "):
        fe.judge_targets([scene], targets, batch=3, device="cpu")

    def broken(*a, **kw):
        raise RuntimeError("a bug, not memory")

    monkeypatch.setattr(gr, "_grasp_model", broken)
    with pytest.raises(RuntimeError, match="a bug, not memory"):
        fe.judge_targets([scene], targets, batch=3, device="cpu")


@pytest.mark.parametrize("args, expect", [(["--physics"], "false"), (["--physics", "--device", "cpu"], None),
                                          ([], None)])
def test_cli_lets_jax_allocate_on_demand_before_a_gpu_physics_run(tmp_path, args, expect):
    # The sweep's JAX and the physics share the process: with --physics on a GPU JAX must not take most of
    # its memory at start. The variable is set before JAX is imported (a missing file stops the run early).
    code = ("import os, sys; sys.path.insert(0, 'benchmarks'); import evaluate_families as ef; "
            f"rc = ef.main(['--families-file', {str(tmp_path / 'none.npz')!r}, '--out', {str(tmp_path)!r}] + {args!r}); "
            "print(rc, os.environ.get('XLA_PYTHON_CLIENT_PREALLOCATE'), 'jax' in sys.modules)")
    env = {k: v for k, v in __import__("os").environ.items() if k != "XLA_PYTHON_CLIENT_PREALLOCATE"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert done.stdout.split()[-3:] == ["1", str(expect), "False"], done.stdout + done.stderr
    assert "no stored family set" in done.stderr


def test_the_grasp_models_self_contact_filter_is_newtons_own_copied_per_towel():
    # newton builds its filter of topologically near pairs (threshold 2) edge by edge in Python; the
    # grasp model builds one towel's and copies it: the same pairs, vertex-triangle and edge-edge.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth.sim import collision_pipeline

    one = _fold_scene(7, 0.1, "one")
    two = ClothScene((one.towel, dataclasses.replace(one.towel, scene_id="b")), scene_id="two")
    model, solver = _grasp_model([one, two], [(0.0, 0.0)] * 2)
    ours = solver.collision_pipeline._soft_self_contact_detector
    reference = collision_pipeline(model)
    reference.init_soft_self_contact(topological_filter_threshold=2)
    ref = reference._soft_self_contact_detector
    for name in ("vertex_triangle_filtering_list", "vertex_triangle_filtering_list_offsets", "edge_filtering_list",
                 "edge_filtering_list_offsets"):
        a, b = getattr(ours, name).numpy(), getattr(ref, name).numpy()
        assert len(a) > model.particle_count and np.array_equal(a, b), name


def test_judge_targets_verbose_prints_each_model_and_the_phases_of_its_path(capsys):
    # evaluate_families --verbose: a line per model before and after it, and the simulation's own
    # progress in between (the model built, its first step, each phase of the hand's path). Real newton,
    # a tiny scene on a short path.
    pytest.importorskip("newton")
    from wrinkle_jax._src.cloth import judge as jd

    scene = _fold_scene(6, 0.1)
    targets = {("fold", "highest"): dict(pixel=(1, 2), point=(0.0, 0.0), source="cloth")}
    g = dataclasses.replace(jd.JUDGE_GRIPPER, t_descend=0.05, t_close=0.05, t_lift=0.05, t_hold=0.05)
    quiet = fe.judge_targets([scene], targets, batch=3, device="cpu", gripper=g, substeps=1)
    assert capsys.readouterr().out == ""  # quiet by default
    loud = fe.judge_targets([scene], targets, batch=3, device="cpu", gripper=g, substeps=1, verbose=True)
    lines = capsys.readouterr().out.splitlines()
    assert [v["success"] for v in loud.values()] == [v["success"] for v in quiet.values()]
    assert lines[0] == "physics: 1 grasps to simulate (of 1 chosen) in 1 newton models"
    assert lines[1] == "physics model 1/1: 1 grasps on 1 scenes"
    assert lines[2].startswith("grasp model: 1 grasps (0 unreachable, not simulated), 36 particles, built in ")
    assert lines[3].startswith("grasp first step: ")
    assert [ln.split(":")[0] for ln in lines[4:8]] == ["grasp descend", "grasp close", "grasp lift", "grasp hold"]
    assert lines[4].startswith("grasp descend: 3 frames, 3 steps in ")
    assert lines[8].startswith("physics model 1/1 judged: ") and len(lines) == 9


def test_reach_check_plans_every_sweep_row_and_counts_them(tmp_path):
    """tools/reach_check.py: each row's reach is the judge's plan of its grasp point; the summary counts
    them. A 5 cm box beside the towel: a pick on the table at the box's foot is blocked as given."""
    import csv
    import json

    from wrinkle_jax._src.cloth.gripper import plan_grasps
    from wrinkle_jax._src.cloth.scene import Obstacle

    sys.path.insert(0, str(ROOT / "tools"))
    import reach_check

    base = _fold_scene()
    scene = ClothScene(base.towels, (Obstacle("box", (0.27, 0.0), (0.06, 0.2, 0.05)),), family="tiny", seed=3,
                       scene_id="fold")
    path = tmp_path / "tiny.npz"
    save_scenes([scene], path)
    items = fe.family_items([scene], shape=(240, 320), cameras=True, held_out=None)
    items[0].depth  # noqa: B018 (renders the scene)
    s = items[0].surfaces["fold"]
    picks = {"fold": _nearest_pixel(s, (0.0, 0.0)), "foot": _nearest_pixel(s, (0.235, 0.0), cloth=False)}
    sweep = tmp_path / "sweep.csv"
    with open(sweep, "w", newline="") as f:
        w = csv.DictWriter(f, ["scene_id", "label", "row", "col", "success"])
        w.writeheader()
        for name, px in picks.items():
            w.writerow(dict(scene_id="fold", label=name, row=px[0], col=px[1], success="true"))
    reach_check.main([str(path), str(sweep), "--json", str(tmp_path / "r.json")])
    got = json.loads((tmp_path / "r.json").read_text())
    want = {n: plan_grasps([scene], [tuple(s["world_points"][px][:2])])[0]["reach"] for n, px in picks.items()}
    assert {r["strategy"]: r["reach"] for r in got["rows"]} == want
    assert want["fold"] == "as given" and want["foot"] != "as given"
    table = {t["strategy"]: t for t in got["summary"]}
    assert table["fold"]["label_and_reachable"] == 1 and table["fold"]["as given"] == 1
    assert table["foot"]["label_and_reachable"] == (want["foot"] != "unreachable")


def test_curated_stability_all_pools_the_two_stability_keys():
    """The stored stability of today's default: its pooled table is stability_summary of the two runs'
    grasps, and no scene is in both."""
    import json

    wsf = json.loads((ROOT / "benchmarks" / "results" / "families-physics-gpu-h200.json").read_text())["with_support_floor"]
    first, rest = wsf["stability"]["grasps"], wsf["stability_rest"]["grasps"]
    assert not {g["scene_id"] for g in first} & {g["scene_id"] for g in rest}
    pooled = fe.stability_summary(first + rest)
    assert [(s["family"], s["grasps"], s["fully_stable"]) for s in pooled] == \
        [(s["family"], s["grasps"], s["fully_stable"]) for s in wsf["stability_all"]["table"]]
    assert [round(s["agreement"], 4) for s in pooled] == [round(s["agreement"], 4) for s in wsf["stability_all"]["table"]]
    assert wsf["stability_all"]["grasps"] == len(first) + len(rest) == 90

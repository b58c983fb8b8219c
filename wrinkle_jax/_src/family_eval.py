"""The grasp benchmark end to end on scene families: each strategy's chosen pixel grasped by the simulated
hand, the physics verdict beside the geometric label.

    scenes = load_family_set("plateau.npz")                      # ClothScenes (cloth/families.py)
    items = family_items(scenes, shape=(240, 320))               # rendered + labelled on first access
                                                                 # (cameras=True: sampled per scene)
    sweep = evaluate(items, strategy_settings((240, 320)))[0]    # select_grasp per scene and strategy
    rows, info = physics_rows(scenes, items, sweep, hand="three_finger")

`physics_rows` gives the report rows of `wrinkle_jax._src.report` (scene_id, family, strategy,
success_label, success_physics, seconds), the geometric label beside the physics verdict.

From pixel to grasp (the decisions):

* The grasp point of a chosen pixel is the true surface point seen there (`RenderedScene.world_points`,
  the noiseless ray hit: defined at depth holes too, so a hole the strategy picked still has the point
  the camera looked at; under a tilted camera too). The hand descends vertically at its (x, y), as the
  geometric label assumes.
* `family_items(cameras=True)`: each scene seen by its own sampled camera (`scene_camera`: fixed by the
  scene's seed, held-out camera seeds for held-out scenes); `item.camera` records the view, and
  `physics_rows` passes it into each grasp's details.
* A pixel whose surface is the table or an obstacle is grasped there all the same (`off_cloth="grasp"`):
  that is where the robot would go, and fingers closing beside a towel's edge may still catch it, which
  only the simulation can tell. `off_cloth="fail"` calls it a failure without simulating.
* No pixel (the strategy failed) or no surface under it (the ray left the table) is a failure, not
  simulated (`source` in the details says which).

Identical grasps (the same pixel of one scene, chosen by several strategies) are simulated once; the
grasps of up to `batch` scenes whose towels share a grid and a material are one newton model
(`judge.judge_grasps` takes lists). With `stability=True` each grasp runs with its ten perturbations
(`judge.stability`, the nominal verdict among them) and `stability_summary` gives, per family and
strategy, the share of perturbed verdicts that agree with the nominal one.
"""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from .report import strategy_name

__all__ = ["family_items", "grasp_targets", "judge_targets", "physics_rows", "scene_camera", "stability_summary",
           "stability_table", "OFF_CLOTH"]

OFF_CLOTH = ("grasp", "fail")


def _scene_id(sc, i) -> str:
    return sc.scene_id or f"scene{i}"


# Scene families whose cloths need the cameras of another `cameras.FAMILY_RANGES` entry.
_CAMERA_RANGES = {"large_material": "large"}


def scene_camera(scene, held_out: bool | None = None):
    """The sampled camera (`cloth.cameras`) of one scene, fixed by its seed: camera seed = the scene's seed,
    in the held-out camera range (`HELD_OUT_START` + seed) when the scene is held out. held_out None:
    held out when the seed lies in its family's test seeds (`families.FAMILIES`); a scene of no family
    takes a training camera."""
    from .cloth.cameras import HELD_OUT_START, sample_camera
    from .cloth.families import FAMILIES
    from .cloth.scene import as_scene

    sc = as_scene(scene)
    seed = int(sc.seed)
    if not 0 <= seed < HELD_OUT_START:
        raise ValueError(f"scene {sc.scene_id!r}: a sampled camera needs a scene seed in 0..{HELD_OUT_START - 1}, "
                         f"got {seed}; pass cameras= a list of cameras.Camera instead.")
    if held_out is None:
        spec = FAMILIES.get(sc.family)
        held_out = spec is not None and seed in spec.test_seeds
    ranges = _CAMERA_RANGES.get(sc.family, sc.family or "default")
    return sample_camera(seed + (HELD_OUT_START if held_out else 0), ranges, held_out=bool(held_out))


def _fixed_camera_record(shape, noise, camera_height) -> dict:
    """The camera record (as `Camera.to_dict`) of family_items' fixed camera (straight down)."""
    from .cloth.noise import SENSORS, KinectNoise, noise_model

    model = noise_model(noise, KinectNoise())
    sensor = None if model is None else next(k for k, v in SENSORS.items() if isinstance(model, v))
    return dict(height=float(camera_height), tilt_deg=0.0, tilt_axis_deg=0.0, shape=list(shape), sensor=sensor,
                seed=None)


def _scene_cameras(scenes, cameras, held_out, shape, sensor=None):
    """Per scene its Camera (or None: the fixed camera) at the image shape (and sensor) asked for."""
    import dataclasses

    from .cloth.cameras import Camera
    from .cloth.noise import SENSORS

    if sensor is not None and sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {sorted(SENSORS)} or None, got {sensor!r}.")
    if cameras is None or cameras is False:
        if shape is None:
            raise ValueError("family_items needs shape= (H, W) with the fixed camera (cameras=None).")
        if sensor is not None:
            raise ValueError("sensor= replaces the sensor of sampled or given cameras; the fixed camera "
                             "(cameras=None) is always Kinect v1. Pass cameras=True with it.")
        return [None] * len(scenes)
    if cameras is True or cameras == "sampled":
        cams = [scene_camera(sc, held_out) for sc in scenes]
    elif isinstance(cameras, (list, tuple)) and all(isinstance(c, Camera) for c in cameras):
        if len(cameras) != len(scenes):
            raise ValueError(f"cameras= needs one Camera per scene, got {len(cameras)} for {len(scenes)} scenes.")
        cams = list(cameras)
    else:
        raise ValueError(f"cameras must be None, True / 'sampled' or a list of cameras.Camera, got {cameras!r}.")
    if sensor is not None:
        cams = [dataclasses.replace(c, sensor=sensor) for c in cams]
    return cams if shape is None else [dataclasses.replace(c, shape=tuple(int(v) for v in shape)) for c in cams]


def family_items(scenes, *, shape=(240, 320), noise=True, camera_height=0.75, cameras=None, held_out=None,
                 sensor=None):
    """ClothScenes (or ClothStates) as sweep items, rendered (`cloth.render`) and labelled
    (`cloth.labels.grasp_labels`) on first access; the render's surface (world points, cloth mask, towel
    id) stays in `item.surfaces[scene_id]` (one dict shared by the items) for `grasp_targets` after the
    sweep has released the frames. `item.camera`: the view's record (height, tilt_deg, tilt_axis_deg,
    shape, sensor, seed).

    Args:
        cameras: None: every scene from one camera `camera_height` above the table, straight down, with
            `noise` (Kinect noise seeded with the scene's seed); True or "sampled": each scene seen by its
            own sampled camera (`scene_camera`: height, tilt, sensor and noise seed fixed by the scene's
            seed; held-out camera seeds for held-out scenes, as `held_out` says); or one
            `cameras.Camera` per scene.
        shape: (H, W) of every image; None with cameras: each camera's own.
        held_out: sampled cameras: None: per scene by its family's test seeds; True / False: every scene.
        sensor: None, or "kinect_v1" / "tof" (`noise.SENSORS`) for every view in place of its camera's own,
            the view otherwise kept (height, tilt, shape, noise seed): the same scenes seen by each sensor.
    """
    from .cloth.scene import as_scene
    from .sweep_scenes import SceneItem

    scenes = [as_scene(s) for s in scenes]
    cams = _scene_cameras(scenes, cameras, held_out, shape, sensor)
    surfaces: dict = {}

    def make(sid, sc, cam):
        from .cloth import labels as lab
        from .cloth import render as ren

        kw = (dict(shape=tuple(shape), camera_height=camera_height, noise=noise, seed=int(sc.seed)) if cam is None
              else cam.render_kwargs())
        r = ren.render(sc, **kw)
        labels = lab.grasp_labels(r)
        surfaces[sid] = dict(world_points=r.world_points, cloth_mask=r.cloth_mask, towel_id=r.towel_id)
        return dict(depth=r.depth, rgb=r.rgb, intrinsics=r.intrinsics, mask=r.cloth_mask,
                    judge=lambda px: lab.judge(labels, px), rendered=r, labels=labels)

    items, seen = [], set()
    for i, (sc, cam) in enumerate(zip(scenes, cams)):
        sid = _scene_id(sc, i)
        if sid in seen:
            raise ValueError(f"two scenes are called {sid!r}; scene ids must be unique in a family set.")
        seen.add(sid)
        view = [list(shape), repr(noise), float(camera_height)] if cam is None else ["camera", cam.to_dict()]
        fp = ["cloth-scene", np.asarray(sc.vertices), [list(t.grid_shape) for t in sc.towels], int(sc.seed), sid,
              [o.to_dict() for o in sc.obstacles], *view]
        hw = tuple(shape) if cam is None else tuple(cam.shape)
        item = SceneItem(sid, fingerprint=fp, shape=hw, factory=lambda sid=sid, sc=sc, cam=cam: make(sid, sc, cam))
        item.surfaces = surfaces
        item.camera = _fixed_camera_record(shape, noise, camera_height) if cam is None else cam.to_dict()
        items.append(item)
    return items


def _surface(item) -> dict:
    """The item's render surface, rendering it again when the sweep resumed without making it."""
    if not hasattr(item, "surfaces"):
        raise ValueError(f"item {item.scene_id!r} has no render surface; make the items with family_items.")
    if item.scene_id not in item.surfaces:
        item.release()
        item.depth  # noqa: B018 (makes the scene, which stores its surface)
    return item.surfaces[item.scene_id]


def grasp_targets(items, sweep_rows, *, off_cloth: str = "grasp") -> dict:
    """Per (scene_id, strategy name) the grasp to simulate: dict(pixel, point (x, y) or None, source).

    source: "cloth", "table" (table or obstacle), "no pixel", "no surface"; point is None where the
    grasp is a failure without simulation (module docstring)."""
    if off_cloth not in OFF_CLOTH:
        raise ValueError(f"off_cloth must be one of {OFF_CLOTH}, got {off_cloth!r}.")
    by_id = {it.scene_id: it for it in items}
    out = {}
    for r in sweep_rows:
        if r["scene_id"] not in by_id:
            raise ValueError(f"sweep row of scene {r['scene_id']!r}, which is not among the items.")
        key = (r["scene_id"], strategy_name(r["label"]))
        if r.get("row") is None or r.get("col") is None or not np.isfinite(float(r["row"])):
            out[key] = dict(pixel=None, point=None, source="no pixel")
            continue
        s = _surface(by_id[r["scene_id"]])
        h, w = s["cloth_mask"].shape
        px = (min(max(int(round(float(r["row"]))), 0), h - 1), min(max(int(round(float(r["col"]))), 0), w - 1))
        p = s["world_points"][px]
        if not np.all(np.isfinite(p)):
            out[key] = dict(pixel=px, point=None, source="no surface")
        elif s["cloth_mask"][px]:
            out[key] = dict(pixel=px, point=(float(p[0]), float(p[1])), source="cloth")
        else:
            out[key] = dict(pixel=px, point=None if off_cloth == "fail" else (float(p[0]), float(p[1])),
                            source="table")
    return out


def _model_key(sc) -> tuple:
    """What one grasp model shares (`gripper.MODEL_KEYS`: grid, material, solver): scenes that differ in it
    are simulated in separate models."""
    from .cloth.gripper import MODEL_KEYS, _grasp_config

    return tuple(sorted({(t.grid_shape, tuple(getattr(_grasp_config(t), k) for k in MODEL_KEYS)) for t in sc.towels}))


def _batches(keys, scenes_by_id, batch):
    """The unique grasps (scene_id, pixel) in groups of at most `batch` scenes of one model key."""
    groups = defaultdict(list)
    for k in keys:
        groups[_model_key(scenes_by_id[k[0]])].append(k)
    for ks in groups.values():
        ids = list(dict.fromkeys(k[0] for k in ks))
        for i in range(0, len(ids), batch):
            chunk = set(ids[i:i + batch])
            yield [k for k in ks if k[0] in chunk]


def _out_of_memory(keys, scenes, stability, batch, device, err) -> MemoryError:
    """The error for a grasp model that did not fit on its device: its size and what to do."""
    grasps = f"{len(keys)} grasps" + (" (each with its perturbations)" if stability else "")
    return MemoryError(
        f"the newton model of {grasps} on {len(set(k[0] for k in keys))} scenes "
        f"({sum(len(s.towels) for s in scenes)} towels, one copy of its scene per grasp) did not fit on "
        f"device {device or 'default'}: {err}. Lower batch (now {batch} scenes per model; --batch of "
        f"benchmarks/evaluate_families.py), or free that device's memory (another process, or JAX "
        f"preallocating it in this one: XLA_PYTHON_CLIENT_PREALLOCATE=false before JAX is imported).")


def judge_targets(scenes, targets, *, hand="three_finger", batch=8, stability=False, device=None,
                  verbose=False, on_model=None, judged=None, **judge_kw) -> dict:
    """Simulate the targets of `grasp_targets` (each unique (scene, pixel) once, `batch` scenes a model).
    `on_model`: called after every model with every verdict known so far (this run's and all of `judged`,
    those of grasps this run did not choose included), so a caller that keeps them when a long run is cut
    loses nothing it was given. `judged`: verdicts of an earlier run with the same hand and settings,
    keyed as the result (`load_verdicts`); those grasps are taken as they are and not simulated again.
    `verbose`: a line per model (before and after) and the simulation's progress
    (`gripper.print_progress`: the model's build, the first step, each phase of the path).

    Returns per unique (scene_id, pixel): the judge's verdict (`judge.judge_grasps`; with stability, the
    nominal verdict with "agreement" and "perturbed" added) and "seconds", its model's wall time over
    its grasps."""
    from .cloth import judge as jd
    from .cloth.scene import as_scene

    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be an int >= 1 (scenes per newton model), got {batch!r}.")
    scenes_by_id = {_scene_id(sc, i): sc for i, sc in enumerate(as_scene(s) for s in scenes)}
    points = {}
    for (sid, _), t in targets.items():
        if t["point"] is not None:
            if sid not in scenes_by_id:
                raise ValueError(f"a grasp on scene {sid!r}, which is not among the scenes.")
            points.setdefault((sid, t["pixel"]), t["point"])
    verdicts = {k: v for k, v in (judged or {}).items() if k in points}
    if stability and any("agreement" not in v for v in verdicts.values()):
        raise ValueError("judged= holds verdicts without stability, but stability=True: resume a run made with "
                         "the same settings, or start afresh.")
    batches = list(_batches([k for k in points if k not in verdicts], scenes_by_id, int(batch)))
    if verbose:
        before = f"; {len(verdicts)} judged before" if verdicts else ""
        print(f"physics: {len(points) - len(verdicts)} grasps to simulate (of {len(targets)} chosen{before}) in "
              f"{len(batches)} newton models", flush=True)
    for m, keys in enumerate(batches):
        sc, pts = [scenes_by_id[k[0]] for k in keys], [points[k] for k in keys]
        if verbose:
            print(f"physics model {m + 1}/{len(batches)}: {len(keys)} grasps on {len(set(k[0] for k in keys))} "
                  f"scenes{' (each with its ten perturbations)' if stability else ''}", flush=True)
        t0 = time.perf_counter()
        try:
            if stability:
                res = jd.stability(sc, pts, hand, device=device, verbose=verbose, **judge_kw)["points"]
                vs = [dict(p["nominal"], agreement=p["agreement"], perturbed=p["perturbed"]) for p in res]
            else:
                vs = jd.judge_grasps(sc, pts, hand, device=device, verbose=verbose, **judge_kw)
        except RuntimeError as e:  # Warp reports a failed device allocation as a RuntimeError
            if "allocate" not in str(e) and "out of memory" not in str(e):
                raise
            raise _out_of_memory(keys, sc, stability, batch, device, e) from e
        per = (time.perf_counter() - t0) / len(keys)
        for k, v in zip(keys, vs):
            verdicts[k] = dict(v, seconds=per)
        if verbose:
            print(f"physics model {m + 1}/{len(batches)} judged: {sum(bool(v['success']) for v in vs)} of "
                  f"{len(vs)} succeed, {per * len(keys):.1f} s ({per:.1f} s a grasp)", flush=True)
        if on_model is not None:
            on_model({**(judged or {}), **verdicts})
    return verdicts


# the verdict fields each grasp's record keeps (physics_rows' info["grasps"])
VERDICT_FIELDS = ("reason", "reach", "held", "towels_lifted", "layers_pinched", "lifted_share", "off_table_share",
                  "in_hand_at_lift", "in_hand_at_hold_end", "top", "tip_grip")


def stored_physics(sweep_rows, verdicts) -> dict:
    """{(scene_id, strategy name): success} for the sweep rows whose chosen (scene, pixel) has a verdict in
    `verdicts` (`load_verdicts`): a verdict belongs to a pixel and a hand, not to the strategy that chose
    it. Rows without a grasp (no pixel, or NaN) get none. `report.rows_from_sweep` takes the result."""
    out = {}
    for r in sweep_rows:
        row, col = r.get("row"), r.get("col")
        if row is None or col is None or not np.isfinite(float(row)) or not np.isfinite(float(col)):
            continue
        v = verdicts.get((r["scene_id"], (int(row), int(col))))
        if v is not None:
            out[(r["scene_id"], strategy_name(r["label"]))] = bool(v["success"])
    return out


def load_verdicts(spec, *, hand, stability=False) -> dict:
    """Verdicts to resume from, keyed (scene_id, (row, col)) as `judge_targets` takes them as `judged`.

    `spec` is a path, or "path:key" for a key of a JSON file (e.g. a results file's
    "with_support_floor"; "a/b" for key b inside key a). The file (or key) is either a verdicts file of
    `evaluate_families.py` (`{"hand", "stability", "verdicts": [...]}`, what a cut run leaves in its --out
    folder), or a results
    file of `benchmarks/physics_results.py` (`{"hand", "grasps": {family: [...]}}`): its grasps' physics
    verdicts, those of grasps with no pixel or no verdict left out. Either must name the hand it was
    judged with, and it must be `hand`; results files hold nominal verdicts only, so they cannot resume a
    `stability` run."""
    import json
    import os

    path, key = str(spec), None
    if not os.path.isfile(path) and ":" in path:
        path, key = path.rsplit(":", 1)
    if not os.path.isfile(path):
        raise ValueError(f"verdicts {spec!r}: no file {path!r}; give a verdicts or results JSON, "
                         f"optionally as PATH:KEY.")
    try:
        with open(path) as f:
            obj = json.load(f)
    except ValueError as e:
        raise ValueError(f"verdicts {spec!r}: {path} is not JSON ({e}).") from None
    for part in key.split("/") if key is not None else ():
        if not isinstance(obj, dict) or not isinstance(obj.get(part), dict):
            keys = sorted(k for k, v in obj.items() if isinstance(v, dict)) if isinstance(obj, dict) else []
            raise ValueError(f"verdicts {spec!r}: {path} has no object under key {part!r}; there: {keys}.")
        obj = obj[part]
    if not isinstance(obj, dict) or not ("verdicts" in obj or isinstance(obj.get("grasps"), dict)):
        raise ValueError(f"verdicts {spec!r} is neither a verdicts file (a dict with 'verdicts') nor a physics "
                         f"results file (a dict with 'grasps' per family).")
    results = "verdicts" not in obj
    if obj.get("hand") is None:
        raise ValueError(f"verdicts {spec!r} does not name its hand (key 'hand'); only verdicts of the hand "
                         f"{hand!r} can be resumed: add it if you know it, or judge afresh.")
    if obj["hand"] != hand or (not results and bool(obj.get("stability")) != bool(stability)):
        raise ValueError(f"verdicts {spec!r} holds verdicts of hand {obj['hand']!r}, stability "
                         f"{False if results else bool(obj.get('stability'))}; this run asks for hand {hand!r}, "
                         f"stability {bool(stability)}. Use the same settings, or another --out.")
    if results and stability:
        raise ValueError(f"verdicts {spec!r}: a results file keeps nominal verdicts only, without the ten "
                         f"perturbations a --stability run needs; resume it from its own verdicts file.")
    try:
        if not results:
            return {(v["scene_id"], tuple(v["pixel"])): {k: x for k, x in v.items() if k not in ("scene_id", "pixel")}
                    for v in obj["verdicts"]}
        return {(g["scene_id"], tuple(g["pixel"])): dict(success=bool(g["physics"]), seconds=g.get("seconds"),
                                                          **{k: g.get(k) for k in VERDICT_FIELDS})
                for fam in obj["grasps"].values() for g in fam
                if g.get("pixel") is not None and g.get("physics") is not None}
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"verdicts {spec!r}: an entry lacks scene_id, pixel or its verdict ({e!r}).") from None


def physics_rows(scenes, items, sweep_rows, *, hand="three_finger", batch=8, stability=False,
                 off_cloth="grasp", device=None, verbose=False, on_model=None, judged=None,
                 **judge_kw) -> tuple[list[dict], dict]:
    """Report rows with the physics verdict of every sweep row's grasp, and the details (`on_model`,
    `judged`: see `judge_targets`).

    Returns (rows, info): rows as `report.FIELDS` (family = the scene's family, seconds = the strategy's
    time); info = dict(grasps: per row its target, verdict fields and physics_seconds (its model's wall
    time over its grasps); simulated: how many unique grasps have a verdict, `judged` ones included;
    physics_s: their models' wall time, as stored with each verdict; resumed: how many of them came
    from `judged`; run_s: the wall time of this call's own models; rows_per_grasp)."""
    from .cloth.scene import as_scene

    scenes = [as_scene(s) for s in scenes]
    family = {_scene_id(sc, i): sc.family or "scenes" for i, sc in enumerate(scenes)}
    targets = grasp_targets(items, sweep_rows, off_cloth=off_cloth)
    by_item = {it.scene_id: it for it in items}
    verdicts = judge_targets(scenes, targets, hand=hand, batch=batch, stability=stability, device=device,
                             verbose=verbose, on_model=on_model, judged=judged, **judge_kw)
    physics_s = sum(v["seconds"] or 0.0 for v in verdicts.values())  # the models' wall time, resumed ones included
    resumed = [k for k in verdicts if k in (judged or {})]  # judge_targets never simulates a judged grasp again
    run_s = physics_s - sum(verdicts[k]["seconds"] or 0.0 for k in resumed)
    rows, grasps = [], []
    for r in sweep_rows:
        name = strategy_name(r["label"])
        t = targets[(r["scene_id"], name)]
        v = verdicts.get((r["scene_id"], t["pixel"])) if t["point"] is not None else None
        ok = bool(v["success"]) if v is not None else False
        rows.append(dict(scene_id=r["scene_id"], family=family[r["scene_id"]], strategy=name,
                         success_label=bool(r["success"]), success_physics=ok, seconds=float(r["time_s"])))
        g = dict(rows[-1], pixel=t["pixel"], point=t["point"], source=t["source"],
                 camera=getattr(by_item.get(r["scene_id"]), "camera", None))
        if v is not None:
            g.update({k: v[k] for k in VERDICT_FIELDS if k in v})
            g["physics_seconds"] = v["seconds"]
            if stability:
                g["agreement"], g["perturbed"] = v["agreement"], v["perturbed"]
        grasps.append(g)
    info = dict(grasps=grasps, simulated=len(verdicts), physics_s=physics_s, resumed=len(resumed), run_s=run_s,
                hand=hand, stability=bool(stability),
                rows_per_grasp=len(rows) / len(verdicts) if verdicts else float("nan"))
    return rows, info


def stability_summary(grasps) -> list[dict]:
    """Per (family, strategy) of `physics_rows`' info["grasps"] (with stability): the simulated grasps,
    the mean share of perturbed verdicts agreeing with the nominal one, how many agreed fully, and, where
    every grasp of the row keeps its perturbed verdicts, that share per kind of perturbation (`by_kind`:
    "shift", "tilt", "yaw", the first word of judge.stability's names; not over a subset of the row)."""
    by, kinds, partial = defaultdict(list), defaultdict(lambda: defaultdict(list)), set()
    for g in grasps:
        if "agreement" in g:
            for key in ((g["family"], g["strategy"]), ("all", g["strategy"])):
                by[key].append(float(g["agreement"]))
                if not g.get("perturbed"):
                    partial.add(key)
                    continue
                nominal = next((g[k] for k in ("success_physics", "physics", "success") if k in g), None)
                if nominal is None:
                    raise ValueError(f"stability: grasp {g.get('scene_id')!r} has perturbed verdicts but no nominal "
                                     f"one (success_physics, physics or success).")
                for p in g["perturbed"]:
                    kinds[key][p["name"].split()[0]].append(bool(p["success"]) == bool(nominal))
    out = []
    for (f, s), a in sorted(by.items()):
        row = dict(family=f, strategy=s, grasps=len(a), agreement=float(np.mean(a)),
                   fully_stable=int(sum(x == 1.0 for x in a)))
        if kinds.get((f, s)) and (f, s) not in partial:
            row["by_kind"] = {k: float(np.mean(v)) for k, v in sorted(kinds[(f, s)].items())}
        out.append(row)
    return out


def stability_table(summary) -> str:
    """`stability_summary` as a Markdown table (a column a kind of perturbation where it has them)."""
    if not summary:
        return "Stability: not measured (run with --stability)."
    kinds = sorted({k for s in summary for k in s.get("by_kind", {})})
    lines = ["Stability of the physics verdict (ten perturbations per grasp: +-2 mm in x and y, 10 degrees "
             "of approach tilt four ways, +-10 degrees of yaw):", "",
             "| family | strategy | grasps | agreement with the nominal verdict | fully stable |"
             + "".join(f" {k} |" for k in kinds),
             "|---|---|---:|---:|---:|" + "---:|" * len(kinds)]
    for s in summary:
        lines.append(f"| {s['family']} | {s['strategy']} | {s['grasps']} | {100 * s['agreement']:.0f} % | "
                     f"{s['fully_stable']}/{s['grasps']} |"
                     + "".join(f" {100 * s['by_kind'][k]:.0f} % |" if k in s.get("by_kind", {}) else " - |"
                               for k in kinds))
    return "\n".join(lines)

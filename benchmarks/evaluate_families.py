"""The grasp benchmark's report per scene family (issue 35, item 3), written into docs/evaluation.md.

    # run the evaluation on stored sets (family = set name; --cameras: also under sampled cameras)
    python benchmarks/evaluate_families.py --sets default p48s8_rested --limit 20 --shape 120 160 \
        --backend warp --cameras --doc docs/evaluation.md
    # or from rows made elsewhere (physics verdicts included), or from evaluation CSVs
    python benchmarks/evaluate_families.py --rows rows.csv --doc docs/evaluation.md
    python benchmarks/evaluate_families.py --sweep-csv plateau=eval-plateau.csv piles=eval-piles.csv --doc ...
    # the same rows judged by stored hand verdicts (by scene and pixel), into a second section of the page
    python benchmarks/evaluate_families.py --sweep-csv ... --verdicts results.json:KEY --strategies highest \
        graspability --doc docs/evaluation.md --doc-section families-physics-report --figure ''
    # scene families (benchmarks/make_families.py), success judged by the simulated hand; --cameras:
    # each scene seen by its own sampled camera (--camera-shapes: at the camera's own image size)
    python benchmarks/evaluate_families.py --families-file plateau.npz pile.npz --physics \
        --hand three_finger [--stability] [--cameras [--camera-shapes]] --strategies highest graspability \
        [--verbose]   # progress: the sweep, each newton model built, each phase of the hand's path

Rows (one per grasp): scene_id, family, strategy, success_label, success_physics (empty until the
physics judge has run), seconds; `wrinkle_jax._src.report` has the statistics (Wilson intervals,
McNemar's exact test against `--reference`, Cohen's kappa of label against physics). Writes
`<out>/families-rows.csv`, `<out>/families-report.json` (with --physics also `<out>/families-grasps.json`:
per grasp its pixel, world point, verdict and physics seconds; `wrinkle_jax._src.family_eval`; and,
rewritten after every newton model, `<out>/families-verdicts-partial.json`, which `--resume` takes up after a
cut run; `--resume-from` adds the verdicts of other runs or of a curated results file), the figure (`--figure`, default
docs/evaluation_families.png) and the Markdown between the markers of `--doc` (or prints it).
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wrinkle_jax._src import report as rep  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def _variants(entries, args):
    """Settings or sweep rows (both name their "strategy" and "label") less the paper's variants that
    --wrinkledness-variants leaves out."""
    if not args.wrinkledness_variants:
        return list(entries)
    keep = {f"wrinkledness {v}" for v in args.wrinkledness_variants}
    return [e for e in entries if e["strategy"] != "wrinkledness" or rep.strategy_name(e["label"]) in keep]


def _sweep_by_shape(items, args, tag):
    """Sweep rows of `items` (resumable CSVs under args.out), one sweep per frame size: the windows scale
    with it."""
    from wrinkle_jax._src.evaluate import evaluate, strategy_settings

    groups: dict = {}
    for it in items:
        groups.setdefault(tuple(it.frame_shape), []).append(it)
    rows = []
    for hw, group in groups.items():
        settings = _variants(strategy_settings(hw, backend=args.backend, probe_item=group[0],
                                               strategies=args.strategies), args)
        t0 = time.perf_counter()
        got = evaluate(group, settings, out=Path(args.out) / f"families-{tag}-{hw[0]}x{hw[1]}.csv",
                       progress="always" if args.verbose else False)[0]
        if args.verbose:
            print(f"sweep {tag} {hw[0]}x{hw[1]}: {len(got)} rows ({len(group)} scenes x {len(settings)} strategies) "
                  f"in {time.perf_counter() - t0:.1f} s", flush=True)
        rows += got
    return rows


def _views(args) -> str:
    """The sweep CSV's name part for sampled cameras (a forced sensor named: its rows differ)."""
    return "+cameras" + (f"+{args.sensor}" if args.sensor else "")


def _evaluate_set(name, args, out, cameras=False):
    """Sweep rows of the evaluation on stored set `name` (resumable CSV under out); with `cameras`, each
    scene seen by its sampled camera (held-out camera seeds, `family_eval.scene_camera`)."""
    from wrinkle_jax._src import family_eval as fe
    from wrinkle_jax._src.evaluate import scene_items

    shape = tuple(args.shape)
    if cameras:
        from wrinkle_jax._src.cloth.sceneset import load_scenes, split_scene_set

        states = load_scenes(name)
        states = states if args.split == "all" else split_scene_set(states)[args.split]
        items = fe.family_items(_slice(states, args), cameras=True, held_out=True,
                                shape=None if args.camera_shapes else shape, sensor=args.sensor)
    else:
        items = _slice(scene_items(name, shape=shape, limit=_end(args), split=args.split), args)
    if not items:
        raise ValueError(f"--sets {name} --split {args.split} holds no scenes{_sliced(args)}.")
    return _sweep_by_shape(items, args, f"{Path(name).stem}{_views(args) if cameras else ''}")


def _end(args):
    """Scenes a source must give for --skip and --limit (None: all)."""
    return None if args.limit is None else args.skip + args.limit


def _slice(scenes, args):
    """The scenes --skip and --limit select, in their stored order."""
    return scenes[args.skip:_end(args)]


def _sliced(args):
    """Where --skip selected nothing: said in the error."""
    return f" from scene {args.skip + 1} on (--skip {args.skip}); lower --skip" if args.skip else ""


def _sweep_csv(spec, args, verdicts):
    """Report rows of one --sweep-csv FAMILY=PATH: its sweep rows of the strategies asked for
    (--strategies, --wrinkledness-variants), each with the stored hand verdict of its (scene, pixel)
    where --verdicts has one."""
    from wrinkle_jax._src.sweep_table import read_results

    family, sep, path = spec.partition("=")
    if not sep or not family or not path:
        raise ValueError(f"--sweep-csv takes FAMILY=PATH, got {spec!r}.")
    from wrinkle_jax._src.family_eval import stored_physics

    sweep = _variants([r for r in read_results(path) if not args.strategies or r["strategy"] in args.strategies], args)
    return rep.rows_from_sweep(sweep, family, stored_physics(sweep, verdicts))


def _sweep_families_file(source, args, out):
    """(scenes, items, sweep rows) of the ClothScenes of `source` (a stored family set name or an .npz of
    save_scenes): every strategy's chosen pixel and its geometric label; with --cameras each scene seen by
    its sampled camera (held-out camera seeds for --split test, training ones for train / val, by the
    family's test seeds for all)."""
    from wrinkle_jax._src import family_eval as fe
    from wrinkle_jax._src.cloth.sceneset import load_family_set, split_scene_set

    scenes = load_family_set(source)
    scenes = scenes if args.split == "all" else split_scene_set(scenes)[args.split]
    scenes = _slice(scenes, args)
    if not scenes:
        raise ValueError(f"--families-file {source} --split {args.split} holds no scenes{_sliced(args)}.")
    shape = None if args.cameras and args.camera_shapes else tuple(args.shape)
    held_out = None if args.split == "all" else args.split == "test"
    items = fe.family_items(scenes, shape=shape, cameras=True if args.cameras else None, held_out=held_out,
                            sensor=args.sensor)
    sweep = _sweep_by_shape(items, args, f"{Path(str(source)).stem}{_views(args) if args.cameras else ''}")
    return scenes, items, sweep


def _evaluate_families_files(args, out, physics_info):
    """Report rows of every --families-file (family = each scene's family); with --physics the hand's
    verdicts, the grasps of all files batched together (details appended to physics_info)."""
    from wrinkle_jax._src import family_eval as fe

    scenes, items, sweep = [], [], []
    for source in args.families_file:
        sc, it, sw = _sweep_families_file(source, args, out)
        scenes, items, sweep = scenes + sc, items + it, sweep + sw
    if len({sc.scene_id for sc in scenes}) != len(scenes):
        raise ValueError("--families-file: a scene id occurs in two files; scene ids must be unique.")
    if args.cameras:  # each scene's view (height, tilt, shape, sensor, seed); with --physics also per grasp
        write_json(out / "families-cameras.json", {it.scene_id: it.camera for it in items}, indent=1)
    if not args.physics:
        fam = {sc.scene_id: sc.family or "scenes" for sc in scenes}
        return [dict(r, family=fam[r["scene_id"]]) for r in rep.rows_from_sweep(sweep, "")]
    partial = out / "families-verdicts-partial.json"
    judged = None
    if args.resume or args.resume_from:  # the files given first, then this --out folder's own (newest)
        judged = {}
        for spec in (args.resume_from or []) + ([str(partial)] if args.resume and partial.exists() else []):
            judged.update(fe.load_verdicts(spec, hand=args.hand, stability=args.stability))

    def keep(verdicts):  # after every model: every verdict known, given ones included (--resume reads it)
        extra = ("agreement", "perturbed") if args.stability else ()
        write_json(partial, dict(hand=args.hand, stability=bool(args.stability), verdicts=[
            dict(scene_id=sid, pixel=list(px), success=v.get("success"), seconds=v.get("seconds"),
                 **{k: v.get(k) for k in fe.VERDICT_FIELDS + extra}) for (sid, px), v in verdicts.items()]),
                   indent=1, default=str)

    rows, info = fe.physics_rows(scenes, items, sweep, hand=args.hand, batch=args.batch, stability=args.stability,
                                 off_cloth=args.off_cloth, device=args.device, on_model=keep, judged=judged,
                                 verbose=args.verbose)
    physics_info.append(info)
    return rows


def collect_rows(args, out, physics_info=None) -> list[dict]:
    rows = []
    if args.families_file:
        rows += _evaluate_families_files(args, out, physics_info if physics_info is not None else [])
    for path in args.rows or ():
        rows += rep.read_rows(path)
    verdicts = {}
    if args.verdicts:
        from wrinkle_jax._src import family_eval as fe

        for spec in args.verdicts:  # later files win, as --resume-from's
            verdicts.update(fe.load_verdicts(spec, hand=args.hand))
    for spec in args.sweep_csv or ():
        rows += _sweep_csv(spec, args, verdicts)
    for name in () if args.cameras_only else args.sets or ():
        rows += rep.rows_from_sweep(_evaluate_set(name, args, out), Path(name).stem)
    for name in (args.sets or ()) if args.cameras else ():
        rows += rep.rows_from_sweep(_evaluate_set(name, args, out, cameras=True), f"{Path(name).stem}+cameras")
    return rep.check_rows(rows)


def _physics_summary(infos, out) -> dict:
    """The physics runs' totals (grasps simulated, seconds per grasp, stability per strategy), their
    grasps written to <out>/families-grasps.json, and their Markdown lines."""
    from wrinkle_jax._src import family_eval as fe

    grasps = [g for i in infos for g in i["grasps"]]
    simulated = sum(i["simulated"] for i in infos)
    seconds = sum(i["physics_s"] for i in infos)
    write_json(out / "families-grasps.json", grasps, indent=1, default=str)
    stab = fe.stability_summary(grasps)
    hand = infos[0]["hand"] if infos else None
    resumed = sum(i.get("resumed", 0) for i in infos)
    run_s = sum(i.get("run_s", i["physics_s"]) for i in infos)
    per = seconds / simulated if simulated else float("nan")
    ran = simulated - resumed
    # resumed verdicts keep the seconds of the run that made them: this run's own time is told apart
    resumed_md = (f"; {resumed} resumed, {ran} simulated in this run in {run_s:.0f} s"
                  f"{f' ({run_s / ran:.1f} s a grasp)' if ran else ''}" if resumed else "")
    md = (f"Physics judge: hand {hand}; {len(grasps)} chosen grasps, {simulated} judged (identical pixels of "
          f"one scene once), {seconds:.0f} s in all, {per:.1f} s per judged grasp"
          f"{' (each with its ten perturbations)' if infos and infos[0]['stability'] else ''}{resumed_md}; "
          f"off the cloth: {sum(g['source'] != 'cloth' for g in grasps)}.")
    if stab:
        md += "\n\n" + fe.stability_table(stab)
    return dict(hand=hand, grasps=len(grasps), simulated=simulated, physics_s=seconds, s_per_grasp=per,
                resumed=resumed, run_s=run_s, stability=stab, markdown=md)


def build_parser():
    p = argparse.ArgumentParser(prog="python benchmarks/evaluate_families.py", description=__doc__.split("\n")[0])
    src = p.add_argument_group("rows (any mix; at least one)")
    src.add_argument("--sets", nargs="+", help="stored scene sets to evaluate now; family = set name")
    src.add_argument("--rows", nargs="+", help="CSVs of report rows (scene_id, family, strategy, success_label, "
                     "success_physics, seconds)")
    src.add_argument("--sweep-csv", nargs="+", metavar="FAMILY=PATH",
                     help="row CSVs of python -m wrinkle_jax.evaluate, one family each")
    src.add_argument("--families-file", nargs="+", metavar="PATH",
                     help="stored family sets (a name of data/cloth_families_<name>.npz or an .npz of "
                     "benchmarks/make_families.py); family = each scene's family")
    verdicts_help = ("--sweep-csv: each row takes the stored verdict of --hand for its (scene, pixel), from "
                     "verdicts files or physics_results.py files (PATH:KEY, as --resume-from takes them); a family "
                     "is judged by physics where all its rows have one (--strategies, --wrinkledness-variants "
                     "select the rows)")
    src.add_argument("--verdicts", nargs="+", metavar="PATH[:KEY]", default=None, help=verdicts_help)
    phys = p.add_argument_group("physics judge (--families-file)")
    phys.add_argument("--physics", action="store_true", help="judge every chosen grasp with the simulated hand "
                      "(cloth/judge.py): success_physics, kappa of the label against it")
    phys.add_argument("--hand", default="three_finger", choices=("three_finger", "parallel_jaw"))
    phys.add_argument("--stability", action="store_true", help="each grasp with its ten perturbations (+-2 mm, "
                      "10 degrees of tilt and yaw); the agreement with the nominal verdict per strategy")
    phys.add_argument("--batch", type=int, default=8, help="scenes per newton model (default 8): each scene "
                      "brings its distinct chosen pixels (at most one per strategy) as grasps, each grasp a copy "
                      "of its scene with its own hand (x11 with --stability); lower it when the device runs out "
                      "of memory")
    phys.add_argument("--off-cloth", default="grasp", choices=("grasp", "fail"), help="a pixel on the table "
                      "or an obstacle: grasped there (default) or a failure without simulation")
    phys.add_argument("--device", default=None, help="newton's device (default: Warp's default)")
    phys.add_argument("--resume", action="store_true", help="take the verdicts of a cut run from "
                      "<out>/families-verdicts-partial.json (same hand and --stability) and simulate only the rest")
    phys.add_argument("--resume-from", nargs="+", metavar="PATH[:KEY]", default=None,
                      help="also take the verdicts of these files: verdicts files of other --out folders, or "
                      "physics_results.py results files (a key of one as PATH:KEY, e.g. benchmarks/results/"
                      "families-physics-gpu-h200.json:with_support_floor); same hand. With --resume, "
                      "<out>'s own file is read last. The verdicts file this run keeps holds them all")
    p.add_argument("--verbose", action="store_true", help="progress on stdout: the sweep's rows (and its "
                   "progress line on stderr), per newton model of the physics its grasps, particles and build "
                   "seconds, its first step (Warp's kernel compilation) and each phase of the hand's path")
    p.add_argument("--cameras", action="store_true", help="each scene seen by its own sampled camera "
                   "(cloth/cameras.py: 0.6-1.2 m, tilt 0-20 degrees, Kinect v1 or ToF; fixed by the scene's seed; "
                   "the image size stays --shape). --sets: also, as family <set>+cameras, with held-out camera "
                   "seeds; --families-file: instead of the fixed camera, held-out camera seeds for held-out "
                   "scenes (--split test, or the family's test seeds with --split all); the views in "
                   "<out>/families-cameras.json and, with --physics, per grasp")
    p.add_argument("--sensor", default=None, choices=("kinect_v1", "tof"), help="--cameras: every view with "
                   "this sensor in place of its sampled one (height, tilt, size and noise seed kept): the same "
                   "scenes under each sensor; tools/reach_check.py --sensor judges such a sweep's reach")
    p.add_argument("--cameras-only", action="store_true", help="--sets --cameras: only the <set>+cameras "
                   "families (the stored sets under their sampled cameras), not the sets under the fixed camera")
    p.add_argument("--camera-shapes", action="store_true", help="--cameras: each frame at its camera's own size "
                   "(320 x 240 to 1280 x 960; windows scaled per size) instead of --shape")
    p.add_argument("--limit", type=int, default=None, help="the first N scenes of each --sets or "
                   "--families-file source (after --split and --skip)")
    p.add_argument("--skip", type=int, default=0, help="leave out the first N scenes of each source (after "
                   "--split): with --limit, a slice, so one set's physics can be split over runs or machines "
                   "(a scene's camera and noise follow its own seed, not its place)")
    p.add_argument("--split", default="all", choices=("all", "train", "val", "test"))
    p.add_argument("--shape", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    p.add_argument("--backend", default="warp", choices=("numpy", "jax", "warp"))
    p.add_argument("--strategies", nargs="+", default=None, help="subset of STRATEGIES (default: all)")
    p.add_argument("--wrinkledness-variants", nargs="+", metavar="VARIANT", default=None,
                   help="only these of the paper's six variants (e.g. '2D hard w33'; default all)")
    p.add_argument("--reference", default="highest", help="the strategy paired differences are taken to")
    p.add_argument("--out", default="wrinkle-jax-results/families", help="folder for rows, JSON, evaluation CSVs")
    p.add_argument("--doc", default=None, help="Markdown file with the report markers to write into (else: print)")
    p.add_argument("--doc-section", default="families-report", help="--doc: the name of the markers to write "
                   "between (<!-- NAME:begin ... --> and <!-- NAME:end -->), so a page can hold several reports")
    p.add_argument("--figure", default="docs/evaluation_families.png", help="the figure's path ('' for none)")
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    if not (args.sets or args.rows or args.sweep_csv or args.families_file):
        p.error("give rows: --sets, --rows, --sweep-csv or --families-file.")
    if (args.physics or args.stability) and not args.families_file:
        p.error("--physics and --stability judge the scenes of --families-file; give it.")
    if args.stability and not args.physics:
        p.error("--stability needs --physics.")
    try:  # a bad section name is refused before anything runs or is written
        rep.markers(args.doc_section)
    except ValueError as e:
        p.error(str(e))
    if args.verdicts and not args.sweep_csv:
        p.error("--verdicts attaches stored verdicts to --sweep-csv rows; give --sweep-csv.")
    if (args.resume or args.resume_from) and not args.physics:
        p.error("--resume and --resume-from take up the hand's verdicts: they need --physics.")
    if args.sensor and not args.cameras:
        p.error("--sensor replaces the sampled cameras' sensor: give --cameras too.")
    if args.cameras_only and not (args.cameras and args.sets):
        p.error("--cameras-only selects the <set>+cameras families: give --sets and --cameras.")
    if args.batch < 1:
        p.error(f"--batch must be >= 1, got {args.batch}.")
    if args.limit is not None and args.limit < 1:
        p.error(f"--limit must be >= 1, got {args.limit}.")
    if args.skip < 0:
        p.error(f"--skip must be >= 0, got {args.skip}.")
    if args.physics and str(args.device or "").lower() != "cpu" and "jax" not in sys.modules:
        # The sweep runs JAX first, in this process: by default JAX takes 75 % of the GPU's memory when it
        # starts, and newton (Warp) then allocates the physics from what is left; on demand, JAX holds only
        # what it uses. Set here, before anything imports JAX (the sweep imports it lazily).
        os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        physics_info: list = []
        rows = collect_rows(args, out, physics_info)
        report = rep.family_report(rows, reference=args.reference)
        rep.write_rows(rows, out / "families-rows.csv")
        physics = _physics_summary(physics_info, out) if args.physics else None
        command = shlex.join(["python", "benchmarks/evaluate_families.py"] + list(argv if argv is not None else sys.argv[1:]))
        figure_ref = None
        if args.figure:
            rep.plot_report(report, args.figure)
            if args.doc:
                figure_ref = os.path.relpath(os.path.abspath(args.figure), os.path.dirname(os.path.abspath(args.doc)))
        text = rep.markdown_report(report, figure=figure_ref, command=command)
        if physics is not None:
            text += "\n\n" + physics.pop("markdown")
        write_json(out / "families-report.json", dict(report, command=command, physics=physics,
                                                       wall_s=time.perf_counter() - t0), indent=1)
        if args.doc:
            rep.write_between_markers(args.doc, text, section=args.doc_section)
            print(f"{len(rows)} rows, {len(report['families'])} families -> {args.doc}")
        else:
            print(text)
    except (ValueError, OSError, MemoryError) as e:  # MemoryError: a grasp model too big for its device
        print(f"{p.prog}: error: {e or 'out of host memory; lower --batch'}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

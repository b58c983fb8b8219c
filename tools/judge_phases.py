"""Where the time of a physics-judged grasp goes: one scene's grasp(s), phase by phase.

    # this CPU, cold Warp kernel cache (a fresh temporary cache dir), the first plateau test scene
    nice -n 10 python tools/judge_phases.py --cold --device cpu --out /tmp/judge-phases-cpu.json
    # a GPU: the same, and a model of 15 copies of the grasp (a scene's strategies in one model)
    python tools/judge_phases.py --cold --device cuda:0 --out $OUT/phases-1.json
    python tools/judge_phases.py --device cuda:0 --grasps 15 --out $OUT/phases-15.json   # warm cache

The grasp is the judge's (`judge.JUDGE_GRIPPER`, three fingers unless --hand) at the scene's highest
particle (about what the `highest` strategy picks; --point X Y for another), run as `judge.judge_grasps`
runs it: plan (`gripper.plan_grasps`), build the newton model (`gripper._grasp_model`: builder, finalize,
self-contact filters, solver), step the path (descend, close, lift, hold; there is no settle: the scene
starts as stored) and judge the snapshots (`judge._verdict`). Prints per phase the wall time, the part of
it Warp spent compiling (or loading from its cache) modules, the frames and substeps; with --out also
as JSON. --cold points Warp's kernel cache at a new temporary directory before Warp starts (so every
module this run needs is compiled: the cost on a fresh machine), and removes it at the end.
--profile N: also the N slowest functions (cumulative) of the stepping, by cProfile. --preload JSON
--workers N: Warp's modules compiled in N threads once the model is built (the list from an earlier
run's --out), to see what a parallel warm-up would save on a cold cache. --build-only: the model of
--grasps copies built (its parts timed), nothing stepped. --kernels N: the N kernels that took longest
in the stepping after the first substep, with their share.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

_LOAD = re.compile(r"Module (\S+) .*load on device '[^']*' took ([\d.]+) ms\s*\((compiled|cached)\)")


class _WarpLog:
    """stdout that records Warp's module-load lines (time, module, seconds, compiled?) and passes the
    rest on (the load lines too with `echo`)."""

    def __init__(self, out, echo=False):
        self.out, self.echo, self.loads, self._buf = out, echo, [], ""

    def write(self, text):
        self._buf += text
        while "\n" in self._buf:
            line, self._buf = self._buf.split("\n", 1)
            m = _LOAD.search(line)
            if m:
                self.loads.append((time.perf_counter(), m.group(1), float(m.group(2)) / 1e3, m.group(3) == "compiled"))
            if not m or self.echo:
                self.out.write(line + "\n")
        return len(text)

    def flush(self):
        self.out.flush()


def _highest(scene):
    import numpy as np

    v = np.concatenate([t.vertices for t in scene.towels])
    k = int(np.argmax(v[:, 2]))
    return float(v[k, 0]), float(v[k, 1])


def _rows(marks, loads):
    """Per phase (name, start, end, extra): wall, Warp load seconds within it, modules compiled."""
    rows = []
    for name, a, b, extra in marks:
        inside = [ld for ld in loads if a <= ld[0] <= b]
        rows.append(dict(phase=name, seconds=round(b - a, 3), warp_load_s=round(sum(ld[2] for ld in inside), 3),
                         compiled=sum(ld[3] for ld in inside), loaded=len(inside), **extra))
    return rows


def _table(rows) -> str:
    lines = ["| phase | wall [s] | of it Warp compile/load [s] | modules compiled / loaded | frames | substeps |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['phase']} | {r['seconds']:.2f} | {r['warp_load_s']:.2f} | {r['compiled']} / {r['loaded']} "
                     f"| {r.get('frames', '')} | {r.get('steps', '')} |")
    return "\n".join(lines)


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families-file", default="wrinkle_jax/data/cloth_families_plateau_test.npz")
    ap.add_argument("--scene", default="0", help="index or scene_id in the file (default the first)")
    ap.add_argument("--point", type=float, nargs=2, default=None, metavar=("X", "Y"))
    ap.add_argument("--grasps", type=int, default=1, help="copies of the grasp in one model (default 1)")
    ap.add_argument("--hand", default="three_finger", choices=("three_finger", "parallel_jaw"))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--cold", action="store_true", help="a fresh temporary Warp kernel cache")
    ap.add_argument("--warp-log", action="store_true", help="also print Warp's module-load lines")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile the stepping, top N")
    ap.add_argument("--build-only", action="store_true", help="build the model of --grasps and stop (its parts)")
    ap.add_argument("--build-profile", type=int, default=0, metavar="N", help="--build-only: cProfile it, top N")
    ap.add_argument("--preload", default=None, metavar="JSON", help="once the model is built, load (compile) the "
                    "modules a previous run's --out lists, in --workers threads (wp.force_load), before stepping")
    ap.add_argument("--workers", type=int, default=4, help="--preload: threads (default 4)")
    ap.add_argument("--kernels", type=int, default=0, metavar="N", help="the N kernels that took longest after "
                    "the first substep (CPU: each launch timed, launches are synchronous there; CUDA: Warp's "
                    "kernel activity timing)")
    ap.add_argument("--out", default=None, help="JSON of the phases")
    return ap.parse_args(argv)


def main(argv=None):
    args = _parse(argv)
    t_start = time.perf_counter()
    import warp as wp

    cache = tempfile.mkdtemp(prefix="warp-cache-") if args.cold else None
    if cache:
        wp.config.kernel_cache_dir = cache  # before wp.init (the project's kernels runtime calls it on import)
    log = _WarpLog(sys.stdout, echo=args.warp_log)
    sys.stdout = log
    try:
        return _measure(args, wp, log, t_start, cache)
    finally:
        sys.stdout = log.out
        if cache:
            shutil.rmtree(cache, ignore_errors=True)


class _KernelTimes:
    """Seconds per kernel name between start() and stop(): on a CPU every wp.launch timed (synchronous
    there), on CUDA Warp's activity timing of the kernels."""

    def __init__(self, wp, device):
        self.wp, self.cuda = wp, str(device).startswith("cuda")
        self.seconds, self.count, self._real = {}, {}, None

    def _add(self, name, dt):
        self.seconds[name] = self.seconds.get(name, 0.0) + dt
        self.count[name] = self.count.get(name, 0) + 1

    def start(self):
        if self.cuda:
            self.wp.timing_begin(cuda_filter=self.wp.TIMING_KERNEL)
            return
        self._real = real = self.wp.launch

        def timed(kernel, *a, **kw):
            t = time.perf_counter()
            out = real(kernel, *a, **kw)
            self._add(getattr(kernel, "key", str(kernel)), time.perf_counter() - t)
            return out
        self.wp.launch = timed

    def stop(self, top):
        if self.cuda:
            for r in self.wp.timing_end():
                self._add(r.name, r.elapsed / 1e3)  # ms
        elif self._real is not None:
            self.wp.launch = self._real
        total = sum(self.seconds.values()) or float("nan")
        rows = sorted(self.seconds.items(), key=lambda kv: -kv[1])[:top]
        return [dict(kernel=k, seconds=round(v, 3), share=round(v / total, 3), launches=self.count[k]) for k, v in rows]


def _preload(wp, args):
    """(start, end) of loading the modules of args.preload's run in args.workers threads."""
    from warp._src import context

    with open(args.preload) as f:
        names = [m["module"] for m in json.load(f)["modules"]]
    t = time.perf_counter()
    mods = [context.user_modules[n] for n in names if n in context.user_modules]
    wp.force_load(device=args.device, modules=mods, max_workers=args.workers)
    return t, time.perf_counter()


def _build_only(args, wp, log, gr, sc, plans, marks, g):
    """--build-only: the model of the grasps built (as run_grasps builds it), its parts timed."""
    import numpy as np

    cfg = gr._grasp_config(sc[0].towel, friction_epsilon=g.friction_epsilon)
    offsets = gr._offsets(sc, None)
    parts = {}
    prof = None
    if args.build_profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    t = time.perf_counter()
    with wp.ScopedDevice(args.device):
        model, _ = gr._grasp_model(sc, offsets, cfg, g, np.stack([pl["quats"] for pl in plans]), parts)
        wp.synchronize_device()
    if prof:
        import pstats

        prof.disable()
        pstats.Stats(prof, stream=log.out).sort_stats("tottime").print_stats(args.build_profile)
    marks.append(("build model", t, time.perf_counter(), {k: round(v, 3) for k, v in parts.items()}))
    rows = _rows(marks, log.loads)
    print(json.dumps(dict(grasps=args.grasps, device=args.device, particles=model.particle_count)))
    print(_table(rows))
    print(json.dumps(rows[-1]))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(grasps=args.grasps, device=args.device, phases=rows), f, indent=1)
    return 0


def _run_marks(events, pre, args, marks):
    """The build, preload, first-substep and phase marks of run_grasps' progress events (appended to
    marks); returns when the last phase ended."""
    model = next(e for e in events if e["event"] == "model")
    marks.append(("build model", model["at"] - model["seconds"], model["at"],
                  {k: round(v, 3) for k, v in model["parts"].items()}))
    prev = model["at"]
    if pre:
        marks.append((f"preload ({args.workers} threads)", pre[0][0], pre[0][1], {}))
        prev = pre[0][1]
    for e in (e for e in events if e["event"] in ("first_step", "phase")):
        if e["event"] == "first_step":
            marks.append(("first substep", prev, e["at"], dict(steps=1)))
        else:
            first = e["first_step"]
            marks.append((e["phase"] + (" (less the first substep)" if first else ""), prev, e["at"],
                          dict(frames=e["frames"], steps=e["steps"] - first)))
        prev = e["at"]
    return prev


def _measure(args, wp, log, t_start, cache):
    import dataclasses

    from wrinkle_jax._src.cloth import gripper as gr
    from wrinkle_jax._src.cloth import judge as jd
    from wrinkle_jax._src.cloth.sceneset import load_family_set

    gr._import_newton()  # newton and Warp imported, Warp initialised
    wp.config.log_level = wp.LOG_INFO  # module-load lines (the runtime lowers them to warnings)
    marks = [("import + Warp init", t_start, time.perf_counter(), {})]
    scenes = load_family_set(args.families_file)
    ids = [s.scene_id for s in scenes]
    scene = scenes[ids.index(args.scene)] if args.scene in ids else scenes[int(args.scene)]
    point = tuple(args.point) if args.point else _highest(scene)
    g = dataclasses.replace(jd.JUDGE_GRIPPER, hand=args.hand)
    sc, pts = [scene] * args.grasps, [point] * args.grasps
    t = time.perf_counter()
    plans = gr.plan_grasps(sc, pts, g)
    marks.append(("plan", t, time.perf_counter(), {}))
    if args.build_only:
        return _build_only(args, wp, log, gr, sc, plans, marks, g)
    events = []
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    t_run = time.perf_counter()
    pre, kernels = [], _KernelTimes(wp, args.device)

    def progress(e):
        events.append(dict(e, at=time.perf_counter()))
        if e["event"] == "model" and args.preload:
            pre.append(_preload(wp, args))
        if e["event"] == "first_step" and args.kernels:
            kernels.start()

    res = gr.run_grasps(sc, pts, g, device=args.device, plans=plans, progress=progress)
    if prof:
        prof.disable()
    top = kernels.stop(args.kernels) if args.kernels else []
    t = time.perf_counter()
    verdicts = [jd._verdict(s, pl, res["snapshots"], i, g, jd.JudgeCriteria(), res["config"])
                for i, (s, pl) in enumerate(zip(sc, res["grasps"]))]
    t_end = time.perf_counter()
    model = next(e for e in events if e["event"] == "model")
    prev = _run_marks(events, pre, args, marks)
    marks.append(("snapshots out", prev, t, {}))
    marks.append(("verdict", t, t_end, {}))
    rows = _rows(marks, log.loads)
    cfg = res["config"]
    head = dict(scene=scene.scene_id, point=point, grasps=args.grasps, hand=args.hand, device=args.device,
                cold_cache=bool(cache), particles=model["particles"], substeps=cfg.substeps,
                iterations=cfg.iterations, fps=cfg.fps, total_s=round(t_end - t_start, 2),
                run_grasps_s=round(t - t_run, 2), warp_load_s=round(sum(ld[2] for ld in log.loads), 2),
                success=[v["success"] for v in verdicts], reason=[v["reason"] for v in verdicts],
                in_hand_at_hold_end=[v["in_hand_at_hold_end"] for v in verdicts])
    print(json.dumps(head))
    print(_table(rows))
    for k in top:
        print(f"{k['seconds']:9.3f} s {100 * k['share']:5.1f} % {k['launches']:7d} launches  {k['kernel']}")
    if prof:
        import pstats

        pstats.Stats(prof, stream=log.out).sort_stats("cumulative").print_stats(args.profile)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(head, phases=rows, kernels=top, modules=[dict(module=m, seconds=round(s, 3), compiled=c)
                                                       for _, m, s, c in log.loads]), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

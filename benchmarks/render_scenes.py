"""Rendered cloth scenes: a figure (depth, RGB, labels) and the time to render and label a scene.

    python benchmarks/render_scenes.py                       # figure + timings, paper cases (+ scene set)
    python benchmarks/render_scenes.py --cases-figure        # also each strategy's choice on the 5 cases
    python benchmarks/render_scenes.py --no-figure --n-set 20 --repeats 3

Timing: per scene and image size, `render` (mesh upsampling, Warp BVH, camera / projector / lamp
rays, Kinect noise, RGB) and `grasp_labels` (vertical rays, three-finger profiles on the 2.5 mm
grid, lookup per pixel; it reuses the mesh and BVH the render built). The caches are cleared before
each repeat, so every call costs what a new scene does. One warm-up scene first (Warp kernel load),
then the median over scenes of the median of `--repeats` calls. Results go to
wrinkle-jax-results/render_scenes-cpu-<date>.json (or --results) with the machine and commit.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)
from _provenance import RESULTS, provenance  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def parse_size(s):
    h, w = s.lower().split("x")
    return int(h), int(w)


def commit():
    return provenance(short=True)["commit"]


def machine():
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(), "loadavg": load}


def synthetic_towels(n, grid_shape=(48, 48)):
    """Seeded stand-ins for simulated towels (40 x 40 cm, random ridges and bumps, no physics)."""
    from wrinkle_jax._src.cloth.state import heightfield_state

    out = []
    for k in range(n):
        rng = np.random.default_rng(k)
        feats = [(rng.uniform(-0.15, 0.15, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.005, 0.035),
                  rng.uniform(0.005, 0.02)) for _ in range(rng.integers(2, 6))]

        def height(x, y, feats=feats):
            z = np.full_like(x, 0.0025)
            for (cx, cy), a, h, sig in feats:
                across = -(x - cx) * np.sin(a) + (y - cy) * np.cos(a)
                along = (x - cx) * np.cos(a) + (y - cy) * np.sin(a)
                z = np.maximum(z, 0.0025 + h * np.exp(-0.5 * (across / sig) ** 2 - 0.5 * (along / 0.06) ** 2))
            return z

        out.append(heightfield_state(height, size=(0.4, 0.4), grid_shape=grid_shape, seed=k, scene_id=f"synth{k}"))
    return out


def scenes(n_set):
    from wrinkle_jax._src.cloth.cases import paper_cases

    out = list(paper_cases().values())
    if n_set:
        try:
            from wrinkle_jax._src.cloth.sceneset import load_scene_set

            out += load_scene_set()[:n_set]
        except (FileNotFoundError, ImportError) as e:
            print(f"(no scene set: {e}; timing {n_set} synthetic 48 x 48 towels instead)")
            out += synthetic_towels(n_set)
    return out


def clear_caches():
    """Forget the meshes, BVHs and label grids kept for the last towels: each call then costs what a
    new scene costs."""
    from wrinkle_jax._src.cloth import labels, render

    render.clear_caches()
    labels._grid_of.cache_clear()


def time_scenes(states, shapes, repeats):
    from wrinkle_jax._src.cloth.labels import grasp_labels
    from wrinkle_jax._src.cloth.render import render

    grasp_labels(render(states[0], shape=shapes[0]))  # warm-up: Warp kernels
    rows = []
    for shape in shapes:
        for st in states:
            tr, tl = [], []
            for k in range(repeats):
                clear_caches()
                t0 = time.perf_counter()
                s = render(st, shape=shape, seed=k)
                t1 = time.perf_counter()
                lab = grasp_labels(s)
                t2 = time.perf_counter()
                tr.append(t1 - t0)
                tl.append(t2 - t1)
            rows.append({"scene": st.scene_id, "shape": list(shape), "grid": list(st.grid_shape),
                         "render_s": statistics.median(tr), "labels_s": statistics.median(tl),
                         "graspable_px": int(lab.graspable.sum()), "cloth_px": int(lab.cloth_mask.sum()),
                         "holes": float((s.depth == 0).mean())})
            print(f"{st.scene_id:>16} {shape[0]}x{shape[1]} grid {st.grid_shape}: render {rows[-1]['render_s']:.3f} s,"
                  f" labels {rows[-1]['labels_s']:.3f} s, graspable {rows[-1]['graspable_px']} px")
    summary = {}
    for shape in shapes:
        sel = [r for r in rows if tuple(r["shape"]) == tuple(shape)]
        summary[f"{shape[0]}x{shape[1]}"] = {
            "render_s": statistics.median(r["render_s"] for r in sel),
            "labels_s": statistics.median(r["labels_s"] for r in sel),
            "total_s": statistics.median(r["render_s"] + r["labels_s"] for r in sel), "scenes": len(sel)}
    return rows, summary


def _depth_img(ax, s):
    import matplotlib.pyplot as plt

    d = np.where(s.depth > 0, s.depth, np.nan)
    cm = plt.get_cmap("viridis_r").copy()
    cm.set_bad("black")
    lo, hi = np.nanpercentile(d[s.cloth_mask], 1), np.nanmax(d)
    ax.imshow(d, cmap=cm, vmin=lo, vmax=hi)


def _label_img(ax, s, lab):
    ridge = np.where(s.cloth_mask, np.clip(lab.ridge_height / 0.03, 0, 1), np.nan)
    ax.imshow(ridge, cmap="Greys_r", vmin=0, vmax=1)
    over = np.zeros(s.depth.shape + (4,))
    over[lab.graspable] = (1.0, 0.1, 0.1, 0.9)
    over[(lab.layers >= 2) & ~lab.graspable] = (0.2, 0.5, 1.0, 0.35)
    ax.imshow(over)


def _crop(ax, s, pad=0.15):
    ys, xs = np.nonzero(s.cloth_mask)
    dy, dx = pad * (ys.max() - ys.min()), pad * (xs.max() - xs.min())
    ax.set_xlim(max(xs.min() - dx, 0), min(xs.max() + dx, s.depth.shape[1] - 1))
    ax.set_ylim(min(ys.max() + dy, s.depth.shape[0] - 1), max(ys.min() - dy, 0))


def _holes_img(ax, s):
    from wrinkle_jax._src.cloth import noise as kn

    grey = s.rgb.mean(-1, keepdims=True).repeat(3, -1) / 255 * 0.6 + 0.2
    colours = {kn.HOLE_SPECKLE: (1.0, 0.85, 0.0), kn.HOLE_SHADOW: (1.0, 0.1, 0.1), kn.HOLE_GRAZING: (0.0, 0.9, 1.0),
               kn.HOLE_RANGE: (1.0, 0.0, 1.0)}
    for code, c in colours.items():
        grey[s.holes == code] = c
    ax.imshow(grey)


def figure(states, shape, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wrinkle_jax._src.cloth.labels import grasp_labels
    from wrinkle_jax._src.cloth.render import render

    n = len(states)
    fig, axes = plt.subplots(n, 4, figsize=(12, 3.0 * n))
    axes = np.atleast_2d(axes)
    for k, st in enumerate(states):
        s = render(st, shape=shape, seed=0)
        lab = grasp_labels(s)
        _depth_img(axes[k, 0], s)
        axes[k, 1].imshow(s.rgb)
        _label_img(axes[k, 2], s, lab)
        _holes_img(axes[k, 3], s)
        axes[k, 0].set_ylabel(st.scene_id, fontsize=10)
        if k == 0:
            for a, t in zip(axes[k], ["depth (black: holes)", "RGB", "graspable (red), ridge height (grey,\n"
                                      "white >= 3 cm), two+ layers (blue)", "holes: speckle (yellow), projector\n"
                                      "shadow (red), grazing (cyan)"]):
                a.set_title(t, fontsize=9)
        for a in axes[k]:
            _crop(a, s)
            a.set_xticks([])
            a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
    print("wrote", path)


def cases_figure(shape, window, path, backend):
    """Each strategy's choice on the five constructed cases (the paper's figure 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import wrinkle_jax as wj
    from wrinkle_jax._src.cloth.cases import paper_cases
    from wrinkle_jax._src.cloth.labels import grasp_labels, judge
    from wrinkle_jax._src.cloth.render import render

    cases = paper_cases()
    strategies = list(wj.STRATEGIES)
    markers = "ovs^DPX*h<>"
    fig, axes = plt.subplots(2, len(cases), figsize=(3.6 * len(cases), 6.4))
    table = {}
    for k, (name, st) in enumerate(cases.items()):
        s = render(st, shape=shape, seed=0)
        lab = grasp_labels(s)
        w = wj.wrinkledness(s.depth, intrinsics=s.intrinsics, mask=s.cloth_mask, window=window, backend=backend)
        axes[0, k].imshow(np.where(s.cloth_mask, w, np.nan), cmap="magma")
        axes[0, k].set_title(f"{k + 1}. {name}", fontsize=10)
        _label_img(axes[1, k], s, lab)
        table[name] = {}
        for m, strat in zip(markers, strategies):
            try:
                g = wj.select_grasp(s.depth, rgb=s.rgb, intrinsics=s.intrinsics, strategy=strat, window=window,
                                    backend=backend)
            except FileNotFoundError as e:  # e.g. a learned strategy whose weights are not trained yet
                print(f"{name:>15} {strat:>13}: skipped ({e})")
                continue
            j = judge(lab, g.pixel)
            table[name][strat] = {"pixel": list(map(int, g.pixel)), **j}
            for row, a in enumerate(axes[:, k]):
                a.plot(g.pixel[1], g.pixel[0], m, ms=8, mfc="lime" if j["success"] else "none",
                       mec="lime" if j["success"] else "red", mew=1.5,
                       label=strat if k == 0 and row == 0 else None)
            print(f"{name:>15} {strat:>13}: {'ok  ' if j['success'] else 'FAIL'} {j['distance_m'] * 100:.1f} cm")
        for a in axes[:, k]:
            a.set_xticks([])
            a.set_yticks([])
            _crop(a, s, pad=0.05)
    axes[0, 0].set_ylabel(f"wrinkledness (window {window})")
    axes[1, 0].set_ylabel("geometric label")
    fig.legend(loc="lower center", ncol=len(strategies), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=70)
    plt.close(fig)
    print("wrote", path)
    return table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shapes", nargs="+", type=parse_size, default=[(240, 320), (480, 640)])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n-set", type=int, default=5, help="scenes of the stored scene set to add (if present)")
    ap.add_argument("--figure", default=os.path.join(ROOT, "docs", "cloth_scenes.png"))
    ap.add_argument("--no-figure", action="store_true")
    ap.add_argument("--figure-shape", type=parse_size, default=(480, 640))
    ap.add_argument("--cases-figure", action="store_true")
    ap.add_argument("--cases-shape", type=parse_size, default=(480, 640))
    ap.add_argument("--window", type=int, default=33)
    ap.add_argument("--backend", default="numpy")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--results", default=RESULTS)
    args = ap.parse_args(argv)

    states = scenes(args.n_set)
    out = {"machine": machine(), "commit": commit(), "date": datetime.datetime.now(datetime.UTC).isoformat(),
           "command": " ".join(sys.argv)}
    if not args.no_timing:
        rows, summary = time_scenes(states, args.shapes, args.repeats)
        out.update(rows=rows, summary=summary)
        for k, v in summary.items():
            print(f"{k}: median render {v['render_s']:.3f} s + labels {v['labels_s']:.3f} s = {v['total_s']:.3f} s "
                  f"per scene ({v['scenes']} scenes)")
    if not args.no_figure:
        figure(states[:5] + states[5:8], args.figure_shape, args.figure)
    if args.cases_figure:
        out["cases"] = cases_figure(args.cases_shape, args.window,
                                    os.path.join(ROOT, "docs", "cloth_cases_strategies.png"), args.backend)
    os.makedirs(args.results, exist_ok=True)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    path = os.path.join(args.results, f"render_scenes-cpu-{stamp}.json")
    write_json(path, out, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()

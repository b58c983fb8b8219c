"""Check the time-of-flight model on a stored towel: where its flying pixels and its multipath bias fall.

    python benchmarks/tof_check.py --scenes p48s8 --index 3 --shape 480 640 --tilt 20 --axis 30 \
        --out /tmp/tof_check.png

Renders the towel three times from one tilted camera (aimed at the origin): noise-free, with the ToF
model, and with the ToF model without multipath and flying pixels (the same random stream, so their
difference is exactly what those two effects add). Prints how many pixels are mixed and how many of
them lie within 2 px of the cloth's outline (the rest lie on inner layer edges), and the mean depth
bias on cloth pixels by concavity; writes a four-panel figure (depth, depth error, multipath + flying
pixels with the cloth's outline, concavity).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def check(state, shape, height, tilt, axis, seed, noise):
    from scipy import ndimage

    from wrinkle_jax._src.cloth.noise import tof_concavity
    from wrinkle_jax._src.cloth.render import render

    kw = dict(shape=shape, camera_height=height, tilt_deg=tilt, tilt_axis_deg=axis, aim=True, seed=seed)
    sc = render(state, noise=noise, **kw)
    z = render(state, noise=False, **kw).true_depth.astype(np.float64)
    plain = render(state, noise=dataclasses.replace(noise, multipath_gain=0.0, flying_prob=0.0), **kw)
    d, m = sc.depth.astype(np.float64), sc.cloth_mask
    both = (d > 0) & (plain.depth > 0)
    added = np.where(both, d - plain.depth, np.nan)
    conc = tof_concavity(z, sc.intrinsics[0], noise.multipath_radius)
    ring = np.ones((3, 3), bool)
    outline = ndimage.binary_dilation(m, ring, iterations=2) & ~ndimage.binary_erosion(m, ring, iterations=2)
    fly = both & (np.abs(added - noise.multipath_gain * conc) > 1e-3)
    stats = dict(flying_pixels=int(fly.sum()), flying_at_outline=float((fly & outline).sum() / max(fly.sum(), 1)),
                 holes=int((sc.holes > 0).sum()))
    for name, sel in (("concave", m & (conc > 3e-3) & ~fly), ("flat_or_convex", m & (conc < 3e-4) & ~fly)):
        stats[f"cloth_{name}_pixels"] = int(sel.sum())
        stats[f"cloth_{name}_mean_error_mm"] = float(1e3 * np.nanmean(np.where(d > 0, d - z, np.nan)[sel]))
    return stats, dict(depth=d, error=np.where(d > 0, d - z, np.nan), added=added, concavity=conc, mask=m)


def figure(maps, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = maps["mask"]
    rr, cc = np.nonzero(m)
    pad = 15
    win = (slice(max(rr.min() - pad, 0), rr.max() + pad), slice(max(cc.min() - pad, 0), cc.max() + pad))
    fig, ax = plt.subplots(2, 2, figsize=(13, 10), constrained_layout=True)
    ax = ax.ravel()
    ax[0].imshow(np.where(maps["depth"] > 0, maps["depth"], np.nan)[win], cmap="viridis")
    ax[0].set_title("ToF depth (white: holes)")
    panels = (("error", "depth - true depth (mm)", "RdBu_r", (-8, 8)),
              ("added", "multipath + flying pixels (mm), cloth outline", "RdBu_r", (-8, 8)),
              ("concavity", "concavity (mm)", "magma", (0, None)))
    for a, (key, name, cmap, (lo, hi)) in zip(ax[1:], panels):
        im = a.imshow(1e3 * maps[key][win], cmap=cmap, vmin=lo, vmax=hi)
        a.set_title(name)
        fig.colorbar(im, ax=a, shrink=0.8)
    ax[2].contour(m[win], [0.5], colors="k", linewidths=0.5)
    fig.suptitle(title)
    fig.savefig(path, dpi=70)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python benchmarks/tof_check.py", description=__doc__.split("\n")[0])
    p.add_argument("--scenes", default="p48s8")
    p.add_argument("--index", type=int, default=3)
    p.add_argument("--shape", type=int, nargs=2, default=(480, 640))
    p.add_argument("--height", type=float, default=0.75)
    p.add_argument("--tilt", type=float, default=20.0)
    p.add_argument("--axis", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--out", default=None, help="the figure (PNG); none without")
    args = p.parse_args(argv)
    from wrinkle_jax._src.cloth.noise import ToFNoise
    from wrinkle_jax._src.cloth.sceneset import load_scene_set

    states = load_scene_set(args.scenes)
    if not 0 <= args.index < len(states):
        p.error(f"--index must be in 0..{len(states) - 1} for {args.scenes}, got {args.index}.")
    state = states[args.index]
    try:
        stats, maps = check(state, tuple(args.shape), args.height, args.tilt, args.axis, args.seed, ToFNoise())
    except ValueError as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(dict(scene=state.scene_id, **vars(args), **stats), indent=1))
    if args.out:
        figure(maps, args.out, f"{args.scenes}[{args.index}] {state.scene_id}: ToF, tilt {args.tilt} deg, "
                               f"{args.shape[0]} x {args.shape[1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

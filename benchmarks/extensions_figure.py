"""The figure of docs/extensions.md: docs/beyond_the_paper.png.

    python benchmarks/extensions_figure.py

Row 1, the "concave" sample scene (240 x 320, seed 0, window 17): the paper's wrinkledness (its peak
in the dent, paper section 2 test 5), the concavity weight, and the default graspability with the grasp.
Row 2, constructed scenes: a flap of cloth 2 cm above four small wrinkles, plain vs continuity
(test 4); and a large and a small wrinkle at a fine and a coarse scale (the pyramid).
"""
from __future__ import annotations

import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def main():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches  # noqa: F401
    import matplotlib.pyplot as plt

    import wrinkle_jax as wj

    sc = wj.sample_scene("concave", seed=0, shape=(240, 320))
    opts = dict(rgb=sc.rgb, intrinsics=sc.intrinsics, window=17)
    plain = wj.select_grasp(sc.depth, strategy="wrinkledness", **opts)
    grasp = wj.select_grasp(sc.depth, **opts)
    curv = wj.concavity(sc.depth, intrinsics=sc.intrinsics, mask=plain.maps["mask"], sigma=17 / 5)
    weight = wj.concavity_weight(curv)
    m = plain.maps["mask"]
    crop = (slice(70, 200), slice(60, 260))

    fig, ax = plt.subplots(2, 3, figsize=(15, 8.6), constrained_layout=True)

    def show(a, img, title, cmap="jet", label=None, marks=()):
        im = a.imshow(img, cmap=cmap)
        fig.colorbar(im, ax=a, shrink=0.8, label=label)
        for (r, c), style in marks:
            a.plot(c, r, style, ms=14, mew=2.5, mfc="none")
        a.set_title(title)
        a.set_xticks([])
        a.set_yticks([])

    def rel(p):
        return (p[0] - crop[0].start, p[1] - crop[1].start)

    feats = [(rel(sc.features["concavity"]), "w+"), (rel(sc.features["wrinkle"]), "wx")]
    show(ax[0, 0], np.where(m, plain.maps["wrinkledness"], np.nan)[crop],
         "wrinkledness (paper): peak in the dent", label="nats", marks=feats + [(rel(plain.pixel), "ro")])
    show(ax[0, 1], np.where(m, weight, np.nan)[crop], "concavity weight (sigma = window / 5)", cmap="RdBu",
         label="0 concave .. 1 convex", marks=feats)
    show(ax[0, 2], np.where(m, grasp.maps["graspability"], np.nan)[crop],
         "graspability (default): grasp on the wrinkle", label="0..1", marks=feats + [(rel(grasp.pixel), "ro")])

    yy, xx = np.mgrid[:64, :64].astype(float)
    h = np.full((64, 64), 0.003)
    for dy, dx in ((0, 7), (0, -7), (7, 0), (-7, 0)):
        h += 0.006 * np.exp(-((yy - 32 - dy) ** 2 + (xx - 32 - dx) ** 2) / (2 * 2.5**2))
    flap = (abs(yy - 32) <= 2) & (abs(xx - 32) <= 2)
    d = 0.7 - np.where(flap, 0.023, h)
    fo = dict(intrinsics=(525.0, 525.0, 31.5, 31.5), window=17, normal_window=3)
    w_plain = wj.wrinkledness(d, **fo)
    w_cont = wj.continuous_wrinkledness(d, **fo)
    zoom = (slice(18, 47), slice(18, 47))
    both = np.concatenate([w_plain[zoom], np.full((29, 1), np.nan), w_cont[zoom]], axis=1)
    pk = [np.unravel_index(np.nanargmax(x), x.shape) for x in (w_plain, w_cont)]
    show(ax[1, 0], both, "flap 2 cm above 4 wrinkles: plain | continuity", label="nats",
         marks=[((pk[0][0] - 18, pk[0][1] - 18), "wo"), ((pk[1][0] - 18, pk[1][1] - 18 + 30), "wo")])
    ax[1, 0].add_patch(matplotlib.patches.Rectangle((11.5, 11.5), 5, 5, fill=False, ec="w", ls="--"))
    ax[1, 0].add_patch(matplotlib.patches.Rectangle((41.5, 11.5), 5, 5, fill=False, ec="w", ls="--"))

    yy, xx = np.mgrid[:80, :144].astype(float)
    d2 = 0.7 - (0.01 + 0.02 * np.exp(-((yy - 40) ** 2 + (xx - 40) ** 2) / 162.0)
                + 0.008 * np.exp(-((yy - 40) ** 2 + (xx - 110) ** 2) / 8.0))
    ms = wj.multiscale_wrinkledness(d2, intrinsics=(525.0, 525.0, 71.5, 39.5), windows=(9, 33, 65), pyramid=True,
                                    min_window=9)
    show(ax[1, 1], ms.maps[0] / ms.bounds[0], f"large and small wrinkle, window {ms.windows[0]}", label="/ bound")
    show(ax[1, 2], ms.maps[1] / ms.bounds[1], f"pyramid level {ms.levels[1]}, effective window {ms.windows[1]}",
         label="/ bound")
    out = os.path.join(os.path.dirname(__file__), "..", "docs", "beyond_the_paper.png")
    fig.savefig(out, dpi=70)
    print("wrote", os.path.normpath(out))


if __name__ == "__main__":
    main()

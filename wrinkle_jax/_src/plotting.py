"""Figures like the paper's 2 and 4: the image, the wrinkledness map with its colour bar, the grasp."""
from __future__ import annotations

import numpy as np


def plot_grasp(result, *, rgb=None, path=None, title=None):
    """Draw image | score map (colour bar) | chosen grasp and candidates.

    Args:
      result: a GraspResult from select_grasp.
      rgb: optional [H, W, 3] image for the first panel (else the depth is shown).
      path: if given, the figure is saved there (PNG, PDF, ... by suffix) and closed.

    Returns:
      the matplotlib Figure (None when saved to path).
    """
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    maps = result.maps
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4), constrained_layout=True)
    if rgb is not None:
        axes[0].imshow(rgb)
        axes[0].set_title("image")
    else:
        im = axes[0].imshow(maps["depth"], cmap="gray_r")
        fig.colorbar(im, ax=axes[0], label="depth (m)", shrink=0.85)
        axes[0].set_title("depth")
    if result.strategy == "wrinkledness" and "wrinkledness" in maps:
        stride = int(result.params.get("stride", 1))
        w = maps["wrinkledness"]
        full = np.repeat(np.repeat(w, stride, 0), stride, 1)[: maps["mask"].shape[0], : maps["mask"].shape[1]]
        shown = np.where(maps["mask"], full, np.nan)
        label = "wrinkledness (entropy, nats)"
        name = "wrinkledness map (segmented)"
    else:
        shown = np.where(maps["mask"], maps["score"], np.nan)
        label = {"highest": "height above table (m)", "graspability": "graspability (cues in [0, 1])",
                 "reweighted": "wrinkledness x concavity weight (nats)", "convexity": "convexity (0..1)",
                 "volume": "cloth volume within reach (0..1)"}.get(result.strategy, "score")
        name = f"{result.strategy} score"
        if result.strategy == "highest":
            shown = np.where(maps["mask"], maps["height"], np.nan)
    im = axes[1].imshow(shown, cmap="jet")
    fig.colorbar(im, ax=axes[1], label=label, shrink=0.85)
    axes[1].set_title(name)
    axes[2].imshow(rgb if rgb is not None else maps["depth"], cmap=None if rgb is not None else "gray_r")
    for i, c in enumerate(result.candidates):
        axes[2].plot(c.pixel[1], c.pixel[0], "o", ms=14 if i == 0 else 8, mfc="none",
                     mec="yellow" if i == 0 else "white", mew=2.5 if i == 0 else 1.2)
    r, c = result.pixel
    axes[2].plot(c, r, "+", color="red", ms=16, mew=2.5)
    axes[2].set_title(f"grasp ({result.strategy}) at row {r}, col {c}")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    return finish_figure(fig, title=title, path=path)


def finish_figure(fig, *, title=None, path=None):
    """Give the figure its title, and save and close it when a path is given.

    Returns:
      the figure, or None when it was saved to path.
    """
    if title:
        fig.suptitle(title)
    if path is None:
        return fig
    import matplotlib.pyplot as plt

    from .atomic import save_figure

    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
    return None

"""The stored scene set: settled newton towels in `wrinkle_jax/data/cloth_scenes_<name>.npz`.

Made by `benchmarks/make_scenes.py` (see `wrinkle_jax/data/README.md`); depth and RGB re-render on
demand from the mesh states.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from wrinkle_jax._src.cloth.state import ClothState, load_states

DATA_DIR = Path(__file__).resolve().parents[2] / "data"


def scene_set_path(name: str = "default") -> Path:
    """Path of the stored set called `name`."""
    if not isinstance(name, str) or not name or "/" in name or "\\" in name:
        raise ValueError(f"scene set name must be a plain non-empty string such as 'default', got {name!r}.")
    return DATA_DIR / f"cloth_scenes_{name}.npz"


def available_scene_sets() -> list[str]:
    """Names of the stored sets."""
    return sorted(p.stem[len("cloth_scenes_"):] for p in DATA_DIR.glob("cloth_scenes_*.npz"))


def load_scene_set(name: str = "default") -> list[ClothState]:
    """All scenes of the stored set `name` (>= 200 settled towels for "default"), in seed order."""
    path = scene_set_path(name)
    if not path.exists():
        raise FileNotFoundError(
            f"no stored scene set {name!r} at {path}; stored sets: {available_scene_sets() or 'none'}. "
            f"Generate one with `python benchmarks/make_scenes.py --out {path}`.")
    return load_states(path)


def family_set_path(name: str) -> Path:
    """Path of the stored set of ClothScenes called `name` (benchmarks/make_families.py --out)."""
    if not isinstance(name, str) or not name or "/" in name or "\\" in name:
        raise ValueError(f"scene set name must be a plain non-empty string such as 'plateau', got {name!r}.")
    return DATA_DIR / f"cloth_families_{name}.npz"


def load_family_set(source):
    """The ClothScenes of a stored family set by name (`family_set_path`) or of an .npz of `save_scenes`."""
    from .scene import load_scenes as _load

    path = Path(source) if str(source).endswith(".npz") else family_set_path(source)
    if not path.exists():
        stored = sorted(p.stem[len("cloth_families_"):] for p in DATA_DIR.glob("cloth_families_*.npz"))
        raise FileNotFoundError(f"no stored family set at {path}; stored: {stored or 'none'}. Make one with "
                                f"`python benchmarks/make_families.py --family NAME --out {path}`.")
    return _load(path)


def load_scenes(source) -> list[ClothState]:
    """Scenes from a stored set by name (`load_scene_set`) or from an .npz file of `save_states`."""
    return load_states(source) if str(source).endswith(".npz") else load_scene_set(source)


def split_scene_set(states, seed: int = 0, fractions=(0.6, 0.2, 0.2)) -> dict[str, list[ClothState]]:
    """Split scenes (whole scenes, never pixels of one scene across parts) into train / val / test.

    The split is a seeded permutation of the scene ids, so it does not depend on the order of `states`.

    Args:
        states: sequence of ClothState with unique scene_id.
        seed: permutation seed.
        fractions: (train, val, test), non-negative, summing to 1.

    Returns:
        dict(train=[...], val=[...], test=[...]), each in scene_id order.
    """
    states = list(states)
    fr = np.asarray(fractions, float)
    if fr.shape != (3,) or np.any(fr < 0) or not np.isclose(fr.sum(), 1.0):
        raise ValueError(f"fractions must be three non-negative numbers summing to 1 (train, val, test), "
                         f"got {fractions}.")
    ids = [s.scene_id for s in states]
    if len(set(ids)) != len(ids):
        raise ValueError("split_scene_set needs unique scene_id per state; duplicates found.")
    order = sorted(range(len(states)), key=lambda i: ids[i])
    perm = np.random.default_rng(seed).permutation(len(states))
    n_train = int(round(fr[0] * len(states)))
    n_val = int(round(fr[1] * len(states)))
    parts = {"train": perm[:n_train], "val": perm[n_train:n_train + n_val], "test": perm[n_train + n_val:]}
    return {k: [states[order[j]] for j in sorted(v)] for k, v in parts.items()}

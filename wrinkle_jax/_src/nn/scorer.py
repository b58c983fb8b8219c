"""A small fully convolutional grasp scorer: depth (+ the module's features) -> per-pixel logits.

Input channels (`scorer_inputs`): the height above the table (metres x HEIGHT_SCALE; 0 at holes),
the depth's validity, the cloth mask, and optionally the `WrinkleFeatures` output stack. The
network is a stack of 3 x 3 convolutions with growing dilation (receptive field 1 + 2 sum(dilations)
pixels: 31 at the defaults), ReLU, and a 1 x 1 convolution to one logit per pixel: graspable or not.

A `LearnedScorer` bundles the feature module (or None: the ablation without features), the network
and the resolution it was trained at; `save_scorer` / `load_scorer` keep all three in one small .npz
(config as JSON plus float32 parameters). At another resolution the depth is resampled to the trained
one (every k-th pixel, intrinsics scaled) and the logits are read back by nearest neighbour, since
the features' windows are in pixels.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from .. import validation as v
from . import features as F
from .module import WrinkleFeatures, param_arrays, set_param_arrays

HEIGHT_SCALE = 20.0  # 1 / m: a 5 cm fold is 1
BASE_CHANNELS = ("height", "valid", "mask")
DATA_DIR = Path(__file__).resolve().parents[2] / "data"
DEFAULT_WEIGHTS = DATA_DIR / "scorer_learned.npz"


class GraspScorer(nnx.Module):
    """Per-pixel graspability logits from an input stack [..., H, W, C] (see the module docstring).

    Args:
      in_channels: C.
      width: channels of the hidden layers.
      dilations: dilation of each hidden 3 x 3 convolution.
      dtype: computation dtype (e.g. jnp.bfloat16: sound here, the inputs are O(1) and the output is
        a logit; the parameters stay in param_dtype).
      rngs: nnx.Rngs for the initialisation.
    """

    def __init__(self, in_channels: int, *, width: int = 16, dilations=(1, 2, 4, 8), dtype=None,
                 param_dtype=jnp.float32, rngs: nnx.Rngs):
        self.in_channels = int(in_channels)
        self.width = int(width)
        self.dilations = tuple(int(d) for d in dilations)
        chans = [self.in_channels] + [self.width] * len(self.dilations)
        self.hidden = nnx.List([
            nnx.Conv(chans[k], chans[k + 1], kernel_size=(3, 3), kernel_dilation=(d, d), padding="SAME",
                     dtype=dtype, param_dtype=param_dtype, rngs=rngs)
            for k, d in enumerate(self.dilations)])
        self.out = nnx.Conv(self.width, 1, kernel_size=(1, 1), dtype=dtype, param_dtype=param_dtype, rngs=rngs)

    def __call__(self, x):
        squeeze = x.ndim == 3
        if squeeze:
            x = x[None]
        if x.shape[-1] != self.in_channels:
            raise ValueError(f"the scorer takes {self.in_channels} input channels, got {x.shape[-1]}.")
        for conv in self.hidden:
            x = jax.nn.relu(conv(x))
        y = self.out(x)[..., 0]
        y = y.astype(jnp.promote_types(y.dtype, jnp.float32))  # logits (and the loss) in >= float32
        return y[0] if squeeze else y


def scorer_inputs(height, valid, mask, feats=None):
    """[..., H, W, C] network input from height (m), validity, mask and an optional feature stack."""
    base = jnp.stack([jnp.where(valid, height, 0) * HEIGHT_SCALE, valid.astype(height.dtype),
                      mask.astype(height.dtype)], axis=-1)
    if feats is None:
        return base
    return jnp.concatenate([base, feats.astype(height.dtype)], axis=-1)


class LearnedScorer(nnx.Module):
    """Feature module (or None) + GraspScorer, and the resolution they were trained at.

    Args:
      module: a WrinkleFeatures, or None for the depth-only ablation.
      scorer: a GraspScorer whose in_channels match.
      shape: (H, W) of the training images.
      meta: JSON-able notes (how it was trained: command, data, metrics).
    """

    def __init__(self, module, scorer, shape, meta=None):
        self.module = module
        self.scorer = scorer
        self.shape = tuple(int(x) for x in shape)
        self.meta = json.dumps(meta or {})

    @property
    def uses_features(self) -> bool:
        return self.module is not None

    def inputs(self, depth, mask, plane, intrinsics, raw=None):
        """The network's input stack for depth [..., H, W] at the trained shape.

        raw: the module's raw feature stack, precomputed (frozen temperatures), or None to compute it.
        """
        from ..jax_impl import camera

        shape, _ = v.check_depth(depth)
        intr = tuple(v.check_intrinsics(intrinsics, shape[-2:]))
        pn, pd = F.resolve_plane(depth, mask, plane, intr)
        d = jnp.asarray(depth)
        d = d.astype(jnp.float32) if d.dtype in (jnp.uint16, jnp.bfloat16, jnp.float16) else d
        m = jnp.broadcast_to(jnp.asarray(mask).astype(bool), d.shape)

        def base(dd, mm, n, o):
            z, valid = camera.depth_to_metres(dd)
            pts = camera.depth_to_points(z, valid, intr)
            return jnp.sum(pts * n.astype(z.dtype), axis=-1) + o.astype(z.dtype), valid, mm

        pn_, pd_ = jnp.asarray(pn, d.dtype), jnp.asarray(pd, d.dtype)
        h, valid, mm = jax.vmap(base)(d, m, pn_, pd_) if d.ndim == 3 else base(d, m, pn_, pd_)
        if self.module is None:
            return scorer_inputs(h, valid, mm)
        if raw is None:
            raw = self.module.raw_features(d, m, (pn, pd), intr)
        return scorer_inputs(h, valid, mm, self.module.head(raw, m))

    def __call__(self, depth, mask, plane, intrinsics, raw=None):
        """[..., H, W] logits (graspable) at the trained shape."""
        return self.scorer(self.inputs(depth, mask, plane, intrinsics, raw))


def build_scorer(config: F.FeatureConfig | None, shape, *, width=16, dilations=(1, 2, 4, 8), seed=0, meta=None,
                 intrinsics=None):
    """A fresh LearnedScorer: config None = without module features (depth-only ablation)."""
    module = None if config is None else WrinkleFeatures(config, intrinsics=intrinsics)
    cin = len(BASE_CHANNELS) + (0 if module is None else len(module.names))
    scorer = GraspScorer(cin, width=width, dilations=dilations, rngs=nnx.Rngs(seed))
    return LearnedScorer(module, scorer, shape, meta)


def save_scorer(model: LearnedScorer, path) -> None:
    """Write a LearnedScorer to one .npz: config JSON and float32 parameters."""
    meta = dict(kind="LearnedScorer", shape=list(model.shape), width=model.scorer.width,
                dilations=list(model.scorer.dilations),
                config=None if model.module is None else model.module.config_for(model.shape).to_dict(),
                meta=json.loads(model.meta))
    arrays = {"s:" + k: a.astype(np.float32) for k, a in param_arrays(model.scorer).items()}
    if model.module is not None:
        arrays.update({"m:" + k: a.astype(np.float32) for k, a in param_arrays(model.module).items()})
    from ..atomic import npz_name, save_npz

    save_npz(npz_name(path), __meta__=np.asarray(json.dumps(meta)), **arrays)


def load_scorer(path=None) -> LearnedScorer:
    """Read a LearnedScorer written by `save_scorer` (None = the stored default weights)."""
    path = DEFAULT_WEIGHTS if path is None else Path(path)
    if not Path(path).exists():
        raise FileNotFoundError(f"no scorer weights at {path}; train them with `python benchmarks/train_scorer.py` "
                                f"(docs/learned_scorer.md).")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
    if meta.get("kind") != "LearnedScorer":
        raise ValueError(f"{path} does not hold a LearnedScorer (kind {meta.get('kind')!r}).")
    cfg = None if meta["config"] is None else F.FeatureConfig.from_dict(meta["config"])
    model = build_scorer(cfg, meta["shape"], width=meta["width"], dilations=meta["dilations"], meta=meta["meta"])
    set_param_arrays(model.scorer, {k[2:]: a for k, a in arrays.items() if k.startswith("s:")})
    if model.module is not None:
        set_param_arrays(model.module, {k[2:]: a for k, a in arrays.items() if k.startswith("m:")})
    return model


_LOADED: dict = {}


def load_variant(variant: str) -> "LearnedScorer":
    """The stored weights of one variant ("learned", "frozen", "nofeatures"), loaded once per process."""
    if variant not in ("learned", "frozen", "nofeatures"):
        raise ValueError(f"variant must be 'learned', 'frozen' or 'nofeatures', got {variant!r}.")
    if variant not in _LOADED:
        _LOADED[variant] = load_scorer(DATA_DIR / f"scorer_{variant}.npz")
    return _LOADED[variant]


def score_map(model: LearnedScorer, depth, *, mask, plane, intrinsics=None):
    """Graspability logits [H, W] of one frame at its own resolution (resampled to the trained one).

    The frame is read at every k-th pixel (k = H / trained H, which must be a whole number equal to
    W / trained W) with the intrinsics scaled, scored, and the logits are repeated back to full size.
    """
    shape, _ = v.check_depth(depth)
    if len(shape) != 2:
        raise ValueError(f"score_map takes one frame [H, W], got shape {shape}.")
    h, w = shape
    th, tw = model.shape
    k = h // th
    if k < 1 or h != k * th or w != k * tw:
        raise ValueError(f"the scorer was trained at {model.shape}; a frame of {shape} must be a whole multiple of "
                         f"it (e.g. {(2 * th, 2 * tw)} or {(4 * th, 4 * tw)}).")
    intr = v.check_intrinsics(intrinsics, shape)
    # Pixel (i, j) of the subsampled frame is pixel (k i, k j): fx / k, cx / k.
    sub_intr = (intr.fx / k, intr.fy / k, intr.cx / k, intr.cy / k)
    d = np.asarray(depth)[::k, ::k]
    m = np.asarray(mask).astype(bool)[::k, ::k]
    logits = np.asarray(model(d, m, plane, sub_intr), np.float64)
    return np.repeat(np.repeat(logits, k, axis=0), k, axis=1)

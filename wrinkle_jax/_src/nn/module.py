"""The wrinkledness feature stack as a Flax NNX module with learnable parameters.

Learnable parameters (all float32 by default, unconstrained; the constrained values are properties):
  temperature, descriptor_temperature  raw r of the tent half-widths tau = 1/2 + 3/2 sigmoid(r)
                                       in (1/2, 2) bins (r = log 1/2 gives tau = 1: bilinear votes);
  scale_logits [S]                     per-scale weights softmax(scale_logits) (0 = equal weights);
  log_concavity_scale                  the convexity weight's scale exp(.) in 1/m (log 20);
  mix [4]                              cue mixing of the "score" channel over (entropy, convexity,
                                       height, descriptor_mean), each cue rescaled to [0, 1] on the
                                       cloth (default 0.5, 0.5, 0, 0).

Output channels (`WrinkleFeatures.names`), [..., H, W, C]:
  entropy            sum_s softmax(scale_logits)_s entropy_s / bound_s (combine_scales "mean");
  entropy_<w>        each scale divided by its bound (log min(bins, 5 w^2), as multiscale_wrinkledness);
  convexity          concavity_weight(curvature, scale) in (0, 1);
  height             metres above the table;
  descriptor_mean, descriptor_concat   divided by log(descriptor bins) and log(cells^2 bins);
  score              sum_k mix_k cue_k.
At the default parameters each channel equals the package's non-learned functions (tests/test_nn.py):
`combine_scales(multiscale_wrinkledness(voting="soft"), method="mean")`, `concavity_weight(concavity)`,
and with one scale `graspability(voting="soft", weights={"entropy": .5, "convexity": .5},
pinch_height=None).score` (the learned score has no pinch factor).

Mixed precision: the features are computed in float32 (see features.py: normals and entropies of
counts are not sound in half precision); `dtype=jnp.bfloat16` runs the normalisation and mixing
and returns the stack in bfloat16, for a network that reads it in bfloat16.
"""
from __future__ import annotations

import json
import math

import numpy as np

import jax
import jax.numpy as jnp
from flax import nnx

from .. import validation as v
from ..jax_impl import concavity as jconcavity
from ..jax_impl import graspability as jgrasp
from ..reference.multiscale import entropy_bound
from . import features as F

MIX_CUES = ("entropy", "convexity", "height", "descriptor_mean")
DEFAULT_MIX = (0.5, 0.5, 0.0, 0.0)
TAU_SPAN = F.SUPPORT - F.TEMPERATURE_MIN


def temperature_to_raw(tau):
    p = (float(tau) - F.TEMPERATURE_MIN) / TAU_SPAN
    if not 0 < p < 1:
        raise ValueError(f"a learnable temperature must lie strictly inside ({F.TEMPERATURE_MIN}, {F.SUPPORT}) "
                         f"bins, got {tau!r}.")
    return math.log(p / (1 - p))


def raw_to_temperature(raw):
    return F.TEMPERATURE_MIN + TAU_SPAN * jax.nn.sigmoid(raw)


class WrinkleFeatures(nnx.Module):
    """Learnable wrinkledness features: depth [N, H, W] -> [N, H, W, C] (see the module docstring).

    Args:
      config: FeatureConfig (static options: scales, bins, descriptor, normals), windows in pixels of
        the frames the module is given. None: `default_config(shape)` when shape= is given, else
        `default_config` of each frame's own shape at call time (then `names_for(shape)` gives the
        channel names; `names` needs config= or shape=).
      shape: (H, W) of the frames, for config=None.
      backend: "jax" (learnable temperatures) or "warp" (the entropy channels from the Warp kernels,
        differentiable in depth under jit / grad; bilinear votes only, so the entropy temperature
        stays 1 and is not learned: `temperature` must be 1.0; the other channels run in JAX).
      intrinsics: the camera (None = Kinect v1 scaled to the image at call time).
      temperature, descriptor_temperature: initial tent half-widths in bins (1 = bilinear).
      scale_weights: initial per-scale weights (None = equal).
      concavity_scale: initial convexity scale, 1/m.
      mix: initial cue mixing over MIX_CUES.
      dtype: dtype of the returned stack (None = the features' float32 / float64).
      param_dtype: dtype of the parameters.

    Call: module(depth, mask=None, plane=None) with depth [H, W] or [N, H, W] (metres, holes
    allowed); plane as `features` (required under jit / grad, since it cannot be fitted to traced
    depth). Works under jax.jit, jax.vmap and jax.grad (Modules are pytrees; or nnx.jit, nnx.grad).
    """

    def __init__(self, config=None, *, shape=None, backend="jax", intrinsics=None, temperature=1.0,
                 descriptor_temperature=1.0, scale_weights=None, concavity_scale=20.0, mix=DEFAULT_MIX,
                 dtype=None, param_dtype=jnp.float32):
        if config is None and shape is not None:
            config = F.default_config(shape)
        if config is not None and not isinstance(config, F.FeatureConfig):
            raise TypeError(f"config must be a FeatureConfig (or None: nn.default_config of the frame's shape), "
                            f"got {type(config).__name__}.")
        v.check_backend(backend)
        if backend == "warp":
            F.check_warp_temperature(temperature)
        self.config = config
        self.backend = backend
        self.intrinsics = None if intrinsics is None else tuple(float(x) for x in intrinsics)
        self.dtype = dtype
        s = len(F.FeatureConfig().scales if config is None else config.scales)  # default_config: 3 scales
        if scale_weights is None:
            logits = np.zeros(s)
        else:
            w = np.asarray(scale_weights, float)
            if w.shape != (s,) or np.any(w <= 0):
                raise ValueError(f"scale_weights must be {s} positive numbers (one per scale), got {scale_weights!r}.")
            logits = np.log(w / w.sum())
        mix = np.asarray(mix, float)
        if mix.shape != (len(MIX_CUES),):
            raise ValueError(f"mix must be {len(MIX_CUES)} numbers for {MIX_CUES}, got {mix!r}.")
        cs = v.check_positive_float("concavity_scale", concavity_scale)
        self.temperature = nnx.Param(jnp.asarray(temperature_to_raw(temperature), param_dtype))
        self.descriptor_temperature = nnx.Param(jnp.asarray(temperature_to_raw(descriptor_temperature), param_dtype))
        self.scale_logits = nnx.Param(jnp.asarray(logits, param_dtype))
        self.log_concavity_scale = nnx.Param(jnp.asarray(math.log(cs), param_dtype))
        self.mix = nnx.Param(jnp.asarray(mix, param_dtype))

    def config_for(self, shape) -> F.FeatureConfig:
        """The FeatureConfig used on frames of `shape` (H, W) (config=None: `default_config(shape)`)."""
        return F.default_config(shape) if self.config is None else self.config

    def names_for(self, shape) -> tuple:
        """The output channel names on frames of `shape`, windows labelled in pixels of that frame."""
        return ("entropy",) + tuple(f"entropy_{w}" for w in self.config_for(shape).scales) + (
            "convexity", "height", "descriptor_mean", "descriptor_concat", "score")

    @property
    def names(self):
        if self.config is None:
            raise ValueError("this WrinkleFeatures chooses its windows from each frame's shape (config=None): use "
                             "names_for((H, W)), or build it with shape=(H, W) or config=nn.default_config((H, W)).")
        return self.names_for(None)

    def tau(self):
        return raw_to_temperature(self.temperature[...]), raw_to_temperature(self.descriptor_temperature[...])

    def raw_features(self, depth, mask=None, plane=None, intrinsics=None):
        """The stack of `features` at the module's temperatures: [..., H, W, len(config.names)]
        (intrinsics: None = the module's own)."""
        shape, _ = v.check_depth(depth)
        v.check_mask("mask", mask, shape)
        cfg = self.config_for(shape[-2:]).validated(shape[-2:])
        intr = tuple(v.check_intrinsics(self.intrinsics if intrinsics is None else intrinsics, shape[-2:]))
        pn, pd = F.resolve_plane(depth, mask, plane, intr)
        tau, dtau = self.tau()
        if self.backend == "warp":
            tau = 1.0  # the Warp kernels' bilinear vote; the temperature parameter is not used
        return F.compute(depth, mask, pn, pd, tau, dtau, intr=intr, cfg=cfg, backend=self.backend)

    def __call__(self, depth, mask=None, plane=None, intrinsics=None):
        raw = self.raw_features(depth, mask, plane, intrinsics)
        return self.head(raw, mask)

    def head(self, raw, mask=None):
        """Raw feature stack [..., H, W, C_raw] (e.g. cached, with the temperatures frozen) -> output."""
        cfg = self.config_for(raw.shape[-3:-1])
        dt = raw.dtype if self.dtype is None else self.dtype
        s = len(cfg.scales)
        ncodes = cfg.bins[0] * cfg.bins[1] + (1 if cfg.cap > 0 else 0)
        nd = cfg.descriptor_bins[0] * cfg.descriptor_bins[1] + (1 if cfg.cap > 0 else 0)
        bounds = jnp.asarray([entropy_bound([ncodes], [5 if cfg.cap > 0 else 4], w, math.e) for w in cfg.scales],
                             raw.dtype)
        ent = raw[..., :s] / bounds
        wts = jax.nn.softmax(self.scale_logits[...].astype(raw.dtype))
        combined = jnp.sum(ent * wts, axis=-1)
        curv, height, dm, dc = (raw[..., s + k] for k in range(4))
        conv = jconcavity.concavity_weight(curv, jnp.exp(self.log_concavity_scale[...].astype(raw.dtype)))
        dm_n, dc_n = dm / math.log(nd), dc / math.log(cfg.cells ** 2 * nd)
        if mask is None:
            m = jnp.ones(raw.shape[:-1], bool)
        else:
            m = jnp.broadcast_to(jnp.asarray(mask).astype(bool), raw.shape[:-1])
        cues = jnp.stack([combined, conv, height, dm_n], axis=-1).astype(dt)

        def rescale(c, mm):
            return jnp.stack([jgrasp.rescale_on(c[..., k], mm) for k in range(c.shape[-1])], axis=-1)

        if cues.ndim == 4:
            r = jax.vmap(rescale)(cues, m)
        else:
            r = rescale(cues, m)
        score = jnp.sum(r * self.mix[...].astype(dt), axis=-1)
        out = [combined] + [ent[..., k] for k in range(s)] + [conv, height, dm_n, dc_n]
        return jnp.stack([o.astype(dt) for o in out] + [score], axis=-1)


# ------------------------------------------------------------------------------------- save / load


def param_arrays(module) -> dict:
    """{"a/b": np.ndarray} of a module's Params (paths joined by '/')."""
    flat = nnx.to_flat_state(nnx.state(module, nnx.Param))
    return {"/".join(str(p) for p in path): np.asarray(var[...]) for path, var in flat}


def set_param_arrays(module, arrays: dict) -> None:
    """Load {"a/b": array} into a module's Params in place; shapes must match (clear error otherwise)."""
    flat = nnx.to_flat_state(nnx.state(module, nnx.Param))
    have = {"/".join(str(p) for p in path): var for path, var in flat}
    missing, extra = sorted(set(have) - set(arrays)), sorted(set(arrays) - set(have))
    if missing or extra:
        raise ValueError(f"parameters do not match the module: missing {missing}, unexpected {extra}.")
    for k, var in have.items():
        a = np.asarray(arrays[k])
        if a.shape != tuple(var[...].shape):
            raise ValueError(f"parameter {k} has shape {a.shape} in the file, {tuple(var[...].shape)} in the module.")
        var[...] = jnp.asarray(a, var[...].dtype)


def save_features_module(module, path) -> None:
    """Write a WrinkleFeatures (config, intrinsics and parameters) to an .npz file."""
    meta = dict(kind="WrinkleFeatures", config=None if module.config is None else module.config.to_dict(),
                intrinsics=module.intrinsics, backend=module.backend)
    from ..atomic import npz_name, save_npz

    save_npz(npz_name(path), compressed=False, __meta__=np.asarray(json.dumps(meta)),
             **{"p:" + k: a for k, a in param_arrays(module).items()})


def load_features_module(path):
    """Read a WrinkleFeatures written by `save_features_module`."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        arrays = {k[2:]: z[k] for k in z.files if k.startswith("p:")}
    if meta.get("kind") != "WrinkleFeatures":
        raise ValueError(f"{path} does not hold a WrinkleFeatures module (kind {meta.get('kind')!r}).")
    cfg = None if meta["config"] is None else F.FeatureConfig.from_dict(meta["config"])
    m = WrinkleFeatures(cfg, intrinsics=meta["intrinsics"], backend=meta.get("backend", "jax"))
    set_param_arrays(m, arrays)
    return m

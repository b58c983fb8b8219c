"""Training and evaluation of the learned grasp scorer (docs/learned_scorer.md).

Data: scenes (ClothState) rendered by `cloth.render.render` (Kinect noise, seed = the scene's seed),
labels `cloth.labels.grasp_labels(...).graspable`, the cloth mask segmented from the colour image as
`select_grasp` does at inference (the rendered ground-truth mask where segmentation fails), the table
plane fitted by RANSAC as `select_grasp` does. Split by scene (`split_scene_set`).

Loss: binary cross-entropy of the per-pixel logits on the cloth pixels, positives weighted by the
training set's negative / positive ratio (clipped to [1, 50]). Selection: the peak logit inside the
cloth mask eroded by `margin` pixels, judged by `cloth.labels.judge` (graspable, or within 5 mm).

Variants (`VARIANTS`): "learned" (module features, the module's parameters trained with the
scorer), "frozen" (module features at the default parameters, precomputed once per scene and cached
in a temporary directory), "nofeatures" (depth, validity and mask only).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..optional import require

from ..atomic import atomic_open, npz_name, save_npz
from ..progress import Progress
from . import features as F
from .features import default_config  # noqa: F401  (public as nn.default_config; train's default)
from .scorer import LearnedScorer, build_scorer

VARIANTS = ("learned", "frozen", "nofeatures")


@dataclasses.dataclass
class Sample:
    """One rendered scene at the training resolution."""

    scene_id: str
    depth: np.ndarray  # [H, W] float32 metres, 0 at holes
    mask: np.ndarray  # [H, W] bool, segmented cloth
    plane_n: np.ndarray  # [3]
    plane_d: float
    intrinsics: tuple
    graspable: np.ndarray  # [H, W] bool
    world_points: np.ndarray  # [H, W, 3] float32 (for judge)
    cloth_mask: np.ndarray  # [H, W] bool, ground truth

    def labels(self):
        from ..cloth.labels import GraspLabels, Hand

        return GraspLabels(graspable=self.graspable, ridge_height=None, width=None, layers=None, height=None,
                           cloth_mask=self.cloth_mask, world_points=self.world_points, hand=Hand(), grid=None)


def _cache_dir(cache_dir=None) -> Path:
    p = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "wrinkle_jax_nn_cache"
    p.mkdir(parents=True, exist_ok=True)
    return p


def _key(*parts) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def prepare(state, shape, *, cache_dir=None) -> Sample:
    """Render one scene at `shape`, label it, segment it; cached on disk by scene and shape."""
    from .. import segmentation
    from ..cloth.labels import grasp_labels
    from ..cloth.render import render

    path = _cache_dir(cache_dir) / f"scene_{_key(state.scene_id, state.seed, list(shape), state.vertices.sum().item())}.npz"
    if path.exists():
        z = np.load(path)
        return Sample(state.scene_id, z["depth"], z["mask"], z["plane_n"], float(z["plane_d"]),
                      tuple(z["intrinsics"].tolist()), z["graspable"], z["world_points"], z["cloth_mask"])
    sc = render(state, shape=tuple(shape), seed=int(state.seed))
    lab = grasp_labels(sc)
    depth = np.asarray(sc.depth, np.float32)
    dm = np.where(depth > 0, depth, np.nan)
    try:
        mask = segmentation.segment_cloth_rgb(np.asarray(sc.rgb), depth=dm)
        if not mask.any():
            raise ValueError("empty mask")
    except ValueError:
        mask = np.asarray(sc.cloth_mask, bool)
    intr = tuple(float(x) for x in sc.intrinsics)
    pn, pd = F.resolve_plane(depth, mask, None, intr)
    s = Sample(state.scene_id, depth, np.asarray(mask, bool), np.asarray(pn, np.float64), float(pd), intr,
               np.asarray(lab.graspable, bool), np.asarray(lab.world_points, np.float32),
               np.asarray(sc.cloth_mask, bool))
    save_npz(npz_name(path), compressed=False, depth=s.depth, mask=s.mask, plane_n=s.plane_n, plane_d=s.plane_d,
             intrinsics=np.asarray(intr), graspable=s.graspable, world_points=s.world_points,
             cloth_mask=s.cloth_mask)
    return s


def raw_features_cached(module, samples, *, cache_dir=None):
    """[N, H, W, C] raw features of the samples at the module's (frozen) temperatures, cached per scene
    (one frame at a time, [1, H, W]: one compilation serves every scene)."""
    tau, dtau = (float(x) for x in module.tau())
    out = []
    for s in samples:
        key = _key("raw", s.scene_id, s.depth.shape, module.config.to_dict(), round(tau, 9), round(dtau, 9),
                   float(s.depth.sum()))
        path = _cache_dir(cache_dir) / f"feat_{key}.npy"
        if not path.exists():
            raw = module.raw_features(s.depth[None], s.mask[None], (s.plane_n[None], np.asarray([s.plane_d])),
                                      s.intrinsics)
            with atomic_open(path, "wb") as f:
                np.save(f, np.asarray(raw[0], np.float32))
        out.append(path)
    return np.stack([np.load(p) for p in out])


def batch_arrays(samples):
    return dict(depth=np.stack([s.depth for s in samples]), mask=np.stack([s.mask for s in samples]),
                plane_n=np.stack([s.plane_n for s in samples]).astype(np.float32),
                plane_d=np.asarray([s.plane_d for s in samples], np.float32),
                label=np.stack([s.graspable for s in samples]))


def masked_bce(logits, label, mask, pos_weight):
    """Mean binary cross-entropy over mask pixels, positives weighted by pos_weight."""
    optax = require("optax", "nn", "training a scorer")

    lab = label.astype(logits.dtype)
    per = optax.sigmoid_binary_cross_entropy(logits, lab) * jnp.where(label, pos_weight, 1.0)
    w = mask.astype(logits.dtype)
    return jnp.sum(per * w) / jnp.maximum(jnp.sum(w), 1)


def make_loss(gdef, intrinsics, pos_weight):
    """loss(state, batch, raw) of a split LearnedScorer; raw = cached module features or None."""

    def loss(state, b, raw=None):
        model = nnx.merge(gdef, state)
        logits = model(b["depth"], b["mask"], (b["plane_n"], b["plane_d"]), intrinsics, raw)
        return masked_bce(logits, b["label"], b["mask"], pos_weight)

    return loss


def _trainable_labels(state, learn_module):
    def lab(path, _):
        top = str(getattr(path[0], "key", path[0]))
        if top == "scorer":
            return "scorer"
        return "module" if learn_module else "freeze"

    return jax.tree_util.tree_map_with_path(lab, state)


def select_pixel(logits, mask, margin=1):
    """(row, col) of the peak logit inside the mask eroded by margin pixels (the mask if that empties it)."""
    from ..grasp import erode_cross

    allowed = mask
    if margin > 0:
        er = erode_cross(mask, margin)
        allowed = er if er.any() else mask
    s = np.where(allowed, logits, -np.inf)
    return divmod(int(np.argmax(s)), s.shape[1])


def evaluate(model: LearnedScorer, samples, raw=None, *, margin=1, batch=4):
    """dict(loss-free metrics): success rate of the peak, mean distance, pixel AP-like precision at the peak."""
    from ..cloth.labels import judge

    succ, dist, logits_all = [], [], []
    for k in range(0, len(samples), batch):
        ss = samples[k:k + batch]
        b = batch_arrays(ss)
        r = None if raw is None else raw[k:k + batch]
        lg = np.asarray(model(b["depth"], b["mask"], (b["plane_n"], b["plane_d"]), ss[0].intrinsics, r))
        logits_all.extend(lg)
    for s, lg in zip(samples, logits_all):
        px = select_pixel(lg, s.mask, margin)
        j = judge(s.labels(), px)
        succ.append(bool(j["success"]))
        dist.append(float(j["distance_m"]))
    has = [bool(s.graspable.any()) for s in samples]
    return dict(success_rate=float(np.mean(succ)) if succ else float("nan"), n=len(samples),
                n_with_graspable=int(sum(has)), median_distance_m=float(np.median(dist)) if dist else float("nan"),
                successes=[int(x) for x in succ], **pixel_metrics(samples, logits_all))


def pixel_metrics(samples, maps) -> dict:
    """How well a whole score map ranks the graspable pixels of the segmented cloth, per scene: the
    average precision (`evaluate.average_precision`; per scene_id in "ap", their mean over scenes with a
    graspable pixel and spread) and the share of the top 1 % of cloth pixels that are graspable (mean over scenes). The
    peak's success rate saturates when a set is easy; these still separate the models."""
    from ..evaluate import average_precision

    ap, top = {}, []
    for s, m in zip(samples, maps):
        m = np.asarray(m, np.float64)
        sel = s.mask & np.isfinite(m)
        y = s.graspable[sel]
        if not y.any():
            continue
        v = m[sel]
        ap[s.scene_id] = average_precision(v, y)
        k = max(1, int(round(0.01 * v.size)))
        top.append(float(np.mean(y[np.argsort(-v, kind="stable")[:k]])))
    pos = [float(np.mean(s.graspable[s.mask])) for s in samples if s.mask.any()]
    a = list(ap.values())
    return dict(mean_ap=float(np.mean(a)) if a else float("nan"),
                ap_p25_p75=[float(np.percentile(a, 25)), float(np.percentile(a, 75))] if a else None,
                precision_top1pct=float(np.mean(top)) if top else float("nan"),
                graspable_share=float(np.mean(pos)) if pos else float("nan"), n_ap=len(a),
                ap={k: round(v, 5) for k, v in ap.items()})


def train(splits, *, variant="frozen", shape=(120, 160), config=None, epochs=30, batch=4, lr=3e-3,
          width=16, seed=0, cache_dir=None, init=None, log=print, learn_steps=None, module_lr=3e-2):
    """Train a LearnedScorer on splits = dict(train=[ClothState], val=[...], test=[...]).

    Args:
      variant: "learned", "frozen" or "nofeatures" (module docstring).
      shape: training resolution (H, W).
      config: FeatureConfig (None = `default_config(shape)`).
      epochs, batch, lr, width, seed: optimisation (Adam) and network width.
      init: a LearnedScorer to start from (e.g. the frozen one, for "learned").
      learn_steps: for "learned", the number of optimisation steps (features are recomputed every
        step, so this is the expensive variant); None = epochs over the training set.
      module_lr: Adam step of the module's parameters ("learned"): a handful of interpretable
        scalars (temperatures, scale weights, concavity scale, mix), which move too slowly at the
        network's step.

    Returns:
      (model, report dict with timings, losses and val/test metrics).
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}.")
    t0 = time.perf_counter()
    data = {k: [prepare(s, shape, cache_dir=cache_dir) for s in v] for k, v in splits.items()}
    t_prep = time.perf_counter() - t0
    cfg = default_config(shape) if config is None else config
    intr = data["train"][0].intrinsics
    if init is not None:
        model = init
    else:
        model = build_scorer(None if variant == "nofeatures" else cfg, shape, width=width, seed=seed, intrinsics=intr)
    t1 = time.perf_counter()
    raw = {}
    if variant == "frozen":
        raw = {k: raw_features_cached(model.module, v, cache_dir=cache_dir) for k, v in data.items()}
    t_feat = time.perf_counter() - t1
    tr = data["train"]
    pos = sum(int((s.graspable & s.mask).sum()) for s in tr)
    neg = sum(int((~s.graspable & s.mask).sum()) for s in tr)
    pos_weight = float(np.clip(neg / max(pos, 1), 1.0, 50.0))
    gdef, state, opt, step = _optimiser(model, intr, pos_weight, variant == "learned", lr, module_lr)
    steps_per_epoch = max(1, len(tr) // batch)
    total = steps_per_epoch * epochs if learn_steps is None else int(learn_steps)
    t2 = time.perf_counter()
    state, losses = _optimise(step, state, opt, tr, raw.get("train"), total, steps_per_epoch, batch, seed, log)
    t_train = time.perf_counter() - t2
    model = nnx.merge(gdef, state)
    metrics = {k: evaluate(model, data[k], raw.get(k)) for k in ("val", "test") if data.get(k)}
    n_params = sum(int(np.prod(a.shape)) for a in jax.tree_util.tree_leaves(nnx.state(model, nnx.Param)))
    report = dict(variant=variant, shape=list(shape), n_train=len(tr), n_val=len(data.get("val", [])),
                  n_test=len(data.get("test", [])), epochs=epochs, batch=batch, lr=lr, steps=total,
                  module_lr=module_lr if variant == "learned" else None,
                  pos_weight=pos_weight, n_params=n_params, prepare_s=round(t_prep, 1),
                  features_s=round(t_feat, 1), train_s=round(t_train, 1), loss_first=losses[0],
                  loss_last=float(np.mean(losses[-steps_per_epoch:])), metrics=metrics,
                  device=str(jax.devices()[0]))
    if model.module is not None:
        tau, dtau = (float(x) for x in model.module.tau())
        report["module"] = dict(temperature=tau, descriptor_temperature=dtau,
                                scale_weights=np.asarray(jax.nn.softmax(model.module.scale_logits[...])).tolist(),
                                concavity_scale=float(np.exp(model.module.log_concavity_scale[...])),
                                mix=np.asarray(model.module.mix[...]).tolist())
    return model, report


def _optimiser(model, intr, pos_weight, learn_module, lr, module_lr):
    """(graph def, state, optimiser state, jitted step): Adam on the scorer, its own step on the module's
    parameters when `learn_module`, the rest frozen."""
    optax = require("optax", "nn", "training a scorer")

    gdef, state = nnx.split(model)
    loss_fn = make_loss(gdef, intr, pos_weight)
    labels = _trainable_labels(state, learn_module)
    tx = optax.multi_transform({"scorer": optax.adam(lr), "module": optax.adam(module_lr),
                                "freeze": optax.set_to_zero()}, labels)
    opt = tx.init(state)

    @jax.jit
    def step(state, opt, b, r):
        lval, g = jax.value_and_grad(loss_fn)(state, b, r)
        upd, opt = tx.update(g, opt, state)
        return optax.apply_updates(state, upd), opt, lval

    return gdef, state, opt, step


def _optimise(step, state, opt, tr, raw_train, total, steps_per_epoch, batch, seed, log):
    """`total` steps over seeded shuffles of the training samples; (state, losses)."""
    rng = np.random.default_rng(seed)
    losses = []
    n = len(tr)
    t2 = time.perf_counter()
    order = []
    bar = Progress(total, "training", unit="steps")  # shown on a terminal only
    for it in range(total):
        if not order:
            order = list(rng.permutation(n))
        idx = [order.pop() for _ in range(min(batch, len(order)))]
        b = {k: jnp.asarray(a) for k, a in batch_arrays([tr[i] for i in idx]).items()}
        r = None if raw_train is None else jnp.asarray(raw_train[idx])
        state, opt, lval = step(state, opt, b, r)
        losses.append(float(lval))
        bar.update(1)
        if (it + 1) % steps_per_epoch == 0 or it + 1 == total:
            log(f"step {it + 1}/{total} loss {np.mean(losses[-steps_per_epoch:]):.4f} "
                f"({time.perf_counter() - t2:.0f} s)")
    bar.close()
    return state, losses


def baseline(samples, strategy="graspability", *, window=None):
    """Success rate of a hand-designed select_grasp strategy on the same samples (same masks, planes)."""
    import wrinkle_jax as wj

    from ..cloth.labels import judge

    h = samples[0].depth.shape[0]
    win = default_config(samples[0].depth.shape).scales[1] if window is None else window
    succ, maps = [], []
    for s in samples:
        g = wj.select_grasp(s.depth, mask=s.mask, intrinsics=s.intrinsics, strategy=strategy, window=win,
                            margin=max(1, round(3 * h / 480)))
        succ.append(bool(judge(s.labels(), g.pixel)["success"]))
        maps.append(g.maps["score"])
    return dict(success_rate=float(np.mean(succ)), n=len(succ), window=win, successes=[int(x) for x in succ],
                **pixel_metrics(samples, maps))

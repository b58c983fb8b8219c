"""wrinkle_jax.nn (issue 7): tempered votes, the feature stack, the NNX module, gradients, training,
save / load (the learned select_grasp strategies: test_nn_strategies.py).

Compilation dominates the cost on CPU, so the tests share one frame size, one intrinsics and one
feature config (every jitted function is compiled once), and the gradient check and the training
steps use one jitted loss (its VJP is compiled once).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from helpers_nn import towel
from jax.test_util import check_grads
from tolerances import CURVATURE, ENTROPY, GRAD_FD, assert_close

import wrinkle_jax as wj
from wrinkle_jax import nn
from wrinkle_jax._src.nn import reference as tref
from wrinkle_jax._src.nn import tempered
from wrinkle_jax._src.nn import train as T
from wrinkle_jax._src.reference import angles as rangles
from wrinkle_jax._src.reference import graspability as rgrasp

H, W = 24, 32
INTR = tuple(wj.Intrinsics.kinect_v1((H, W)))
PLANE = ((0.0, 0.0, -1.0), 0.75)
CFG = nn.FeatureConfig(scales=(3, 5), bins=(4, 4), descriptor_bins=(2, 2), cells=2, descriptor_window=5,
                       normal_window=1)
OPTS = dict(scales=CFG.scales, bins=CFG.bins, descriptor_bins=CFG.descriptor_bins, cells=CFG.cells,
            descriptor_window=CFG.descriptor_window, normal_window=CFG.normal_window)


def wavy(seed, holes=True):
    """A towel-like frame: folds, 0.1 mm noise, a hole, a tilted flat patch (no exactly camera-facing plane)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    d = 0.75 - 0.03 * np.sin(xx / 2.5 + seed) * np.cos(yy / 3.5) ** 2 - 1e-4 * rng.standard_normal((H, W))
    d[16:, 20:] = 0.74 + 0.004 * xx[16:, 20:] / W
    hole = np.zeros((H, W), bool)
    if holes:
        hole[4:6, 8 + seed : 12 + seed] = True
    return np.where(hole, 0.0, d), hole


def mask_of():
    m = np.zeros((H, W), bool)
    m[2:22, 3:29] = True
    return m


def dense(codes, weights, n_codes):
    """[n_codes, ...] histogram of every pixel's votes."""
    out = np.zeros((n_codes,) + codes.shape[1:])
    idx = np.indices(codes.shape[1:])
    for k in range(codes.shape[0]):
        np.add.at(out, (codes[k],) + tuple(idx), weights[k])
    return out


# -------------------------------------------------------------------------------------- tempered votes


def test_tent_vote_reduces_to_bilinear_sums_to_one_and_matches_jax():
    rng = np.random.default_rng(0)
    shape = (7, 9)
    inc = rng.uniform(-0.1, 1.8, shape)  # below 0 and past pi/2: clamped to the edge bins
    az = rng.uniform(-np.pi, np.pi, shape)
    inc.flat[:6] = [0.0, np.pi / 2, np.pi / 8, np.pi / 16, 0.02, 1.2]  # bin edges, centres, the cap
    az.flat[:6] = [-np.pi, np.pi - 1e-12, 0.0, np.pi / 2, -np.pi / 4, 3.0]
    valid = rng.random(shape) > 0.2
    bins, rng_inc, cap = (5, 6), (0.0, np.pi / 2), np.radians(5)

    @jax.jit
    def jax_votes(i, z, ok, tau):  # one compilation for every tau: the width may be traced (learned)
        votes, _ = tempered.joint_votes(i, z, ok, bins, rng_inc, tau, cap)
        return (votes, *tempered.joint_density(i, z, ok, bins, rng_inc, tau, cap))
    (c1, w1), n1 = tref.joint_votes(inc, az, valid, bins, rng_inc, 1.0, cap)
    c0, w0, n0 = rangles.joint_votes(inc, az, valid, bins, rng_inc, "soft", cap)
    assert n1 == n0 == 31
    np.testing.assert_allclose(dense(c1, w1, n1), dense(c0, w0, n0), atol=1e-12)
    for tau in (0.55, 0.8, 1.3, 2.0):
        (c, w), n = tref.joint_votes(inc, az, valid, bins, rng_inc, tau, cap)
        hist = dense(c, w, n)
        np.testing.assert_allclose(hist.sum(0), valid.astype(float), atol=1e-12)
        assert hist.min() >= 0
        (cj, wj_), a, b, capw = jax_votes(jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid), jnp.asarray(tau))
        np.testing.assert_allclose(dense(np.asarray(cj), np.asarray(wj_), n), hist, atol=1e-12)
        outer = (np.asarray(a)[:, None] * np.asarray(b)[None]).reshape((-1,) + shape)
        np.testing.assert_allclose(np.concatenate([outer, np.asarray(capw)[None]]), hist, atol=1e-12)
    # Continuous in tau (the learnable width), and a wider tent spreads the votes: higher entropy.
    (ca, wa), n = tref.joint_votes(inc, az, valid, bins, rng_inc, 1.3, cap)
    (cb, wb), _ = tref.joint_votes(inc, az, valid, bins, rng_inc, 1.3 + 1e-7, cap)
    assert np.abs(dense(ca, wa, n) - dense(cb, wb, n)).max() < 1e-6

    def mean_entropy(tau):
        (c, w), n = tref.joint_votes(inc, az, valid, bins, rng_inc, tau, 0.0)
        p = dense(c, w, n)[:, valid]
        return float(np.mean(-np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1)), 0), axis=0)))

    assert mean_entropy(0.6) < mean_entropy(1.0) < mean_entropy(1.5) < mean_entropy(2.0)


# ------------------------------------------------------------------------------------------- features


def test_features_match_the_reference_and_the_package_functions():
    d, _ = wavy(0)
    m = mask_of()
    ref = nn.features(d, intrinsics=INTR, mask=m, plane=PLANE, temperature=1.3, descriptor_temperature=0.8,
                      backend="numpy", **OPTS)
    out = nn.features(jnp.asarray(d), intrinsics=INTR, mask=m, plane=PLANE, temperature=1.3,
                      descriptor_temperature=0.8, **OPTS)
    assert out.shape == (H, W, 6) and out.dtype == jnp.float64
    names = nn.feature_names(CFG.scales)
    for k, name in enumerate(names):
        table = CURVATURE if name == "curvature" else ENTROPY
        assert_close(table, "float64", "jax", out[..., k], ref[..., k])
    # At temperature 1 the channels are the package's non-learned maps.
    one = np.asarray(nn.features(jnp.asarray(d), intrinsics=INTR, mask=m, plane=PLANE, **OPTS))
    for k, w in enumerate(CFG.scales):
        want = wj.wrinkledness(d, intrinsics=INTR, mask=m, window=w, bins=CFG.bins, voting="soft", normal_window=1)
        assert_close(ENTROPY, "float64", "jax", one[..., k], want)
    curv = wj.concavity(d, intrinsics=INTR, mask=m, sigma=CFG.sigma)
    assert_close(CURVATURE, "float64", "jax", one[..., 2], np.nan_to_num(curv))
    want_h = np.where(d > 0, 0.75 - d, 0)  # n . p + d with n = (0, 0, -1), d = 0.75
    np.testing.assert_allclose(one[..., 3], want_h, atol=1e-12)
    desc = wj.depth_descriptors(d, intrinsics=INTR, mask=m, window=5, cells=2, bins=2, voting="soft",
                                normalize="none", normal_window=1)
    for k, mode in ((4, "mean"), (5, "concat")):
        assert_close(ENTROPY, "float64", "jax", one[..., k], wj.descriptor_entropy(desc, cells=2, mode=mode))
    # Tempered votes change the entropy (a wider tent is a smoother histogram).
    assert float(np.mean(np.asarray(out)[..., 1][m])) > float(np.mean(one[..., 1][m]))


def test_features_errors_are_clear():
    d, _ = wavy(0)
    with pytest.raises(ValueError, match=r"temperature must lie in \(0.5, 2\]"):
        nn.features(d, temperature=0.5, plane=PLANE, **OPTS)
    with pytest.raises(ValueError, match="odd"):
        nn.features(d, plane=PLANE, **{**OPTS, "scales": (4,)})
    with pytest.raises(ValueError, match="plane="):
        jax.jit(lambda x: nn.features(x, **OPTS))(jnp.asarray(d))
    with pytest.raises(ValueError, match="plane must be normal"):
        nn.features(d, plane=(np.zeros(2), 0.7), **OPTS)
    with pytest.raises(NotImplementedError, match="temperature=1.0"):
        nn.features(d, plane=PLANE, temperature=1.5, backend="warp", **OPTS)
    with pytest.raises(ValueError, match="no valid pixel"):
        nn.features(np.zeros((H, W)), plane=PLANE, **OPTS)


# --------------------------------------------------------------------------------------------- module


def test_module_at_default_parameters_equals_the_non_learned_functions():
    d, _ = wavy(1)
    m = mask_of()
    mod = nn.WrinkleFeatures(CFG, intrinsics=INTR, param_dtype=jnp.float64)
    out = np.asarray(mod(jnp.asarray(d), mask=m, plane=PLANE))
    assert out.shape == (H, W, len(mod.names)) and mod.names[0] == "entropy" and mod.names[-1] == "score"
    ms = wj.multiscale_wrinkledness(d, intrinsics=INTR, mask=m, windows=CFG.scales, bins=CFG.bins, voting="soft",
                                    normal_window=1)
    combined = wj.combine_scales(ms, method="mean")
    assert_close(ENTROPY, "float64", "jax", out[..., 0], combined)
    for k in range(len(CFG.scales)):
        assert_close(ENTROPY, "float64", "jax", out[..., 1 + k], ms.maps[k] / ms.bounds[k])
    conv = wj.concavity_weight(np.nan_to_num(wj.concavity(d, intrinsics=INTR, mask=m, sigma=CFG.sigma)))
    np.testing.assert_allclose(out[..., 3], conv, atol=1e-9)
    # The score channel: graspability's weighted mean of cues rescaled on the cloth, weights 0.5 / 0.5.
    want = 0.5 * rgrasp.rescale_on(combined, m) + 0.5 * rgrasp.rescale_on(conv, m)
    np.testing.assert_allclose(out[..., -1], want, atol=1e-9)
    # Mixed precision: the stack in bfloat16 (features still computed in float32 / float64).
    low = nn.WrinkleFeatures(CFG, intrinsics=INTR, dtype=jnp.bfloat16)(jnp.asarray(d), mask=m, plane=PLANE)
    assert low.dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(low[..., 0], np.float64), out[..., 0], atol=1e-2)
    with pytest.raises(ValueError, match="strictly inside"):
        nn.WrinkleFeatures(CFG, temperature=2.0)


# ------------------------------------------------------------------------ gradients, training, save/load


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Three rendered towels (Kinect noise and holes) at H x W with their grasp labels."""
    cache = tmp_path_factory.mktemp("nn_cache")
    return dict(samples=[T.prepare(towel(i), (H, W), cache_dir=cache) for i in range(3)], cache=cache)


def module_loss(gdef):
    """Brier score of the module's own "score" channel (its cue mixing) against the grasp labels."""

    @jax.jit
    def f(state, depth, holes, label, mask):
        out = nnx.merge(gdef, state)(jnp.where(holes, 0.0, depth), mask=mask, plane=PLANE)
        w = mask.astype(out.dtype)
        return jnp.sum((out[..., -1] - label) ** 2 * w) / jnp.sum(w) + 0.01 * jnp.mean(out[..., :-1] ** 2)

    return f


def test_gradients_checked_finite_on_holes_and_flat_cloth_and_training_steps(tiny):
    import optax

    mod = nn.WrinkleFeatures(CFG, intrinsics=INTR, temperature=1.2, descriptor_temperature=0.9,
                             scale_weights=(0.3, 0.7), mix=(0.4, 0.4, 0.1, 0.1), param_dtype=jnp.float64)
    gdef, state = nnx.split(mod)
    f = module_loss(gdef)
    s0 = tiny["samples"][0]
    label, m = jnp.asarray(s0.graspable, jnp.float64), jnp.asarray(s0.mask)
    d, holes = wavy(0)
    # Depth and every learnable parameter (temperatures, scale weights, concavity scale, mix) against
    # central differences; the loss reads every output channel.
    check_grads(lambda st, x: f(st, x, holes, label, m), (state, jnp.asarray(d)), order=1, modes=["rev"], **GRAD_FD)
    # Rendered scenes: Kinect holes, and table and cloth seen exactly face-on (normals at the pole).
    none = jnp.zeros((H, W), bool)
    rd = jnp.asarray(s0.depth, jnp.float64)
    for x in (rd, rd.at[2:10, 2:12].set(0.75)):
        _, pull = jax.vjp(lambda st, x: f(st, x, none, label, m), state, x)
        gs, gx = pull(jnp.ones(()))
        assert all(bool(jnp.all(jnp.isfinite(a))) for a in jax.tree_util.tree_leaves(gs))
        assert bool(jnp.all(jnp.isfinite(gx))) and float(jnp.abs(gx).max()) > 0
    # A few Adam steps over the tiny scene set lower the loss and move every parameter.
    data = [(jnp.asarray(s.depth, jnp.float64), jnp.asarray(s.graspable, jnp.float64), jnp.asarray(s.mask))
            for s in tiny["samples"]]

    def total(st):
        return sum(float(f(st, x, none, y, mm)) for x, y, mm in data)

    tx = optax.adam(5e-2)
    opt, st = tx.init(state), state
    start = total(state)
    for k in range(6):
        x, y, mm = data[k % len(data)]
        # The same VJP as above (state and depth): compiled once.
        _, pull = jax.vjp(lambda s_, x_: f(s_, x_, none, y, mm), st, x)
        g, _ = pull(jnp.ones(()))
        upd, opt = tx.update(g, opt, st)
        st = optax.apply_updates(st, upd)
    assert total(st) < start
    after = dict(nnx.to_flat_state(st))
    for path, var in nnx.to_flat_state(state):
        assert np.abs(np.asarray(after[path][...]) - np.asarray(var[...])).max() > 0, path


def test_pixel_metrics_rank_the_graspable_pixels():
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    mask = np.zeros((20, 30), bool)
    mask[3:17, 4:26] = True
    grasp = mask & (rng.random(mask.shape) < 0.2)
    s = SimpleNamespace(mask=mask, graspable=grasp, scene_id="a")
    share = grasp[mask].mean()
    good = T.pixel_metrics([s], [np.where(grasp, 2.0, 1.0)])
    assert good["mean_ap"] == 1.0 and good["precision_top1pct"] == 1.0 and good["n_ap"] == 1
    assert good["graspable_share"] == pytest.approx(share)
    # the reverse ranking: every negative first, so AP = the share of positives (one threshold holds them)
    bad = T.pixel_metrics([s], [np.where(grasp, 1.0, 2.0)])
    assert bad["mean_ap"] == pytest.approx(share) and bad["precision_top1pct"] == 0.0
    # outside the mask and NaN do not count; a scene without a graspable pixel is left out of the AP
    noisy = np.where(mask, np.where(grasp, 2.0, 1.0), 99.0)
    assert T.pixel_metrics([s], [noisy])["mean_ap"] == 1.0
    empty = SimpleNamespace(mask=mask, graspable=np.zeros_like(mask), scene_id="b")
    both = T.pixel_metrics([s, empty], [noisy, noisy])
    assert both["n_ap"] == 1 and both["mean_ap"] == 1.0 and both["ap"] == {"a": 1.0}


def test_train_and_save_load_round_trip(tiny, tmp_path):
    samples = tiny["samples"]
    states = [towel(i) for i in range(3)]
    splits = dict(train=states[:2], val=states[2:], test=states[2:])
    model, rep = nn.train(splits, variant="nofeatures", shape=(H, W), epochs=4, batch=2, width=4, lr=1e-2,
                          cache_dir=tiny["cache"], log=lambda s: None)
    assert rep["loss_last"] < rep["loss_first"] and rep["n_train"] == 2
    assert set(rep["metrics"]) == {"val", "test"} and rep["metrics"]["val"]["n"] == 1
    assert {"mean_ap", "precision_top1pct", "graspable_share"} <= set(rep["metrics"]["val"])
    path = tmp_path / "scorer.npz"
    nn.save_scorer(model, path)
    back = nn.load_scorer(path)
    assert back.shape == model.shape and not back.uses_features
    for (p, a), (q, b) in zip(nnx.to_flat_state(nnx.state(model, nnx.Param)),
                              nnx.to_flat_state(nnx.state(back, nnx.Param))):
        assert p == q
        np.testing.assert_array_equal(np.asarray(a[...]), np.asarray(b[...]))
    s = samples[0]
    args = (s.depth, s.mask, (s.plane_n, s.plane_d), INTR)
    np.testing.assert_array_equal(np.asarray(model(*args)), np.asarray(back(*args)))
    assert path.stat().st_size < 100_000
    # The feature module: parameters away from their defaults survive the file.
    mod = nn.WrinkleFeatures(CFG, intrinsics=INTR, temperature=1.3, scale_weights=(0.2, 0.8), param_dtype=jnp.float64)
    nn.save_features_module(mod, tmp_path / "module.npz")
    mod2 = nn.load_features_module(tmp_path / "module.npz")
    d, _ = wavy(1)
    np.testing.assert_allclose(np.asarray(mod2(d, mask=mask_of(), plane=PLANE)),
                               np.asarray(mod(d, mask=mask_of(), plane=PLANE)), atol=1e-6)
    with pytest.raises(ValueError, match="does not hold a LearnedScorer"):
        nn.load_scorer(tmp_path / "module.npz")
    with pytest.raises(FileNotFoundError, match="train_scorer"):
        nn.load_scorer(tmp_path / "missing.npz")

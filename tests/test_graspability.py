"""Combined graspability: cues, their rescaling and weights, select_grasp strategies, jit/grad."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
from wrinkle_jax._src.ext_graspability import DEFAULT_PINCH_HEIGHT, PINCH_FLOOR
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy import ndimage

import wrinkle_jax as wj
from conftest import case_id, cases, depth_maps
from helpers_warp import BACKENDS, as_backend_input, layered, needs_warp
from tolerances import GRAD_FD, GRASP, assert_close
from wrinkle_jax._src.reference import graspability as ref_g

SHAPE = (18, 22)
INTR = (525.0, 525.0, 10.5, 8.5)
PLANE = (np.array([0.0, 0.0, -1.0]), 0.71)  # a table 0.71 m from the camera, facing it


def cloth(seed, shape=SHAPE):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    d = 0.7 - 0.006 * np.exp(-((yy - rng.uniform(4, 14)) ** 2 + (xx - rng.uniform(4, 18)) ** 2) / 12.0)
    d = d + 0.003 * np.sin(xx / rng.uniform(1.2, 2.5)) * np.cos(yy / 2.0) + 0.0003 * rng.standard_normal(shape)
    d[rng.random(shape) < 0.04] = 0
    mask = np.ones(shape, bool)
    mask[:, :3] = False
    d[:, :3] = 0.71
    return d, mask


@st.composite
def drawn_cloth(draw, shape=SHAPE):
    """cloth() with every part drawn: a 6 mm bump at a drawn place on wavy depth with holes; the first 3
    columns are the table (0.71 m), outside the mask."""
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    cy, cx = draw(st.floats(4, shape[0] - 4)), draw(st.floats(4, shape[1] - 4))
    d = draw(depth_maps(shape, wave=0.003)) - 0.006 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 12.0)
    d = np.where(d < 0.6, 0, d)  # the holes stay holes
    mask = np.ones(shape, bool)
    mask[:, :3] = False
    d[:, :3] = 0.71
    return d, mask


EVERY_CUE = {"entropy": 1, "height": 1, "volume": 1, "convexity": 1}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("flags", cases(full=False, stride=(1, 2), voting=("hard", "soft"), dtype=(np.float64, np.float32),
                                        weights=(None, EVERY_CUE)), ids=case_id)
@settings(max_examples=2)
@given(scene=drawn_cloth())
def test_backend_matches_reference(backend, flags, scene):
    d, mask = scene
    dtype, stride = flags["dtype"], flags["stride"]
    d = d.astype(dtype)
    opts = dict(intrinsics=INTR, mask=mask, plane=PLANE, reference_depth=0.7, reach=0.004, window=5, bins=6,
                voting=flags["voting"], stride=stride, weights=flags["weights"])
    ref = wj.graspability(d, **opts)
    (x,) = as_backend_input(backend, d)
    out = wj.graspability(x, backend=backend, **opts)
    # Warp's float32 arccos / atan2 may move a hard vote across a bin edge (close_from_depth): then the
    # entropy cue (and the score made of it) differs at the few windows holding that vote.
    moved = backend == "warp" and dtype == np.float32 and flags["voting"] == "hard"
    for name in ref._fields:
        a, b = np.asarray(getattr(out, name)), getattr(ref, name)
        assert a.shape == b.shape == (-(-SHAPE[0] // stride), -(-SHAPE[1] // stride)), name
        if moved and name in ("entropy", "score"):
            atol, rtol = GRASP[("float32", "warp")]
            assert np.mean(np.abs(a - b) > atol + rtol * np.abs(b)) < 0.05, name
        elif name == "raw_volume":
            np.testing.assert_allclose(a, b, rtol=GRASP[(np.dtype(dtype).name, backend)][1] * 10, atol=0)
        elif name not in ("curvature",):
            assert_close(GRASP, dtype, backend, a, b)
    on = mask[::stride, ::stride]
    for name in ("score", "entropy", "convexity", "height", "volume"):
        c = getattr(ref, name)[on]
        assert c.min() >= 0 and c.max() <= 1 + 1e-12, name
    assert ref.entropy[on].max() == pytest.approx(1) and ref.entropy[on].min() == pytest.approx(0)


def test_weights_pick_cues_and_default_is_documented():
    d, mask = cloth(1)
    opts = dict(intrinsics=INTR, mask=mask, plane=PLANE, window=5, bins=6)
    g = wj.graspability(d, **opts)
    mean = 0.48 * (g.entropy + g.convexity) + 0.02 * (g.height + g.volume)
    np.testing.assert_allclose(g.score, np.maximum(g.pinch, PINCH_FLOOR) * mean)
    np.testing.assert_allclose(g.pinch, np.clip(g.raw_drop / 0.03, 0, 1))
    assert 0 < g.pinch[mask].mean() < 1  # the factor is neither all 0 nor all 1 here: the check can fail
    assert wj.GRASP_WEIGHTS == {"entropy": 0.48, "convexity": 0.48, "height": 0.02, "volume": 0.02}
    assert DEFAULT_PINCH_HEIGHT == 0.03
    plain = wj.graspability(d, pinch_height=None, **opts)
    np.testing.assert_allclose(plain.score, mean)
    assert np.all(plain.pinch == 1) and np.all(plain.raw_drop == 0)  # off: the drop is not computed
    flat = wj.graspability(np.full_like(d, 0.7), **{**opts, "mask": np.ones_like(mask)})
    assert np.all(flat.pinch == 0)  # nothing to get under: the floor keeps the mean's order
    np.testing.assert_allclose(flat.score, PINCH_FLOOR * wj.graspability(
        np.full_like(d, 0.7), pinch_height=None, **{**opts, "mask": np.ones_like(mask)}).score)
    for cue in ("entropy", "convexity", "height", "volume"):
        one = wj.graspability(d, weights={cue: 2.0}, pinch_height=None, **opts)
        np.testing.assert_allclose(one.score, getattr(one, cue))
    for bad in (0.0, -0.01, float("nan"), "3 cm"):
        with pytest.raises((ValueError, TypeError), match="pinch_height"):
            wj.graspability(d, pinch_height=bad, **opts)
    with pytest.raises(ValueError, match="weights"):
        wj.graspability(d, weights={"colour": 1.0}, **opts)
    with pytest.raises(ValueError, match="weights"):
        wj.graspability(d, weights={"entropy": -1.0}, **opts)


def test_disk_sum_and_volume_oracles():
    rng = np.random.default_rng(0)
    img = rng.random((15, 17))
    for radius in (1, 3, 5):
        yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
        disk = (yy**2 + xx**2 <= radius**2).astype(float)
        np.testing.assert_allclose(ref_g.disk_sum(img, radius), ndimage.correlate(img, disk, mode="constant"))
        from wrinkle_jax._src.jax_impl import graspability as jax_g

        np.testing.assert_allclose(np.asarray(jax_g.disk_sum(jnp.asarray(img), radius)),
                                   ref_g.disk_sum(img, radius), atol=1e-12)
    # a 1 cm layer at 0.7 m: volume = height x the footprint of the disk's pixels
    z = np.full((31, 31), 0.7)
    vol = ref_g.local_volume(np.full((31, 31), 0.01), z, np.ones((31, 31), bool), 525.0, 525.0, 5)
    n_pix = int(sum(2 * half + 1 for _, half in ref_g.disk_offsets(5)))
    assert vol[15, 15] == pytest.approx(0.01 * n_pix * (0.7 / 525.0) ** 2)


def _drop_oracle(h, ok, radius):
    """three_finger_drop pixel by pixel, with plain loops (the rays from ray_offsets)."""
    H, W = h.shape
    rays = ref_g.ray_offsets(radius)
    n3 = len(rays) // 3
    out = np.zeros((H, W))
    for r in range(H):
        for c in range(W):
            if not ok[r, c]:
                continue
            drops = []
            for offs in rays:
                seen = [h[r + dy, c + dx] for dy, dx in offs
                        if 0 <= r + dy < H and 0 <= c + dx < W and ok[r + dy, c + dx]]
                drops.append(h[r, c] - min(seen) if seen else 0.0)
            out[r, c] = max(min(drops[a], drops[a + n3], drops[a + 2 * n3]) for a in range(n3))
    return out


def test_three_finger_drop_oracles():
    from wrinkle_jax._src.jax_impl import graspability as jax_g

    rng = np.random.default_rng(1)
    for shape, radius in (((9, 11), 3), ((14, 13), 12), ((16, 18), 25)):
        h = rng.random(shape) * 0.05
        ok = rng.random(shape) > 0.2
        want = _drop_oracle(h, ok, radius)
        np.testing.assert_allclose(ref_g.three_finger_drop(h, ok, radius), want, atol=1e-15)
        np.testing.assert_allclose(np.asarray(jax_g.three_finger_drop(jnp.asarray(h), jnp.asarray(ok), radius)),
                                   want, atol=1e-15)
    rays = ref_g.ray_offsets(40)
    assert len(rays) == 12 and all(len(o) == 10 for o in rays)  # 10 samples a ray at any radius
    for k, offs in enumerate(rays):  # each ray ends at the reach, 30 degrees after the last
        phi = 2 * np.pi * k / 12
        assert offs[-1] == (round(40 * np.sin(phi)), round(40 * np.cos(phi)))
    assert ref_g.ray_offsets(4)[0] == [(0, 1), (0, 2), (0, 3), (0, 4)]
    with pytest.raises(ValueError, match="multiple of 3"):
        ref_g.three_finger_drop(np.zeros((5, 5)), np.ones((5, 5), bool), 2, n_directions=8)
    # the cases the factor is for: a fold on the table stands its height above its surroundings; flat
    # cloth, a box's top and the cloth's edge over the box (one finger points over the box) give 0
    yy, xx = np.mgrid[0:40, 0:60]
    ok = np.ones((40, 60), bool)
    fold = 0.03 * np.exp(-(((xx - 30) / 3.0) ** 2))
    d = ref_g.three_finger_drop(fold, ok, 12)
    assert d[20, 30] == pytest.approx(0.03, abs=2e-3) and abs(d[20, 5]) < 1e-12
    box = np.where(xx < 30, 0.05, 0.0)
    d = ref_g.three_finger_drop(box, ok, 12)
    assert np.all(d[:, :30] == 0) and np.all(d <= 0)
    # holes (height 0 where the camera saw nothing) on a box's top are skipped, not read as a drop
    grid = ok & ~((yy % 4 == 0) | (xx % 4 == 0))
    top = np.where(grid, 0.05, 0.0)
    assert ref_g.three_finger_drop(top, grid, 6)[21, 15] == 0
    assert ref_g.three_finger_drop(top, ok, 6)[21, 15] == pytest.approx(0.05)  # read, they would drop


def test_jit_vmap_and_grad():
    d, mask = cloth(2)
    opts = dict(intrinsics=INTR, mask=mask, plane=PLANE, reference_depth=0.7, reach=0.004, window=5, bins=6,
                voting="soft", backend="jax")
    ref = wj.graspability(d, **{**opts, "backend": "numpy"})

    @jax.jit
    def score(x):
        return wj.graspability(x, **opts).score

    np.testing.assert_allclose(np.asarray(score(jnp.asarray(d))), ref.score, atol=1e-9)
    batch = jnp.stack([jnp.asarray(d), jnp.asarray(d[:, ::-1])])
    planes = (np.stack([PLANE[0]] * 2), np.array([PLANE[1]] * 2))
    out = wj.graspability(batch, **{**opts, "plane": planes, "mask": np.stack([mask, mask[:, ::-1]])})
    np.testing.assert_allclose(np.asarray(out.score[0]), ref.score, atol=1e-9)
    with pytest.raises(ValueError, match="plane= and reference_depth="):
        jax.jit(lambda x: wj.graspability(x, intrinsics=INTR, window=5, backend="jax").score)(jnp.asarray(d))
    x = jnp.asarray(np.where(d > 0, d, 0.7))

    every = {"entropy": 1, "convexity": 1, "height": 1, "volume": 1}

    @functools.partial(jax.jit, static_argnums=1)  # one forward for jax.grad, check_grads's vjp and its FDs
    def f(x, pinch):
        return wj.graspability(x, **{**opts, "weights": every, "pinch_height": pinch}).score.sum()

    assert bool(jnp.all(jnp.isfinite(jax.grad(f)(x, 0.03))))
    # The pinch factor is piecewise linear in the heights (mins along rays, a clip): finite differences
    # are checked on the smooth cues here and on the factor's own drop below, away from its ties.
    check_grads(lambda x: f(x, None), (x,), order=1, modes=["rev"], **GRAD_FD)
    from wrinkle_jax._src.jax_impl import graspability as jax_g

    yy, xx = np.mgrid[0:12, 0:14]
    h = 0.03 * np.exp(-((xx - 6.3) ** 2 + (yy - 5.7) ** 2) / 8.0) + 1e-3 * np.random.default_rng(3).random((12, 14))
    ok = jnp.ones((12, 14), bool)
    check_grads(lambda h: jax_g.three_finger_drop(h, ok, 4).sum(), (jnp.asarray(h),), order=1, modes=["rev"],
                **GRAD_FD)


@pytest.fixture(scope="module")
def concave():
    return wj.sample_scene("concave", seed=0, shape=(240, 320))


def near(p, f, tol=12):
    return max(abs(p[0] - f[0]), abs(p[1] - f[1])) <= tol


def test_default_strategy_is_graspability_and_takes_the_convex_wrinkle(concave):
    sc = concave
    g = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=17)
    assert g.strategy == "graspability" and wj.STRATEGIES[0] == "graspability"
    assert near(g.pixel, sc.features["wrinkle"]) and not near(g.pixel, sc.features["concavity"])
    assert g.score == pytest.approx(g.maps["graspability"][g.pixel]) and 0 <= g.score <= 1
    assert {"wrinkledness", "convexity", "volume", "curvature"} <= set(g.maps)


@pytest.mark.parametrize("strategy", ["convexity", "volume", "reweighted"])
def test_single_cue_strategies(strategy, concave):
    sc = concave
    g = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=17, strategy=strategy, stride=2)
    assert g.pixel[0] % 2 == 0 and g.pixel[1] % 2 == 0 and sc.mask[g.pixel]
    key = strategy
    assert g.score == pytest.approx(g.maps[key][g.pixel[0] // 2, g.pixel[1] // 2])
    if strategy == "volume":  # the bulkiest cloth is the mound with the dent (why volume weighs 0)
        assert near(g.pixel, sc.features["concavity"], 30)


@needs_warp
def test_graspability_warp_with_continuity():
    d = layered(5, (18, 22))
    mask = np.ones(d.shape, bool)
    opts = dict(intrinsics=(525.0, 525.0, 10.5, 8.5), mask=mask, plane=PLANE, reference_depth=0.7, reach=0.004,
                window=5, bins=6, normal_window=3, voting="soft")
    for cont in (None, "connected"):
        ref = wj.graspability(d, continuity=cont, **opts)
        out = wj.graspability(d, continuity=cont, backend="warp", **opts)
        for a, b in zip(out, ref):
            assert_close(GRASP, np.float64, "warp", a, b)
        assert ref.score.max() > ref.score.min()  # the cues vary over the frame


def test_the_pinch_factor_takes_the_fold_beside_a_box_not_the_box_edge():
    """Cloth over a 6 cm box (its edge a convex, wrinkled drape) and a 1.5 cm fold on the table beside it:
    without the pinch factor the default takes the box's edge, where no finger gets under the cloth (the
    plateau family's failure under the simulated hand); with it, the fold."""
    H, W = 96, 128
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    fx = 525.0 * W / 640
    intr = (fx, fx, W / 2 - 0.5, H / 2 - 0.5)
    height = (0.06 / (1 + np.exp(xx - 50)) + 0.015 * np.exp(-(((xx - 95) / 5) ** 2) - ((yy - 48) / 25) ** 2)
              + 0.002 * np.exp(-(((xx - 25) / 6) ** 2)))
    mask = (xx > 5) & (xx < 122) & (yy > 5) & (yy < 90)
    on, off = (wj.select_grasp(0.75 - height, intrinsics=intr, mask=mask, window=9, pinch_height=p)
               for p in (DEFAULT_PINCH_HEIGHT, None))
    assert abs(on.pixel[1] - 95) <= 4 and abs(off.pixel[1] - 50) <= 6
    assert on.maps["pinch"][off.pixel] == 0 < on.maps["pinch"][on.pixel]


def _floor_oracle(h, ok, flat_radius, sweep):
    """support_floor pixel by pixel: the smoothed height's range over the square (its good pixels), the
    ramp of SUPPORT_TOLERANCE, the support, and its max over the disk, with plain loops."""
    from wrinkle_jax._src.reference.concavity import smooth_depth

    hs, fit = smooth_depth(np.where(ok, h, 0.0), ok, flat_radius / 2)
    good = ok & fit
    H, W = h.shape
    t0, t1 = ref_g.SUPPORT_TOLERANCE
    support = np.zeros((H, W))
    for r in range(H):
        for c in range(W):
            if good[r, c]:
                win = (slice(max(0, r - flat_radius), r + flat_radius + 1), slice(max(0, c - flat_radius), c + flat_radius + 1))
                vals = hs[win][good[win]]
                share = min(max((t1 - (vals.max() - vals.min())) / (t1 - t0), 0.0), 1.0)
                support[r, c] = share * max(hs[r, c] - ref_g.CLOTH_THICKNESS, 0.0)
    floor = np.zeros((H, W))
    for r in range(H):
        for c in range(W):
            floor[r, c] = max(support[a, b] for a in range(H) for b in range(W) if (a - r) ** 2 + (b - c) ** 2 <= sweep ** 2)
    return floor


def test_support_floor_oracles_and_cases():
    from wrinkle_jax._src.jax_impl import graspability as jax_g

    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:24, 0:30]
    for flat_radius, sweep in ((2, 5), (3, 9)):
        # a plateau with noise and holes, beside a fold: flat, ramped and not flat pixels all occur
        h = np.where(xx < 14, 0.05, 0.0) + 0.02 * np.exp(-(((xx - 22) / 2.0) ** 2)) + 0.002 * rng.random((24, 30))
        ok = rng.random((24, 30)) > 0.1
        want = _floor_oracle(h, ok, flat_radius, sweep)
        assert want.max() > 0.04 and (want == 0).any()
        np.testing.assert_allclose(ref_g.support_floor(h, ok, flat_radius, sweep), want, atol=1e-12)
        np.testing.assert_allclose(np.asarray(jax_g.support_floor(jnp.asarray(h), jnp.asarray(ok), flat_radius, sweep)),
                                   want, atol=1e-9)
    img = rng.random((13, 17))
    for radius in (1, 4, 20):
        np.testing.assert_array_equal(np.asarray(jax_g.disk_max(jnp.asarray(img), radius)), ref_g.disk_max(img, radius))
    # The cases the floor is for, at 2.5 mm a pixel: a 6 cm box under the cloth and a narrow 5 cm fold 8 px
    # (2 cm) beside it. Every finger drops 5 cm around the fold (three_finger_drop), but a rigid hand
    # sweeping 4.1 cm stops on the box first: the drop it can take is 0. The fold far from the box and
    # a fold on the table keep their drop; flat cloth on the table is no support.
    H, W = 60, 160
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    box = 0.06 / (1 + np.exp(2 * (xx - 50)))
    fold = 0.05 * np.exp(-(((xx - 58) / 2.0) ** 2)) + 0.05 * np.exp(-(((xx - 130) / 2.0) ** 2))
    h, ok = np.maximum(box, fold), np.ones((H, W), bool)
    flat_radius, sweep, reach = 4, 16, 12
    floor = ref_g.support_floor(h, ok, flat_radius, sweep)
    drop = ref_g.three_finger_drop(h, ok, reach)
    kept = ref_g.supported_drop(drop, h, floor)
    assert floor[30, 58] == pytest.approx(0.06 - ref_g.CLOTH_THICKNESS, abs=1e-3)
    assert drop[30, 58] > 0.04 and kept[30, 58] == 0
    assert floor[30, 130] == 0 and kept[30, 130] == drop[30, 130] > 0.04
    assert ref_g.support_floor(np.full((H, W), 0.004), ok, flat_radius, sweep).max() == 0


def test_the_default_leaves_a_fold_beside_a_box_for_one_on_the_table():
    """select_grasp on the case above (a 1.5 cm fold on the table, far from the box): the fold beside the
    box stands higher and as sharp, but a rigid hand cannot reach under it; the default takes the other."""
    H, W = 120, 200
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    fx = 300.0
    intr = (fx, fx, W / 2 - 0.5, H / 2 - 0.5)  # 2.5 mm a pixel at 0.75 m
    box = 0.06 / (1 + np.exp(2 * (xx - 60))) * ((yy > 10) & (yy < 110))
    fold = (0.05 * np.exp(-(((xx - 66) / 2.5) ** 2)) + 0.02 * np.exp(-(((xx - 160) / 3.0) ** 2))) * np.exp(-((yy - 60) / 30) ** 2)
    h = np.maximum(box, fold)
    mask = (xx > 4) & (xx < W - 4) & (yy > 4) & (yy < H - 4)
    g = wj.select_grasp(0.75 - h, intrinsics=intr, mask=mask, window=9)
    assert abs(g.pixel[1] - 160) <= 4, g.pixel
    # along the box, the crest (66) and 2 px each side; the floor is seen from where the box top reads flat
    # (about 1 cm inside its edge) out to the sweep, 4.1 cm: not past column 68 here
    assert g.maps["pinch"][20:100, 64:69].max() == 0 < g.maps["pinch"][g.pixel]

"""Depth units (issue 33, item 1): depth_unit=, the plausibility check, float16, absurd scales, masks, stride."""
import inspect
import math
import warnings

import numpy as np
import pytest

import wrinkle_jax as wj

SCENE = wj.sample_scene("default")
K = SCENE.intrinsics
METRES = np.where(SCENE.depth > 0, SCENE.depth.astype(np.float64) / 1000.0, np.nan)  # the scene's uint16 mm
README_PIXEL = (291, 369)

DEPTH_FUNCTIONS = ("estimate_normals", "wrinkledness", "multiscale_wrinkledness", "reweighted_wrinkledness",
                   "continuous_wrinkledness", "concavity", "graspability", "depth_descriptors", "select_grasp")


def _grasp(depth, **kw):
    return wj.select_grasp(depth, intrinsics=K, **kw)


@pytest.fixture(scope="module")
def reference():
    return _grasp(METRES.astype(np.float32))


@pytest.mark.parametrize("name", DEPTH_FUNCTIONS)
def test_every_depth_function_takes_depth_unit(name):
    p = inspect.signature(getattr(wj, name)).parameters
    assert "depth_unit" in p and p["depth_unit"].kind == inspect.Parameter.KEYWORD_ONLY
    assert p["depth_unit"].default is None


@pytest.mark.parametrize("case", ["metres float64", "mm float32", "uint16 mm", "uint16 0.25 mm"])
def test_same_scene_in_every_unit_gives_the_same_grasp(case, reference):
    depth, unit = {
        "metres float64": (METRES, None),
        "mm float32": ((METRES * 1000).astype(np.float32), 0.001),
        "uint16 mm": (SCENE.depth, None),
        "uint16 0.25 mm": (np.round(np.nan_to_num(METRES) * 4000).astype(np.uint16), 0.00025),
    }[case]
    g = _grasp(depth, depth_unit=unit)
    assert reference.pixel == README_PIXEL
    assert g.pixel == reference.pixel
    # float32 and float64 depth of the same metres differ by float32 rounding; the score agrees to the
    # README's four decimals, the point to float32 resolution at 0.7 m
    assert round(g.score, 4) == round(reference.score, 4) == 0.9851
    assert g.point == pytest.approx(reference.point, abs=1e-6)
    assert g.depth_unit == (unit if unit is not None else (1.0 if depth.dtype.kind == "f" else 0.001))


def test_uint16_depth_unit_matches_the_default_millimetres_exactly():
    a = wj.wrinkledness(SCENE.depth, intrinsics=K, window=9, bins=8)
    b = wj.wrinkledness(SCENE.depth, intrinsics=K, window=9, bins=8, depth_unit=0.001)
    np.testing.assert_array_equal(a, b)


def test_float_millimetres_without_depth_unit_names_the_unit():
    with pytest.raises(ValueError, match=r"median valid depth is 7\d\d m.*millimetres.*depth_unit=0\.001"):
        _grasp((METRES * 1000).astype(np.float32))


def test_plausibility_check_on_every_depth_function():
    mm = (METRES[100:160, 200:260] * 1000).astype(np.float32)
    for name in DEPTH_FUNCTIONS[:-1]:
        kw = dict(window=9) if name not in ("estimate_normals", "concavity", "multiscale_wrinkledness") else {}
        if name == "multiscale_wrinkledness":
            kw = dict(windows=(9, 15))
        with pytest.raises(ValueError, match="depth_unit=0.001"):
            getattr(wj, name)(mm, intrinsics=K, **kw)


def test_uint16_in_quarter_millimetres_read_as_mm_is_refused_when_implausible():
    # 0.25 mm units of a scene at 2.6 m are 10400 counts: 10.4 m read as millimetres
    far = np.full((40, 50), 10400, np.uint16)
    with pytest.raises(ValueError, match=r"10\.4 m.*integer depth is read as millimetres.*0\.25 mm \(RealSense "
                                         r"L515\): pass depth_unit=0\.00025"):
        wj.wrinkledness(far, intrinsics=K, window=9)
    assert np.isfinite(wj.wrinkledness(far, intrinsics=K, window=9, depth_unit=0.00025)).all()


@pytest.mark.parametrize("scale", [1e30, 1e-30])
def test_absurd_depth_scale_is_a_clear_error_without_runtime_warnings(scale):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="median valid depth.*no common unit"):
            _grasp(METRES * scale)


def test_absurd_intrinsics_are_a_clear_error_without_runtime_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="fx=1e-30.*field of view"):
            wj.select_grasp(SCENE.depth, intrinsics=(1e-30, 1e-30, 319.5, 239.5))
        with pytest.raises(ValueError, match="cx=1e\\+30.*principal point"):
            wj.select_grasp(SCENE.depth, intrinsics=(525, 525, 1e30, 239.5))


@pytest.mark.parametrize("unit, exc", [(0, ValueError), (-1e-3, ValueError), (math.inf, ValueError),
                                       ("mm", TypeError), (True, TypeError)])
def test_bad_depth_unit(unit, exc):
    with pytest.raises(exc, match="depth_unit"):
        wj.wrinkledness(SCENE.depth, intrinsics=K, window=9, depth_unit=unit)


def test_float16_is_upcast_and_gives_the_float32_grasp(reference):
    half = METRES.astype(np.float16)
    g16 = _grasp(half)
    g32 = _grasp(half.astype(np.float32))
    assert g16.pixel == g32.pixel and g16.score == g32.score
    np.testing.assert_array_equal(g16.maps["curvature"], g32.maps["curvature"])
    assert np.nanmax(np.abs(g16.maps["curvature"])) > 0
    # float16 rounds 0.7 m to 0.25-0.5 mm steps: the grasp is the float32 scene's
    assert g16.pixel == reference.pixel


@pytest.mark.parametrize("backend", ["jax", "warp"])
def test_depth_unit_on_other_backends(backend):
    if backend == "warp":
        pytest.importorskip("warp")
    crop = SCENE.depth[100:164, 200:264]
    quarter = (crop.astype(np.int64) * 4).astype(np.uint16)
    # against float metres: the Warp kernels' own uint16 reading (raw * 0.001) rounds differently from / 1000
    metres = crop.astype(np.float32) / np.float32(1000)
    a = np.asarray(wj.wrinkledness(metres, intrinsics=K, window=9, bins=8, backend=backend))
    b = np.asarray(wj.wrinkledness(quarter, intrinsics=K, window=9, bins=8, depth_unit=0.00025, backend=backend))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("backend", ["numpy", "jax", "warp"])
def test_nan_in_float_mask_and_valid_is_not_cloth(backend):
    if backend == "warp":
        pytest.importorskip("warp")
    d = METRES[100:160, 200:260].astype(np.float32)
    mask = np.ones(d.shape)
    mask[:, :30] = np.nan
    as_bool = np.isfinite(mask)
    kw = dict(window=9, bins=8, backend=backend)
    np.testing.assert_array_equal(np.asarray(wj.wrinkledness(d, intrinsics=K, mask=mask, **kw)),
                                  np.asarray(wj.wrinkledness(d, intrinsics=K, mask=as_bool, **kw)))
    inc, az = wj.normal_angles(wj.estimate_normals(d, intrinsics=K))
    inc, az = np.nan_to_num(inc), np.nan_to_num(az)
    np.testing.assert_array_equal(np.asarray(wj.angle_entropy(inc, az, valid=mask, **kw)),
                                  np.asarray(wj.angle_entropy(inc, az, valid=as_bool, **kw)))


def test_nan_in_select_grasp_mask_is_not_cloth():
    mask = np.full(SCENE.depth.shape, np.nan)
    mask[250:330, 330:410] = 1.0
    g = wj.select_grasp(SCENE.depth, intrinsics=K, mask=mask, strategy="highest")
    assert g.maps["mask"].dtype == bool and g.maps["mask"].sum() == 80 * 80
    assert 250 <= g.pixel[0] < 330 and 330 <= g.pixel[1] < 410


def test_stride_larger_than_the_frame_is_an_error_in_select_grasp():
    with pytest.raises(ValueError, match="stride=1000 is not smaller than the image"):
        wj.select_grasp(SCENE.depth, intrinsics=K, stride=1000)
    # The maps take it: one computed pixel, a well-defined (degenerate) map.
    assert wj.wrinkledness(SCENE.depth, intrinsics=K, stride=1000, window=9, bins=8).shape == (1, 1)


def test_stride_grid_missing_the_cloth_is_an_error():
    mask = np.zeros(SCENE.depth.shape, bool)
    mask[201:260, 301:390] = True  # rows 201-259, cols 301-389: no multiple of 200 in either
    with pytest.raises(ValueError, match="stride=200: no pixel of the stride grid lies on the cloth"):
        wj.select_grasp(SCENE.depth, intrinsics=K, mask=mask, stride=200, strategy="wrinkledness")


def test_segment_cloth_depth_takes_depth_unit():
    ref = wj.segment_cloth_depth(SCENE.depth, K)
    quarter = (SCENE.depth.astype(np.int64) * 4).astype(np.uint16)
    np.testing.assert_array_equal(wj.segment_cloth_depth(quarter, K, depth_unit=0.00025), ref)
    with pytest.raises(ValueError, match="depth_unit=0.001"):
        wj.segment_cloth_depth((METRES * 1000).astype(np.float32), K)


def _outcome(check, raw, unit):
    try:
        check(raw, unit, False)
    except ValueError as e:
        return str(e)
    return None


def _edge_depths():
    """Depths whose median sits on, just inside and just outside each limit, in odd and even counts, with
    holes, NaN and inf; as float32/float64/float16 metres and uint16 millimetres."""
    rng = np.random.default_rng(7)
    for limit in (0.1, 10.0):
        for rel in (-1e-3, -1e-6, 0.0, 1e-6, 1e-3, 0.05):
            for n in (1, 2, 5, 6, 1001, 1002):
                m = limit * (1 + rel)
                vals = np.concatenate([rng.uniform(0.5 * m, m, n // 2), [m] * (n % 2), rng.uniform(m, 2 * m, n // 2)])
                holes = np.array([0.0, np.nan, np.inf, -1.0])
                yield np.concatenate([vals, holes]), 1.0
                yield np.concatenate([vals, holes]).astype(np.float32), 1.0
                yield np.concatenate([vals, holes]).astype(np.float16), 1.0
                yield np.round(np.concatenate([vals, [0.0]]) * 1000).astype(np.uint16), 0.001
    # the two middle values of an even count on either side of a limit: the median is their mean
    yield np.array([0.05, 0.0999, 0.1001, 0.2]), 1.0
    yield np.array([0.05, 0.0995, 0.1001, 0.2]), 1.0
    yield np.array([99, 100, 101, 101], np.uint16), 0.001
    yield np.array([5, 9, 12, 20], np.int32), 0.01


def test_plausibility_by_counting_decides_as_the_median():
    """check_plausible counts instead of sorting where the median is clearly inside the range; every depth,
    the ones at the limits included, gets the exact median's decision and message."""
    from wrinkle_jax._src import units

    for raw, unit in _edge_depths():
        assert _outcome(units.check_plausible, raw, unit) == _outcome(units._check_median, raw, unit), (raw, unit)
    fast = [units._median_surely_plausible(raw, unit) for raw, unit in _edge_depths()]
    assert any(fast) and not all(fast)  # both paths taken
    # never "surely" for a median within the margin of a limit, whatever the dtype
    for raw, unit in _edge_depths():
        vals = raw[(raw > 0) & np.isfinite(raw)].astype(np.float64) * unit
        if vals.size and not 0.1 * (1 + 1e-3) <= np.median(vals) <= 10 * (1 - 1e-3):
            assert not units._median_surely_plausible(raw, unit), (raw, unit)


def test_plausibility_by_counting_on_the_sample_scene():
    from wrinkle_jax._src import units

    assert units._median_surely_plausible(SCENE.depth, 0.001)
    assert units._median_surely_plausible(METRES, 1.0)
    assert not units._median_surely_plausible(METRES * 1000, 1.0)  # millimetres read as metres: the median says
    assert not units._median_surely_plausible(np.zeros((4, 4), np.uint16), 0.001)  # no valid pixel

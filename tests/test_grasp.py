"""select_grasp on the sample scenes: the paper's method and baselines, candidates, 3-D points."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import wrinkle_jax as wj
from wrinkle_jax._src.reference.camera import depth_to_metres, depth_to_points

SHAPE = (240, 320)
WIN = 17  # the paper's 33 px at 480 x 640, scaled to the half-size frame


@pytest.fixture(scope="module")
def scenes():
    return {n: wj.sample_scene(n, seed=0, shape=SHAPE) for n in wj.SCENE_NAMES}


def near(pixel, target, tol):
    return max(abs(pixel[0] - target[0]), abs(pixel[1] - target[1])) <= tol


def test_wrinkledness_grasp_lands_on_a_wrinkle(scenes):
    sc = scenes["default"]
    g = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, strategy="wrinkledness")
    feats = list(sc.features["ridges"]) + [sc.features["corner_wrinkle"]]
    assert any(near(g.pixel, f, 12) for f in feats)
    assert sc.height[g.pixel] > 0.01
    assert g.score == pytest.approx(g.maps["wrinkledness"][g.pixel])


def test_third_experiment_highest_point_is_flat_wrinkledness_finds_the_lower_wrinkle(scenes):
    # Paper section 2, test 3: the highest point is an almost flat surface; the measure finds a lower one.
    sc = scenes["high_flat"]
    w = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, strategy="wrinkledness")
    h = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, strategy="highest")
    assert near(w.pixel, sc.features["wrinkle"], 12)
    assert not near(h.pixel, sc.features["wrinkle"], 20)
    assert sc.height[h.pixel] > sc.height[w.pixel]


def test_fifth_experiment_concavity_fools_the_plain_measure(scenes):
    # Paper section 2, test 5 (the failure): a concavity scores highest with the paper's plain measure.
    # The concavity re-weighting ("reweighted") and the default "graspability" fix it: see
    # tests/test_concavity.py and tests/test_graspability.py.
    sc = scenes["concave"]
    g = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, strategy="wrinkledness")
    assert near(g.pixel, sc.features["concavity"], 12)


def test_baselines(scenes):
    sc = scenes["default"]
    h = wj.select_grasp(sc.depth, intrinsics=sc.intrinsics, mask=sc.mask, strategy="highest")
    assert h.score == pytest.approx(np.nanmax(np.where(sc.mask, h.maps["height"], np.nan)), abs=1e-9) or h.score > 0.02
    assert abs(h.score - sc.height[h.pixel]) < 0.004  # fitted plane vs true height, with noise
    c = wj.select_grasp(sc.depth, intrinsics=sc.intrinsics, mask=sc.mask, strategy="centroid")
    rows, cols = np.nonzero(sc.mask)
    assert near(c.pixel, (rows.mean(), cols.mean()), 1)
    assert sc.mask[c.pixel]


def test_centroid_moves_onto_the_cloth_when_outside():
    d = np.full((60, 60), 0.7, np.float32)
    mask = np.zeros((60, 60), bool)
    mask[5:55, 5:15] = True
    mask[5:15, 5:55] = True  # an L: its centroid lies off the cloth
    d[mask] = 0.69
    c = wj.select_grasp(d, mask=mask, strategy="centroid", margin=0, window=9)
    assert mask[c.pixel]


def test_candidates_sorted_distinct_and_3d_points_consistent(scenes):
    sc = scenes["default"]
    g = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, top_k=4)
    assert len(g.candidates) == 4
    scores = [c.score for c in g.candidates]
    assert scores == sorted(scores, reverse=True)
    for a in range(4):
        for b in range(a + 1, 4):
            pa, pb = g.candidates[a].pixel, g.candidates[b].pixel
            assert max(abs(pa[0] - pb[0]), abs(pa[1] - pb[1])) > WIN
    z, valid = depth_to_metres(sc.depth)
    pts = depth_to_points(z, valid, sc.intrinsics)
    for c in g.candidates:
        assert sc.mask[c.pixel]
        if valid[c.pixel]:
            np.testing.assert_allclose(c.point, pts[c.pixel], atol=1e-6)
    assert g.point == g.candidates[0].point and g.pixel == g.candidates[0].pixel
    data = json.loads(g.to_json())
    assert data["pixel"] == list(g.pixel) and len(data["candidates"]) == 4


def test_grasp_point_at_a_hole_uses_neighbours():
    d = np.full((50, 50), 0.7, np.float32)
    d[20:30, 20:30] -= 0.02 * np.hanning(10)[:, None] * np.hanning(10)[None, :]
    d[24:26, 24:26] = 0  # a hole at the peak
    g = wj.select_grasp(d, mask=np.ones((50, 50), bool), strategy="highest", margin=0, window=9)
    assert np.all(np.isfinite(g.point))


def test_mask_from_depth_when_no_rgb(scenes):
    sc = scenes["default"]
    g = wj.select_grasp(sc.depth, intrinsics=sc.intrinsics, window=WIN)
    iou = (g.maps["mask"] & sc.mask).sum() / (g.maps["mask"] | sc.mask).sum()
    assert iou > 0.85
    assert sc.mask[g.pixel]


def test_stride_picks_from_the_grid_near_the_dense_choice(scenes):
    sc = scenes["default"]
    dense = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, strategy="wrinkledness")
    st3 = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, stride=3,
                          strategy="wrinkledness")
    assert st3.pixel[0] % 3 == 0 and st3.pixel[1] % 3 == 0
    assert st3.maps["wrinkledness"].shape == (80, 107)
    assert near(st3.pixel, dense.pixel, 6)


def test_jax_backend_same_grasp(scenes):
    sc = scenes["center_wrinkle"]
    opts = dict(rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN, bins=16)
    a = wj.select_grasp(sc.depth, **opts)
    b = wj.select_grasp(sc.depth, backend="jax", **opts)
    assert near(a.pixel, b.pixel, 2)
    assert a.score == pytest.approx(b.score, abs=1e-3)


# ------------------------------------------------------------------------- peaks and candidates
from wrinkle_jax._src import grasp as _grasp  # noqa: E402


def _spikes(shape, spikes):
    m = np.zeros(shape)
    for (r, c), v in spikes.items():
        m[r, c] = v
    return m


def test_peaks_returns_the_maximum_first_and_skips_nan():
    m = np.full((9, 11), np.nan)
    m[2, 3], m[7, 9], m[5, 1] = 1.0, 3.0, 2.0
    assert _grasp.peaks(m, top_k=5, nms_radius=1) == [(7, 9), (5, 1), (2, 3)]
    assert _grasp.peaks(np.full((4, 4), np.nan), top_k=3) == []


def test_peaks_ties_go_to_the_first_pixel_in_row_major_order():
    m = np.zeros((6, 6))
    m[4, 1] = m[1, 4] = 1.0
    assert _grasp.peaks(m, top_k=1, nms_radius=1) == [(1, 4)]


@pytest.mark.parametrize("offset", [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)])
def test_peaks_suppression_box_is_inclusive(offset):
    """A peak exactly nms_radius away (Chebyshev) is suppressed; one pixel further it is kept."""
    radius, top = 4, (15, 15)
    for dist, kept in ((radius, False), (radius + 1, True)):
        second = (top[0] + offset[0] * dist, top[1] + offset[1] * dist)
        m = _spikes((31, 31), {top: 2.0, second: 1.0})
        m[m == 0] = np.nan
        found = _grasp.peaks(m, top_k=2, nms_radius=radius)
        assert found == ([top, second] if kept else [top]), (offset, dist, found)


def test_peaks_defaults_are_one_peak_and_a_radius_of_16():
    """peaks(score) returns the single maximum; with top_k=3 the default radius suppresses a spike 16 px
    away (Chebyshev) and keeps one 17 px away."""
    m = _spikes((40, 40), {(5, 5): 3.0, (5, 21): 2.0, (22, 5): 1.0})
    assert _grasp.peaks(m) == [(5, 5)]
    m[m == 0] = np.nan
    assert _grasp.peaks(m, top_k=3) == [(5, 5), (22, 5)]


def test_peaks_suppression_is_clipped_at_the_border():
    m = _spikes((10, 10), {(0, 0): 3.0, (0, 9): 2.0, (9, 9): 1.0})
    assert _grasp.peaks(m, top_k=3, nms_radius=8) == [(0, 0), (0, 9), (9, 9)]
    assert _grasp.peaks(m, top_k=3, nms_radius=9) == [(0, 0)]


def test_peaks_agree_with_skimage_peak_local_max_on_separated_spikes():
    """On spikes over zeros, pairwise more than nms_radius apart (Chebyshev), skimage's peak_local_max
    (min_distance = nms_radius, max norm) finds the same peaks in the same order."""
    feature = pytest.importorskip("skimage.feature")
    rng = np.random.default_rng(7)
    for _ in range(20):
        radius = int(rng.integers(1, 6))
        shape = (int(rng.integers(20, 40)), int(rng.integers(20, 40)))
        spikes = {}
        for _ in range(40):
            p = (int(rng.integers(shape[0])), int(rng.integers(shape[1])))
            if all(max(abs(p[0] - q[0]), abs(p[1] - q[1])) > radius for q in spikes):
                spikes[p] = float(rng.uniform(0.1, 1.0))
        m = _spikes(shape, spikes)
        ref = feature.peak_local_max(m, min_distance=radius, exclude_border=False, p_norm=np.inf,
                                     num_peaks=len(spikes))
        assert _grasp.peaks(m, top_k=len(spikes), nms_radius=radius) == [tuple(int(x) for x in p) for p in ref]


def test_peaks_suppress_a_lower_neighbour_within_the_radius_like_skimage():
    feature = pytest.importorskip("skimage.feature")
    m = _spikes((30, 30), {(10, 10): 1.0, (10, 13): 0.5, (20, 25): 0.7, (24, 25): 0.6})
    ref = feature.peak_local_max(m, min_distance=3, exclude_border=False, p_norm=np.inf)
    assert _grasp.peaks(m, top_k=3, nms_radius=3) == [tuple(int(x) for x in p) for p in ref]
    assert _grasp.peaks(m, top_k=4, nms_radius=3) == [(10, 10), (20, 25), (24, 25)] + [(0, 0)]


def test_peaks_keep_a_peak_whose_suppressor_was_suppressed_unlike_skimage():
    """Why peaks stays greedy: spikes A > B > C in a row, B within the radius of A and of C, C beyond A's:
    greedy suppression keeps A and C; peak_local_max keeps only window maxima, so C (B in its window)
    is dropped and two distinct candidates become one."""
    feature = pytest.importorskip("skimage.feature")
    m = _spikes((21, 31), {(10, 5): 1.0, (10, 9): 0.9, (10, 13): 0.8})
    assert _grasp.peaks(m, top_k=2, nms_radius=4) == [(10, 5), (10, 13)]
    ref = feature.peak_local_max(m, min_distance=4, exclude_border=False, p_norm=np.inf, num_peaks=2)
    assert [tuple(int(x) for x in p) for p in ref] == [(10, 5)]


def _flat_points(shape):
    z, valid = depth_to_metres(np.full(shape, 0.7))
    return depth_to_points(z, valid, wj.Intrinsics.kinect_v1(shape)), valid


def test_candidates_keep_margin_and_stride_grid_and_report_points():
    shape = (30, 40)
    points, valid = _flat_points(shape)
    mask = np.zeros(shape, bool)
    mask[5:25, 5:35] = True
    score = np.arange(15 * 20, dtype=float).reshape(15, 20)  # stride 2 grid; its maximum at the corner
    cands = _grasp.candidates(score, mask=mask, points=points, valid=valid, stride=2, margin=3, top_k=3,
                              nms_radius=4)
    for c in cands:
        r, col = c.pixel
        assert r % 2 == 0 and col % 2 == 0
        assert 8 <= r < 22 and 8 <= col < 32
        assert c.point == tuple(float(x) for x in points[r, col])
        assert c.score == score[r // 2, col // 2]
    assert cands[0].pixel == (20, 30)
    zero = _grasp.candidates(score, mask=mask, points=points, valid=valid, stride=2, zero_score=True)
    assert [c.pixel for c in zero] == [c.pixel for c in _grasp.candidates(score, mask=mask, points=points,
                                                                          valid=valid, stride=2)]
    assert all(c.score == 0.0 for c in zero)


def test_allowed_score_defaults_are_stride_1_and_a_margin_of_3():
    mask = np.zeros((20, 20), bool)
    mask[2:18, 2:18] = True
    score = np.arange(400.0).reshape(20, 20)
    want = np.full((20, 20), np.nan)
    want[5:15, 5:15] = score[5:15, 5:15]  # the 16 x 16 square eroded by 3 pixels, every pixel kept
    np.testing.assert_array_equal(_grasp.allowed_score(score, mask=mask), want)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 5), st.integers(0, 2**32 - 1), st.floats(0.2, 0.95))
def test_erode_cross_is_scipys_iterated_binary_erosion(h, w, iterations, seed, fill):
    from scipy import ndimage

    mask = np.random.default_rng(seed).random((h, w)) < fill
    want = ndimage.binary_erosion(mask, iterations=iterations) if iterations else mask
    np.testing.assert_array_equal(_grasp.erode_cross(mask, iterations), want)


def test_points_at_gathers_what_point_at_gives_on_numpy_and_device_points():
    import jax.numpy as jnp

    rng = np.random.default_rng(4)
    points = rng.normal(size=(12, 15, 3)).astype(np.float32)
    valid = rng.random((12, 15)) > 0.3
    valid[5, 7] = False  # a hole among the pixels: the median of its box
    pixels = [(0, 0), (5, 7), (11, 14), (3, 9)]
    want = [_grasp.point_at(points, valid, px) for px in pixels]
    assert _grasp.points_at(points, valid, pixels) == want
    got = _grasp.points_at(jnp.asarray(points), valid, pixels)
    np.testing.assert_array_equal(np.array(got), np.array(want))
    assert _grasp.points_at(points, valid, []) == []


def test_select_grasp_tells_a_point_cloud_from_a_batch_and_a_narrow_frame(scenes):
    with pytest.raises(ValueError, match="pass points="):
        wj.select_grasp(np.full((4, 9, 3), 0.7))  # [H, W, 3] as depth: an organised point cloud
    with pytest.raises(ValueError, match="pass points="):
        wj.select_grasp(np.full((4, 9, 3), 0.7).tolist())  # the same as nested lists (no .shape)
    sc = scenes["default"]
    cloud = np.where((sc.depth > 0)[..., None], depth_to_points(*depth_to_metres(sc.depth), sc.intrinsics), np.nan)
    one = wj.select_grasp(points=cloud, window=WIN, strategy="highest")  # [H, W, 3] as points=: one frame
    assert isinstance(one, wj.GraspResult)
    z = depth_to_metres(sc.depth)[0]
    many = wj.select_grasp(np.stack([z] * 2).tolist(), intrinsics=sc.intrinsics, window=WIN,
                           strategy="highest")  # [N, H, W] (here nested lists): a batch of depth frames
    single = wj.select_grasp(z.astype(np.float64), intrinsics=sc.intrinsics, window=WIN, strategy="highest")
    assert [g.to_dict() for g in many] == [single.to_dict()] * 2
    with pytest.raises(ValueError) as err:  # [H, 3]: a narrow depth frame, no point cloud
        wj.select_grasp(np.full((9, 3), 0.7), mask=np.zeros((9, 3), bool))
    assert "points=" not in str(err.value)


def test_candidates_errors():
    shape = (12, 12)
    points, valid = _flat_points(shape)
    with pytest.raises(ValueError, match="mask is empty"):
        _grasp.candidates(np.ones(shape), mask=np.zeros(shape, bool), points=points, valid=valid)
    with pytest.raises(ValueError, match="no valid grasp candidate"):
        _grasp.candidates(np.full(shape, np.nan), mask=np.ones(shape, bool), points=points, valid=valid)


def test_select_grasp_candidates_are_the_candidates_of_its_score_map(scenes):
    sc = scenes["two_layers"]
    g = wj.select_grasp(sc.depth, intrinsics=sc.intrinsics, window=WIN, strategy="wrinkledness", stride=2)
    z, valid = depth_to_metres(sc.depth)
    points = depth_to_points(z, valid, sc.intrinsics)
    c = _grasp.candidates(g.maps["wrinkledness"], mask=g.maps["mask"], points=points, valid=valid, stride=2,
                          nms_radius=WIN)
    assert c == g.candidates


def test_select_grasp_pinch_height_reaches_the_score_and_the_command():
    """pinch_height goes from select_grasp (and the command's --pinch-height, 0 = off) to the score."""
    from wrinkle_jax._src.cli import build_parser, grasp_options

    sc = wj.sample_scene("default", seed=0, shape=(96, 128))
    kw = dict(rgb=sc.rgb, intrinsics=sc.intrinsics, window=9)
    on, off, low = (wj.select_grasp(sc.depth, pinch_height=p, **kw) for p in (0.03, None, 0.005))
    assert on.params["pinch_height"] == 0.03 and off.params["pinch_height"] is None
    assert np.all(off.maps["pinch"] == 1) and not np.array_equal(low.maps["pinch"], on.maps["pinch"])
    from wrinkle_jax._src.ext_graspability import PINCH_FLOOR

    np.testing.assert_allclose(on.maps["graspability"],
                               np.maximum(on.maps["pinch"], PINCH_FLOOR) * off.maps["graspability"], rtol=1e-12)
    assert "pinch" not in wj.select_grasp(sc.depth, strategy="convexity", **kw).maps  # graspability's alone
    assert grasp_options(build_parser().parse_args(["--pinch-height", "0"]))["pinch_height"] is None
    assert grasp_options(build_parser().parse_args([]))["pinch_height"] == 0.03

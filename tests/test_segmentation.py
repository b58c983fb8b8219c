"""Tests of cloth segmentation and table-plane fitting (wrinkle_jax/_src/segmentation.py)."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import ndimage

from wrinkle_jax._src import scenes, segmentation as seg
from wrinkle_jax._src.reference import camera
from wrinkle_jax._src.validation import Intrinsics

NAMES = scenes.SCENE_NAMES


@functools.lru_cache(maxsize=None)
def scene(name="default", seed=0, shape=(480, 640)):
    return scenes.sample_scene(name, seed=seed, shape=shape)


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def angle_deg(n1, n2):
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(n1, n2))))))


def plane_cloud(shape=(60, 80), normal=(0.02, -0.03, -1.0), d=0.7, noise=0.0, seed=0,
                intrinsics=None):
    """Points of a plane n . p + d = 0 seen through a pinhole: [H, W, 3] and the unit normal."""
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    fx, fy, cx, cy = intrinsics or Intrinsics.kinect_v1(shape)
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    r = np.stack([(cols - cx) / fx, (rows - cy) / fy, np.ones(shape)], axis=-1)
    t = -d / (r @ n)
    pts = r * t[..., None]
    if noise:
        pts = pts * (1 + noise * np.random.default_rng(seed).standard_normal(shape))[..., None]
    return pts, n


# --- RGB ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_rgb_segmentation_iou(name):
    s = scene(name)
    m = seg.segment_cloth_rgb(s.rgb)
    assert m.dtype == bool and m.shape == s.mask.shape
    assert iou(m, s.mask) > 0.9


def test_rgb_segmentation_other_seed_shape_and_colour_spaces():
    s = scene("default", seed=3, shape=(240, 320))
    for space in seg.COLOUR_SPACES:
        m = seg.segment_cloth_rgb(s.rgb, colour_space=space, min_size=100)
        assert iou(m, s.mask) > 0.9, space


def test_rgb_float_input_matches_uint8():
    s = scene("two_layers")
    a = seg.segment_cloth_rgb(s.rgb)
    b = seg.segment_cloth_rgb(s.rgb.astype(np.float32) / 255.0)
    assert np.array_equal(a, b)


def test_rgb_with_depth_and_fixed_threshold():
    s = scene("concave")
    m = seg.segment_cloth_rgb(s.rgb, depth=s.depth, intrinsics=s.intrinsics)
    assert iou(m, s.mask) > 0.9
    m = seg.segment_cloth_rgb(s.rgb, threshold=25.0)
    assert iou(m, s.mask) > 0.9
    # a threshold above every distance finds nothing
    assert not seg.segment_cloth_rgb(s.rgb, threshold=1e6).any()


def test_rgb_cloth_holes_are_filled_and_speckle_removed():
    s = scene("center_wrinkle")
    rgb = s.rgb.copy()
    ys, xs = np.nonzero(s.mask)
    r0, c0 = int(ys.mean()), int(xs.mean())
    rgb[r0 - 5:r0 + 5, c0 + 40:c0 + 50] = s.rgb[5, 5]  # a table-coloured patch on the towel
    rgb[20:23, 20:23] = s.rgb[r0, c0]  # a towel-coloured speck on the table
    m = seg.segment_cloth_rgb(rgb)
    assert m[r0, c0 + 45] and not m[21, 21]
    assert not seg.segment_cloth_rgb(rgb, fill_holes=False)[r0, c0 + 45]


def test_rgb_no_cloth_gives_empty_mask():
    rgb = np.full((60, 80, 3), 180, dtype=np.uint8)
    assert not seg.segment_cloth_rgb(rgb).any()
    noisy = np.clip(180 + np.random.default_rng(0).normal(0, 2, (120, 160, 3)), 0, 255).astype(np.uint8)
    assert not seg.segment_cloth_rgb(noisy).any()


@pytest.mark.parametrize("bad, err, match", [
    (np.zeros((40, 40), np.uint8), ValueError, r"rgb must be \[H, W, 3\]"),
    (np.zeros((40, 40, 4), np.uint8), ValueError, "rgb"),
    (np.zeros((40, 40, 3), np.int32), TypeError, "rgb"),
    (np.zeros((40, 40, 3), bool), TypeError, "rgb"),
    (np.full((40, 40, 3), 2.0), ValueError, r"\[0, 1\]"),
    (np.full((40, 40, 3), np.nan), ValueError, "rgb"),
    ("not an image", ValueError, "rgb"),
])
def test_rgb_bad_input(bad, err, match):
    with pytest.raises(err, match=match):
        seg.segment_cloth_rgb(bad)


def test_rgb_bad_options():
    rgb = scene("default", shape=(48, 64)).rgb
    with pytest.raises(ValueError, match="depth"):
        seg.segment_cloth_rgb(rgb, depth=np.ones((10, 10), np.float32))
    with pytest.raises(ValueError, match="lab"):
        seg.segment_cloth_rgb(rgb, colour_space="hsl")
    with pytest.raises(ValueError, match="border"):
        seg.segment_cloth_rgb(rgb, border=0.7)
    with pytest.raises(ValueError, match="closing_radius"):
        seg.segment_cloth_rgb(rgb, closing_radius=-1)
    with pytest.raises(TypeError):
        seg.segment_cloth_rgb(rgb, None)  # options are keyword-only


# --- plane --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_plane_fit_recovers_tilt(name):
    s = scene(name)
    pts = seg._points_from_depth(s.depth, s.intrinsics)
    n, d = seg.fit_table_plane(pts)
    assert n.shape == (3,) and n.dtype == np.float64 and isinstance(d, float)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert n[2] < 0 and d > 0  # towards the camera; the camera is above the table
    assert angle_deg(n, s.table_plane[0]) < 0.5
    assert abs(d - s.table_plane[1]) < 2e-3
    # height above the fitted plane: ~0 on the table, positive on the cloth, NaN at holes
    h = seg.height_above_plane(pts, (n, d))
    assert h.shape == s.depth.shape and h.dtype == pts.dtype
    assert np.array_equal(np.isnan(h), s.depth == 0)
    table = ~s.mask & (s.depth > 0)
    assert abs(np.median(h[table])) < 1e-3
    assert np.median(h[s.mask & (s.depth > 0)]) > 2e-3
    assert np.nanmax(np.abs(h - s.height)) < 0.02  # noise, not bias


def test_plane_fit_exact_with_outliers_and_deterministic():
    pts, n_true = plane_cloud()
    pts = pts.copy()
    rng = np.random.default_rng(1)
    out = rng.random(pts.shape[:2]) < 0.3
    pts[out, 2] -= rng.uniform(0.01, 0.2, out.sum())  # clutter above the plane
    pts[rng.random(pts.shape[:2]) < 0.1] = np.nan
    n, d = seg.fit_table_plane(pts)
    assert angle_deg(n, n_true) < 1e-6 and d == pytest.approx(0.7, abs=1e-9)
    n2, d2 = seg.fit_table_plane(pts)
    assert np.array_equal(n, n2) and d == d2


def test_plane_fit_seed_changes_the_sampling_not_the_plane():
    """skimage.measure.ransac draws the hypotheses from the given seed; the refined plane is the same
    table for any seed (the default sample scene, its own cloth mask left out)."""
    s = scene()
    z, valid = camera.depth_to_metres(s.depth)
    pts = np.where(valid[..., None], camera.depth_to_points(z, valid, s.intrinsics), np.nan)
    planes = [seg.fit_table_plane(pts, valid=valid & ~s.mask, seed=k) for k in (0, 1, 2)]
    for n, d in planes:
        assert angle_deg(n, s.table_plane[0]) < 0.05 and abs(d - s.table_plane[1]) < 1e-4
    assert np.array_equal(planes[0][0], seg.fit_table_plane(pts, valid=valid & ~s.mask, seed=0)[0])


def test_plane_fit_collinear_points_are_a_clear_error():
    x = np.linspace(-0.2, 0.2, 40)
    pts = np.stack([x, 2 * x, 0.7 + x], axis=-1).reshape(5, 8, 3)  # every point on one line
    with pytest.raises(ValueError, match="collinear"):
        seg.fit_table_plane(pts)


def test_plane_fit_falls_back_to_all_points():
    pts, n_true = plane_cloud(noise=1e-4)
    pts = pts.copy()
    band = seg._border_band(pts.shape[:2], 0.1, 0.1)
    pts[band] = np.nan  # no table visible at the border
    n, d = seg.fit_table_plane(pts)
    assert angle_deg(n, n_true) < 0.5
    # a border band that is all clutter: its best plane explains too little, so all points are used
    pts, n_true = plane_cloud(noise=1e-4)
    pts = pts.copy()
    pts[band, 2] -= np.random.default_rng(0).uniform(0.01, 0.3, band.sum())
    n, d = seg.fit_table_plane(pts)
    assert angle_deg(n, n_true) < 0.5


def test_plane_fit_valid_mask_excludes_points():
    pts, n_true = plane_cloud()
    other, _ = plane_cloud(normal=(0.3, 0.0, -1.0))
    mixed = np.where(np.arange(80)[None, :, None] < 40, pts, other)
    valid = np.zeros(pts.shape[:2], bool)
    valid[:, :40] = True
    n, _ = seg.fit_table_plane(mixed, valid=valid)
    assert angle_deg(n, n_true) < 1e-6


def test_plane_bad_input():
    pts, _ = plane_cloud()
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        seg.fit_table_plane(pts[..., :2])
    with pytest.raises(TypeError, match="float"):
        seg.fit_table_plane(pts.astype(np.int32))
    with pytest.raises(ValueError, match="valid"):
        seg.fit_table_plane(pts, valid=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="at least 3"):
        seg.fit_table_plane(np.full_like(pts, np.nan))
    with pytest.raises(ValueError, match="threshold"):
        seg.fit_table_plane(pts, threshold=0)
    with pytest.raises(ValueError, match="plane"):
        seg.height_above_plane(pts, ((0, 0, 0), 1.0))
    with pytest.raises(ValueError, match="plane"):
        seg.height_above_plane(pts, (1.0, 2.0))
    with pytest.raises(ValueError, match="points"):
        seg.height_above_plane(pts[..., 0], ((0, 0, -1), 0.7))


def test_height_above_plane_sign_and_nan():
    pts = np.array([[[0.0, 0.0, 0.7], [0.0, 0.0, 0.69], [np.nan, np.nan, np.nan]]], np.float32)
    h = seg.height_above_plane(pts, (np.array([0.0, 0.0, -2.0]), 1.4))  # normalised to z = 0.7
    assert h.dtype == np.float32
    assert h[0, 0] == pytest.approx(0.0, abs=1e-7) and h[0, 1] == pytest.approx(0.01, abs=1e-6)
    assert np.isnan(h[0, 2])


# --- depth --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_depth_segmentation_iou(name):
    s = scene(name)
    m = seg.segment_cloth_depth(s.depth, s.intrinsics)
    assert m.dtype == bool and m.shape == s.mask.shape
    assert iou(m, s.mask) > 0.85
    # holes in the depth inside the cloth belong to the cloth: all those the cloth encloses, and
    # most of those near its edge
    lab, _ = ndimage.label(s.depth == 0)
    touching = np.unique(lab[ndimage.binary_dilation(~s.mask) & (lab > 0)])
    enclosed = (lab > 0) & ~np.isin(lab, touching)
    assert enclosed.any()
    assert m[enclosed].mean() > 0.99
    assert m[(s.depth == 0) & s.mask].mean() > 0.5


def test_depth_segmentation_fills_a_large_hole():
    s = scene("center_wrinkle")
    ys, xs = np.nonzero(s.mask)
    r0, c0 = int(ys.mean()), int(xs.mean())
    depth = s.depth.copy()
    depth[r0 - 12:r0 + 12, c0 + 30:c0 + 60] = 0
    m = seg.segment_cloth_depth(depth, s.intrinsics)
    assert m[r0 - 12:r0 + 12, c0 + 30:c0 + 60].all()
    assert not seg.segment_cloth_depth(depth, s.intrinsics, fill_holes=False)[r0, c0 + 45]


def test_depth_segmentation_metres_and_plane_argument():
    s = scene("high_flat")
    a = seg.segment_cloth_depth(s.depth, s.intrinsics)
    b = seg.segment_cloth_depth(s.depth_m, s.intrinsics)  # NaN holes, float metres
    c = seg.segment_cloth_depth(s.depth, None, plane=s.table_plane)  # None: Kinect default
    assert iou(a, b) > 0.99 and iou(a, c) > 0.98


def test_depth_segmentation_flat_towel():
    # a flat 3 mm towel never reaches min_height; the largest raised component is still found
    shape = (120, 160)
    pts, n = plane_cloud(shape, normal=(0.01, 0.02, -1.0), d=0.75)
    z = pts[..., 2].copy()
    truth = np.zeros(shape, bool)
    truth[40:80, 50:110] = True
    z[truth] -= 0.003 / -n[2]
    z += 0.0015 * np.random.default_rng(0).standard_normal(shape)
    depth = np.rint(z * 1000).astype(np.uint16)
    m = seg.segment_cloth_depth(depth, None, min_size=100)
    assert iou(m, truth) > 0.85


def test_depth_no_cloth_gives_empty_mask():
    pts, _ = plane_cloud((120, 160), d=0.75)
    z = pts[..., 2] + 0.0015 * np.random.default_rng(0).standard_normal((120, 160))
    assert not seg.segment_cloth_depth(z.astype(np.float32), None).any()


def test_depth_bad_input():
    s = scene("default", shape=(48, 64))
    with pytest.raises(ValueError, match="depth_m"):
        seg.segment_cloth_depth(s.depth[None], s.intrinsics)
    with pytest.raises(TypeError, match="uint16"):
        seg.segment_cloth_depth(s.depth.astype(np.int32), s.intrinsics)
    with pytest.raises(ValueError, match="no valid pixel"):
        seg.segment_cloth_depth(np.zeros((48, 64), np.float32), s.intrinsics)
    with pytest.raises((TypeError, ValueError), match="intrinsics"):
        seg.segment_cloth_depth(s.depth, (1.0, 2.0))
    with pytest.raises(ValueError, match="edge_height"):
        seg.segment_cloth_depth(s.depth, s.intrinsics, edge_height=-1.0)
    with pytest.raises(TypeError):
        seg.segment_cloth_depth(s.depth, s.intrinsics, 0.006)  # options are keyword-only


def test_points_from_depth():
    depth = np.array([[750, 0, 750], [760, 800, 750], [750, 750, 750]], np.uint16)
    pts = seg._points_from_depth(depth, (500.0, 500.0, 0.0, 0.0))
    assert pts.shape == (3, 3, 3) and pts.dtype == np.float32
    assert np.all(np.isnan(pts[0, 1]))
    assert tuple(pts[1, 1]) == pytest.approx((0.8 / 500, 0.8 / 500, 0.8))
    assert tuple(pts[2, 0]) == pytest.approx((0.0, 2 * 0.75 / 500, 0.75))
    zm = np.full((3, 3), 0.75)
    zm[0, 1], zm[1, 0], zm[1, 1] = -1.0, np.inf, np.nan
    pts = seg._points_from_depth(zm, (500.0, 500.0, 0.0, 0.0))
    assert pts.dtype == np.float64
    bad = np.zeros((3, 3), bool)
    bad[0, 1] = bad[1, 0] = bad[1, 1] = True
    assert np.isnan(pts[bad]).all() and np.isfinite(pts[~bad]).all()

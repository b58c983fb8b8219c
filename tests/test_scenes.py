"""Tests of the procedural sample scenes (wrinkle_jax/_src/scenes.py)."""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from scipy import ndimage

from wrinkle_jax._src import scenes

NAMES = scenes.SCENE_NAMES


@functools.lru_cache(maxsize=None)
def scene(name="default", seed=0, shape=(480, 640), noise=True):
    return scenes.sample_scene(name, seed=seed, shape=shape, noise=noise)


def window(a, pos, r):
    r0, c0 = pos
    return a[max(r0 - r, 0):r0 + r + 1, max(c0 - r, 0):c0 + r + 1]


def true_depth(s):
    """Depth along the optical axis of the true surface (table plane raised by s.height)."""
    fx, fy, cx, cy = s.intrinsics
    h, w = s.height.shape
    n, d = np.asarray(s.table_plane[0]), s.table_plane[1]
    rx = (np.arange(w) - cx) / fx
    ry = (np.arange(h) - cy) / fy
    nr = n[0] * rx[None, :] + n[1] * ry[:, None] + n[2]
    return (s.height - d) / nr  # n . (z r) + d = height


# --- basic contract -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_dtypes_shapes_and_fields(name):
    s = scene(name)
    assert s.name == name and isinstance(s.seed, int)
    assert s.depth.shape == (480, 640) and s.depth.dtype == np.uint16
    assert s.rgb.shape == (480, 640, 3) and s.rgb.dtype == np.uint8
    assert s.mask.shape == (480, 640) and s.mask.dtype == bool
    assert s.height.shape == (480, 640) and s.height.dtype == np.float32
    assert s.holes.shape == (480, 640) and s.holes.dtype == np.uint8
    dm = s.depth_m
    assert dm.dtype == np.float32 and dm.shape == (480, 640)
    assert np.array_equal(np.isnan(dm), s.depth == 0)
    assert np.allclose(dm[s.depth > 0], s.depth[s.depth > 0] / 1000.0)
    fx, fy, cx, cy = s.intrinsics
    assert (fx, fy, cx, cy) == pytest.approx((525.0, 525.0, 319.5, 239.5))
    n, d = s.table_plane
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert n[2] < 0 and 0.7 < d < 0.8  # normal towards the camera, camera ~0.75 m above the table
    assert 0.0 < s.tilt_deg <= 2.0 + 1e-9
    assert "towel_center" in s.features
    with pytest.raises(ValueError):
        s.depth[0, 0] = 1  # read-only, as the dataclass is frozen


def test_intrinsics_scale_with_shape():
    s = scene("default", shape=(240, 320))
    assert tuple(s.intrinsics) == pytest.approx((262.5, 262.5, 159.5, 119.5))
    s = scene("default", shape=(96, 64))
    assert tuple(s.intrinsics) == pytest.approx((52.5, 105.0, 31.5, 47.5))
    assert s.depth.shape == (96, 64)


def test_deterministic_given_seed():
    small = (120, 160)
    a, b = scene("default", shape=small), scenes.sample_scene("default", seed=0, shape=small)
    for field in ("depth", "rgb", "mask", "height", "holes"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert a.features == b.features and a.table_plane == b.table_plane
    c = scene("default", seed=1, shape=small)
    assert not np.array_equal(a.depth, c.depth)
    assert not np.array_equal(a.mask, c.mask)
    assert a.table_plane != c.table_plane


def test_geometry_does_not_depend_on_shape():
    big, small = scene("concave"), scene("concave", shape=(240, 320))
    assert big.table_plane == small.table_plane
    down = big.mask[::2, ::2]
    iou = (down & small.mask).sum() / (down | small.mask).sum()
    assert iou > 0.97
    assert abs(float(big.height.max()) - float(small.height.max())) < 2e-3


# --- geometry and ground truth ------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_towel_mask_height_and_wrinkles(name):
    s = scene(name)
    frac = s.mask.mean()
    assert 0.08 < frac < 0.3  # a ~0.4 x 0.3 m towel seen from 0.75 m
    assert np.all(s.height[~s.mask] == 0)  # no height outside the mask
    assert np.all(s.height[s.mask] > 0)
    assert s.height[s.mask].max() > 0.015  # a real wrinkle somewhere
    assert s.height.max() < 0.06
    # large flat regions: most of the towel is within 1 cm of the table
    assert (s.height[s.mask] < 0.01).mean() > 0.6
    # one connected towel that does not touch the image border
    lab, n = ndimage.label(s.mask)
    assert n == 1
    assert not (s.mask[0].any() or s.mask[-1].any() or s.mask[:, 0].any() or s.mask[:, -1].any())


@pytest.mark.parametrize("name", NAMES)
def test_depth_matches_geometry(name):
    s = scene(name)
    valid = s.depth > 0
    err = s.depth_m.astype(np.float64) - true_depth(s)
    e = err[valid]
    # Kinect model: sigma 1.5 mm * (z / 0.75)^2, then rounding to whole millimetres
    assert abs(np.median(e)) < 3e-4
    assert 1.0e-3 < e.std() < 2.2e-3


@pytest.mark.parametrize("name", ["default", "high_flat"])
def test_clean_depth_is_rounded_true_depth(name):
    clean = scene(name, shape=(240, 320), noise=False)
    assert np.all(clean.depth > 0)
    assert np.abs(clean.depth_m - true_depth(clean)).max() < 0.5e-3 + 1e-5


def test_cloth_is_closer_than_table():
    s = scene("default", shape=(240, 320), noise=False)
    dm = s.depth_m
    assert np.nanmedian(dm[s.mask]) < np.nanmedian(dm[~s.mask])


@pytest.mark.parametrize("name", NAMES)
def test_holes_present_and_only_where_expected(name):
    s = scene(name)
    assert np.array_equal(s.holes != 0, s.depth == 0)
    kinds = set(np.unique(s.holes).tolist())
    assert kinds <= {scenes.HOLE_NONE, scenes.HOLE_SPECKLE, scenes.HOLE_SHADOW, scenes.HOLE_GRAZING}
    assert scenes.HOLE_SPECKLE in kinds and scenes.HOLE_SHADOW in kinds
    assert 0.0005 < (s.depth == 0).mean() < 0.03
    # shadows and grazing-angle dropouts only on or right next to the cloth (a cast shadow is at most
    # a couple of centimetres wide)
    near = ndimage.binary_dilation(s.mask, iterations=15)
    physical = (s.holes == scenes.HOLE_SHADOW) | (s.holes == scenes.HOLE_GRAZING)
    assert not np.any(physical & ~near)
    # a few small dropout blobs (3 to 8 ellipses, semi-axes up to 5.5 px; two may overlap)
    lab, n = ndimage.label(s.holes == scenes.HOLE_SPECKLE)
    assert 1 <= n <= 8
    assert np.bincount(lab.ravel())[1:].max() < 2 * np.pi * 5.5**2
    assert (s.holes == scenes.HOLE_SPECKLE).sum() < 8 * np.pi * 5.5**2


def test_shadow_holes_on_the_side_away_from_the_projector():
    # The projector sits at +x; steep flanks whose normal leans to -x lose depth, so a ridge's shadow
    # holes lie on its -x (left) side: the height rises to the right of a shadow pixel.
    s = scene("default")
    h = s.height.astype(np.float64)
    gx = ndimage.sobel(ndimage.gaussian_filter(h, 1.0), axis=1)
    shadow = (s.holes == scenes.HOLE_SHADOW) & (s.height > 0.005)
    assert shadow.sum() > 20
    assert (gx[shadow] > 0).mean() > 0.9


def test_hole_codes_are_the_kinect_models():
    from wrinkle_jax._src.cloth import noise as kn

    ours = (scenes.HOLE_NONE, scenes.HOLE_SPECKLE, scenes.HOLE_SHADOW, scenes.HOLE_GRAZING)
    assert ours == (kn.HOLE_NONE, kn.HOLE_SPECKLE, kn.HOLE_SHADOW, kn.HOLE_GRAZING) == (0, 1, 2, 3)
    assert scenes.HOLE_DROPOUT == kn.HOLE_SPECKLE


def test_noise_takes_a_kinect_model():
    # noise=True is the shared Kinect model with the sample scenes' parameters; other parameters of the
    # same model apply to the sample scenes as they do to the cloth renderer.
    from wrinkle_jax._src.cloth import noise as kn

    small = (120, 160)
    a = scenes.sample_scene("default", shape=small)
    b = scenes.sample_scene("default", shape=small, noise=kn.SAMPLE_SCENE_NOISE)
    for f in ("depth", "holes", "rgb"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    quiet = dataclasses.replace(kn.SAMPLE_SCENE_NOISE, axial_sigma=0.0, shadows=False, flank_deg=None,
                                grazing_deg=(89.9, 90.0), speckle_blobs=(0, 0))
    q = scenes.sample_scene("default", shape=small, noise=quiet)
    clean = scenes.sample_scene("default", shape=small, noise=False)
    valid = q.holes == scenes.HOLE_NONE
    assert valid.mean() > 0.999 and not np.array_equal(q.holes, a.holes)
    np.testing.assert_array_equal(q.depth[valid], clean.depth[valid])
    d = scenes.sample_scene("default", shape=small, noise=kn.KinectNoise())
    assert not np.array_equal(d.depth, a.depth)
    assert (d.holes == kn.HOLE_SPECKLE).sum() > (a.holes == kn.HOLE_SPECKLE).sum()
    with pytest.raises(TypeError, match="noise"):
        scenes.sample_scene(noise="kinect")


def test_no_holes_without_noise():
    s = scene("default", shape=(240, 320), noise=False)
    assert np.all(s.holes == 0) and np.all(s.depth > 0)


def test_rgb_cloth_differs_from_table():
    s = scene("default")
    towel = s.rgb[s.mask].astype(float).mean(axis=0)
    table = s.rgb[~s.mask].astype(float).mean(axis=0)
    assert towel[0] > towel[1] + 80 and towel[0] > towel[2] + 80  # red towel
    assert np.ptp(table) < 40  # a neutral table
    # shading and texture: the towel is not a flat colour
    assert s.rgb[s.mask][:, 0].astype(float).std() > 5


# --- the variants -------------------------------------------------------------------------------------


def test_default_has_ridges_corner_wrinkle_and_fold():
    s = scene("default")
    f = s.features
    assert len(f["ridges"]) >= 3
    for p in f["ridges"]:
        assert s.mask[p] and s.height[p] > 0.01
    assert s.height[f["corner_wrinkle"]] > 0.015
    # the fold: a double layer with a raised rounded edge
    assert s.height[f["fold"]] > 0.006
    assert ((s.height > 0.0045) & (s.height < 0.0075)).sum() > 2000


def test_center_wrinkle_one_clear_central_peak():
    s = scene("center_wrinkle")
    top = np.unravel_index(np.argmax(s.height), s.height.shape)
    assert np.hypot(*np.subtract(top, s.features["peak"])) < 5
    assert np.hypot(*np.subtract(top, s.features["towel_center"])) < 40  # ~5 cm
    _, n = ndimage.label(s.height > 0.015)
    assert n == 1
    assert (s.height > 0.01)[s.mask].mean() < 0.06  # flat elsewhere


def test_corner_wrinkle_is_at_a_corner():
    s = scene("corner_wrinkle")
    top = np.unravel_index(np.argmax(s.height), s.height.shape)
    assert np.hypot(*np.subtract(top, s.features["corner_wrinkle"])) < 20
    assert np.hypot(*np.subtract(top, s.features["towel_center"])) > 110  # > 15 cm from the centre
    assert s.height.max() > 0.015
    _, n = ndimage.label(s.height > 0.01)
    assert n == 1


def test_high_flat_highest_point_is_a_plateau_and_a_lower_wrinkle_exists():
    s = scene("high_flat")
    h = s.height
    top = np.unravel_index(np.argmax(h), h.shape)
    assert np.hypot(*np.subtract(top, s.features["plateau"])) < 25
    r = 12  # ~1.7 cm
    assert window(h, top, r).std() < 1e-3  # almost flat around the highest point
    w = s.features["wrinkle"]
    assert 0.015 < h[w] < h.max() - 0.008  # a real wrinkle, clearly lower
    assert window(h, w, r).std() > 4e-3  # and not flat


def test_two_layers_mostly_covered_by_a_fold():
    s = scene("two_layers")
    h = s.height
    assert (h > 0.0045)[s.mask].mean() > 0.5  # most of the towel is a double layer
    assert h[s.features["fold"]] > 0.006
    assert len(s.features["wrinkles"]) == 2
    for p in s.features["wrinkles"]:
        assert h[p] > 0.012
        around = window(h, p, 20)[window(s.mask, p, 20)]
        base = around[around < 0.008]  # the cloth beside the wrinkle
        assert np.median(base) < 0.0045  # on the single-layer, uncovered part


def test_concave_dent_beside_a_convex_wrinkle():
    s = scene("concave")
    h = s.height.astype(np.float64)
    c, w = s.features["concavity"], s.features["wrinkle"]
    assert h[c] <= window(h, c, 8).min() + 5e-4  # bottom of a bowl
    assert window(h, c, 40).max() > h[c] + 0.008  # with a rim around it
    lap = ndimage.gaussian_laplace(h, 4.0)
    assert lap[c] > 0 > lap[w]  # concave there, convex here
    assert h[w] > 0.015
    assert 30 < np.hypot(*np.subtract(c, w)) < 160


# --- bad input ----------------------------------------------------------------------------------------


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="center_wrinkle"):
        scenes.sample_scene("towel")


@pytest.mark.parametrize("shape", [(31, 640), (480, 0), (480,), (480, 640, 3), (480.0, 640),
                                   (True, 640), "480x640", 480, (-480, 640)])
def test_bad_shape(shape):
    with pytest.raises(ValueError, match="shape"):
        scenes.sample_scene("default", shape=shape)


def test_bad_seed_and_distance():
    with pytest.raises(TypeError, match="seed"):
        scenes.sample_scene(seed=1.5)
    with pytest.raises(ValueError, match="distance"):
        scenes.sample_scene(distance=0.0)
    with pytest.raises(ValueError, match="distance"):
        scenes.sample_scene(distance="far")


def test_options_are_keyword_only():
    with pytest.raises(TypeError):
        scenes.sample_scene("default", 0)


def test_other_distance():
    s = scenes.sample_scene("center_wrinkle", shape=(120, 160), distance=1.2)
    assert 1150 < np.median(s.depth[s.depth > 0]) < 1250
    assert s.mask.mean() < scene("center_wrinkle").mask.mean()

"""The whole select_grasp on the backend's device (issue 34): the JAX segmentation and table plane equal the
NumPy reference, no NumPy stage runs inside the call for "jax" and "warp", and the grasp stays the same."""
import re

import jax.numpy as jnp
import numpy as np
import pytest

import wrinkle_jax as wj
from wrinkle_jax._src import grasp as _grasp
from wrinkle_jax._src import segmentation as seg
from wrinkle_jax._src.jax_impl import segmentation as jseg
from wrinkle_jax._src.reference import concavity as rconc
from wrinkle_jax._src.reference import graspability as rgrasp
from wrinkle_jax._src.reference.camera import depth_to_metres, depth_to_points

SHAPE = (240, 320)
WIN = 17


def _points(sc):
    z, v = depth_to_metres(np.asarray(sc.depth))
    return np.where(v[..., None], depth_to_points(z, v, sc.intrinsics), np.nan).astype(z.dtype)


@pytest.fixture(scope="module")
def scenes():
    return {n: wj.sample_scene(n, seed=0, shape=SHAPE) for n in wj.SCENE_NAMES}


def _device_masks(sc):
    pts = _points(sc)
    fn = _grasp._scene_fn(tuple(float(x) for x in sc.intrinsics), True, False)
    z, v = depth_to_metres(np.asarray(sc.depth))
    colour = np.asarray(fn(jnp.asarray(z), jnp.asarray(v), jnp.asarray(sc.rgb), None)[0])
    depth = np.asarray(_grasp._scene_fn(tuple(float(x) for x in sc.intrinsics), False, False)(
        jnp.asarray(z), jnp.asarray(v), None, None)[0])
    return pts, colour, depth


@pytest.mark.parametrize("name", wj.SCENE_NAMES)
def test_device_segmentation_equals_the_reference_on_the_sample_scenes(scenes, name):
    sc = scenes[name]
    pts, colour, depth = _device_masks(sc)
    assert colour.sum() > 1000
    np.testing.assert_array_equal(colour, seg.segment_rgb_points(sc.rgb, pts))
    # The depth mask thresholds a smoothed height: float32 against the reference's float64 may move a
    # pixel whose smoothed height is within rounding of edge_height (1 pixel of about 14000 here).
    assert int((depth != seg.segment_cloth_points(pts)).sum()) <= 2


def test_device_segmentation_equals_the_reference_on_a_stored_scene_set():
    for sc in list(wj.load_scene_set("p48s8", shape=SHAPE))[:3]:
        pts, colour, depth = _device_masks(sc)
        np.testing.assert_array_equal(colour, seg.segment_rgb_points(sc.rgb, pts))
        # Not equal: these frames' depth comes in 2 mm steps, so the plane refit has several fixed points
        # (whole steps enter or leave the 4 mm inlier band) and the JAX RANSAC, sampling with another
        # generator than skimage's, can settle 0.25 mm away; the cloth's outline moves by a pixel.
        ref = seg.segment_cloth_points(pts)
        assert (depth & ref).sum() / (depth | ref).sum() > 0.98
        sc.release()


def test_device_plane_matches_fit_table_plane(scenes):
    sc = scenes["default"]
    pts = _points(sc)
    valid = np.isfinite(pts[..., 2]) & ~sc.mask
    n, d = seg.fit_table_plane(pts, valid=valid)
    jn, jd, ok = jseg.fit_plane(jnp.asarray(pts), jnp.asarray(valid))
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(jn), n, atol=2e-5)
    assert float(jd) == pytest.approx(d, abs=2e-5)


def test_components_and_morphology_match_skimage_and_scipy():
    from scipy import ndimage
    from skimage import measure, morphology

    rng = np.random.default_rng(3)
    m = ndimage.binary_opening(rng.random((40, 50)) < 0.55)
    m[5:30, 20] = True  # a thin bridge
    lab = np.asarray(jseg.components(jnp.asarray(m)))
    ref = measure.label(m, connectivity=1)
    # Same partition; labels are 1 + the smallest flat index of the component (raster order as skimage).
    for k in range(1, ref.max() + 1):
        vals = np.unique(lab[ref == k])
        assert len(vals) == 1 and vals[0] == 1 + np.flatnonzero((ref == k).ravel())[0]
    for r in (1, 2, 4):
        disk = morphology.disk(r)
        np.testing.assert_array_equal(np.asarray(jseg.erode(jnp.asarray(m), r)), ndimage.binary_erosion(m, disk))
        np.testing.assert_array_equal(np.asarray(jseg.dilate(jnp.asarray(m), r)), ndimage.binary_dilation(m, disk))
    ring = np.zeros((30, 30), bool)
    ring[5:25, 5:25] = True
    ring[10:20, 10:20] = False
    ring[0:3, 0:3] = True  # a small component: the largest one is kept
    got = np.asarray(jseg.clean_mask(jnp.asarray(ring), 0, 0, 10, True))
    np.testing.assert_array_equal(got, seg._clean_mask(ring, 0, 0, 10, True))
    assert got[15, 15] and not got[1, 1]
    assert not np.asarray(jseg.clean_mask(jnp.asarray(ring), 0, 0, 10_000, True)).any()  # below min_size


def test_otsu_matches_skimage():
    from skimage import filters

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(2, 0.5, 3000), rng.normal(7, 1.0, 1000)]).astype(np.float32)
    assert float(jseg.otsu_threshold(jnp.asarray(x))) == pytest.approx(float(filters.threshold_otsu(x)), rel=1e-5)


def _forbid_numpy_stages(monkeypatch):
    """Make every NumPy stage of the default call raise: segmentation, plane, concavity, cues."""
    def boom(*a, **k):
        raise AssertionError("a NumPy stage ran inside select_grasp")

    for mod, name in ((seg, "segment_rgb_points"), (seg, "segment_cloth_points"), (seg, "fit_table_plane"),
                      (seg, "height_above_plane"), (rconc, "smooth_depth"), (rconc, "mean_curvature"),
                      (rgrasp, "disk_sum"), (rgrasp, "local_volume"), (rgrasp, "rescale_on")):
        monkeypatch.setattr(mod, name, boom)


@pytest.mark.parametrize("backend", ["jax", "warp"])
def test_default_select_grasp_runs_no_numpy_stage(backend, scenes, monkeypatch):
    sc = scenes["concave"]
    kw = dict(rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN)
    ref = wj.select_grasp(sc.depth, **kw)
    _forbid_numpy_stages(monkeypatch)
    with pytest.raises(AssertionError, match="NumPy stage"):
        wj.select_grasp(sc.depth, **kw)  # the guard is live
    out = wj.select_grasp(sc.depth, backend=backend, **kw)
    assert out.pixel == ref.pixel
    np.testing.assert_array_equal(out.maps["mask"], ref.maps["mask"])
    noc = wj.select_grasp(sc.depth, intrinsics=sc.intrinsics, window=WIN, backend=backend)  # depth segmentation
    assert sc.mask[noc.pixel]


@pytest.mark.parametrize("name", ["default", "center_wrinkle", "two_layers"])
def test_grasp_pixels_unchanged_on_the_sample_scenes(scenes, name):
    sc = scenes[name]
    kw = dict(rgb=sc.rgb, intrinsics=sc.intrinsics, window=WIN)
    ref = wj.select_grasp(sc.depth, **kw)
    for backend in ("jax", "warp"):
        out = wj.select_grasp(sc.depth, backend=backend, **kw)
        assert out.pixel == ref.pixel, backend
        assert out.score == pytest.approx(ref.score, abs=2e-3)
        np.testing.assert_allclose(out.maps["height"], ref.maps["height"], atol=1e-5, equal_nan=True)


@pytest.mark.parametrize("backend", ["jax", "warp"])
def test_device_path_refuses_the_colour_images_the_numpy_path_refuses(backend):
    """The colour image is checked once, by the same function, on every path: an RGBA image or a float
    image outside [0, 1] is the NumPy path's clear error on the device path too (it once went through
    silently there)."""
    if backend == "warp":
        pytest.importorskip("warp")
    sc = wj.sample_scene("default", seed=0, shape=(60, 80))
    rgba = np.concatenate([sc.rgb, np.full(sc.rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1)
    loud = sc.rgb.astype(np.float32)  # 0..255 as floats
    for rgb, says in ((rgba, "Drop an alpha channel"), (loud, "must be in [0, 1]")):
        errors = []
        for be in ("numpy", backend):
            with pytest.raises(ValueError, match=re.escape(says)) as e:
                wj.select_grasp(sc.depth, rgb=rgb, intrinsics=sc.intrinsics, window=9, backend=be)
            errors.append(str(e.value))
        assert errors[0] == errors[1]

"""Camera variety (issue 35, item 1e): the time-of-flight model, tilted cameras up to 20 degrees, and the
seeded camera sampler."""
import dataclasses

import numpy as np
import pytest

from wrinkle_jax._src.cloth import noise as kn
from wrinkle_jax._src.cloth.cameras import (HELD_OUT_SEEDS, SHAPES, Camera, CameraRanges, is_held_out,
                                            sample_camera, sample_cameras)
from wrinkle_jax._src.cloth.noise import ToFNoise, apply_noise, apply_tof_noise, tof_concavity
from wrinkle_jax import Intrinsics

SHAPE = (60, 80)
INTR = Intrinsics.kinect_v1(SHAPE)
BARE = ToFNoise(axial_sigma=0.0, multipath_gain=0.0, flying_prob=0.0, dropout_fraction=0.0, round_mm=False)


def _view(depth, cos=None):
    depth = np.asarray(depth, np.float32)
    cos = np.ones_like(depth) if cos is None else np.asarray(cos, np.float32)
    off = np.zeros(depth.shape, bool)
    return kn.SensorView(depth, cos, cos, off, off)


def _plane(z0=0.75, slope=0.0):
    """Depth of a plane seen by INTR: z = z0 / (1 - slope * x / z) along image x."""
    xn = (np.arange(SHAPE[1]) - INTR.cx) / INTR.fx
    return np.broadcast_to(z0 / (1.0 - slope * xn), SHAPE).copy()


# ------------------------------------------------------------------------------------------------ ToF


def test_tof_axial_noise_grows_with_depth_and_grazing():
    noise = dataclasses.replace(BARE, axial_sigma=0.0015)
    rng = np.random.default_rng(0)
    stds = {}
    for z, cos in ((0.6, 1.0), (1.2, 1.0), (1.2, 0.25)):
        view = _view(np.full((200, 200), z), np.full((200, 200), cos))
        d, holes = apply_tof_noise(view, Intrinsics.kinect_v1((200, 200)), noise, rng)
        ok = holes == kn.HOLE_NONE
        stds[(z, cos)] = float(np.std(d[ok] - z))
        assert abs(stds[(z, cos)] / float(noise.depth_sigma(z, cos)) - 1) < 0.05
    assert abs(stds[(1.2, 1.0)] / stds[(0.6, 1.0)] - 2.0) < 0.1          # linear in depth
    assert abs(stds[(1.2, 0.25)] / stds[(1.2, 1.0)] - 2.0) < 0.1         # 1 / sqrt(cos)


def test_flying_pixels_lie_between_the_two_sides_of_a_step_and_nowhere_else():
    z = np.full(SHAPE, 0.75)
    z[:, 40:] = 0.70                                                        # a 5 cm step
    noise = dataclasses.replace(BARE, flying_prob=0.6)
    d, holes = apply_tof_noise(_view(z), INTR, noise, np.random.default_rng(1))
    changed = np.abs(d - z) > 1e-6
    assert not changed[:, :39].any() and not changed[:, 41:].any()         # only the two columns at the step
    assert 0.45 < changed[:, 39:41].mean() < 0.75                          # about flying_prob of them
    assert np.all((d[changed] > 0.70) & (d[changed] < 0.75))               # mixed depths, between the sides


def test_multipath_biases_concave_folds_away_and_grows_with_concavity():
    xn = (np.arange(SHAPE[1]) - INTR.cx) / INTR.fx * 0.75                   # metres across the image
    noise = dataclasses.replace(BARE, multipath_gain=0.5)
    biases = []
    for depth_cm in (0.5, 1.0, 2.0):
        z = 0.75 + depth_cm / 100 * np.exp(-0.5 * (xn / 0.01) ** 2)        # a valley (farther in the middle)
        z = np.broadcast_to(z, SHAPE).copy()
        d, _ = apply_tof_noise(_view(z), INTR, noise, np.random.default_rng(2))
        bias = d - z
        assert np.all(bias >= -1e-7)                                       # never towards the camera
        biases.append(float(bias[:, SHAPE[1] // 2].mean()))
    assert 0 < biases[0] < biases[1] < biases[2]
    np.testing.assert_allclose(biases[2] / biases[0], 4.0, rtol=0.05)      # linear in the concavity
    ridge = 0.75 - (z - 0.75)                                              # the same shape, convex
    d, _ = apply_tof_noise(_view(ridge), INTR, noise, np.random.default_rng(2))
    assert abs(float((d - ridge)[:, SHAPE[1] // 2].mean())) < 1e-6         # no bias on a convex ridge


def test_a_tilted_plane_has_no_multipath_even_at_the_image_border():
    z = _plane(0.75, slope=0.36)                                           # tan(20 degrees)
    assert float(tof_concavity(z, INTR.fx, 0.01).max()) < 2e-5


def test_tof_holes_use_the_kinect_codes():
    z = np.full(SHAPE, 0.75)
    cos = np.ones(SHAPE)
    cos[:, :10] = 0.01                                                     # grazing: low signal
    z[:5, 40:] = 0.45                                                      # too close
    noise = dataclasses.replace(BARE, dropout_fraction=0.02)
    d, holes = apply_tof_noise(_view(z, cos), INTR, noise, np.random.default_rng(3))
    assert np.all(holes[5:, :10] == kn.HOLE_GRAZING)
    assert np.all(holes[:5, 40:] == kn.HOLE_RANGE)
    assert 0 < np.sum(holes[5:, 10:] == kn.HOLE_SPECKLE) < 0.05 * holes[5:, 10:].size
    assert np.all((d == 0) == (holes != kn.HOLE_NONE))
    bright = dataclasses.replace(BARE, saturation=1.5)                      # amplitude at 0.75 m facing: 1.78
    _, holes = apply_tof_noise(_view(np.full(SHAPE, 0.75)), INTR, bright, np.random.default_rng(0))
    assert np.all(holes == kn.HOLE_RANGE)
    assert set(np.unique(holes)) <= set(kn.HOLE_NAMES)


def test_apply_noise_dispatches_on_the_model_type():
    z = _plane()
    for model, fn in ((kn.KinectNoise(), kn.apply_kinect_noise), (ToFNoise(), apply_tof_noise)):
        a = apply_noise(_view(z), INTR, model, np.random.default_rng(5))
        b = fn(_view(z), INTR, model, np.random.default_rng(5))
        np.testing.assert_array_equal(a[0], b[0])
    with pytest.raises(TypeError, match="KinectNoise or a ToFNoise"):
        apply_noise(_view(z), INTR, "tof", np.random.default_rng(0))
    assert kn.noise_model(ToFNoise(), kn.KinectNoise()) == ToFNoise()


@pytest.mark.parametrize("bad", [dict(axial_sigma=-1.0), dict(low_signal=(0.3, 0.1)), dict(flying_prob=1.5),
                                 dict(saturation=0.1), dict(min_range=5.0), dict(multipath_radius=0.0)])
def test_tof_parameters_are_checked(bad):
    with pytest.raises(ValueError, match="ToFNoise"):
        ToFNoise(**bad)


# ------------------------------------------------------------------------------------------------ sampler


def test_sampler_is_seeded_and_within_its_ranges():
    cams = sample_cameras(300)
    assert cams == sample_cameras(300)
    assert all(0.6 <= c.height <= 1.2 and 0 <= c.tilt_deg <= 20 and 0 <= c.tilt_axis_deg <= 360 for c in cams)
    assert {c.shape for c in cams} == set(SHAPES) and {c.sensor for c in cams} == {"kinect_v1", "tof"}
    assert max(c.tilt_deg for c in cams) > 18 and min(c.height for c in cams) < 0.65
    assert Camera.from_dict(cams[7].to_dict()) == cams[7]
    assert all(c.height >= 0.9 for c in sample_cameras(50, "large"))
    only_tof = CameraRanges(sensors=("tof",), shapes=((240, 320),))
    assert {(c.sensor, c.shape) for c in sample_cameras(20, ranges=only_tof)} == {("tof", (240, 320))}


def test_held_out_seeds_are_kept_apart():
    test = sample_cameras(5, held_out=True)
    assert all(is_held_out(c.seed) for c in test) and test[0].seed == HELD_OUT_SEEDS.start
    assert not any(is_held_out(c.seed) for c in sample_cameras(5))
    with pytest.raises(ValueError, match="held-out"):
        sample_camera(3, held_out=True)
    with pytest.raises(ValueError, match="held-out"):
        sample_camera(HELD_OUT_SEEDS.start, held_out=False)
    with pytest.raises(ValueError, match="leave the training range"):
        sample_cameras(10, start=HELD_OUT_SEEDS.start - 5)
    with pytest.raises(ValueError, match="sensors"):
        CameraRanges(sensors=("lidar",))
    with pytest.raises(ValueError, match="max_tilt"):
        CameraRanges(max_tilt=25.0)


# ------------------------------------------------------------------------------------------------ renders

warp = pytest.importorskip("warp")
from wrinkle_jax._src.cloth.labels import grasp_labels  # noqa: E402
from wrinkle_jax._src.cloth.render import render  # noqa: E402
from wrinkle_jax._src.cloth.state import heightfield_state  # noqa: E402

RIDGE = heightfield_state(lambda x, y: 0.002 + 0.03 * np.exp(-0.5 * (x / 0.01) ** 2), size=(0.2, 0.2),
                          grid_shape=(33, 33), scene_id="ridge")


def _back_project(scene):
    h, w = scene.true_depth.shape
    fx, fy, cx, cy = scene.intrinsics
    z = scene.true_depth.astype(np.float64)
    cam = np.stack([(np.arange(w)[None, :] - cx) / fx * z, (np.arange(h)[:, None] - cy) / fy * z, z], -1)
    return cam @ scene.camera_to_world[:3, :3].T + scene.camera_to_world[:3, 3]


def test_renderer_and_labels_agree_under_a_20_degree_tilt():
    flat = render(RIDGE, shape=SHAPE, camera_height=0.7, noise=False)
    tilted = render(RIDGE, shape=SHAPE, camera_height=0.7, noise=False, tilt_deg=20.0, tilt_axis_deg=30.0, aim=True)
    axis = tilted.camera_to_world[:3, 2]
    assert abs(np.degrees(np.arccos(-axis[2])) - 20.0) < 1e-9
    hit = tilted.true_depth > 0
    np.testing.assert_allclose(_back_project(tilted)[hit], tilted.world_points[hit], atol=2e-4)
    table = hit & ~tilted.cloth_mask
    assert np.abs(tilted.world_points[table, 2]).max() < 1e-5 and np.ptp(tilted.true_depth[table]) > 0.1
    grid = grasp_labels(flat).grid                                        # the mesh's labels, camera-free
    cols = np.nonzero(grid.graspable.any(axis=0))[0]
    band = np.abs(grid.x0 + cols * grid.res).max() + grid.res / 2         # the crest's graspable band
    assert 0.005 < band < 0.02
    for s in (flat, tilted):                                             # both views label the same band
        x = np.abs(s.world_points[grasp_labels(s).graspable, 0])
        assert x.size > 5 and x.min() < 0.006 and x.max() <= band  # pixels ~1 cm apart
    with pytest.raises(ValueError, match=r"\[0, 20\]"):
        render(RIDGE, shape=SHAPE, tilt_deg=21.0)


def test_tof_render_puts_flying_pixels_at_the_cloth_edges():
    box = heightfield_state(lambda x, y: np.full_like(x, 0.03), size=(0.16, 0.16), grid_shape=(17, 17),
                            scene_id="plateau")
    kw = dict(shape=SHAPE, camera_height=0.7, tilt_deg=15.0, tilt_axis_deg=100.0, aim=True, seed=4)
    quiet = render(box, noise=dataclasses.replace(BARE, flying_prob=0.0), **kw)
    fly = render(box, noise=dataclasses.replace(BARE, flying_prob=1.0), **kw)
    mixed = np.abs(fly.depth.astype(float) - quiet.depth) > 1e-4
    from scipy import ndimage

    ring = np.ones((3, 3), bool)                                          # 8-neighbours, as the model's jumps
    outline = ndimage.binary_dilation(quiet.cloth_mask, ring) & ~ndimage.binary_erosion(quiet.cloth_mask, ring)
    assert mixed.sum() > 20 and np.all(outline[mixed])


def test_a_sampled_camera_renders():
    cam = dataclasses.replace(sample_camera(4), shape=SHAPE)
    assert cam.sensor == "tof" and cam.tilt_deg > 15
    s = render(RIDGE, **cam.render_kwargs())
    assert isinstance(s.noise, ToFNoise) and s.depth.shape == SHAPE
    assert set(np.unique(s.holes)) <= set(kn.HOLE_NAMES) and (s.depth > 0).mean() > 0.95


def test_the_sample_scenes_take_the_tof_model_too():
    import wrinkle_jax as wj

    s = wj.sample_scene("default", shape=SHAPE, noise=ToFNoise())
    assert (s.depth > 0).mean() > 0.95 and set(np.unique(s.holes)) <= set(kn.HOLE_NAMES)
    assert not np.array_equal(s.depth, wj.sample_scene("default", shape=SHAPE, noise=False).depth)

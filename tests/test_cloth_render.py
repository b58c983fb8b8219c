"""Rendering of cloth states (Warp ray casting) and the Kinect v1 noise model: analytic checks."""
import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("warp")

import wrinkle_jax as wj  # noqa: E402
from wrinkle_jax._src.cloth import noise as kn  # noqa: E402
from wrinkle_jax._src.cloth.cases import paper_cases  # noqa: E402
from wrinkle_jax._src.cloth.render import (  # noqa: E402
    KinectNoise,
    RenderedScene,
    camera_pose,
    pixel_to_world,
    render,
    subdivide_grid,
)
from wrinkle_jax._src.cloth.state import heightfield_state  # noqa: E402

SMALL = (96, 128)
QUIET = KinectNoise(disparity_sigma=0.0, speckle_fraction=0.0, shadows=False, grazing_deg=(89.0, 90.0),
                    round_mm=False)


def _flat(z=0.01, size=(0.2, 0.2)):
    return heightfield_state(lambda x, y: np.full_like(x, z), size=size, grid_shape=(24, 24), scene_id="flat")


def _box_ridge(height=0.05, half_width=0.015):
    """A ridge along y with near-vertical walls (a super-Gaussian profile)."""
    return heightfield_state(lambda x, y: 0.002 + height * np.exp(-np.abs(x / half_width) ** 16),
                             size=(0.24, 0.24), grid_shape=(49, 121), scene_id="box")


def test_subdivision_interpolates_particles_and_keeps_planes():
    rng = np.random.default_rng(0)
    grid = rng.normal(size=(7, 9, 3))
    fine = subdivide_grid(grid, 3)
    assert fine.shape == (19, 25, 3)
    np.testing.assert_allclose(fine[::3, ::3, :2], grid[..., :2], atol=1e-12)
    yy, xx = np.mgrid[0:5, 0:6].astype(float)
    plane = np.stack([xx, yy, 0.3 + 0.1 * xx - 0.2 * yy], -1)
    fp = subdivide_grid(plane, 4)
    np.testing.assert_allclose(fp[..., 2], 0.3 + 0.1 * fp[..., 0] - 0.2 * fp[..., 1], atol=1e-12)


def test_flat_towel_gives_the_analytic_depth():
    s = render(_flat(0.01), shape=SMALL, camera_height=0.75, noise=False)
    assert isinstance(s, RenderedScene)
    assert s.depth.dtype == np.float32 and s.rgb.dtype == np.uint8 and s.rgb.shape == SMALL + (3,)
    # the towel (0.2 m) covers the centre; top-down camera: depth = camera height - z exactly
    np.testing.assert_allclose(s.true_depth[s.cloth_mask], 0.74, atol=2e-6)
    np.testing.assert_allclose(s.true_depth[~s.cloth_mask], 0.75, atol=2e-6)
    # its footprint in pixels: 0.2 m at 0.74 m with fx = 105 px
    fx = s.intrinsics.fx
    cols = np.nonzero(s.cloth_mask[SMALL[0] // 2])[0]
    assert abs((cols[-1] - cols[0] + 1) - 0.2 * fx / 0.74) <= 2
    # quantised disparity only: within half a disparity step of the analytic depth
    q = render(_flat(0.01), shape=SMALL, noise=QUIET)
    step = QUIET.depth_step(0.74, fx_native=525.0)
    err = np.abs(q.depth[q.cloth_mask] - 0.74)
    assert err.max() <= step / 2 + 1e-6 and step > 1e-3
    # and with whole millimetres on top
    mm = render(_flat(0.01), shape=SMALL, noise=dataclasses.replace(QUIET, round_mm=True))
    assert np.abs(mm.depth[mm.cloth_mask] - 0.74).max() <= step / 2 + 0.5e-3 + 1e-6
    np.testing.assert_allclose(mm.depth * 1000, np.round(mm.depth * 1000), atol=1e-3)


def test_camera_frame_is_opencv_and_pixel_to_world():
    st = heightfield_state(lambda x, y: 0.002 + 0.03 * np.exp(-((x - 0.06) ** 2 + (y - 0.04) ** 2) / (2 * 0.01 ** 2)),
                           size=(0.3, 0.3), grid_shape=(61, 61))
    s = render(st, shape=SMALL, noise=False)
    r, c = np.unravel_index(np.argmin(np.where(s.cloth_mask, s.true_depth, np.inf)), SMALL)
    fx, fy, cx, cy = s.intrinsics
    # world +x is image right, world +y is image up
    assert abs(c - (cx + 0.06 * fx / s.true_depth[r, c])) <= 1.5
    assert abs(r - (cy - 0.04 * fy / s.true_depth[r, c])) <= 1.5
    x, y, z = pixel_to_world(s, (r, c))
    assert abs(x - 0.06) < 0.004 and abs(y - 0.04) < 0.004 and abs(z - 0.032) < 0.003
    # world points agree with the depth through the pose
    pose = s.camera_to_world
    p_cam = np.array([(c - cx) / fx, (r - cy) / fy, 1.0]) * s.true_depth[r, c]
    np.testing.assert_allclose(pose[:3, :3] @ p_cam + pose[:3, 3], (x, y, z), atol=1e-5)


def test_tilted_camera_still_sees_the_table_at_z0():
    s = render(_flat(0.01), shape=SMALL, noise=False, tilt_deg=5.0, seed=3)
    rot = s.camera_to_world[:3, :3]
    assert abs(math.degrees(math.acos(-rot[2, 2])) - 5.0) < 1e-6
    table = ~s.cloth_mask
    np.testing.assert_allclose(s.world_points[table][:, 2], 0.0, atol=1e-5)
    np.testing.assert_allclose(s.world_points[s.cloth_mask][:, 2], 0.01, atol=1e-5)
    assert np.ptp(s.true_depth[table]) > 0.05  # the table plane is tilted in the image
    assert not np.allclose(camera_pose(0.75, 5.0, seed=3), camera_pose(0.75, 5.0, seed=4))


def _profile_shadowed(x, z, profile, b, cam):
    """2-D truth for a ridge along y: the segment from (x, z) to the projector (b, cam) dips below the
    profile somewhere (the projector is at y = 0, and the ridge does not change along y)."""
    xs = np.linspace(-0.12, 0.12, 24001)
    zs = profile(xs)
    out = np.zeros(x.shape, bool)
    for k, (x0, z0) in enumerate(zip(x, z)):
        sel = (xs > x0 + 5e-4) & (xs < b)
        line = z0 + (xs[sel] - x0) * (cam - z0) / (b - x0)
        out[k] = np.any(line < zs[sel] - 2e-4)
    return out


def test_projector_shadows_fall_on_the_side_the_baseline_predicts():
    h, hw, cam = 0.08, 0.012, 0.75
    noise = dataclasses.replace(QUIET, shadows=True)
    s = render(_box_ridge(h, hw), shape=(192, 256), camera_height=cam, noise=noise)
    shadow = s.holes == kn.HOLE_SHADOW
    assert shadow.sum() > 0 and np.all(s.depth[shadow] == 0)
    rows = slice(70, 122)  # away from the ridge's ends
    pts = s.world_points[rows].reshape(-1, 3)
    sh = shadow[rows].ravel()
    # projector at +x (baseline 7.5 cm): the shadow lies left of the ridge (-x)
    assert np.all(pts[sh, 0] < -hw + 0.002) and sh.sum() >= 2 * 52
    # and it is where the 2-D geometry of the profile puts it
    near = np.abs(pts[:, 0] + hw) < 0.02
    truth = _profile_shadowed(pts[near, 0], pts[near, 2],
                              lambda x: 0.002 + h * np.exp(-np.abs(x / hw) ** 16), noise.baseline, cam)
    assert truth.sum() >= 2 * 52
    assert (truth != sh[near]).sum() <= 0.1 * truth.sum(), ((truth != sh[near]).sum(), truth.sum())
    # a plain render has none
    assert not np.any(render(_box_ridge(h, hw), shape=(192, 256), noise=False).holes)


def test_noise_std_grows_with_the_square_of_depth():
    noise = KinectNoise(speckle_fraction=0.0, shadows=False, round_mm=False, correlation_px=0.0,
                        grazing_deg=(89.0, 90.0))
    stds = {}
    for cam in (0.6, 1.2):
        s = render(_flat(0.002, size=(0.05, 0.05)), shape=SMALL, camera_height=cam, noise=noise, seed=1)
        table = ~s.cloth_mask & (s.depth > 0)
        err = (s.depth - s.true_depth)[table]
        expected = math.hypot(noise.depth_sigma(cam), noise.depth_step(cam) / math.sqrt(12))
        assert abs(err.std() / expected - 1) < 0.1, (cam, err.std(), expected)
        assert abs(err.mean()) < 0.2 * expected
        stds[cam] = err.std()
    assert abs(stds[1.2] / stds[0.6] - 4.0) < 0.5


def test_default_noise_has_holes_of_each_kind_and_is_seeded():
    st = _box_ridge()
    a = render(st, shape=(192, 256), seed=0)
    b = render(st, shape=(192, 256), seed=0)
    c = render(st, shape=(192, 256), seed=1)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.depth, c.depth)
    kinds = set(np.unique(a.holes))
    assert {kn.HOLE_NONE, kn.HOLE_SPECKLE, kn.HOLE_SHADOW, kn.HOLE_GRAZING} <= kinds
    assert np.all((a.depth == 0) == (a.holes != kn.HOLE_NONE))
    assert 0.002 < (a.holes == kn.HOLE_SPECKLE).mean() < 0.005
    # grazing holes sit on the steep walls
    n_up = a.normals[..., 2]
    assert np.nanmedian(n_up[a.holes == kn.HOLE_GRAZING]) < 0.5


def test_rgb_segmentation_finds_the_towel():
    st = paper_cases(grid_shape=(48, 48))["center_wrinkle"]
    s = render(st, shape=(120, 160), seed=0)
    m = wj.segment_cloth_rgb(s.rgb)
    iou = (m & s.cloth_mask).sum() / (m | s.cloth_mask).sum()
    assert iou > 0.9, iou
    # there is work to do: texture and shading spread the towel's colours
    towel = s.rgb[s.cloth_mask].astype(float)
    assert towel.std(axis=0).max() > 4.0


def test_bad_inputs_are_rejected_with_clear_errors():
    st = _flat()
    with pytest.raises(TypeError, match="ClothState"):
        render(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="shape"):
        render(st, shape=(4, 640))
    with pytest.raises(ValueError, match="camera_height"):
        render(st, camera_height=10.0)
    with pytest.raises(TypeError, match="noise"):
        render(st, noise="kinect")
    with pytest.raises(ValueError, match="subdivision"):
        render(st, subdivision=0)
    with pytest.raises(ValueError, match="disparity_sigma"):
        KinectNoise(disparity_sigma=-1.0)
    with pytest.raises(ValueError, match="camera"):
        render(heightfield_state(lambda x, y: 0.0 * x + 0.72), camera_height=0.75)
    s = render(st, shape=SMALL, noise=False)
    with pytest.raises(ValueError, match="outside"):
        pixel_to_world(s, (500, 3))


def test_kinect_model_hole_causes_and_sampled_pixels():
    # The shared model on a hand-made frame: a flank turned away from the projector (p = 1 at 80 degrees
    # with the sample scenes' 50-70 degree ramp), grazing pixels (smootherstep((80 - 70) / 15) = 0.79),
    # a projector shadow, and pixels outside `sampled` that draw no chance holes.
    h, w = 64, 80
    z = np.full((h, w), 0.75)
    cos = np.ones((h, w))
    cos[:, :40] = math.cos(math.radians(80.0))
    away = np.zeros((h, w), bool)
    away[:32] = True
    shadow = np.zeros((h, w), bool)
    shadow[60:] = True
    view = kn.SensorView(z, cos, cos, shadow, away)
    intr = (525 * w / 640, 525 * h / 480, w / 2 - 0.5, h / 2 - 0.5)
    model = dataclasses.replace(kn.SAMPLE_SCENE_NOISE, speckle_blobs=(0, 0))
    depth, holes = kn.apply_kinect_noise(view, intr, model, np.random.default_rng(0))
    assert np.all((depth == 0) == (holes != kn.HOLE_NONE))
    assert np.all(holes[:32, :40] == kn.HOLE_SHADOW) and np.all(holes[60:] == kn.HOLE_SHADOW)
    assert np.all(holes[:60, 40:] == kn.HOLE_NONE)
    assert 0.72 < (holes[32:60, :40] == kn.HOLE_GRAZING).mean() < 0.86
    assert set(np.unique(holes[32:60, :40])) == {kn.HOLE_NONE, kn.HOLE_GRAZING}
    sel = np.zeros((h, w), bool)
    sel[:, 20:] = True
    _, some = kn.apply_kinect_noise(dataclasses.replace(view, sampled=sel), intr, model, np.random.default_rng(0))
    assert not some[:60, :20].any() and np.all(some[60:] == kn.HOLE_SHADOW)
    assert (some[32:60, 20:40] == kn.HOLE_GRAZING).mean() > 0.6

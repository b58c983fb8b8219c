"""select_grasp on a batch [N, H, W]: per-frame results equal to the single-frame calls, on every backend."""
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

import wrinkle_jax as wj
from wrinkle_jax._src import grasp_batch, strategies

SHAPE = (60, 80)
WIN = 9


@pytest.fixture(scope="module")
def batch():
    """Three frames in float metres: holes as 0, holes as NaN, and a frame farther away (so its hand reach
    in pixels differs from the others')."""
    scs = [wj.sample_scene(n, seed=s, shape=SHAPE) for n, s in (("default", 0), ("default", 1), ("two_layers", 0))]
    depth = np.stack([sc.depth for sc in scs]).astype(np.float32) / 1000
    depth[0, 10:16, 30:50] = 0
    depth[1, 20:26, 5:70] = np.nan
    depth[2] *= 1.4
    return depth, np.stack([sc.rgb for sc in scs]), scs[0].intrinsics


def assert_same_result(one, many):
    assert one.to_dict() == many.to_dict()
    assert set(one.maps) == set(many.maps)
    for k, m in one.maps.items():
        assert m.dtype == many.maps[k].dtype, k
        np.testing.assert_array_equal(m, many.maps[k], err_msg=k)


CASES = [(be, s, {}) for be in ("numpy", "jax", "warp") for s in ("graspability", "wrinkledness")] + [
    ("warp", "reweighted", dict(stride=2)),
    ("warp", "volume", dict(top_k=3)),
    ("jax", "highest", {}),
    ("warp", "centroid", {}),  # maps frame by frame after the batched scene
]


# The batch's maps equal the single-frame calls' bit for bit in the programs XLA:CPU builds with its MLIR
# fusion emitters, its default and what users run. tests/conftest.py turns them off for the suite's
# compile time, and under the elemental emitters a batched float32 graspability or volume map can differ
# from the single frame's in the last bit (the batched program is another program). Under that setting
# the check runs in one child pytest with the emitters on (the session's other flags kept), not here.
_FUSION_EMITTERS_OFF = "--xla_cpu_use_fusion_emitters=false" in os.environ.get("XLA_FLAGS", "")


@pytest.mark.skipif(_FUSION_EMITTERS_OFF, reason="run with XLA's fusion emitters by "
                    "test_each_frame_is_its_single_frame_call_under_the_default_xla_emitters")
@pytest.mark.parametrize("backend,strategy,kw", CASES, ids=[f"{b}-{s}" for b, s, _ in CASES])
def test_each_frame_of_a_batch_is_its_single_frame_call(batch, backend, strategy, kw):
    depth, rgb, intr = batch
    kw = dict(intrinsics=intr, window=WIN, strategy=strategy, backend=backend, **kw)
    many = wj.select_grasp(depth, rgb=rgb, **kw)
    assert isinstance(many, list) and len(many) == len(depth)
    for i, got in enumerate(many):
        one = wj.select_grasp(depth[i], rgb=rgb[i], **kw)
        assert isinstance(one, wj.GraspResult)
        assert_same_result(one, got)


@pytest.mark.skipif(not _FUSION_EMITTERS_OFF, reason="the check runs in this process")
def test_each_frame_is_its_single_frame_call_under_the_default_xla_emitters():
    flags = os.environ["XLA_FLAGS"].replace("--xla_cpu_use_fusion_emitters=false", "--xla_cpu_use_fusion_emitters=true")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k",
                        "test_each_frame_of_a_batch_is_its_single_frame_call"], env=dict(os.environ, XLA_FLAGS=flags),
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert f"{len(CASES)} passed" in r.stdout, r.stdout[-3000:]


def test_a_mask_for_every_frame_or_one_for_all(batch):
    depth, _, intr = batch
    masks = np.isfinite(depth) & (depth > 0)
    masks[:, :, :20] = False
    kw = dict(intrinsics=intr, window=WIN, strategy="wrinkledness", backend="jax")
    per_frame = wj.select_grasp(depth, mask=masks, **kw)
    shared = wj.select_grasp(depth, mask=masks[0], **kw)
    for i in range(len(depth)):
        assert_same_result(wj.select_grasp(depth[i], mask=masks[i], **kw), per_frame[i])
        assert_same_result(wj.select_grasp(depth[i], mask=masks[0], **kw), shared[i])
        assert not shared[i].maps["score"][:, :20][np.isfinite(shared[i].maps["score"][:, :20])].size


@pytest.mark.parametrize("backend", ["numpy", "jax", "warp"])
def test_a_frame_with_no_cloth_gives_the_single_frame_error_naming_the_frame(batch, backend):
    depth, _, intr = batch
    masks = np.ones(depth.shape, bool)
    masks[1] = False
    kw = dict(intrinsics=intr, window=WIN, backend=backend)
    with pytest.raises(ValueError) as single:
        wj.select_grasp(depth[1], mask=masks[1], **kw)
    with pytest.raises(ValueError, match="frame 1 of the batch of 3") as batched:
        wj.select_grasp(depth, mask=masks, **kw)
    assert str(single.value) in str(batched.value)
    flat = np.full(SHAPE, 0.8, np.float32)  # a bare table: the segmentation finds no cloth
    with pytest.raises(ValueError, match="frame 1 of the batch of 2: the cloth mask is empty"):
        wj.select_grasp(np.stack([depth[0], flat]), **kw)


def test_the_batch_runs_as_one_device_call(batch, monkeypatch):
    depth, rgb, intr = batch
    calls = {"scene": [], "graspability": []}
    scene, grasp_of = grasp_batch.device_scene, strategies.graspability_of

    def spy_scene(frame, *a, **k):
        calls["scene"].append(frame.shape)
        return scene(frame, *a, **k)

    def spy_grasp(frame, *a, **k):
        calls["graspability"].append(frame.shape)
        return grasp_of(frame, *a, **k)

    monkeypatch.setattr(grasp_batch, "device_scene", spy_scene)
    monkeypatch.setattr(strategies, "graspability_of", spy_grasp)
    wj.select_grasp(depth, rgb=rgb, intrinsics=intr, window=WIN, backend="jax")
    # One scene call for the batch; the two frames at one depth share one map call, the farther frame (another
    # hand reach in pixels, so another disk) takes its own.
    assert calls == {"scene": [depth.shape], "graspability": [(2,) + SHAPE, SHAPE]}


def test_batch_shapes_are_told_apart(batch):
    depth, rgb, intr = batch
    with pytest.raises(ValueError, match="pass points="):
        wj.select_grasp(np.full((9, 12, 3), 0.7, np.float32))  # [H, W, 3] as depth: a point cloud
    with pytest.raises(ValueError, match=r"rgb must be \[N, H, W, 3\]"):
        wj.select_grasp(depth, rgb=rgb[0], intrinsics=intr)  # one colour image for a batch
    with pytest.raises(ValueError, match="rgb must have the depth's size"):
        wj.select_grasp(depth, rgb=rgb[:2], intrinsics=intr)
    with pytest.raises(ValueError, match="mask must be"):
        wj.select_grasp(depth, mask=np.ones((2,) + SHAPE, bool), intrinsics=intr)


def test_a_batch_of_point_clouds_is_a_batch_of_frames(batch):
    from wrinkle_jax._src.reference.camera import depth_to_points

    depth, _, intr = batch
    d = np.where(np.isfinite(depth[:2]), depth[:2], 0)
    clouds = np.stack([np.where((z > 0)[..., None], depth_to_points(z, z > 0, intr), np.nan) for z in d])
    kw = dict(window=WIN, strategy="wrinkledness", backend="numpy")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the intrinsics come from the clouds: no assumed-Kinect warning
        many = wj.select_grasp(points=clouds, **kw)
    assert len(many) == 2
    for i in range(2):
        assert_same_result(wj.select_grasp(depth=clouds[i][..., 2], intrinsics=many[i].intrinsics, **kw), many[i])


def test_the_scenes_radix_select_median_is_jnp_nanmedian():
    import jax
    import jax.numpy as jnp

    from wrinkle_jax._src.jax_impl.order import nanmedian

    rng = np.random.default_rng(0)
    xs = []
    for t in range(24):  # one shape (one compile): odd and even counts, ties, holes, inf, negatives, all NaN
        x = (rng.normal(size=301) * 10.0 ** rng.uniform(-4, 3)).astype(np.float32)
        x = np.round(x, 1) if t % 3 == 0 else x
        x[rng.random(x.size) < rng.uniform(0, 0.9)] = np.nan
        x[rng.random(x.size) < (0.05 if t % 4 == 0 else 0)] = np.inf
        xs.append(np.full_like(x, np.nan) if t == 5 else x)
    xs = np.stack(xs)
    got = np.asarray(jax.jit(jax.vmap(nanmedian))(xs))
    want = np.asarray(jax.jit(jax.vmap(jnp.nanmedian))(xs))
    np.testing.assert_array_equal(got, want)
    assert np.isnan(got[5]) and np.isfinite(got).sum() == len(xs) - 1

"""Where backend="warp" of select_grasp runs its kernels: `dispatch.warp_placement` decides once (JAX's
default device where it is a GPU that Warp sees, else Warp's CPU through NumPy arrays), and both
placements give the same grasp. CI has no GPU: the JAX-array path is forced on the CPU through the
internal `_warp_placement` keyword; the CUDA test is skipped without CUDA."""
import jax
import numpy as np
import pytest

wp = pytest.importorskip("warp")

import wrinkle_jax as wj  # noqa: E402
from wrinkle_jax._src import api  # noqa: E402
from wrinkle_jax._src.dispatch import warp_arrays, warp_placement  # noqa: E402
from wrinkle_jax._src.ext_concavity import DEFAULT_CONCAVITY_SCALE  # noqa: E402
from wrinkle_jax._src.frame import make_frame  # noqa: E402
from wrinkle_jax._src.grasp import grasp_context  # noqa: E402
from wrinkle_jax.kernels import concavity as kconcavity  # noqa: E402
from wrinkle_jax.kernels import entropy as kentropy  # noqa: E402

OPTS = dict(window=9, bins=16)


@pytest.fixture(scope="module")
def scene():
    return wj.sample_scene("default", seed=0, shape=(120, 160))


def _options(**kw):
    base = dict(window=9, bins=16, voting="hard", joint=True, stride=1, polar_cap=None, normal_method="gradient",
                normal_window=9, weights=None, reach=0.03, concavity_sigma=None, concavity_scale=DEFAULT_CONCAVITY_SCALE,
                continuity=None)
    return dict(base, **kw)


def test_placement_follows_the_jax_default_backend():
    assert warp_placement("cpu") == "numpy"
    assert warp_placement("cpu", cuda=True) == "numpy"  # JAX on the CPU: Warp's threaded CPU kernels
    assert warp_placement("gpu", cuda=True) == "jax"
    assert warp_placement("gpu", cuda=False) == "numpy"  # a GPU JAX but no CUDA for Warp
    assert warp_placement("tpu") == "numpy"


def test_placement_of_this_machine():
    want = "jax" if jax.default_backend() == "gpu" and wp.is_cuda_available() else "numpy"
    assert warp_placement() == want


def test_warp_arrays_kinds():
    a = np.arange(6.0).reshape(2, 3)
    j, none = warp_arrays("jax", a, None)
    assert isinstance(j, jax.Array) and none is None
    np.testing.assert_array_equal(np.asarray(j), a)
    (n,) = warp_arrays("numpy", j)
    assert isinstance(n, np.ndarray) and not isinstance(n, jax.Array)
    with pytest.raises(ValueError, match="placement must be 'jax' or 'numpy'"):
        warp_arrays("cuda", a)


def test_context_moves_the_frame_by_placement(scene):
    frame = make_frame(scene.depth, intrinsics=scene.intrinsics)
    for placement, kind in (("jax", jax.Array), ("numpy", np.ndarray)):
        ctx = grasp_context(frame, scene.rgb, None, "warp", _options(), placement)
        f = ctx.backend_frame
        assert isinstance(f.depth, kind) and isinstance(f.mask, kind), placement
        if placement == "numpy":
            assert not isinstance(f.depth, jax.Array)


def _calls(fn):
    info = fn.cache_info()
    return info.hits + info.misses


@pytest.mark.parametrize("strategy", ["graspability", "wrinkledness", "reweighted"])
def test_select_grasp_same_pixel_on_both_placements(scene, strategy):
    # float32 metres: both paths then read the same depth. From uint16 millimetres, XLA's division by 1000
    # can land one float32 ulp from NumPy's, which the curvature (a second derivative) turns into ~3e-5
    # relative (the batch test below takes the millimetres and compares pixels).
    depth = scene.depth.astype(np.float32) / np.float32(1000.0)
    kw = dict(rgb=scene.rgb, intrinsics=scene.intrinsics, backend="warp", strategy=strategy, **OPTS)
    before = (_calls(kentropy._jax_fn), _calls(kconcavity._curvature_jax_fn))
    on_numpy = wj.select_grasp(depth, _warp_placement="numpy", **kw)
    # The NumPy placement launches the kernels directly: their JAX-callable factories are not touched.
    assert (_calls(kentropy._jax_fn), _calls(kconcavity._curvature_jax_fn)) == before
    on_jax = wj.select_grasp(depth, _warp_placement="jax", **kw)
    assert _calls(kentropy._jax_fn) > before[0]  # the entropy ran through its JAX path
    if strategy != "wrinkledness":
        assert _calls(kconcavity._curvature_jax_fn) > before[1]
    assert on_jax.pixel == on_numpy.pixel
    assert [c.pixel for c in on_jax.candidates] == [c.pixel for c in on_numpy.candidates]
    np.testing.assert_allclose(on_jax.score, on_numpy.score, rtol=1e-6)
    for name, m in on_numpy.maps.items():
        assert isinstance(on_jax.maps[name], np.ndarray) and not isinstance(on_jax.maps[name], jax.Array), name
        np.testing.assert_allclose(on_jax.maps[name], m, rtol=1e-6, atol=1e-7, equal_nan=True, err_msg=name)


def test_select_grasp_default_placement_is_this_machines(scene):
    kw = dict(rgb=scene.rgb, intrinsics=scene.intrinsics, backend="warp", strategy="wrinkledness", **OPTS)
    assert wj.select_grasp(scene.depth, **kw).pixel == wj.select_grasp(scene.depth, _warp_placement=warp_placement(),
                                                                        **kw).pixel


def test_batch_same_pixels_on_both_placements(scene):
    other = wj.sample_scene("center_wrinkle", seed=1, shape=(120, 160))
    depth = np.stack([scene.depth, other.depth])
    rgb = np.stack([scene.rgb, other.rgb])
    kw = dict(rgb=rgb, intrinsics=scene.intrinsics, backend="warp", **OPTS)
    on_numpy = wj.select_grasp(depth, _warp_placement="numpy", **kw)
    on_jax = wj.select_grasp(depth, _warp_placement="jax", **kw)
    assert [r.pixel for r in on_jax] == [r.pixel for r in on_numpy]
    np.testing.assert_allclose([r.score for r in on_jax], [r.score for r in on_numpy], rtol=1e-4)  # see above


def test_graspability_jax_input_equals_numpy_input(scene):
    """JAX depth to graspability(backend="warp") takes the same placement as NumPy depth (the frame's depth
    is moved by warp_arrays, not converted by hand)."""
    mask = scene.depth > 0
    g_np = wj.graspability(scene.depth, intrinsics=scene.intrinsics, mask=mask, backend="warp", **OPTS)
    g_jx = wj.graspability(jax.numpy.asarray(scene.depth), intrinsics=scene.intrinsics, mask=mask, backend="warp",
                           **OPTS)
    for a, b in zip(g_jx, g_np):
        assert isinstance(a, np.ndarray)
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, equal_nan=True)


@pytest.mark.skipif(not (jax.default_backend() == "gpu" and wp.is_cuda_available()),
                    reason="needs a CUDA GPU seen by both JAX and Warp")
def test_kernels_receive_device_arrays_on_a_gpu(scene):
    frame = make_frame(scene.depth, intrinsics=scene.intrinsics)
    ctx = grasp_context(frame, scene.rgb, None, "warp", _options(), warp_placement())
    assert ctx.placement == "jax"
    f = ctx.backend_frame
    assert {d.platform for d in f.depth.devices()} == {"gpu"}
    entropy = api.wrinkledness_of(f, ctx.nopts, ctx.eopts)  # before select_grasp's conversion to NumPy
    assert isinstance(entropy, jax.Array) and {d.platform for d in entropy.devices()} == {"gpu"}
    r = wj.select_grasp(scene.depth, rgb=scene.rgb, intrinsics=scene.intrinsics, backend="warp", **OPTS)
    assert r.params["backend"] == "warp" and isinstance(r.maps["graspability"], np.ndarray)

"""Where backend="warp" of select_grasp runs its kernels: `dispatch.warp_placement` decides once (JAX's
default device where it is a GPU that Warp sees, else Warp's CPU through NumPy arrays), and both
placements give the same grasp. CI has no GPU: the JAX-array path is forced on the CPU through the
internal `_warp_placement` keyword; the CUDA test is skipped without CUDA."""
import functools

import jax
import numpy as np
import pytest

wp = pytest.importorskip("warp")

import wrinkle_jax as wj  # noqa: E402
from wrinkle_jax._src import api  # noqa: E402
from wrinkle_jax._src.dispatch import warp_inputs, warp_placement  # noqa: E402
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


def test_warp_inputs_placed_whatever_they_are():
    """follow=False (select_grasp, graspability): the placement alone decides where the arrays go."""
    a = np.arange(6.0).reshape(2, 3)
    (j, none), back = warp_inputs("jax", a, None, follow=False)
    assert isinstance(j, jax.Array) and none is None
    np.testing.assert_array_equal(np.asarray(j), a)
    assert _host(back(j))
    (n,), back = warp_inputs("numpy", j, follow=False)  # a JAX array goes to Warp's CPU as NumPy
    assert isinstance(n, np.ndarray) and not isinstance(n, jax.Array) and back(n) is n
    (j2, n2), _ = warp_inputs("jax", j, a, follow=False)  # one JAX input moves the others all the same
    assert isinstance(j2, jax.Array) and isinstance(n2, jax.Array)
    with pytest.raises(ValueError, match="placement must be 'jax' or 'numpy'"):
        warp_inputs("cuda", a, follow=False)


def test_context_moves_the_frame_by_placement(scene):
    frame = make_frame(scene.depth, intrinsics=scene.intrinsics)
    for placement, kind in (("jax", jax.Array), ("numpy", np.ndarray)):
        ctx = grasp_context(frame, scene.rgb, None, "warp", _options(), placement)
        f = ctx.backend_frame
        assert isinstance(f.depth, kind) and isinstance(f.mask, kind), placement
        if placement == "numpy":
            assert not isinstance(f.depth, jax.Array)
        else:
            assert f.mask is ctx.device[2]  # the scene program's mask, not a second upload of the host copy
        np.testing.assert_array_equal(np.asarray(f.mask), ctx.frame.mask)


def test_context_keeps_the_scene_arrays_on_the_device(scene):
    """The JAX backend's frame is the scene program's own depth, validity and mask (nothing uploaded twice),
    equal to the host copies the result reports."""
    frame = make_frame(scene.depth, intrinsics=scene.intrinsics)
    ctx = grasp_context(frame, scene.rgb, None, "jax", _options())
    f = ctx.backend_frame
    assert all(a is b for a, b in zip((f.z, f.valid, f.mask), ctx.device))
    for dev, host in zip(ctx.device, (ctx.frame.z, ctx.frame.valid, ctx.frame.mask)):
        assert isinstance(dev, jax.Array)
        np.testing.assert_array_equal(np.asarray(dev), host)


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
    is moved by warp_inputs, not converted by hand)."""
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


def test_eager_jax_path_compiles_once_per_shape(scene, caplog):
    """The kernels' JAX functions are jitted where they are made: a second eager select_grasp on device
    arrays compiles nothing. Before, every eager call traced and compiled each kernel's ffi_call again
    (about 10 ms a kernel on this CPU; on an H200 it made the GPU placement slower than the host's)."""
    import logging

    run = lambda: wj.select_grasp(scene.depth, rgb=scene.rgb, intrinsics=scene.intrinsics, backend="warp",
                                  _warp_placement="jax", **OPTS)
    first = run()
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        caplog.clear()
        second = run()
    compiled = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling")]
    assert compiled == [], compiled
    assert second.pixel == first.pixel


# ------------------------------------------------------------------ every public backend="warp" function
# Each follows warp_placement() as select_grasp does: NumPy input on a GPU machine runs on JAX's default
# device and comes back as NumPy; JAX input runs where it lives. On this CPU both placements are forced
# with the internal `_warp_placement` keyword and run the same Warp launches.

_R, _C = np.mgrid[:40, :48]
WAVY = (0.7 + 0.012 * np.sin(2 * np.pi * _C / 7) + 0.008 * np.cos(2 * np.pi * _R / 5)).astype(np.float32)
WAVY[5:8, 30:34] = 0.0  # a hole
K = (60.0, 60.0, 23.5, 19.5)
SMALL = dict(window=9, bins=8)
MS = dict(windows=(5, 9), bins=8)


@functools.cache
def _inputs():
    """NumPy inputs of the array-taking functions, from the Warp backend on the NumPy placement."""
    wp_ = dict(backend="warp", _warp_placement="numpy")
    normals = wj.estimate_normals(WAVY, intrinsics=K, **wp_)
    inc, az = wj.normal_angles(normals, **wp_)
    ms = wj.multiscale_wrinkledness(WAVY, intrinsics=K, **MS, **wp_)
    return dict(depth=(WAVY,), depth_mm=((WAVY * 1000).astype(np.uint16),), batch=(np.stack([WAVY, WAVY[::-1]]),),
                normals=(normals,), angles=(inc, az, WAVY > 0.7),
                curvature=(wj.concavity(WAVY, intrinsics=K, sigma=2.0, **wp_),), maps=(ms.maps,),
                descriptors=(wj.angle_descriptors(inc, az, window=5, **wp_),), bounds=ms.bounds)


MASK = WAVY > 0.69
# name: (inputs key, call(*arrays, **kw), tolerance row of tests/tolerances.py for the CUDA comparison)
CASES = {
    "estimate_normals": ("depth", lambda d, **k: wj.estimate_normals(d, intrinsics=K, **k), "normals"),
    "normal_angles": ("normals", lambda n, **k: wj.normal_angles(n, **k), "angles"),
    "angle_entropy": ("angles", lambda i, a, m, **k: wj.angle_entropy(i, a, valid=m, **SMALL, **k), "entropy"),
    "wrinkledness": ("depth", lambda d, **k: wj.wrinkledness(d, intrinsics=K, mask=MASK, **SMALL, **k), "entropy"),
    "wrinkledness_uint16": ("depth_mm", lambda d, **k: wj.wrinkledness(d, intrinsics=K, **SMALL, **k), "entropy"),
    "wrinkledness_batch": ("batch", lambda d, **k: wj.wrinkledness(d, intrinsics=K, **SMALL, **k), "entropy"),
    "concavity": ("depth", lambda d, **k: wj.concavity(d, intrinsics=K, mask=MASK, sigma=2.0, **k), "curvature"),
    "concavity_weight": ("curvature", lambda c, **k: wj.concavity_weight(c, **k), "grasp"),
    "multiscale_wrinkledness": ("depth", lambda d, **k: wj.multiscale_wrinkledness(d, intrinsics=K, mask=MASK, **MS,
                                                                                   **k).maps, "entropy"),
    "combine_scales": ("maps", lambda s, **k: wj.combine_scales(s, bounds=_inputs()["bounds"], **k), "grasp"),
    "continuous_wrinkledness": ("depth", lambda d, **k: wj.continuous_wrinkledness(d, intrinsics=K, mask=MASK,
                                                                                   **SMALL, **k), "entropy"),
    "reweighted_wrinkledness": ("depth", lambda d, **k: wj.reweighted_wrinkledness(d, intrinsics=K, mask=MASK,
                                                                                   **SMALL, **k), "entropy"),
    "angle_descriptors": ("angles", lambda i, a, m, **k: wj.angle_descriptors(i, a, valid=m, window=5, **k),
                          "descriptors"),
    "depth_descriptors": ("depth", lambda d, **k: wj.depth_descriptors(d, intrinsics=K, mask=MASK, window=5, **k),
                          "descriptors"),
    "descriptor_entropy": ("descriptors", lambda d, **k: wj.descriptor_entropy(d, cells=2, **k), "entropy"),
}


def _jax_path_calls():
    """Calls of the kernels' JAX-callable factories (each JAX-path launch asks its factory once)."""
    from wrinkle_jax.kernels import angles, concavity, continuity, descriptors, entropy, multiscale, normals, pipeline

    fns = [getattr(m, n) for m in (angles, concavity, continuity, descriptors, entropy, multiscale, normals, pipeline)
           for n in dir(m) if n.endswith("_jax_fn") and hasattr(getattr(m, n), "cache_info")]
    return sum(_calls(f) for f in fns)


def _parts(out):
    return out if isinstance(out, tuple) else (out,)


def _host(a):
    return isinstance(a, np.ndarray) and not isinstance(a, jax.Array)


@pytest.mark.parametrize("name", CASES)
def test_numpy_input_same_on_both_placements_and_stays_numpy(name):
    key, call, _ = CASES[name]
    arrays = _inputs()[key]
    before = _jax_path_calls()
    on_numpy = _parts(call(*arrays, backend="warp", _warp_placement="numpy"))
    assert _jax_path_calls() == before, "the NumPy placement launched through the JAX path"
    on_jax = _parts(call(*arrays, backend="warp", _warp_placement="jax"))
    assert _jax_path_calls() > before, "the JAX placement did not run the kernels' JAX path"
    assert len(on_jax) == len(on_numpy)
    for a, b in zip(on_jax, on_numpy):
        assert _host(a) and _host(b), (type(a), type(b))
        assert a.dtype == b.dtype and a.shape == b.shape and a.flags.writeable  # a: moved back to the host
        assert np.isfinite(b).any()
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, equal_nan=True)


@pytest.mark.parametrize("name", ["angle_entropy", "wrinkledness", "concavity_weight", "depth_descriptors"])
def test_jax_input_stays_jax_on_both_placements(name):
    key, call, _ = CASES[name]
    arrays = _inputs()[key]
    want = _parts(call(*arrays, backend="warp", _warp_placement="numpy"))
    for placement in ("numpy", "jax"):
        got = _parts(call(*[jax.numpy.asarray(a) for a in arrays], backend="warp", _warp_placement=placement))
        for a, b in zip(got, want):
            assert isinstance(a, jax.Array), (placement, type(a))
            np.testing.assert_allclose(np.asarray(a), b, rtol=1e-6, atol=1e-7, equal_nan=True)


def test_jax_input_keeps_its_gradient_and_jit():
    """A JAX depth runs the kernels' JAX path on either placement: jit and grad as before."""
    depth = jax.numpy.asarray(WAVY.astype(np.float64))

    def total(d, placement):
        return wj.wrinkledness(d, intrinsics=K, voting="soft", backend="warp", _warp_placement=placement,
                               **SMALL).sum()

    g_numpy = jax.grad(total)(depth, "numpy")
    g_jax = jax.jit(jax.grad(total), static_argnums=1)(depth, "jax")
    assert isinstance(g_jax, jax.Array) and bool(jax.numpy.any(g_jax != 0))
    np.testing.assert_allclose(np.asarray(g_jax), np.asarray(g_numpy), rtol=1e-9, atol=1e-12)


def test_float64_without_x64_is_computed_as_float32_on_the_device():
    """JAX without x64 narrows float64 on the way to the device (as the "jax" backend and select_grasp do):
    the kernels run there on the float32 depth and the map comes back as float64 NumPy, no warning."""
    import warnings

    depth = WAVY.astype(np.float64)
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    try:
        want = wj.wrinkledness(depth.astype(np.float32), intrinsics=K, backend="warp", _warp_placement="jax", **SMALL)
        before = _jax_path_calls()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            got = wj.wrinkledness(depth, intrinsics=K, backend="warp", _warp_placement="jax", **SMALL)
        assert _jax_path_calls() > before
    finally:
        jax.config.update("jax_enable_x64", old)
    assert _host(got) and got.dtype == np.float64 and got.flags.writeable and want.dtype == np.float32
    np.testing.assert_array_equal(got, want.astype(np.float64))
    # With x64 (this suite's setting) float64 moves and is kept.
    ref = wj.wrinkledness(depth, intrinsics=K, backend="warp", _warp_placement="numpy", **SMALL)
    moved = wj.wrinkledness(depth, intrinsics=K, backend="warp", _warp_placement="jax", **SMALL)
    assert _host(moved) and moved.dtype == np.float64
    np.testing.assert_allclose(moved, ref, rtol=1e-12, atol=1e-12)


def test_numpy_input_inside_a_jit_trace_stays_a_host_constant():
    """NumPy depth inside a caller's jax.jit runs the kernels' host path at trace time, as before: a NumPy
    constant, not a tracer that could not come back as NumPy."""
    want = wj.wrinkledness(WAVY, intrinsics=K, backend="warp", _warp_placement="numpy", **SMALL)
    seen = []

    @jax.jit
    def shifted(x):
        m = wj.wrinkledness(WAVY, intrinsics=K, backend="warp", _warp_placement="jax", **SMALL)
        seen.append(m)
        return x + m

    out = shifted(jax.numpy.float32(1.0))
    assert _host(seen[0])
    np.testing.assert_array_equal(seen[0], want)
    np.testing.assert_allclose(np.asarray(out), want + 1, rtol=1e-6)


def test_warp_inputs_contract():
    from wrinkle_jax._src.dispatch import warp_inputs

    a = np.ones((3, 4), np.float32)
    (m, none), back = warp_inputs("jax", a, None)
    assert isinstance(m, jax.Array) and none is None
    out = back((m, m * 2))
    assert isinstance(out, tuple) and all(_host(o) for o in out)
    j = jax.numpy.asarray(a)
    (same_j, same_a), back = warp_inputs("jax", j, a)  # one JAX input: nothing moves, nothing comes back
    assert same_j is j and same_a is a and back(j) is j
    (same,), back = warp_inputs("numpy", a)
    assert same is a and back(a) is a
    with pytest.raises(ValueError, match="placement must be 'jax' or 'numpy'"):
        warp_inputs("gpu", a)


def test_graspability_same_on_both_placements():
    """graspability follows the placement already (graspability_of's placement=); NumPy cues either way."""
    from wrinkle_jax._src import validation as v
    from wrinkle_jax._src.ext_graspability import _check_grasp_weights, graspability_of

    frame = make_frame(WAVY, intrinsics=K, mask=MASK, backend="numpy")
    nopts = v.normal_options(frame.shape, "gradient", 9, 0.02)
    eopts = v.entropy_options(frame.shape, 9, 8, "hard", True, 0.05, (0.0, np.pi / 2), None, 1, 64)
    kw = dict(sigma=2.0, scale=DEFAULT_CONCAVITY_SCALE, weights=_check_grasp_weights(None), reach=0.03, copts=None,
              plane=None, reference_depth=None, backend="warp")
    on_numpy = graspability_of(frame, nopts, eopts, placement="numpy", **kw)
    on_jax = graspability_of(frame, nopts, eopts, placement="jax", **kw)
    for name, a, b in zip(on_numpy._fields, on_jax, on_numpy):
        assert _host(a), name
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, equal_nan=True, err_msg=name)


@pytest.mark.skipif(not (jax.default_backend() == "gpu" and wp.is_cuda_available()),
                    reason="needs a CUDA GPU seen by both JAX and Warp")
@pytest.mark.parametrize("name", CASES)
def test_numpy_input_runs_on_the_gpu_and_matches_the_cpu(name):
    import tolerances

    key, call, quantity = CASES[name]
    arrays = _inputs()[key]
    assert warp_placement() == "jax"
    before = _jax_path_calls()
    on_gpu = _parts(call(*arrays, backend="warp"))  # the default placement: this machine's GPU
    assert _jax_path_calls() > before
    on_cpu = _parts(call(*arrays, backend="warp", _warp_placement="numpy"))
    for a, b in zip(on_gpu, on_cpu):
        assert _host(a) and a.dtype == b.dtype, (type(a), a.dtype)
        atol, rtol = tolerances.TOLERANCES[quantity][b.dtype.name]
        np.testing.assert_allclose(a, b, atol=atol, rtol=rtol, equal_nan=True)


@pytest.mark.parametrize("name", ["multiscale_wrinkledness", "depth_descriptors"])
def test_warp_depth_functions_read_the_validated_mask(name):
    """The Warp kernels get the Frame's mask (as wrinkledness always did): a float mask reads as finite and
    non-zero, so 0.5 is cloth and NaN is not (the raw mask cast to uint8 read 0.5 as no cloth)."""
    fmask = np.where(MASK, 0.5, np.nan)
    fn = {"multiscale_wrinkledness": lambda m: wj.multiscale_wrinkledness(WAVY, intrinsics=K, mask=m, backend="warp",
                                                                          **MS).maps,
          "depth_descriptors": lambda m: wj.depth_descriptors(WAVY, intrinsics=K, mask=m, window=5, backend="warp")}[name]
    np.testing.assert_array_equal(fn(fmask), fn(MASK))
    assert not np.array_equal(fn(MASK), fn(None))

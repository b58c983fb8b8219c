"""The public face: explicit __all__, keyword-only options with backend=, clear errors for bad input."""
import inspect
import math

import numpy as np
import pytest

import wrinkle_jax as wj

CONTRACT = ("estimate_normals", "normal_angles", "angle_entropy", "wrinkledness", "select_grasp", "Intrinsics")


def test_contract_names_exported():
    for name in CONTRACT:
        assert name in wj.__all__
        assert hasattr(wj, name)


@pytest.mark.parametrize("name", [n for n in CONTRACT if n != "Intrinsics"])
def test_options_are_keyword_only_and_include_backend(name):
    sig = inspect.signature(getattr(wj, name))
    params = list(sig.parameters.values())
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    # arrays first (depth / normals / the two angle maps), every option keyword-only; depth may default to
    # None only where the keyword-only points= can stand in for it
    takes_points = "points" in sig.parameters and sig.parameters["points"].kind == inspect.Parameter.KEYWORD_ONLY
    assert all(p.default is inspect.Parameter.empty or (takes_points and p.name == "depth" and p.default is None)
               for p in positional), name
    if name in ("wrinkledness", "select_grasp"):
        assert takes_points and "depth_unit" in sig.parameters, name
    assert "backend" in sig.parameters and sig.parameters["backend"].kind == inspect.Parameter.KEYWORD_ONLY
    assert sig.parameters["backend"].default == "numpy"


def test_import_does_not_import_warp():
    import subprocess
    import sys

    code = "import sys, wrinkle_jax; print('warp' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_intrinsics_default_and_tuple():
    assert wj.Intrinsics.kinect_v1() == wj.Intrinsics(525.0, 525.0, 319.5, 239.5)
    assert wj.Intrinsics.kinect_v1((240, 320)) == wj.Intrinsics(262.5, 262.5, 159.5, 119.5)
    d = np.full((20, 20), 0.7)
    a = wj.estimate_normals(d, intrinsics=(500.0, 500.0, 9.5, 9.5))
    b = wj.estimate_normals(d, intrinsics=wj.Intrinsics(500.0, 500.0, 9.5, 9.5))
    np.testing.assert_array_equal(a, b)


DEPTH = np.full((40, 50), 0.7, np.float32)
ANG = np.zeros((40, 50))


@pytest.mark.parametrize(
    "call,exc,words",
    [
        (lambda: wj.wrinkledness(np.zeros((2, 3, 4, 5))), ValueError, ["depth", "[H, W]"]),
        (lambda: wj.wrinkledness(DEPTH, window=32), ValueError, ["window", "odd"]),
        (lambda: wj.wrinkledness(DEPTH, window=1), ValueError, ["window", ">= 3"]),
        (lambda: wj.wrinkledness(DEPTH, window=65), ValueError, ["window", "larger than the image"]),
        (lambda: wj.wrinkledness(DEPTH, window=3.0), TypeError, ["window"]),
        (lambda: wj.wrinkledness(DEPTH, bins=0), ValueError, ["bins", "positive"]),
        (lambda: wj.wrinkledness(DEPTH, bins=(8, -1)), ValueError, ["bins"]),
        (lambda: wj.wrinkledness(DEPTH, bins="64"), TypeError, ["bins"]),
        (lambda: wj.wrinkledness(DEPTH, backend="torch"), ValueError, ["backend", "numpy", "jax", "warp"]),
        (lambda: wj.wrinkledness(DEPTH, voting="medium"), ValueError, ["voting", "hard", "soft"]),
        (lambda: wj.wrinkledness(np.zeros((40, 50))), ValueError, ["no valid pixel"]),
        (lambda: wj.wrinkledness(np.full((40, 50), np.nan)), ValueError, ["no valid pixel"]),
        (lambda: wj.wrinkledness(np.full((40, 50), 700, np.int32)), TypeError, ["uint16"]),
        (lambda: wj.wrinkledness(np.full((40, 50), 70, np.uint8)), TypeError, ["uint16"]),
        (lambda: wj.wrinkledness(DEPTH, mask=np.ones((10, 10), bool)), ValueError, ["mask", "shape"]),
        (lambda: wj.wrinkledness(DEPTH, stride=0), ValueError, ["stride"]),
        (lambda: wj.wrinkledness(DEPTH, base=1), ValueError, ["base"]),
        (lambda: wj.wrinkledness(DEPTH, intrinsics=(1, 2)), TypeError, ["intrinsics"]),
        (lambda: wj.wrinkledness(DEPTH, polar_cap=2.0), ValueError, ["polar_cap"]),
        (lambda: wj.estimate_normals(DEPTH, method="pca"), ValueError, ["method", "gradient", "covariance"]),
        (lambda: wj.estimate_normals(DEPTH, window=4), ValueError, ["window", "odd"]),
        (lambda: wj.normal_angles(np.zeros((4, 4, 2))), ValueError, ["normals", "3"]),
        (lambda: wj.angle_entropy(ANG, np.zeros((40, 51))), ValueError, ["same shape"]),
        (lambda: wj.angle_entropy(ANG[0], ANG[0]), ValueError, ["[H, W]"]),
        (lambda: wj.angle_entropy(ANG.astype(int), ANG), TypeError, ["inclination", "float"]),
        (lambda: wj.angle_entropy(ANG, ANG, joint="yes"), TypeError, ["joint"]),
        (lambda: wj.angle_entropy(ANG, ANG, valid=np.ones((3, 3), bool)), ValueError, ["valid"]),
        (lambda: wj.angle_entropy(ANG, ANG, inclination_range=(1.0, 0.5)), ValueError, ["inclination_range"]),
        (lambda: wj.select_grasp(DEPTH, rgb=np.zeros((40, 51, 3), np.uint8)), ValueError, ["rgb", "size"]),
        (lambda: wj.select_grasp(DEPTH, rgb=np.zeros((40, 50), np.uint8)), ValueError, ["rgb", "[H, W, 3]"]),
        (lambda: wj.select_grasp(DEPTH, strategy="random"), ValueError, ["strategy", "wrinkledness", "highest"]),
        # a batch [N, H, W] is taken (tests/test_select_grasp_batch.py); its colour images and masks must match it
        (lambda: wj.select_grasp(np.stack([DEPTH, DEPTH]), rgb=np.zeros((3, 40, 50, 3), np.uint8)), ValueError,
         ["rgb", "(2, 40, 50)", "(3, 40, 50)"]),
        (lambda: wj.select_grasp(np.stack([DEPTH, DEPTH]), mask=np.ones((3, 40, 50), bool)), ValueError,
         ["mask", "(2, 40, 50)"]),
        (lambda: wj.select_grasp(DEPTH, mask=np.zeros((40, 50), bool)), ValueError, ["mask is empty"]),
    ],
)
def test_bad_input_clear_errors(call, exc, words):
    with pytest.raises(exc) as info:
        call()
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("backend", ["numpy", "jax"])
def test_errors_same_on_every_backend(backend):
    with pytest.raises(ValueError, match="odd"):
        wj.wrinkledness(DEPTH, window=8, backend=backend)
    with pytest.raises(ValueError, match="no valid pixel"):
        wj.wrinkledness(np.zeros((40, 50), np.float32), backend=backend)


def test_holes_are_normal_input_not_errors():
    d = DEPTH.copy()
    d[5:20, 5:20] = 0
    d[30, 30] = np.nan
    w = wj.wrinkledness(d, window=9, bins=8)
    assert np.all(np.isfinite(w)) and w.shape == d.shape


def test_batch_wrinkledness_numpy_and_jax_agree_per_frame():
    import jax.numpy as jnp

    rng = np.random.default_rng(0)
    batch = 0.7 + 0.003 * rng.standard_normal((3, 24, 30))
    batch[1, 3:8, 3:8] = 0
    ref = wj.wrinkledness(batch, window=7, bins=8, normal_window=3, intrinsics=(525.0, 525.0, 15.0, 12.0))
    for i in range(3):
        np.testing.assert_allclose(
            ref[i], wj.wrinkledness(batch[i], window=7, bins=8, normal_window=3, intrinsics=(525.0, 525.0, 15.0, 12.0))
        )
    out = wj.wrinkledness(jnp.asarray(batch), window=7, bins=8, normal_window=3,
                          intrinsics=(525.0, 525.0, 15.0, 12.0), backend="jax")
    assert out.shape == (3, 24, 30)
    np.testing.assert_allclose(np.asarray(out), ref, atol=1e-9)
    assert math.isfinite(float(out.sum()))


def test_option_records_are_hashable_and_static_under_jit():
    import dataclasses

    import jax

    from wrinkle_jax._src import validation as v
    from wrinkle_jax._src.options import EntropyOptions, NormalOptions

    e = v.entropy_options((40, 50), 9, 8, "soft", True, None, (0.0, 1.5), 2, 2, 16, default_cap=0.1)
    assert e == EntropyOptions(window=9, bins=(8, 8), voting="soft", joint=True, base=2.0, stride=2,
                               inclination_range=(0.0, 1.5), polar_cap=0.1, chunk=16)
    assert hash(e) == hash(dataclasses.replace(e)) and {e: 1}[dataclasses.replace(e)] == 1
    n = v.normal_options((40, 50), "covariance", 5, 0.03)
    assert n == NormalOptions("covariance", 5, 0.03)
    f = jax.jit(lambda x, opts: x * opts.window, static_argnames="opts")
    assert float(f(1.0, opts=e)) == 9.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.window = 3


def test_select_grasp_checks_and_converts_the_depth_once(monkeypatch):
    from wrinkle_jax._src import validation as v
    from wrinkle_jax._src.reference import camera

    calls = []
    check, metres = v.check_depth, camera.depth_to_metres
    monkeypatch.setattr(v, "check_depth", lambda *a, **k: calls.append("check") or check(*a, **k))
    monkeypatch.setattr(camera, "depth_to_metres", lambda *a, **k: calls.append("metres") or metres(*a, **k))
    sc = wj.sample_scene("default", shape=(120, 160))
    for strategy in ("wrinkledness", "graspability", "reweighted", "highest"):
        calls.clear()
        wj.select_grasp(sc.depth, intrinsics=sc.intrinsics, strategy=strategy, window=9, bins=8)
        assert calls == ["check", "metres"], strategy


def test_frame_holds_metres_validity_and_mask():
    from wrinkle_jax._src.frame import make_frame

    d = np.full((6, 7), 700, np.uint16)
    d[1, 2] = 0
    f = make_frame(d, mask=np.eye(6, 7, dtype=bool))
    assert f.z.dtype == np.float32 and f.z[0, 0] == np.float32(0.7) and f.z[1, 2] == 0
    assert not f.valid[1, 2] and f.valid.sum() == 41
    assert f.intrinsics == wj.Intrinsics.kinect_v1((6, 7)) and f.shape == (6, 7) and not f.batched
    assert f.has_mask and f.mask.sum() == 6
    g = make_frame(np.stack([d, d]).astype(np.float64) / 1000, backend="jax")
    assert g.batched and g.mask.shape == (2, 6, 7) and bool(g.mask.all()) and g.user_mask is None

"""What the README's float32 agreement means, checked at 480 x 640 on the default sample scene.

Every backend's wrinkledness (hard votes, window 33, 64 x 64 bins, 5 degree cap) against the float64
NumPy reference: within the ENTROPY tolerance at every pixel whose window's votes fall in the same bins
in both; a vote that changes bin (a normal within rounding of a bin edge: integer-millimetre depth puts
many azimuths on the +-pi/4 edges) moves the entropy by at most 2 (1 + ln N) / N nats for N votes in
the window, so a pixel with m such votes in its window is held to m times that. The map is taken on
every 4th pixel (stride 4: the frame, its normals and every window are full 480 x 640) to keep the
NumPy reference at a few seconds.
"""
import math

import jax.numpy as jnp
import numpy as np
import pytest

import wrinkle_jax as wj
from wrinkle_jax._src.reference import angles as rangles
from tolerances import TOLERANCES

WINDOW, BINS, STRIDE = 33, 64, 4
CAP = math.radians(5)
OPTS = dict(window=WINDOW, bins=BINS, voting="hard", polar_cap=CAP, stride=STRIDE)


def _hard_codes(inc, az, valid):
    """Each pixel's hard-vote bin (the cap bin BINS * BINS inside the cap), -1 where it has no vote."""
    codes, weights, n_codes = rangles.joint_votes(inc, az, valid, (BINS, BINS), (0.0, math.pi / 2), "hard", CAP)
    code = np.where(weights[-1] > 0, n_codes - 1, codes[0])
    return np.where(valid, code, -1)


def _box_count(x):
    """Sum of x over each WINDOW x WINDOW window (zero outside the image), on the stride grid."""
    from scipy import ndimage

    k = np.ones(WINDOW)
    s = ndimage.correlate1d(ndimage.correlate1d(x.astype(np.float64), k, axis=0, mode="constant"), k, axis=1,
                            mode="constant")
    return np.rint(s[::STRIDE, ::STRIDE])


def _run(depth, intr, backend, as_jax):
    x = jnp.asarray(depth) if as_jax else depth
    w = np.asarray(wj.wrinkledness(x, intrinsics=intr, backend=backend, **OPTS), np.float64)
    n = wj.estimate_normals(x, intrinsics=intr, backend=backend)
    inc, az = (np.asarray(a) for a in wj.normal_angles(n, backend=backend))
    valid = np.isfinite(inc) & np.isfinite(az)
    return w, _hard_codes(np.where(valid, inc, 0), np.where(valid, az, 0), valid), valid


@pytest.fixture(scope="module")
def scene_and_reference():
    s = wj.sample_scene("default")
    assert s.depth.shape == (480, 640)
    z = np.where(s.depth > 0, s.depth / 1000.0, 0.0)  # the uint16 millimetres in float64 metres
    return z, tuple(s.intrinsics), _run(z, tuple(s.intrinsics), "numpy", False)


@pytest.mark.parametrize("dtype, backend", [
    (np.float32, "numpy"), (np.float32, "jax"), (np.float32, "warp"), (np.float64, "warp"),
])  # JAX float64 (one vote moves there: a 1-ulp normal) left out to keep the file near 20 s
def test_wrinkledness_agrees_with_the_float64_reference_at_480x640(scene_and_reference, dtype, backend):
    z, intr, (w_ref, code_ref, valid_ref) = scene_and_reference
    w, code, valid = _run(z.astype(dtype), intr, backend, backend == "jax")
    np.testing.assert_array_equal(valid, valid_ref)  # the same pixels have a normal
    moved = _box_count(code != code_ref)  # votes that changed bin, per window
    votes = np.maximum(_box_count(valid_ref), 1)
    atol, rtol = TOLERANCES["entropy"][np.dtype(dtype).name]  # the same rows for every backend
    diff = np.abs(w - w_ref)
    same = moved == 0
    assert same.mean() > 0.5, "the test needs windows whose votes all agree"
    np.testing.assert_allclose(w[same], w_ref[same], atol=atol, rtol=rtol)
    bound = moved * 2 * (1 + np.log(votes)) / votes + atol + rtol * np.abs(w_ref)
    assert np.all(diff[~same] <= bound[~same]), float(np.max(diff[~same] - bound[~same]))

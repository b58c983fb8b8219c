"""One tolerance table for every equivalence test against the NumPy reference, keyed by dtype.

TOLERANCES[quantity][dtype] = (atol, rtol), the same for every backend (JAX and Warp): a backend
differs from the reference only by how it rounds, which the dtype decides. The per-quantity dicts
(ENTROPY, NORMALS, ...) are the same rows keyed (dtype, backend), which is how `assert_close` and the
tests look them up.

Why the values are what they are:
  entropy      nats (at most log 4096 ~ 8.3). float64 backends differ from the reference only by
               summation order; float32 ones by the rounding of counts in the box sums (<= 2e-6 nats
               at 480x640, window 33, 64 x 64 soft bins). Multiscale, continuity and descriptor
               entropies are entropies too. With hard votes these rows hold where a window's votes
               fall in the same bins; a vote at a bin edge that changes bin moves the entropy by up to
               2 (1 + ln N) / N nats (N votes): test_agreement.py, at 480x640 on the sample scene.
  normals      unit vectors, compared component-wise; angles in radians.
  curvature    mean curvature (1/m) from second differences of a depth near 0.7 m: in float32 each
               difference carries ~1e-7 m of rounding against ~1e-5 m of signal, so float32 agrees
               only to ~0.1 1/m on 20 x 24 frames (the weights' scale is 20 1/m; Warp: within
               0.07 1/m); float64 to 1e-9 relative (Warp: within 8e-11 1/m of |H| up to 400 1/m).
  descriptors  vote counts (at most window^2) and their normalisations (Warp float64: within 3e-14,
               direct sums against the reference's integral images).
  grasp        graspability cues and score, each in [0, 1]; volumes in m^3 (tiny), compared relative.
"""
import numpy as np

BACKENDS = ("jax", "warp")

TOLERANCES = {
    "entropy": {"float64": (1e-9, 1e-9), "float32": (5e-5, 1e-5)},
    "normals": {"float64": (1e-9, 0.0), "float32": (2e-4, 0.0)},
    "angles": {"float64": (1e-12, 0.0), "float32": (2e-6, 0.0)},
    "curvature": {"float64": (1e-7, 1e-8), "float32": (0.5, 2e-3)},
    "descriptors": {"float64": (1e-9, 1e-9), "float32": (2e-4, 1e-5)},
    "grasp": {"float64": (1e-8, 1e-7), "float32": (2e-3, 1e-3)},
}


def _rows(quantity):
    return {(dtype, b): tol for dtype, tol in TOLERANCES[quantity].items() for b in BACKENDS}


ENTROPY = _rows("entropy")
NORMALS = _rows("normals")
ANGLES = _rows("angles")
CURVATURE = _rows("curvature")
DESCRIPTORS = _rows("descriptors")
GRASP = _rows("grasp")

# Gradients: jax.test_util.check_grads in float64 against central finite differences. The step is in
# metres of depth: soft counts near 0 make c log c strongly curved, so a 1e-6 m step already has a
# 0.08% truncation error on a 24 x 32 frame; at 1e-8 m the FD and autodiff agree to 1e-8 (measured).
GRAD_FD = dict(atol=1e-4, rtol=1e-4, eps=1e-8)


def assert_close(table, dtype, backend, actual, expected, nan_equal=True):
    atol, rtol = table[(np.dtype(dtype).name, backend)]
    np.testing.assert_allclose(np.asarray(actual), np.asarray(expected), atol=atol, rtol=rtol,
                               equal_nan=nan_equal)

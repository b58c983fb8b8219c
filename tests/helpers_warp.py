"""Test helpers shared by the stage modules: the backend / Warp device parameters and their skip
logic, synthetic depth maps, the x64 fixture, window vote counts, the float32 hard-vote bound and the
multiscale property cases."""
import jax
import numpy as np
import pytest

from conftest import bool_maps
from tolerances import ENTROPY, assert_close

try:
    import warp as wp
except ImportError:  # the Warp cases skip
    wp = None

HAS_WARP = wp is not None
HAS_CUDA = HAS_WARP and any(d.is_cuda for d in wp.get_devices())
needs_warp = pytest.mark.skipif(not HAS_WARP, reason="needs warp-lang")
needs_cuda = pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")
# The reference's peers, as pytest parameters: `@pytest.mark.parametrize("backend", BACKENDS)`.
BACKENDS = ["jax", pytest.param("warp", marks=needs_warp)]
# Warp devices for the kernels called directly (the public functions take no device).
DEVICES = [pytest.param("cpu", marks=needs_warp), pytest.param("cuda:0", marks=needs_cuda)]


def as_backend_input(backend, *arrays):
    """JAX arrays for the JAX backend, NumPy arrays (run on Warp's CPU) for Warp."""
    if backend == "jax":
        import jax.numpy as jnp

        return tuple(None if a is None else jnp.asarray(a) for a in arrays)
    return arrays


def close_from_depth(actual, expected, dtype, voting, joint=True, votes=None, table=ENTROPY, backend="warp"):
    """Maps computed from depth against the reference. float32 arccos / atan2 in Warp may differ from
    NumPy's by an ulp and move a hard vote across a bin edge (as tests/test_warp_pipeline.py notes):
    then a few windows differ, each by at most what moving two votes (a marginal pixel: its phi and
    theta votes) can change. A window of S votes changes by at most 2 (log S + 1) / S nats a moved
    vote (two counts change by one, |d(c log c)| <= log S + 1); `votes` gives S per window where known
    (else S = 2, the largest such change). Otherwise the table's tolerance holds everywhere."""
    if backend == "warp" and np.dtype(dtype) == np.float32 and voting == "hard":
        diff = np.abs(np.asarray(actual, np.float64) - expected)
        assert np.mean(diff > 1e-4) < 0.05
        s = np.full(diff.shape, 2.0) if votes is None else np.maximum(votes, 1).astype(np.float64)
        bound = (2 if joint else 4) * 2 * (np.log(s) + 1) / s
        assert np.all(diff <= bound + table[("float32", "warp")][0])
    else:
        assert_close(table, dtype, backend, actual, expected)


@pytest.fixture
def x64():
    """float64 in JAX for this test (conftest enables it for the session; restore whatever was set)."""
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


def layered(seed, shape, holes=0.04):
    """Wavy cloth with a raised rectangle (a second layer 2 to 3 cm up) and a few holes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    d = 0.7 + 0.004 * np.sin(xx / rng.uniform(1.2, 2.5)) * np.cos(yy / rng.uniform(1.2, 2.5))
    r0, c0 = rng.integers(0, shape[0] - 5), rng.integers(0, shape[1] - 5)
    d[r0 : r0 + rng.integers(3, 8), c0 : c0 + rng.integers(3, 8)] -= rng.uniform(0.02, 0.03)
    d = d + 0.0003 * rng.standard_normal(shape)
    d[rng.random(shape) < holes] = 0
    return d


def flap_scene(size):
    """Four small wrinkles on the lower layer around a flat flap of cloth lying 2 cm above it, in the
    middle of a size x size frame."""
    mid = size // 2
    yy, xx = np.mgrid[:size, :size].astype(float)
    h = np.full((size, size), 0.003)
    bumps = [(mid + dy, mid + dx) for dy, dx in ((0, 7), (0, -7), (7, 0), (-7, 0))]
    for cy, cx in bumps:
        h += 0.006 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * 2.5**2))
    flap = (abs(yy - mid) <= 2) & (abs(xx - mid) <= 2)
    return 0.7 - np.where(flap, 0.023, h), flap, bumps


def wavy(seed, shape, holes=0.05):
    """Smooth wavy cloth with sensor noise and holes."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    d = 0.7 + 0.004 * np.sin(xx / rng.uniform(1.2, 2.5) + rng.uniform(0, 6)) * np.cos(yy / rng.uniform(1.2, 2.5))
    d = d + 0.0004 * rng.standard_normal(shape)
    d[rng.random(shape) < holes] = 0
    return d


# The multiscale property tests' cases: `@given(depth=depth_maps(shape))`, parametrised over the
# flags (a case's examples share their compilation), then multiscale_case.
MULTISCALE_FLAGS = dict(pyramid=(False, True), voting=("hard", "soft"), joint=(True, False), stride=(1, 2),
                        dtype=(np.float64, np.float32), masked=(False, True), windows=((3, 7), (5, 9, 13)))


def multiscale_case(intrinsics, depth, windows, pyramid, voting, joint, stride, dtype, masked):
    """(depth, multiscale_wrinkledness options) of one case; masked: the last 4 columns out."""
    mask = None
    if masked:
        mask = np.ones(depth.shape, bool)
        mask[:, -4:] = False
    return depth.astype(dtype), dict(intrinsics=intrinsics, mask=mask, windows=windows, pyramid=pyramid,
                                     min_window=3, bins=(6, 8), voting=voting, joint=joint, stride=stride)


def masks(shape):
    """Strategy: a cloth mask, mostly True with a few drawn pixels out."""
    return bool_maps(shape, sparse=False)


def window_votes(valid, window, stride):
    """Voting pixels in each output window (clipped to the image) of a [..., H, W] bool map."""
    c = np.pad(valid.astype(np.int64).cumsum(-1).cumsum(-2), [(0, 0)] * (valid.ndim - 2) + [(1, 0), (1, 0)])
    h, w = valid.shape[-2:]
    r = window // 2
    ys, xs = np.arange(0, h, stride), np.arange(0, w, stride)
    y0, y1 = np.clip(ys - r, 0, h)[:, None], np.clip(ys + r + 1, 0, h)[:, None]
    x0, x1 = np.clip(xs - r, 0, w), np.clip(xs + r + 1, 0, w)
    return c[..., y1, x1] - c[..., y0, x1] - c[..., y1, x0] + c[..., y0, x0]


# The gradient tests' frame and options, one for every stage, so the JAX-stage VJPs (normals, angles)
# compile once. x64 is on for the session (conftest).
GRAD_SHAPE = (10, 12)
GRAD_OPTS = dict(intrinsics=(525.0, 525.0, 5.5, 4.5), bins=5, voting="soft", normal_window=3)
GRAD_DEPTH = np.where(layered(4, GRAD_SHAPE) > 0, layered(4, GRAD_SHAPE), 0.7)
# The kernels on a Warp device (called directly: the public functions take no device).
DEVICE_BASE = dict(intrinsics=(525.0, 525.0, 23.5, 19.5), normal_method="gradient", normal_window=3,
                   depth_change_factor=0.02, bins=(8, 8), joint=True, base=np.e,
                   inclination_range=(0.0, np.pi / 2), polar_cap=0.1)

"""Test helpers shared by the stage modules and their Warp twins: synthetic depth maps, the x64 fixture,
window vote counts and the multiscale property cases."""
import jax
import numpy as np
import pytest
from hypothesis import strategies as st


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


# The multiscale property tests' cases: `@given(**MULTISCALE_CASES)`, then multiscale_case.
MULTISCALE_CASES = dict(seed=st.integers(0, 10_000), windows=st.sampled_from([(3, 7), (5, 9, 13)]),
                        pyramid=st.booleans(), voting=st.sampled_from(["hard", "soft"]), joint=st.booleans(),
                        stride=st.sampled_from([1, 2]), dtype=st.sampled_from([np.float64, np.float32]),
                        masked=st.booleans())


def multiscale_case(shape, intrinsics, seed, windows, pyramid, voting, joint, stride, dtype, masked):
    """(depth, multiscale_wrinkledness options) of one MULTISCALE_CASES draw; masked: the last 4 columns out."""
    d = wavy(seed, shape).astype(dtype)
    mask = None
    if masked:
        mask = np.ones(shape, bool)
        mask[:, -4:] = False
    return d, dict(intrinsics=intrinsics, mask=mask, windows=windows, pyramid=pyramid, min_window=3, bins=(6, 8),
                   voting=voting, joint=joint, stride=stride)


def window_votes(valid, window, stride):
    """Voting pixels in each output window (clipped to the image) of a [..., H, W] bool map."""
    c = np.pad(valid.astype(np.int64).cumsum(-1).cumsum(-2), [(0, 0)] * (valid.ndim - 2) + [(1, 0), (1, 0)])
    h, w = valid.shape[-2:]
    r = window // 2
    ys, xs = np.arange(0, h, stride), np.arange(0, w, stride)
    y0, y1 = np.clip(ys - r, 0, h)[:, None], np.clip(ys + r + 1, 0, h)[:, None]
    x0, x1 = np.clip(xs - r, 0, w), np.clip(xs + r + 1, 0, w)
    return c[..., y1, x1] - c[..., y0, x1] - c[..., y1, x0] + c[..., y0, x0]

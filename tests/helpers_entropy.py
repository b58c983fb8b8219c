"""Shared by tests/test_entropy.py and tests/test_entropy_warp.py: the entropy by backend, the Warp
engine's config helpers and the drawn angle cases (hypothesis strategies) both files run."""
import dataclasses
import functools
import inspect
import math

import jax
import numpy as np
import pytest
from hypothesis import strategies as st

import wrinkle_jax as wj
from conftest import cases, paint, rectangles, tiled
from helpers_warp import needs_cuda, needs_warp

# (backend, Warp device): the reference's peers; a Warp device other than the CPU takes NumPy inputs there.
BACKENDS = [("jax", None), pytest.param("warp", "cpu", marks=needs_warp),
            pytest.param("warp", "cuda:0", marks=needs_cuda)]


def _kernel_opts(opts, shape):
    """The public angle_entropy options, its defaults filled in and normalised by the same validation
    wrinkle_jax._src.api runs, as the Warp kernels get them (so both paths of `entropy` agree)."""
    from wrinkle_jax._src import validation

    defaults = {k: p.default for k, p in inspect.signature(wj.angle_entropy).parameters.items()
                if p.default is not inspect.Parameter.empty}
    o = {**defaults, **opts}
    e = validation.entropy_options(shape, o["window"], o["bins"], o["voting"], o["joint"], o["polar_cap"],
                                   o["inclination_range"], o["base"], o["stride"])
    return dict(window=e.window, bins=e.bins, voting=e.voting, joint=e.joint, base=e.base, stride=e.stride,
                inclination_range=e.inclination_range, polar_cap=e.polar_cap)


def entropy(inc, az, backend="numpy", device=None, config=None, **opts):
    """angle_entropy by `backend`; Warp on `device` (cpu, cuda:0) and with `config` go through the kernels."""
    if backend != "warp" or (device in (None, "cpu") and config is None):
        return wj.angle_entropy(inc, az, backend=backend, **opts)
    from wrinkle_jax import kernels

    valid = opts.pop("valid", None)
    return kernels.entropy.angle_entropy(inc, az, valid=valid, device=device if not isinstance(inc, jax.Array)
                                         else None, config=config, **_kernel_opts(opts, np.shape(inc)))


def warp_config(device="cpu", **changes):
    """The default WarpEntropyConfig of `device` with `changes`."""
    from wrinkle_jax.kernels import entropy as kentropy

    return dataclasses.replace(kentropy.default_config(device), **changes)


def warp_entropy(inc, az, *, config, valid=None, window, bins, voting="hard", joint=True, polar_cap=0.0, stride=1):
    """kernels.entropy.angle_entropy with a WarpEntropyConfig (the public API runs the device default)."""
    from wrinkle_jax.kernels import entropy as kentropy

    b = (bins, bins) if isinstance(bins, int) else bins
    return kentropy.angle_entropy(inc, az, valid=valid, window=window, bins=b, voting=voting, joint=joint,
                                  base=math.e, stride=stride, inclination_range=(0.0, math.pi / 2),
                                  polar_cap=polar_cap, config=config)


def _sparse(share):
    """Elements of a drawn bool map that is True at about `share` of the pixels (shrinks to False)."""
    return st.sampled_from([False] * (round(1 / share) - 1) + [True])


# The entropy flags every property test below is parametrised over: all 8 combinations of voting,
# joint and a polar cap (its size, stride, bins, window, base and range are drawn).
ANGLE_FLAGS = cases(voting=("hard", "soft"), joint=(True, False), cap=(False, True))


@st.composite
def angle_case(draw, flags, min_side=3, max_side=22, dtypes=(np.float64,), masks=("none", "random"),
               ranges=((0.0, math.pi / 2),), max_bins=(10, 12), max_window=99):
    """(inc, az, angle_entropy options): drawn angle maps (conftest.tiled: a drawn vector laid out row by
    row, so a 40 x 40 frame stays cheap and shrinks), uniform, on and next to bin edges (and the +-pi
    seam), or clustered near the pole; NaN inclinations (holes, some with a NaN azimuth too) and NaN
    azimuths under finite inclinations; no mask, a random one or cloth-like blobs."""
    h = draw(st.integers(min_side, max_side))
    w = draw(st.integers(min_side, max_side))
    shape = (h, w)
    window = draw(st.sampled_from([k for k in range(3, min(max_window, h, w) + 1, 2)]))
    n_phi = draw(st.integers(1, max_bins[0]))
    n_theta = draw(st.integers(1, max_bins[1]))
    lo, hi = draw(st.sampled_from(ranges))
    dtype = draw(st.sampled_from(dtypes))
    kind = draw(st.sampled_from(["uniform", "edges", "clustered"]))
    if kind == "uniform":
        inc = draw(tiled(shape, st.floats(0, math.pi)))  # beyond hi clamps to the last bin
        az = draw(tiled(shape, st.floats(-math.pi, math.pi, exclude_max=True)))
    elif kind == "edges":
        # Exactly at and next to bin edges (and at the +-pi seam), as a vote's bin is decided there.
        eps = st.sampled_from([0.0, 1e-12, -1e-12, 1e-7, -1e-7])
        inc = lo + draw(tiled(shape, st.integers(0, n_phi), dtype=np.int64)) * (hi - lo) / n_phi + draw(tiled(shape, eps))
        az = -math.pi + draw(tiled(shape, st.integers(0, n_theta), dtype=np.int64)) * 2 * math.pi / n_theta \
            + draw(tiled(shape, eps))
        inc = np.clip(inc, 0, math.pi)
        az = np.where(az >= math.pi, az - 2 * math.pi, az)
        az = np.where(az < -math.pi, az + 2 * math.pi, az)
    else:  # a flat-ish surface: most normals near the pole, where the cap matters
        inc = draw(tiled(shape, st.floats(0, 0.5)))
        az = draw(tiled(shape, st.floats(-math.pi, math.pi, exclude_max=True)))
    share = draw(st.sampled_from([0.0, 0.1, 0.5]))
    if share:
        holes = draw(tiled(shape, _sparse(share), max_period=37, dtype=np.bool_))
        inc = np.where(holes, np.nan, inc)
        az = np.where(holes & draw(tiled(shape, st.booleans(), max_period=13, dtype=np.bool_)), np.nan, az)
    az = np.where(draw(tiled(shape, _sparse(0.05), max_period=29, dtype=np.bool_)), np.nan, az)
    masking = draw(st.sampled_from(masks))
    valid = None
    if masking == "random":
        valid = ~draw(tiled(shape, _sparse(0.2), max_period=31, dtype=np.bool_))
    elif masking == "blobs":  # a cloth-like mask: large empty areas, where the kernels skip empty windows
        valid = paint(shape, draw(rectangles(shape, 3, max(h, w) // 2 + 1, min_count=1)))
    opts = dict(
        window=window,
        bins=(n_phi, n_theta),
        voting=flags["voting"],
        joint=flags["joint"],
        stride=draw(st.sampled_from([1, 2, 3, 5])) if window == 3 else draw(st.integers(1, 3)),
        polar_cap=draw(st.sampled_from([0.05, 0.3])) if flags["cap"] else 0.0,
        base=draw(st.sampled_from([None, 2.0])),
        inclination_range=(lo, hi),
        valid=valid,
    )
    return inc.astype(dtype), az.astype(dtype), opts


# The Warp engine's cases: float32 too, cloth-like masks, another inclination range, larger frames.
warp_case = functools.partial(angle_case, min_side=9, max_side=40, dtypes=(np.float64, np.float32),
                              masks=("none", "random", "blobs"), ranges=((0.0, math.pi / 2), (0.1, 1.3)),
                              max_bins=(16, 16), max_window=15)

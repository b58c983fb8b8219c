"""Test-session setup: float64 in JAX, hypothesis profiles, and shared entropy flags and angle maps.

Hypothesis profiles (pick one with `pytest --hypothesis-profile=NAME`; "ci" is the default):
  ci    random seeds (a failure prints its seed and a `@reproduce_failure` blob to rerun it);
  repro the same examples every run (derandomized), for bisecting;
  mutation  two fixed examples a test (tests that set `max_examples=min(n, settings.default.max_examples)`
        follow it), for mutmut's many runs.
`--hypothesis-seed=N` replays one run of the "ci" profile. WJ_HYPOTHESIS_EXAMPLES sets the default
number of examples a test without its own `@settings(max_examples=...)` runs.

Shared by the stage tests (use them instead of drawing a seed for `np.random.default_rng`, so a failing
example shrinks):
  ENTROPY_FLAGS / the `entropy_flags` fixture: every combination of voting (hard, soft), joint
    (True, False), polar cap (0, > 0) and stride (1, 2), 16 dicts of `angle_entropy` keywords.
  ENTROPY_FLAGS_HALF: 8 of them in which every pair of flags still takes all four value pairs (stride
    is 2 exactly when an odd number of the other three is "on"), for backends whose every combination
    costs a compilation.
  angle_maps(shape): a hypothesis strategy of (inclination, azimuth, valid) float64 arrays, drawn
    element by element (NaN inclinations and, independently, NaN azimuths; angles at and past the
    bin range's ends included).
  cases(full=..., **factors): the flag combinations a test is parametrised over: the full product, or
    (full=False) a covering array in which every pair of values of two factors occurs (checked).
  depth_maps(shape, ...): wavy depth (drawn periods and phase, a drawn coarse relief, sparse noise,
    an optional raised layer, drawn holes and blobs of holes).
  bool_maps, float_maps, tiled(...): arrays drawn element by element, or (tiled) as a short drawn
    vector laid out row by row over a larger frame, so large frames stay cheap to draw and shrink.
Every array is drawn, so a failing example shrinks and hypothesis prints it.
"""
import itertools
import math
import os

# XLA's LLVM backend at optimisation level 0 for the tests (and the subprocesses they start, which inherit
# the environment): the suite's time is mostly XLA compiling many small programs once each, and the LLVM
# optimisation is most of that. The programs are the same (HLO passes and fast-math settings unchanged;
# rounding can differ in the last bit where LLVM would have fused a multiply-add, which every tolerance
# already allows). For the same reason XLA:CPU's elemental IR emitters instead of its MLIR fusion
# emitters (--xla_cpu_use_fusion_emitters=false): the same HLO fusions, emitted straight to LLVM IR
# without the MLIR pipeline, the larger part of compiling the suite's small programs (rounding can
# differ in the last bits, as above).
# Set before JAX creates its CPU client; a setting already in XLA_FLAGS wins.
for _flag, _value in (("--xla_backend_optimization_level", "0"), ("--xla_cpu_use_fusion_emitters", "false")):
    if _flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" {_flag}={_value}").strip()

import jax  # noqa: E402
import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

jax.config.update("jax_enable_x64", True)

_COMMON = dict(
    max_examples=int(os.environ.get("WJ_HYPOTHESIS_EXAMPLES", "30")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.register_profile("ci", derandomize=False, **_COMMON)
settings.register_profile("repro", derandomize=True, **_COMMON)
# For mutation testing: few, fixed examples (tests cap their own counts by the profile's).
settings.register_profile("mutation", **{**_COMMON, "max_examples": 2, "derandomize": True})
settings.load_profile("ci")


@pytest.fixture(scope="session")
def rng_seed():
    return 1234


POLAR_CAP = 0.3


def _flags(voting, joint, cap, stride):
    return dict(voting=voting, joint=joint, polar_cap=POLAR_CAP if cap else 0.0, stride=stride)


ENTROPY_FLAGS = [
    _flags(v, j, c, s)
    for v, j, c, s in itertools.product(("hard", "soft"), (True, False), (False, True), (1, 2))
]
ENTROPY_FLAGS_HALF = [
    _flags(v, j, c, 1 + ((v == "soft") + j + c) % 2)
    for v, j, c in itertools.product(("hard", "soft"), (True, False), (False, True))
]


def flags_id(f):
    return "{}-{}-cap{}-s{}".format(f["voting"], "joint" if f["joint"] else "marginal",
                                    int(f["polar_cap"] > 0), f["stride"])


@pytest.fixture(scope="session", params=ENTROPY_FLAGS, ids=flags_id)
def entropy_flags(request):
    """One of the 16 flag combinations (session scope, so it mixes with hypothesis' @given)."""
    return dict(request.param)


def _angles(lo, hi, exclude_max=False):
    return st.one_of(st.floats(lo, hi, exclude_max=exclude_max), st.just(math.nan))


def angle_maps(shape, inc_max=math.pi):
    """Strategy: (inc [*shape] float64 in [0, inc_max] or NaN, az in [-pi, pi) or NaN, valid bool)."""
    def arrays(dtype, elements):
        return hnp.arrays(dtype, shape, elements=elements, fill=st.nothing())

    return st.tuples(
        arrays(np.float64, _angles(0.0, inc_max)),
        arrays(np.float64, _angles(-math.pi, math.pi, exclude_max=True)),
        arrays(np.bool_, st.booleans()),
    )


def cases(full=True, **factors):
    """Dicts of keyword values: the full product of `factors` (name -> values), or (full=False) a greedy
    covering array in which every pair of values of any two factors occurs at least once (for
    backends where each combination costs a compilation). The pair coverage is asserted here."""
    names = list(factors)
    every = [dict(zip(names, combo)) for combo in itertools.product(*factors.values())]
    if full or len(names) < 3:
        return every
    index = [dict(zip(names, combo)) for combo in itertools.product(*(range(len(v)) for v in factors.values()))]
    name_pairs = list(itertools.combinations(names, 2))

    def covered(c):
        return {(a, c[a], b, c[b]) for a, b in name_pairs}

    missing = set().union(*map(covered, index))
    chosen = []
    while missing:
        best = max(index, key=lambda c: len(covered(c) & missing))
        missing -= covered(best)
        chosen.append(best)
    assert all(any(c[a] == i and c[b] == j for c in chosen)
               for a, b in name_pairs for i in range(len(factors[a])) for j in range(len(factors[b])))
    return [{k: factors[k][i] for k, i in c.items()} for c in chosen]


def case_id(case):
    """A readable pytest id of one `cases` dict."""
    def one(v):
        if isinstance(v, dict):
            return "+".join(v)
        return getattr(v, "__name__", None) or str(v)

    return "-".join(f"{k}={one(v)}" for k, v in case.items())


def float_maps(shape, lo, hi, fill=True):
    """Strategy: float64 arrays of `shape` in [lo, hi]; fill=True: a drawn value with a few drawn
    elements (cheap, sparse), fill=False: every element drawn."""
    return hnp.arrays(np.float64, shape, elements=st.floats(lo, hi), fill=None if fill else st.nothing())


def bool_maps(shape, sparse=None):
    """Strategy: bool arrays of `shape`; sparse=True: mostly False with a few drawn elements,
    sparse=False: mostly True with a few drawn elements; None: every element drawn."""
    fill = st.nothing() if sparse is None else st.just(not sparse)
    return hnp.arrays(np.bool_, shape, elements=st.booleans(), fill=fill)


def tiled(shape, elements, max_period=61, dtype=np.float64):
    """Strategy: an array of `shape` made of a drawn vector of 1 to `max_period` elements laid out row
    by row (np.resize): a period that does not divide the row length shifts from row to row, so
    windows see varied values, and a 40 x 40 frame costs at most `max_period` draws."""
    vec = hnp.arrays(dtype, st.integers(1, max_period), elements=elements, fill=st.nothing())
    return vec.map(lambda v: np.resize(v, shape))


def rectangles(shape, max_count=3, max_side=None, min_count=0):
    """Strategy: a list of (row0, col0, height, width) rectangles inside `shape`."""
    h, w = shape
    side = max_side or max(h, w)
    return st.lists(st.tuples(st.integers(0, h - 1), st.integers(0, w - 1), st.integers(1, side),
                              st.integers(1, side)), min_size=min_count, max_size=max_count)


def paint(shape, rects, value=True):
    out = np.full(shape, not value)
    for r0, c0, rh, cw in rects:
        out[r0 : r0 + rh, c0 : c0 + cw] = value
    return out


def _upsample(grid, shape):
    """Bilinear interpolation of a coarse grid over `shape` (corners on the frame's corners)."""
    gy, gx = (np.linspace(0, n - 1, m) for n, m in zip(grid.shape, shape))
    y0, x0 = np.minimum(gy.astype(int), grid.shape[0] - 2), np.minimum(gx.astype(int), grid.shape[1] - 2)
    fy, fx = (gy - y0)[:, None], (gx - x0)[None, :]
    g = grid[y0][:, x0], grid[y0][:, x0 + 1], grid[y0 + 1][:, x0], grid[y0 + 1][:, x0 + 1]
    return (1 - fy) * ((1 - fx) * g[0] + fx * g[1]) + fy * ((1 - fx) * g[2] + fx * g[3])


@st.composite
def depth_maps(draw, shape, *, wave=0.004, periods=(1.2, 2.5), relief=0.003, noise=3e-4, layer=False, holes="sparse",
               z0=0.7):
    """Strategy: float64 depth [shape] in metres: z0 + wave * sin(x / px + phase) cos(y / py) (px, py
    in `periods` pixels: wrinkles), a coarse 3 x 3 relief of up to `relief` bilinearly spread,
    sparse noise of up to `noise`, (layer) a rectangle raised 2 to 3 cm, and holes (0): "sparse" a few
    drawn pixels, "dense" every pixel drawn (about half), "none" no hole, a tuple of these: one drawn;
    "sparse" and "dense" add a drawn blob of holes. At least one pixel keeps its depth."""
    h, w = shape
    yy, xx = np.mgrid[:h, :w]
    px, py, phase = draw(st.floats(*periods)), draw(st.floats(*periods)), draw(st.floats(0.0, 6.3))
    d = z0 + wave * np.sin(xx / px + phase) * np.cos(yy / py)
    d = d + relief * _upsample(draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-1, 1), fill=st.nothing())),
                               shape)
    d = d + noise * draw(float_maps(shape, -1.0, 1.0))
    if layer:
        d = d - draw(st.floats(0.02, 0.03)) * paint(shape, draw(rectangles(shape, 1, 8, min_count=1)))
    holes = draw(st.sampled_from(holes)) if isinstance(holes, tuple) else holes
    if holes != "none":
        hole = draw(bool_maps(shape, sparse=True if holes == "sparse" else None))
        hole |= paint(shape, draw(rectangles(shape, 1, 6)))
        hole.flat[draw(st.integers(0, h * w - 1))] = False
        d[hole] = 0
    return d

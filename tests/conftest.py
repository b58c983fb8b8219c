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
"""
import itertools
import math
import os

import jax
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

"""The JAX entropy stage: its typed tuning record (JaxEntropyConfig) and its one-image angle_entropy."""
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wrinkle_jax._src.jax_impl import entropy as je
from wrinkle_jax._src.reference import angles as ref_angles
from wrinkle_jax._src.reference import entropy as ref_entropy
from tolerances import ENTROPY, assert_close

INC_RANGE = (0.0, math.pi / 2)


def _stage(config=None, **opts):
    """je.angle_entropy jitted with its options (the config among them) static."""
    full = dict(window=7, bins=(6, 8), voting="soft", joint=True, base=math.e, stride=1,
                inclination_range=INC_RANGE, polar_cap=0.0, chunk=64)
    full.update(opts)
    return jax.jit(functools.partial(je.angle_entropy, config=config, **full))


def _angles(seed, shape=(26, 34), dtype=np.float64):
    rng = np.random.default_rng(seed)
    inc = rng.uniform(0, 1.5, shape)
    az = rng.uniform(-math.pi, math.pi, shape)
    valid = rng.random(shape) > 0.15
    return inc.astype(dtype), az.astype(dtype), valid


def _reference(inc, az, valid, *, window, bins, voting, joint, base, stride, polar_cap):
    """The NumPy reference with the stage's masking written out here: a pixel votes where it is valid
    and both angles are finite."""
    m = valid & np.isfinite(inc) & np.isfinite(az)
    inc, az = np.where(m, inc, 0.0), np.where(m, az, 0.0)
    if joint:
        codes, weights, n_codes = ref_angles.joint_votes(inc, az, m, bins, INC_RANGE, voting, polar_cap)
        sets = [((codes, weights), n_codes)]
    else:
        sets = list(ref_angles.marginal_votes(inc, az, m, bins, INC_RANGE, voting, polar_cap))
    return ref_entropy.windowed_entropy(sets, m, window, stride, base)


# ------------------------------------------------------------------------------------- the record


def test_config_is_frozen_hashable_and_static_under_jit():
    a, b = je.JaxEntropyConfig(), je.JaxEntropyConfig()
    assert a == b and hash(a) == hash(b)
    assert a != dataclasses.replace(a, window_sums="matmul")
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.tile_side = 16
    f = jax.jit(lambda x, config: x + config.stored_counts_per_pixel, static_argnames="config")
    assert float(f(jnp.zeros(()), config=a)) == a.stored_counts_per_pixel


def test_default_config_per_platform():
    cpu = je.default_config("cpu")
    assert (cpu.window_sums, cpu.gather_codes, cpu.chunk_unit, cpu.materialize) == ("doubling", "int32", "cache", True)
    gpu = je.default_config("gpu")
    assert (gpu.window_sums, gpu.gather_codes, gpu.chunk_unit, gpu.materialize) == ("matmul", "int16", "frame", False)
    assert je.default_config("cuda") == je.default_config("rocm") == gpu
    for c in (cpu, gpu):
        assert c.tile_side is None and c.stored_counts_bytes == 256 * 2**20 and c.stored_counts_per_pixel == 512
    with pytest.raises(ValueError, match="platform must be one of .*'cpu'.*'gpu'.*got 'tpu'"):
        je.default_config("tpu")


@pytest.mark.parametrize("field, value, error, message", [
    ("window_sums", "fft", ValueError, r"window_sums must be one of \('doubling', 'matmul'\), got 'fft'"),
    ("gather_codes", "int8", ValueError, r"gather_codes must be one of \('int32', 'int16'\), got 'int8'"),
    ("chunk_unit", "rows", ValueError, r"chunk_unit must be one of \('cache', 'frame'\), got 'rows'"),
    ("materialize", 1, TypeError, r"materialize must be True or False, got 1"),
    ("tile_side", 0, ValueError, r"tile_side must be None \(the default rule\) or an integer >= 1, got 0"),
    ("tile_side", 16.0, ValueError, r"tile_side must be None .* got 16.0"),
    ("tile_side", True, ValueError, r"tile_side must be None .* got True"),
    ("stored_counts_bytes", -1, ValueError, r"stored_counts_bytes must be an integer >= 0, got -1"),
    ("stored_counts_per_pixel", 0.5, ValueError, r"stored_counts_per_pixel must be an integer >= 0, got 0.5"),
])
def test_invalid_config_values_are_rejected(field, value, error, message):
    with pytest.raises(error, match=message):
        je.JaxEntropyConfig(**{field: value})


# Every choice away from the CPU default, one at a time, and the GPU default as a whole.
CHOICES = [dict(window_sums="matmul"), dict(gather_codes="int16"), dict(chunk_unit="frame"),
           dict(materialize=False), dict(tile_side=8), dict(tile_side=64), dict(stored_counts_bytes=0),
           dict(stored_counts_bytes=20_000), dict(stored_counts_per_pixel=1), "gpu"]


@functools.cache
def _results(config):
    """The hard joint and soft marginal maps (with a stride), and the soft joint map with its
    value_and_grad, under `config`, all in one jitted program: one compilation per config (cached: the
    CPU default's are shared by every choice)."""
    inc, az, valid = _angles(3)
    args = jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid)
    cot = jnp.asarray(np.random.default_rng(4).normal(size=inc.shape))
    hard, marginal, soft = (functools.partial(je.angle_entropy, config=config, window=7, bins=(6, 8), voting=voting,
                                              joint=joint, base=math.e, stride=stride, inclination_range=INC_RANGE,
                                              polar_cap=0.1, chunk=1)
                            for voting, joint, stride in (("hard", True, 1), ("soft", False, 2), ("soft", True, 1)))

    def loss(i, a, v):
        m = soft(i, a, v)
        return jnp.sum(m * cot), m

    @jax.jit
    def run(i, a, v):
        (value, soft_map), grads = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(i, a, v)
        return (hard(i, a, v), marginal(i, a, v), soft_map), (value, grads)

    return run(*args)


@pytest.mark.parametrize("choice", CHOICES, ids=str)
def test_every_choice_gives_the_default_result(choice):
    """The map (hard and soft, joint and marginal, with a stride and a cap) and the soft map's
    value_and_grad under each choice equal the CPU default's to float64 summation order."""
    base = je.default_config("cpu")
    config = je.default_config("gpu") if choice == "gpu" else dataclasses.replace(base, **choice)
    assert config != base
    (maps1, (v1, g1)), (maps0, (v0, g0)) = _results(config), _results(base)
    for got, want in zip(maps1, maps0):
        assert_close(ENTROPY, np.float64, "jax", got, want)
    assert float(jnp.abs(g0[0]).max()) > 0
    np.testing.assert_allclose(float(v1), float(v0), rtol=1e-12)
    for x, y in zip(g1, g0):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-9, atol=1e-9)


def test_none_config_is_the_default_backends():
    inc, az, valid = _angles(5)
    args = jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid)
    platform = "gpu" if jax.default_backend() in ("gpu", "cuda", "rocm") else "cpu"
    np.testing.assert_array_equal(_stage(None)(*args), _stage(je.default_config(platform))(*args))


# ------------------------------------------------------------------------------- angle_entropy


@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("joint", [True, False])
@pytest.mark.parametrize("polar_cap, stride", [(0.0, 1), (0.12, 2)])
def test_angle_entropy_matches_reference(voting, joint, polar_cap, stride):
    """One image with NaN angles of either kind and invalid pixels, against the NumPy reference fed
    with reference votes."""
    inc, az, valid = _angles(7, shape=(30, 38))
    rng = np.random.default_rng(8)
    inc[rng.random(inc.shape) < 0.05] = np.nan
    az[rng.random(az.shape) < 0.05] = np.nan
    opts = dict(window=9, bins=(5, 7), voting=voting, joint=joint, base=2.0, stride=stride, polar_cap=polar_cap)
    got = _stage(**opts)(jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid))
    assert got.shape == (-(-30 // stride), -(-38 // stride)) and got.dtype == jnp.float64
    assert_close(ENTROPY, np.float64, "jax", got, _reference(inc, az, valid, **opts))


@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_nan_azimuth_with_finite_inclination_does_not_vote(voting):
    """A pixel whose azimuth is NaN but whose inclination is finite casts no vote: its map equals the
    map with the pixel marked invalid, which differs from the map where it votes."""
    inc, az, valid = _angles(9, shape=(21, 23))
    valid[:] = True
    p = (10, 11)
    stage = _stage(voting=voting, window=5, bins=(6, 8))
    voting_map = np.asarray(stage(jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid)))
    az_nan = az.copy()
    az_nan[p] = np.nan
    got = np.asarray(stage(jnp.asarray(inc), jnp.asarray(az_nan), jnp.asarray(valid)))
    masked = valid.copy()
    masked[p] = False
    want = np.asarray(stage(jnp.asarray(inc), jnp.asarray(az), jnp.asarray(masked)))
    np.testing.assert_array_equal(got, want)
    assert np.isfinite(got).all()
    assert np.abs(voting_map - want)[8:13, 9:14].min() > 1e-5  # the pixel's vote shows in every window holding it
    assert_close(ENTROPY, np.float64, "jax", got, _reference(inc, az_nan, valid, window=5, bins=(6, 8), voting=voting,
                                                             joint=True, base=math.e, stride=1, polar_cap=0.0))
    # and its gradient is zero, not NaN
    g = jax.grad(lambda i: jnp.sum(stage(i, jnp.asarray(az_nan), jnp.asarray(valid))))(jnp.asarray(inc))
    assert np.isfinite(np.asarray(g)).all() and float(g[p]) == 0.0


def test_angle_entropy_float32():
    inc, az, valid = _angles(10, dtype=np.float32)
    opts = dict(window=7, bins=(6, 8), voting="soft", joint=True, base=math.e, stride=1, polar_cap=0.1)
    got = _stage(**opts)(jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid))
    assert got.dtype == jnp.float32
    assert_close(ENTROPY, np.float32, "jax", got, _reference(inc.astype(np.float64), az.astype(np.float64), valid,
                                                             **opts))

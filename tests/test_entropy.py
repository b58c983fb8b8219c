"""Entropy stage: every backend (numpy reference, jax, warp) against the reference, analytic oracles and
skimage as an exact oracle, and the JAX engine's own paths (stored counts, the GPU plan on the CPU, band
products). The Warp backend's and engine's own checks are in tests/test_entropy_warp.py (two files, so
pytest-xdist's --dist loadfile can put them on two workers)."""
import dataclasses
import functools
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage.filters.rank import entropy as sk_entropy

import wrinkle_jax as wj
from wrinkle_jax._src.reference import angles as ref_angles
from conftest import case_id, tiled
from helpers_entropy import ANGLE_FLAGS, BACKENDS, angle_case, entropy
from tolerances import ENTROPY, GRAD_FD, assert_close


@pytest.mark.parametrize("flags", ANGLE_FLAGS, ids=case_id)
@settings(max_examples=3)  # each example compiles its own shapes
@given(data=st.data())
def test_jax_matches_reference_float64(flags, data):
    inc, az, opts = data.draw(angle_case(flags), label="case")
    ref = wj.angle_entropy(inc, az, backend="numpy", **opts)
    out = wj.angle_entropy(jnp.asarray(inc), jnp.asarray(az), backend="jax", chunk=5, **opts)
    assert out.shape == ref.shape == (math.ceil(inc.shape[0] / opts["stride"]), math.ceil(inc.shape[1] / opts["stride"]))
    assert_close(ENTROPY, np.float64, "jax", out, ref)


@pytest.mark.parametrize("flags", ANGLE_FLAGS, ids=case_id)
@settings(max_examples=4)
@given(data=st.data())
def test_entropy_range(flags, data):
    inc, az, opts = data.draw(angle_case(flags, max_side=16), label="case")
    n_phi, n_theta = opts["bins"]
    cap = 1 if opts["polar_cap"] > 0 else 0
    top = math.log(n_phi * n_theta + cap) if opts["joint"] else math.log(n_phi) + math.log(n_theta + cap)
    if opts["base"]:
        top /= math.log(opts["base"])
    h = wj.angle_entropy(inc, az, **opts)
    assert np.all(np.isfinite(h))
    assert h.min() >= 0
    assert h.max() <= top + 1e-9


def test_float32_jax_close_to_reference_full_frame_soft():
    rng = np.random.default_rng(0)
    inc = np.abs(rng.normal(0.2, 0.2, (96, 128)))
    az = rng.uniform(-math.pi, math.pi, (96, 128))
    ref = wj.angle_entropy(inc.astype(np.float32), az.astype(np.float32), voting="soft", window=33)
    out = wj.angle_entropy(jnp.asarray(inc, jnp.float32), jnp.asarray(az, jnp.float32), voting="soft",
                           window=33, backend="jax")
    assert out.dtype == jnp.float32
    assert_close(ENTROPY, np.float32, "jax", out, ref)


@pytest.mark.parametrize("window", [3, 9, 15])
def test_skimage_rank_entropy_is_an_exact_oracle_for_hard_joint(window):
    rng = np.random.default_rng(window)
    h, w, bins = 40, 50, (16, 16)
    inc = np.abs(rng.normal(0.3, 0.3, (h, w)))
    az = rng.uniform(-math.pi, math.pi, (h, w))
    valid = rng.random((h, w)) > 0.2
    codes, _, _ = ref_angles.joint_votes(inc, az, valid, bins, (0, math.pi / 2), "hard", 0.0)
    expected = sk_entropy(codes[0].astype(np.uint16), np.ones((window, window), bool), mask=valid)
    for backend in ("numpy", "jax"):
        got = wj.angle_entropy(inc, az, window=window, bins=bins, valid=valid, base=2, backend=backend)
        np.testing.assert_allclose(np.asarray(got), expected, atol=1e-9)


@pytest.mark.parametrize("backend, device", [("numpy", None)] + BACKENDS)
def test_tiled_2x2_pattern_closed_form(backend, device):
    # Four codes tiled 2x2: every window of side w holds counts from a closed form.
    h, w = 20, 24
    rr, cc = np.mgrid[0:h, 0:w]
    code = 2 * (rr % 2) + (cc % 2)  # phi bin 0/1, theta bin 0/1 of a 2 x 2 grid
    inc = (code // 2 + 0.5) * (math.pi / 2) / 2
    az = -math.pi + (code % 2 + 0.5) * 2 * math.pi / 2
    for window in (3, 5, 7):
        out = np.asarray(entropy(inc, az, backend, device, window=window, bins=(2, 2), base=2))
        r = window // 2
        for (i, j) in [(r, r), (h // 2, w // 2), (0, 0), (h - 1, w - 1), (0, w // 2)]:
            rows = np.arange(max(0, i - r), min(h, i + r + 1))
            cols = np.arange(max(0, j - r), min(w, j + r + 1))
            counts = np.array([
                np.sum(rows % 2 == a) * np.sum(cols % 2 == b) for a in (0, 1) for b in (0, 1)
            ], float)
            p = counts[counts > 0] / counts.sum()
            assert out[i, j] == pytest.approx(-(p * np.log2(p)).sum(), abs=1e-12)


def test_four_equal_codes_give_two_bits():
    # skimage test_rank's oracle: a tiled 2x2 pattern of 4 values, an even window -> exactly 2 bits
    # (here: odd windows on a 4-periodic pattern of 4 codes along rows and columns give 2 bits
    # wherever the window covers whole periods).
    h, w = 16, 16
    rr, cc = np.mgrid[0:h, 0:w]
    code = 2 * ((rr // 2) % 2) + ((cc // 2) % 2)
    inc = (code // 2 + 0.5) * (math.pi / 2) / 2
    az = -math.pi + (code % 2 + 0.5) * math.pi
    out = wj.angle_entropy(inc, az, window=3, bins=(2, 2), base=2)
    assert out.max() <= 2 + 1e-12
    full = wj.angle_entropy(inc, az, window=15, bins=(2, 2), base=2)
    # the window at (7, 7) holds rows and columns 0..14: 8 of one code and 7 of the other on each axis
    p = np.array([8 / 15, 7 / 15])
    assert full[7, 7] == pytest.approx(-2 * (p * np.log2(p)).sum(), abs=1e-12)
    assert np.all(full[3:13, 3:13] > 1.9)  # whole periods of 4 in most windows: nearly 2 bits


def test_constant_angles_zero_entropy_and_empty_window_zero():
    inc = np.full((12, 12), 0.4)
    az = np.full((12, 12), 1.0)
    assert np.all(wj.angle_entropy(inc, az, window=5) == 0)
    inc[:] = np.nan
    assert np.all(wj.angle_entropy(inc, az, window=5) == 0)


def test_soft_voting_conserves_mass_and_equals_hard_at_bin_centres():
    rng = np.random.default_rng(3)
    n_phi, n_theta = 6, 8
    inc = rng.uniform(0, math.pi / 2, (30, 30))
    az = rng.uniform(-math.pi, math.pi, (30, 30))
    valid = rng.random((30, 30)) > 0.1
    codes, weights, n_codes = ref_angles.joint_votes(inc, az, valid, (n_phi, n_theta), (0, math.pi / 2), "soft", 0.2)
    np.testing.assert_allclose(weights.sum(0), valid.astype(float), atol=1e-12)
    # bin centres
    i = rng.integers(0, n_phi, (30, 30))
    j = rng.integers(0, n_theta, (30, 30))
    inc_c = (i + 0.5) * (math.pi / 2) / n_phi
    az_c = -math.pi + (j + 0.5) * 2 * math.pi / n_theta
    for joint in (True, False):
        hard = wj.angle_entropy(inc_c, az_c, window=7, bins=(n_phi, n_theta), joint=joint)
        soft = wj.angle_entropy(inc_c, az_c, window=7, bins=(n_phi, n_theta), joint=joint, voting="soft")
        np.testing.assert_allclose(soft, hard, atol=1e-9)


def test_soft_map_is_continuous_in_the_angles():
    rng = np.random.default_rng(4)
    inc = rng.uniform(0, math.pi / 2, (20, 20))
    az = rng.uniform(-math.pi, math.pi, (20, 20))
    base = wj.angle_entropy(inc, az, window=7, bins=8, voting="soft", polar_cap=0.1)
    for eps in (1e-4, 1e-6):
        d_inc = rng.uniform(-eps, eps, inc.shape)
        d_az = rng.uniform(-eps, eps, az.shape)
        moved = wj.angle_entropy(inc + d_inc, az + d_az, window=7, bins=8, voting="soft", polar_cap=0.1)
        # Lipschitz-like: the change shrinks with the perturbation (hard voting jumps by O(1)).
        assert np.abs(moved - base).max() < 200 * eps


def test_azimuth_rotation_and_bin_permutation_invariance():
    rng = np.random.default_rng(5)
    n_theta = 12
    inc = rng.uniform(0, math.pi / 2, (24, 24))
    az = rng.uniform(-math.pi, math.pi, (24, 24))
    for voting in ("hard", "soft"):
        h0 = wj.angle_entropy(inc, az, window=9, bins=(6, n_theta), voting=voting)
        # Rotating every azimuth by a whole number of bins permutes the bins: same entropy.
        shift = 3 * 2 * math.pi / n_theta
        az2 = np.mod(az + shift + math.pi, 2 * math.pi) - math.pi
        h1 = wj.angle_entropy(inc, az2, window=9, bins=(6, n_theta), voting=voting)
        np.testing.assert_allclose(h1, h0, atol=1e-6)
    # Mirroring the image (flipping the window's pixel order) only mirrors the map.
    h_flip = wj.angle_entropy(inc[:, ::-1], az[:, ::-1], window=9, bins=(6, n_theta))
    np.testing.assert_allclose(h_flip, wj.angle_entropy(inc, az, window=9, bins=(6, n_theta))[:, ::-1], atol=1e-12)


def test_stride_is_the_strided_full_map():
    rng = np.random.default_rng(6)
    inc = rng.uniform(0, math.pi / 2, (25, 31))
    az = rng.uniform(-math.pi, math.pi, (25, 31))
    full = wj.angle_entropy(inc, az, window=7, bins=8)
    for s in (2, 3, 4):
        np.testing.assert_allclose(wj.angle_entropy(inc, az, window=7, bins=8, stride=s), full[::s, ::s], atol=1e-12)


def test_jax_jit_and_vmap_batch():
    rng = np.random.default_rng(7)
    inc = rng.uniform(0, math.pi / 2, (3, 16, 18))
    az = rng.uniform(-math.pi, math.pi, (3, 16, 18))
    f = jax.jit(lambda i, a: wj.angle_entropy(i, a, window=5, bins=6, voting="soft", backend="jax"))
    out = f(jnp.asarray(inc), jnp.asarray(az))
    ref = wj.angle_entropy(inc, az, window=5, bins=6, voting="soft")
    assert out.shape == ref.shape == (3, 16, 18)
    assert_close(ENTROPY, np.float64, "jax", out, ref)
    per = jax.vmap(lambda i, a: wj.angle_entropy(i, a, window=5, bins=6, voting="soft", backend="jax"))
    assert_close(ENTROPY, np.float64, "jax", per(jnp.asarray(inc), jnp.asarray(az)), ref)


def test_jax_soft_gradient_matches_finite_differences():
    # The sparse (tile, bin) walk has a hand-written VJP: check it against central differences in
    # float64, with holes, a polar cap and more than one tile and chunk.
    from jax.test_util import check_grads

    from tolerances import GRAD_FD

    rng = np.random.default_rng(8)
    inc = rng.uniform(0.02, math.pi / 2 - 0.02, (14, 40))
    az = rng.uniform(-math.pi + 0.02, math.pi - 0.02, (14, 40))
    valid = rng.random((14, 40)) > 0.15
    # Marginal mode (two histograms) with a stride: both VJP paths and the strided adjoint.
    opts = dict(window=5, bins=(4, 6), voting="soft", joint=False, stride=2, polar_cap=0.1, chunk=1)
    cot = jnp.asarray(rng.normal(size=wj.angle_entropy(inc, az, **opts).shape))

    @jax.jit
    def f(i, a):
        return jnp.sum(wj.angle_entropy(i, a, valid=valid, backend="jax", **opts) * cot)

    check_grads(f, (jnp.asarray(inc), jnp.asarray(az)), order=1, modes=["rev"], **GRAD_FD)
    # Batched gradients (vmap of the custom VJP) equal the per-frame ones.
    g = jax.jit(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, backend="jax", **opts)), argnums=(0, 1)))
    bi, ba = jnp.stack([inc, inc[::-1]]), jnp.stack([az, az[::-1]])
    gb = jax.jit(jax.vmap(g))(bi, ba)
    for n in range(2):
        g1 = g(bi[n], ba[n])
        for x, y in zip(gb, g1):
            np.testing.assert_allclose(np.asarray(x[n]), np.asarray(y), atol=1e-10)


def test_jax_soft_gradient_with_stored_counts():
    """The soft forward under jax.grad keeps d(c log c)/dc of its first `kept` chunks for the
    backward (config.stored_counts_bytes), which reads those pairs' gradient at the votes; it re-walks
    the rest. None, some and all chunks kept, with the CPU's and the GPU's window sums and gathers, give
    the same value and gradient, for one frame and for a vmapped batch whose frames need different
    numbers of chunks (so one runs past its last chunk)."""
    import dataclasses

    from wrinkle_jax._src.jax_impl import entropy as je

    rng = np.random.default_rng(11)
    inc = rng.uniform(0.02, 1.4, (2, 30, 44))
    az = rng.uniform(-math.pi, math.pi, (2, 30, 44))
    inc[1, :, 20:] = np.nan  # the second frame has about half the votes: fewer chunks
    opts = dict(window=7, bins=(6, 8), voting="soft", joint=True, base=math.e, stride=1,
                inclination_range=(0.0, math.pi / 2), polar_cap=0.0, chunk=1)
    cpu = je.default_config("cpu")
    plan = je._Plan(30, 44, 7, 1, 4, 6 * 8, 1, cpu)
    per_chunk = plan.pairs_per_chunk * plan.tile[0] * plan.tile[1] * 8  # float64 bytes a kept chunk

    def vg(n_kept, **choices):
        config = dataclasses.replace(cpu, stored_counts_bytes=n_kept * per_chunk, **choices)
        assert je._stored_chunks(je._Plan(30, 44, 7, 1, 4, 6 * 8, 1, config), np.float64) == n_kept

        def loss(i, a):
            return jnp.sum(je.angle_entropy(i, a, jnp.ones(i.shape, bool), config=config, **opts) ** 2)

        f = jax.value_and_grad(loss, argnums=(0, 1))
        one = jax.jit(f)(jnp.asarray(inc[0]), jnp.asarray(az[0]))
        batch = jax.jit(jax.vmap(f))(jnp.asarray(inc), jnp.asarray(az))
        return [np.asarray(x) for x in jax.tree_util.tree_leaves((one, batch))]

    ref = vg(0)
    # Some (the frames have dozens of chunks of 2 pairs), then all; the GPU's band products for the
    # window sums and their adjoint and its int16 region gathers, with some kept.
    for kept, choices in ((3, {}), (plan.max_chunks, {}), (3, dict(window_sums="matmul", gather_codes="int16"))):
        for x, y in zip(vg(kept, **choices), ref):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
    assert np.abs(ref[-1]).max() > 0  # the second frame's gradient is not empty


def test_stored_counts_budget():
    from wrinkle_jax._src.jax_impl import entropy as je

    config = je.default_config("cpu")
    plan = je._Plan(480, 640, 33, 1, 4, 4097, 64, config)
    kept = je._stored_chunks(plan, np.float32)
    per_chunk = plan.pairs_per_chunk * plan.tile[0] * plan.tile[1] * 4
    assert 0 < kept * per_chunk <= config.stored_counts_bytes < (kept + 1) * per_chunk
    small = je._Plan(30, 40, 33, 1, 4, 4097, 64, config)  # a small frame gets a small buffer
    assert je._stored_chunks(small, np.float32) * small.pairs_per_chunk * small.tile[0] * small.tile[1] \
        <= config.stored_counts_per_pixel * 30 * 40 + small.pairs_per_chunk * small.tile[0] * small.tile[1]


@pytest.mark.parametrize("window", [5, 15, 33])
def test_gpu_plan_on_cpu_matches_reference(window):
    """The JAX backend's GPU defaults (chunks sized by the frame, band-product window sums, int16
    gathers; the tiles as on the CPU, at least 32 input pixels), passed as the config on the CPU: the
    same map as the reference, hard and soft, with a stride."""
    import functools

    from wrinkle_jax._src.jax_impl import entropy as je

    rng = np.random.default_rng(window)
    inc = rng.uniform(0, 1.4, (70, 90))
    az = rng.uniform(-math.pi, math.pi, (70, 90))
    inc[rng.random(inc.shape) < 0.1] = np.nan
    gpu = je.default_config("gpu")
    sides = {p: je._Plan(480, 640, window, 1, 4, 4097, 64, je.default_config(p)).step[0] for p in ("cpu", "gpu")}
    assert sides["cpu"] == sides["gpu"] == max(32, 1 << (math.ceil(math.log2(window)) - 1))
    for voting in ("hard", "soft"):
        opts = dict(window=window, bins=(8, 12), voting=voting, stride=2)
        f = jax.jit(functools.partial(je.angle_entropy, joint=True, base=math.e, inclination_range=(0.0, math.pi / 2),
                                      polar_cap=0.0, config=gpu, **opts))
        out = f(jnp.asarray(inc), jnp.asarray(az), jnp.ones(inc.shape, bool))
        ref = wj.angle_entropy(inc, az, backend="numpy", **opts)
        assert_close(ENTROPY, np.float64, "jax", np.asarray(out), ref)


@settings(max_examples=15)  # each example compiles its own shapes
@given(window=st.integers(1, 9), stride=st.integers(1, 3), ty=st.integers(1, 5), tx=st.integers(1, 5),
       data=st.data())
def test_band_product_window_sums_match_doubling(window, stride, ty, tx, data):
    """The GPU's window sums (one product with a 0/1 band matrix per axis) and their adjoint equal the
    CPU's doubling sums and the adjoint of either, at any window, stride and tile shape (float64)."""
    from wrinkle_jax._src.jax_impl import entropy as je

    out_hw = (ty, tx)
    region = ((ty - 1) * stride + window, (tx - 1) * stride + window)  # as _Plan cuts them
    v = jnp.asarray(data.draw(tiled((2,) + region, st.floats(0, 1)), label="v"))
    g = jnp.asarray(data.draw(tiled((2,) + out_hw, st.floats(-3, 3)), label="g"))

    @jax.jit  # one compile an example (eager, the doubling's slices compile one by one)
    def both(v, g):
        return ([je._tile_sums(v, window, stride, out_hw, m) for m in (False, True)],
                [je._tile_sums_adjoint(g, window, stride, region, m) for m in (False, True)])

    sums, adj = both(v, g)
    np.testing.assert_allclose(sums[1], sums[0], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(adj[1], adj[0], rtol=1e-13, atol=1e-13)
    # the adjoint is the transpose: <T v, g> = <v, T* g>
    np.testing.assert_allclose(float(jnp.sum(sums[1] * g)), float(jnp.sum(v * adj[1])), rtol=1e-12)


def test_materialized_hard_votes_change_nothing():
    """The CPU's hard path writes each region's vote image out through a conditional (_materialized):
    the map equals the path without it, bit for bit, one frame and a vmapped batch (where the cond
    becomes a select), and equals the NumPy reference."""
    import dataclasses
    import functools

    from wrinkle_jax._src.jax_impl import entropy as je

    rng = np.random.default_rng(5)
    inc = rng.uniform(0, np.pi / 2, (2, 24, 30))
    az = rng.uniform(-np.pi, np.pi, (2, 24, 30))
    valid = rng.random((2, 24, 30)) > 0.2
    opts = dict(window=7, bins=(8, 8), voting="hard")

    def maps(materialize):
        config = dataclasses.replace(je.default_config("cpu"), materialize=materialize)
        f = functools.partial(je.angle_entropy, joint=True, base=math.e, stride=1, inclination_range=(0.0, math.pi / 2),
                              polar_cap=0.0, config=config, **opts)
        args = jnp.asarray(inc), jnp.asarray(az), jnp.asarray(valid)
        return np.asarray(jax.jit(f)(*(a[0] for a in args))), np.asarray(jax.jit(jax.vmap(f))(*args))

    on, off = maps(True), maps(False)
    np.testing.assert_array_equal(on[0], off[0])
    np.testing.assert_array_equal(on[1], off[1])
    ref = wj.angle_entropy(inc[0], az[0], valid=valid[0], **opts)
    np.testing.assert_allclose(on[0], ref, atol=1e-5)


def test_import_wrinkle_jax_does_not_import_warp_and_missing_warp_says_how_to_install():
    code = "import sys, wrinkle_jax; assert 'warp' not in sys.modules, 'warp imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
    code = (
        "import sys; sys.modules['warp'] = None\n"
        "try:\n    import wrinkle_jax.kernels\nexcept ImportError as e:\n"
        "    assert 'pip install warp-lang' in str(e), e\nelse:\n    raise SystemExit('no ImportError')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_soft_vote_share_below_the_count_floor_is_no_vote_in_jax_as_in_the_reference():
    """A soft vote this close to an azimuth bin's edge leaves a share of about 1.7e-9 in the next bin;
    the spec drops counts <= COUNT_FLOOR (1e-9) after the window sum. JAX kept them: 3.7e-9 apart from
    the reference (hypothesis found it, tolerance 1e-9)."""
    inc = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    for az0 in (3.639e-9, 1e-10, 5e-10):
        az = np.full((3, 3), az0)
        opts = dict(window=3, bins=(3, 3), voting="soft", joint=True, polar_cap=0.0)
        ref = wj.angle_entropy(inc, az, backend="numpy", **opts)
        out = wj.angle_entropy(jnp.asarray(inc), jnp.asarray(az), backend="jax", chunk=5, **opts)
        assert_close(ENTROPY, np.float64, "jax", out, ref)

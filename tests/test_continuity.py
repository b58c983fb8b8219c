"""Continuity: windows that keep to the centre's layer of cloth (the paper's fourth experiment), on
every backend (NumPy reference, JAX, Warp on its CPU and CUDA devices; Warp and CUDA skip when absent)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import wrinkle_jax as wj
from conftest import case_id, cases, depth_maps
from helpers_warp import (BACKENDS, DEVICE_BASE, DEVICES, GRAD_DEPTH, GRAD_OPTS, as_backend_input, close_from_depth,
                          flap_scene, layered, masks, needs_warp)
from tolerances import ENTROPY, GRAD_FD, assert_close
from wrinkle_jax._src.reference import continuity as ref_cont

SHAPE = (16, 18)
INTR = (525.0, 525.0, 8.5, 7.5)
# Every pair of flag values (each JAX combination is a compilation; Warp's kernels are cached).
# The window is a factor too, so a case's examples share their compilation.
FLAGS = cases(full=False, mode=("connected", "depth"), voting=("hard", "soft"), joint=(True, False), stride=(1, 2),
              dtype=(np.float64, np.float32), masked=(False, True), window=(5, 7))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("flags", FLAGS, ids=case_id)
@settings(max_examples=2)
@given(depth=depth_maps(SHAPE, layer=True), mask=masks(SHAPE))
def test_backend_matches_reference(backend, flags, depth, mask):
    dtype, window = flags["dtype"], flags["window"]
    d = depth.astype(dtype)
    opts = dict(intrinsics=INTR, mask=mask if flags["masked"] else None, window=window, bins=(6, 8),
                voting=flags["voting"], joint=flags["joint"], stride=flags["stride"], continuity=flags["mode"],
                continuity_tolerance=0.004, normal_window=3)
    ref = wj.continuous_wrinkledness(d, **opts)
    (x,) = as_backend_input(backend, d)
    out = wj.continuous_wrinkledness(x, backend=backend, **opts, **(dict(block=3) if backend == "jax" else {}))
    stride = flags["stride"]
    assert out.dtype == dtype and out.shape == ref.shape == (-(-SHAPE[0] // stride), -(-SHAPE[1] // stride))
    assert isinstance(out, np.ndarray if backend == "warp" else jax.Array)
    close_from_depth(out, ref, dtype, flags["voting"], flags["joint"], backend=backend)  # a layer's votes: S unknown


def test_without_discontinuities_or_holes_it_is_the_plain_measure():
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[: SHAPE[0], : SHAPE[1]]
    d = 0.7 + 0.004 * np.sin(xx / 1.5) * np.cos(yy / 2.0) + 0.0003 * rng.standard_normal(SHAPE)
    for voting in ("hard", "soft"):
        opts = dict(intrinsics=INTR, window=7, bins=8, voting=voting)
        np.testing.assert_allclose(wj.continuous_wrinkledness(d, **opts), wj.wrinkledness(d, **opts), atol=1e-12)


def test_a_separated_layer_votes_alone():
    # Exact identity: on a piece of cloth whose border is a depth jump everywhere, the connected windows
    # see only that piece, so its entropy is the entropy with the mask restricted to the piece (at the
    # centres that vote: a centre without a normal has no layer and scores 0).
    d = layered(7, SHAPE)
    d[d == 0] = 0.7
    top = d < 0.69
    votes = top & np.isfinite(wj.estimate_normals(d, intrinsics=INTR, window=3)[..., 0])
    assert votes.sum() >= 9
    opts = dict(intrinsics=INTR, window=7, bins=8, normal_window=3)
    cont = wj.continuous_wrinkledness(d, **opts)
    alone = wj.wrinkledness(d, mask=top, **opts)
    np.testing.assert_allclose(cont[votes], alone[votes], atol=1e-12)
    assert np.all(cont[top & ~votes] == 0)


def test_members_connected_go_around_but_not_across():
    # A wall of depth jumps with a gap: the far side is reached through the gap only.
    z = np.full((7, 7), 0.7)
    z[:, 4:] = 0.65
    z[0, 4:] = 0.7  # the gap in the top row
    vote = np.ones((7, 7), bool)
    right, down = ref_cont.links(z, vote, 0.02)
    rows = cols = np.array([3])
    views = [ref_cont.window_view(f, rows, cols, 7, False) for f in (vote, right, down)]
    member = ref_cont.members_connected(*views, 7)
    m = member[:, :, 0, 0]
    assert m[:, :4].all() and m[0, 4:].all() and not m[1:, 4:].any()


@pytest.mark.parametrize("backend", ["numpy", pytest.param("warp", marks=needs_warp)])
def test_two_layers_the_flap_stops_winning(backend):
    # Paper section 2, test 4: windows on the flap mix in the lower layer's wrinkles, so the plain measure
    # peaks on the flap (a grasp there takes both layers). With continuity the flap is flat on its own
    # (entropy 0) and the peak moves onto the lower layer's wrinkles. normal_window=3: wider normal
    # windows average across the 2 cm step (the normals' edge rule grows with the distance).
    size = 64 if backend == "numpy" else 48
    d, flap, bumps = flap_scene(size)
    c0 = (size - 1) / 2
    opts = dict(intrinsics=(525.0, 525.0, c0, c0), window=17, normal_window=3, backend=backend)
    plain = wj.wrinkledness(d, **opts)
    cont = wj.continuous_wrinkledness(d, **opts)
    p = np.unravel_index(np.argmax(plain), plain.shape)
    c = np.unravel_index(np.argmax(cont), cont.shape)
    assert flap[p] and plain[flap].min() > 0.9 * plain.max()
    assert not flap[c] and cont[flap].max() == 0
    assert min(max(abs(c[0] - b[0]), abs(c[1] - b[1])) for b in bumps) <= 4
    depth_mode = wj.continuous_wrinkledness(d, continuity="depth", continuity_tolerance=0.01, **opts)
    assert depth_mode[flap].max() == 0


def test_two_layers_scene_is_unchanged_by_continuity():
    # The sample scene's fold is one towel thickness (3 mm) over the lower layer: no depth discontinuity
    # at the Kinect's noise, so continuity leaves the choice as it is (docs/extensions.md).
    sc = wj.sample_scene("two_layers", seed=0, shape=(120, 160))
    opts = dict(rgb=sc.rgb, intrinsics=sc.intrinsics, window=9, bins=16, strategy="wrinkledness")
    a = wj.select_grasp(sc.depth, **opts)
    b = wj.select_grasp(sc.depth, continuity="connected", **opts)
    assert max(abs(a.pixel[0] - b.pixel[0]), abs(a.pixel[1] - b.pixel[1])) <= 2


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("mode", ["connected", "depth"])
def test_gradients_finite_and_checked(mode, backend):
    # The Warp backward passes are Warp kernels; the finite differences check them (and the rest of
    # the chain) in float64. One frame and one set of normal options for every stage's gradient test.
    d = jnp.asarray(GRAD_DEPTH)

    def f(x):
        return wj.continuous_wrinkledness(x, window=5, continuity=mode, continuity_tolerance=0.004, backend=backend,
                                          **GRAD_OPTS).sum()

    g = jax.grad(f)(d)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.abs(g))) > 1.0
    check_grads(f, (d,), order=1, modes=["rev"], **GRAD_FD)


@needs_warp
def test_hard_votes_have_zero_gradient():
    g = jax.grad(lambda x: jnp.sum(wj.continuous_wrinkledness(x, window=5, backend="warp",
                                                              **{**GRAD_OPTS, "voting": "hard"})))(
        jnp.asarray(GRAD_DEPTH))
    assert np.all(np.asarray(g) == 0)


def test_errors():
    d = layered(0, SHAPE)
    with pytest.raises(ValueError, match="continuity"):
        wj.continuous_wrinkledness(d, window=5, continuity="layers")
    with pytest.raises(ValueError, match="continuity_tolerance"):
        wj.continuous_wrinkledness(d, window=5, continuity="depth", continuity_tolerance=-1)


# ------------------------------------------------------------------------------------------- Warp


@needs_warp
def test_goes_around_a_wall_but_not_across():
    # A 3 cm wall of depth with a gap in the top row: members of a window beyond the wall come through the
    # gap only (the fixed point of the reference's steps = the breadth-first search's set), and the whole
    # windows the kernel takes from the plain map (no hole, no cut step) sit far from the wall.
    yy, xx = np.mgrid[:20, :24].astype(float)
    d = 0.7 + 0.003 * np.sin(xx / 1.3) * np.cos(yy / 1.7)
    d[2:, 12:14] -= 0.03
    for voting in ("hard", "soft"):
        opts = dict(intrinsics=INTR, window=9, bins=8, voting=voting, normal_window=3)
        ref = wj.continuous_wrinkledness(d, **opts)
        out = wj.continuous_wrinkledness(d, backend="warp", **opts)
        assert_close(ENTROPY, np.float64, "warp", out, ref)
        plain = wj.wrinkledness(d, **opts)
        assert np.abs(ref - plain).max() > 0.1  # the wall changes the windows beside it
        np.testing.assert_allclose(out[:, :4], plain[:, :4], atol=1e-9)


@needs_warp
def test_hard_votes_are_exact_and_jax_input_is_the_same_kernels():
    d = layered(3, SHAPE)
    opts = dict(intrinsics=INTR, window=7, bins=(6, 8), normal_window=3, stride=2)
    a = wj.continuous_wrinkledness(d, backend="warp", **opts)
    b = wj.continuous_wrinkledness(jnp.asarray(d), backend="warp", **opts)
    if jax.default_backend() == "cpu":
        np.testing.assert_array_equal(np.asarray(b), a)
    assert_close(ENTROPY, np.float64, "warp", a, wj.continuous_wrinkledness(d, **opts))


@needs_warp
def test_batch_jit_vmap():
    d = np.stack([layered(0, SHAPE), layered(1, SHAPE)])
    opts = dict(intrinsics=INTR, window=5, bins=6, voting="soft", normal_window=3, backend="warp")
    ref = np.stack([wj.continuous_wrinkledness(x, **{**opts, "backend": "numpy"}) for x in d])
    assert_close(ENTROPY, np.float64, "warp", wj.continuous_wrinkledness(d, **opts), ref)
    f = jax.jit(jax.vmap(lambda x: wj.continuous_wrinkledness(x, **opts)))
    assert_close(ENTROPY, np.float64, "warp", f(jnp.asarray(d)), ref)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("mode", ["connected", "depth"])
def test_on_device(device, voting, mode):
    from wrinkle_jax.kernels import continuity as kcont

    d = layered(8, (40, 48))
    o = dict(DEVICE_BASE, window=9, voting=voting, stride=1, continuity=mode, continuity_factor=0.02,
             continuity_tolerance=0.004)
    out = kcont.continuous_wrinkledness(d, device=device, **o)
    assert_close(ENTROPY, np.float64, "warp", out, wj.continuous_wrinkledness(d, **o))
    if voting == "hard" and device != "cpu":  # fixed-point Q: independent of the thread layout
        np.testing.assert_array_equal(out, kcont.continuous_wrinkledness(d, device="cpu", **o))

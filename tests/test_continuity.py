"""Continuity: windows that keep to the centre's layer of cloth (the paper's fourth experiment)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import wrinkle_jax as wj
from helpers_warp import flap_scene, layered
from tolerances import ENTROPY, GRAD_FD, assert_close
from wrinkle_jax._src.reference import continuity as ref_cont

SHAPE = (16, 18)
INTR = (525.0, 525.0, 8.5, 7.5)


@settings(max_examples=10)
@given(seed=st.integers(0, 10_000), mode=st.sampled_from(["connected", "depth"]),
       voting=st.sampled_from(["hard", "soft"]), joint=st.booleans(), stride=st.sampled_from([1, 2]),
       dtype=st.sampled_from([np.float64, np.float32]))
def test_reference_and_jax_agree(seed, mode, voting, joint, stride, dtype):
    d = layered(seed, SHAPE).astype(dtype)
    opts = dict(intrinsics=INTR, window=7, bins=(6, 8), voting=voting, joint=joint, stride=stride,
                continuity=mode, continuity_tolerance=0.004, normal_window=3, block=3)
    ref = wj.continuous_wrinkledness(d, **opts)
    out = wj.continuous_wrinkledness(jnp.asarray(d), backend="jax", **opts)
    assert out.dtype == dtype and out.shape == ref.shape == (-(-SHAPE[0] // stride), -(-SHAPE[1] // stride))
    assert_close(ENTROPY, dtype, "jax", out, ref)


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


def test_two_layers_the_flap_stops_winning():
    # Paper section 2, test 4: windows on the flap mix in the lower layer's wrinkles, so the plain measure
    # peaks on the flap (a grasp there takes both layers). With continuity the flap is flat on its own
    # (entropy 0) and the peak moves onto the lower layer's wrinkles. normal_window=3: wider normal
    # windows average across the 2 cm step (the normals' edge rule grows with the distance).
    d, flap, bumps = flap_scene(64)
    opts = dict(intrinsics=(525.0, 525.0, 31.5, 31.5), window=17, normal_window=3)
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


def test_gradients_finite_and_checked():
    d = jnp.asarray(np.where(layered(3, (10, 12)) > 0, layered(3, (10, 12)), 0.7))
    intr = (525.0, 525.0, 5.5, 4.5)
    for mode in ("connected", "depth"):
        def f(x, mode=mode):
            return wj.continuous_wrinkledness(x, intrinsics=intr, window=5, bins=6, voting="soft", normal_window=3,
                                              continuity=mode, continuity_tolerance=0.004, backend="jax").sum()

        assert bool(jnp.all(jnp.isfinite(jax.grad(f)(d))))
        check_grads(f, (d,), order=1, modes=["rev"], **GRAD_FD)


def test_errors():
    d = layered(0, SHAPE)
    with pytest.raises(ValueError, match="continuity"):
        wj.continuous_wrinkledness(d, window=5, continuity="layers")
    with pytest.raises(ValueError, match="continuity_tolerance"):
        wj.continuous_wrinkledness(d, window=5, continuity="depth", continuity_tolerance=-1)

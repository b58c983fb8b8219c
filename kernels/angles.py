"""Angles stage, Warp: unit normals -> (inclination, azimuth), and the votes they cast.

Mirrors reference/angles.py. `normal_angles_kernel` converts normals; the vote functions below
(`hard_vote`, `soft_coordinates`, `soft_slot`) are the per-pixel form of joint_votes /
marginal_votes, used by the entropy kernels (entropy.py). They repeat the reference's float
arithmetic operation for operation in the angles' own type (float32 or float64), so a vote lands in
the same bin as the reference's even for angles exactly at a bin edge.

Vote layout, per pixel, K slots of (code, weight):
  joint, hard:     K = 1: i * n_theta + j, or the cap code n_phi * n_theta;
  joint, soft:     K = 4 (+1 cap): slot 2a + b is (i_a * n_theta + j_b, pw_a * tw_b * (1 - cw));
  marginal, hard:  K = 2: slot 0 = i (phi histogram), slot 1 = n_phi + j or the cap n_phi + n_theta;
  marginal, soft:  K = 4 (+1 cap): i_0, i_1 (phi), n_phi + j_0, n_phi + j_1 (theta), cap.
Codes of the theta histogram are offset by n_phi, so both marginal histograms share one code range;
`split` = n_phi tells them apart (joint mode: split = number of codes, one histogram).
"""
import functools
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src.jax_impl import angles as jangles

from ._runtime import (FLOATS, check_jax_device, differentiable, float_dtype, is_jax, jax_callable, resolve_device,
                       stage_vjp, to_warp, wp)

wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def normal_angles_kernel(normals: wp.array(dtype=Any), pi: Any, two_pi: Any, inclination: wp.array(dtype=Any),
                         azimuth: wp.array(dtype=Any)):
    """inclination = arccos(-n_z), azimuth = atan2(n_y, n_x) in [-pi, pi); NaN in, NaN out (per
    component, as NumPy propagates it). One thread per normal.

    pi and 2 pi come in as arguments of the angles' type: a Python float literal in a kernel is a
    float32 constant, which would be wrong in float64.
    """
    i = wp.tid()
    v = normals[i]
    one = type(v[0])(1.0)
    if wp.isnan(v[2]):
        inclination[i] = type(v[0])(wp.nan)
    else:
        inclination[i] = wp.acos(wp.clamp(-v[2], -one, one))
    if wp.isnan(v[0]) or wp.isnan(v[1]):
        azimuth[i] = type(v[0])(wp.nan)
    elif v[0] == type(v[0])(0.0) and v[1] == type(v[0])(0.0):
        azimuth[i] = type(v[0])(0.0)  # the pole: 0 by convention (atan2 of signed zeros gives +-pi)
    else:
        az = wp.atan2(v[1], v[0])
        if az >= pi:
            az = az - two_pi
        azimuth[i] = az


for _t, _v in ((wp.float32, wp.vec3f), (wp.float64, wp.vec3d)):
    wp.overload(normal_angles_kernel, [wp.array(dtype=_v), _t, _t, wp.array(dtype=_t), wp.array(dtype=_t)])


# ------------------------------------------------------------------------------------------ votes
# The binning constants, in the angles' float type T, as NumPy's weak scalar promotion forms them in
# reference/angles.py (scales computed in Python float64, then rounded once to T):
#   phi:   u = (inc - T(lo)) * T(n_phi / (hi - lo))
#   theta: v = (az + T(pi)) * T(n_theta / (2 pi))
#   cap:   hard inc < T(cap); soft cw = clip((T(cap + width) - inc) / T(width), 0, 1)


@wp.struct
class Binning32:
    lo: wp.float32
    phi_scale: wp.float32
    pi: wp.float32
    theta_scale: wp.float32
    n_theta_f: wp.float32
    cap: wp.float32
    cap_edge: wp.float32
    width: wp.float32


@wp.struct
class Binning64:
    lo: wp.float64
    phi_scale: wp.float64
    pi: wp.float64
    theta_scale: wp.float64
    n_theta_f: wp.float64
    cap: wp.float64
    cap_edge: wp.float64
    width: wp.float64


def binning(dtype, bins, inclination_range, polar_cap):
    """The Binning struct of a float dtype (float32 or float64)."""
    n_phi, n_theta = bins
    lo, hi = inclination_range
    width = (hi - lo) / n_phi
    s = Binning64() if np.dtype(dtype) == np.float64 else Binning32()
    cast = np.float64 if np.dtype(dtype) == np.float64 else np.float32
    s.lo, s.phi_scale = cast(lo), cast(n_phi / (hi - lo))
    s.pi, s.theta_scale, s.n_theta_f = cast(math.pi), cast(n_theta / (2 * math.pi)), cast(n_theta)
    s.cap, s.cap_edge, s.width = cast(polar_cap), cast(polar_cap + width), cast(width)
    return s


@wp.func
def floor_mod(a: Any, b: Any):
    """NumPy's float mod: the result has the sign of b (fmod, then + b when the signs differ)."""
    m = wp.mod(a, b)
    if m < type(a)(0.0):
        m = m + b
    return m


@wp.func
def hard_vote(inc: Any, az: Any, bn: Any, n_phi: int, n_theta: int, has_cap: int):
    """(phi bin i, theta bin j, in_cap) of one valid pixel, as reference phi_votes / theta_votes."""
    zero = type(inc)(0.0)
    u = (inc - bn.lo) * bn.phi_scale
    i = int(wp.clamp(wp.floor(u), zero, type(inc)(n_phi - 1)))
    v = (az + bn.pi) * bn.theta_scale
    j = int(floor_mod(wp.floor(v), bn.n_theta_f))
    in_cap = has_cap != 0 and inc < bn.cap
    return i, j, in_cap


@wp.func
def hard_code(k: int, joint: int, n_phi: int, n_theta: int, i: int, j: int, in_cap: bool):
    """Code of hard vote slot k (see the module docstring) of a pixel with bins (i, j) from hard_vote."""
    code = int(0)
    if joint != 0:
        code = i * n_theta + j
        if in_cap:
            code = n_phi * n_theta
    elif k == 0:
        code = i
    else:
        code = n_phi + j
        if in_cap:
            code = n_phi + n_theta
    return code


@wp.func
def soft_coordinates(inc: Any, az: Any, bn: Any, n_phi: int, n_theta: int, has_cap: int):
    """Bilinear vote coordinates of one valid pixel: (i0, i1, f, phi_free, j0, j1, g, cw, cap_free).

    pw = (1 - f, f) on phi bins (i0, i1); tw = (1 - g, g) on theta bins (j0, j1) (circular); cw the
    cap share. phi_free / cap_free: the clip is not active, so d u / d inc and d cw / d inc are
    non-zero (strict inequalities, as jnp.clip's gradient away from ties).
    """
    zero = type(inc)(0.0)
    half = type(inc)(0.5)
    top = type(inc)(n_phi - 1)
    u = (inc - bn.lo) * bn.phi_scale - half
    phi_free = u > zero and u < top
    u = wp.clamp(u, zero, top)
    fi0 = wp.floor(u)
    f = u - fi0
    i0 = int(fi0)
    i1 = wp.min(i0 + 1, n_phi - 1)
    v = floor_mod((az + bn.pi) * bn.theta_scale - half, bn.n_theta_f)
    fj0 = wp.floor(v)
    g = v - fj0
    j0 = int(floor_mod(fj0, bn.n_theta_f))
    j1 = (j0 + 1) % n_theta
    cw = zero
    cap_free = False
    if has_cap != 0:
        raw = (bn.cap_edge - inc) / bn.width
        cap_free = raw > zero and raw < type(inc)(1.0)
        cw = wp.clamp(raw, zero, type(inc)(1.0))
    return i0, i1, f, phi_free, j0, j1, g, cw, cap_free


@wp.func
def soft_slot(k: int, joint: int, n_phi: int, n_theta: int, i0: int, i1: int, f: Any, j0: int, j1: int,
              g: Any, cw: Any):
    """(code, weight) of vote slot k (see the module docstring), the weight in the angles' type with
    the reference's operation order: (pw * tw) * (1 - cw)."""
    one = type(f)(1.0)
    code = int(0)
    wgt = type(f)(0.0)
    if k == 4:
        if joint != 0:
            code = n_phi * n_theta
        else:
            code = n_phi + n_theta
        wgt = cw
    elif joint != 0:
        a = k // 2
        b = k - 2 * a
        ia = i0
        pw = one - f
        if a == 1:
            ia = i1
            pw = f
        jb = j0
        tw = one - g
        if b == 1:
            jb = j1
            tw = g
        code = ia * n_theta + jb
        wgt = (pw * tw) * (one - cw)
    elif k < 2:
        code = i0
        wgt = one - f
        if k == 1:
            code = i1
            wgt = f
    else:
        code = n_phi + j0
        tw = one - g
        if k == 3:
            code = n_phi + j1
            tw = g
        wgt = tw * (one - cw)
    return code, wgt


@wp.func
def soft_slot_derivatives(k: int, joint: int, f: wp.float64, phi_free: bool, g: wp.float64, cw: wp.float64,
                          cap_free: bool, du_dinc: wp.float64, dv_daz: wp.float64, dcw_dinc: wp.float64):
    """(d weight / d inclination, d weight / d azimuth) of vote slot k, in float64."""
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    du = zero
    if phi_free:
        du = du_dinc
    dcw = zero
    if cap_free:
        dcw = dcw_dinc
    d_inc = zero
    d_az = zero
    if k == 4:
        d_inc = dcw
    elif joint != 0:
        a = k // 2
        b = k - 2 * a
        pw = one - f
        dpw = -du
        if a == 1:
            pw = f
            dpw = du
        tw = one - g
        dtw = -dv_daz
        if b == 1:
            tw = g
            dtw = dv_daz
        d_inc = dpw * tw * (one - cw) - pw * tw * dcw
        d_az = pw * dtw * (one - cw)
    elif k < 2:
        d_inc = -du
        if k == 1:
            d_inc = du
    else:
        tw = one - g
        dtw = -dv_daz
        if k == 3:
            tw = g
            dtw = dv_daz
        d_inc = -tw * dcw
        d_az = dtw * (one - cw)
    return d_inc, d_az


def vote_layout(bins, voting, joint, polar_cap):
    """(K slots per pixel, number of codes, split between the marginal histograms)."""
    n_phi, n_theta = bins
    cap = 1 if polar_cap > 0 else 0
    if joint:
        n_codes, split = n_phi * n_theta + cap, n_phi * n_theta + cap
    else:
        n_codes, split = n_phi + n_theta + cap, n_phi
    if voting == "hard":
        k = 1 if joint else 2
    else:
        k = 4 + cap
    return k, n_codes, split


# ----------------------------------------------------------------------------------- host side


def angles_from_normals(normals, inclination=None, azimuth=None):
    """Flat [M] vec3 wp.array -> ([M], [M]) inclination, azimuth wp.arrays (allocated if None)."""
    scalar = wp.float64 if normals.dtype == wp.vec3d else wp.float32
    if inclination is None:
        inclination = wp.empty(normals.shape, dtype=scalar, device=normals.device)
        azimuth = wp.empty(normals.shape, dtype=scalar, device=normals.device)
    wp.launch(normal_angles_kernel, dim=normals.shape, inputs=[normals, scalar(math.pi), scalar(2 * math.pi)],
              outputs=[inclination, azimuth],
              device=normals.device)
    return inclination, azimuth


def _jax_stage_angles(n):
    """The JAX stage's normal_angles (gradient-safe at the pole), NaN normals replaced by the pole."""
    ok = jnp.all(jnp.isfinite(n), axis=-1)
    return jangles.normal_angles(jnp.where(ok[..., None], n, jnp.array([0, 0, -1], n.dtype)))


@functools.cache
def _angles_jax_fn(dtype):
    """JAX [M, 3] normals -> (inclination, azimuth); Warp forward, the JAX stage's VJP backward."""
    scalar, vec = FLOATS[dtype]

    def normal_angles_ffi(normals: wp.array(dtype=vec), inclination: wp.array(dtype=scalar),
                          azimuth: wp.array(dtype=scalar)):
        angles_from_normals(normals, inclination, azimuth)

    call = jax_callable(normal_angles_ffi, num_outputs=2)
    vjp = stage_vjp(_jax_stage_angles)

    def backward(res, ct):
        (n,) = res
        ok = jnp.all(jnp.isfinite(n), axis=-1)
        ci, ca = ct
        return (vjp(n, (jnp.where(ok, ci, 0), jnp.where(ok, ca, 0))),)

    return differentiable(lambda n: tuple(call(n, output_dims=n.shape[:1])), backward)


def _angles_jax(normals):
    """JAX [..., 3] normals -> (inclination, azimuth), differentiable through the JAX stage."""
    dt = float_dtype(normals.dtype)
    flat = normals.reshape((-1, 3)).astype(dt)
    inc, az = _angles_jax_fn(dt)(flat)
    return inc.reshape(normals.shape[:-1]), az.reshape(normals.shape[:-1])


def normal_angles(normals, *, device=None):
    """Spherical angles of unit normals (see wrinkle_jax.normal_angles).

    Args:
      normals: [..., 3] float normals, NaN where missing; NumPy or JAX.
      device: Warp device for NumPy inputs (default "cpu").

    Returns:
      (inclination, azimuth), each [...]: arccos(-n_z) in [0, pi] and atan2(n_y, n_x) in [-pi, pi);
      NaN where the normal is NaN. Float64 input stays float64, other floats give float32.
    """
    if is_jax(normals):
        check_jax_device(device)
        return _angles_jax(normals)
    dev = resolve_device(device)
    normals = np.asarray(normals)
    dt = float_dtype(normals.dtype)
    flat = to_warp(normals.reshape(-1, 3), dt, dev, FLOATS[dt][1])
    inc, az = angles_from_normals(flat)
    return inc.numpy().reshape(normals.shape[:-1]), az.numpy().reshape(normals.shape[:-1])

"""Descriptors stage, Warp: spatially subdivided normal-orientation histograms (FINDDD-like).

Mirrors reference/descriptors.py: the window (odd side w) split into g x g cells, cell k along an
axis spanning the window offsets [floor(k w / g), floor((k + 1) w / g)); each cell holds the joint
(inclination, azimuth) histogram of its pixels' votes (angles.py's hard or soft votes, the polar cap
bin last); the descriptor is the cells' histograms concatenated cell-major.

* `vote_slots_kernel`: one thread per pixel writes its K vote slots (code, float64 weight), hard
  votes with weight 1, code -1 where the pixel casts no vote. Shared with continuity.py.
* `descriptor_field_kernel`: one thread per output pixel adds its window's votes straight into
  its own descriptor (float64; no other thread writes there, so no atomics, and sums of hard votes
  are exact integers). Work per output pixel O(w^2 K), independent of the bin count; the reference's
  integral images cost O(n_bins) per pixel instead.
* `descriptor_field_backward_kernel`: the field is linear in the vote weights, so a vote's cotangent
  is the sum of the field's cotangent at (window, cell, bin) over the windows that hold it: one
  thread per pixel, O((w / stride)^2 K). `chain_kernel` carries it to the angles (the bilinear
  weights' derivatives, angles.soft_slot_derivatives).
* `normalize_kernel`, `descriptor_entropy_kernel`: one thread per descriptor. Their gradients (JAX
  inputs) are the JAX stage's VJP: both are cheap element-wise maps of the field.
"""
import functools
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src.jax_impl import descriptors as jdesc

from . import angles as ang
from . import camera, pipeline
from ._runtime import (DEFAULT, FLOATS, angle_inputs, angles_vjp, check_jax_device, differentiable, float_dtype,
                       is_jax, jax_callable, resolve_device, stage_vjp, to_warp, wp)

wp.set_module_options({"enable_backward": False, "fuse_fp": False})

NORMALIZATIONS = {"none": 0, "l1": 1, "l2": 2, "hellinger": 3}
ENTROPY_MODES = {"cells": 0, "mean": 1, "concat": 2}


# ------------------------------------------------------------------------------------------ votes


@wp.kernel
def vote_slots_kernel(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8),
                      bn: Any, n_phi: int, n_theta: int, joint: int, has_cap: int, hard: int,
                      codes: wp.array4d(dtype=wp.int32), weights: wp.array4d(dtype=wp.float64)):
    """One thread per pixel: its K vote slots (angles.py's layout), code -1 and weight 0 where the pixel
    casts no vote (outside `ok` or an angle NaN). Hard votes weigh 1."""
    n, r, c = wp.tid()
    i = inc[n, r, c]
    a = az[n, r, c]
    if ok[n, r, c] == wp.uint8(0) or not wp.isfinite(i) or not wp.isfinite(a):
        for k in range(codes.shape[3]):
            codes[n, r, c, k] = -1
            weights[n, r, c, k] = wp.float64(0.0)
        return
    if hard != 0:
        pi, tj, in_cap = ang.hard_vote(i, a, bn, n_phi, n_theta, has_cap)
        for k in range(codes.shape[3]):
            codes[n, r, c, k] = ang.hard_code(k, joint, n_phi, n_theta, pi, tj, in_cap)
            weights[n, r, c, k] = wp.float64(1.0)
        return
    i0, i1, f, phi_free, j0, j1, g, cw, cap_free = ang.soft_coordinates(i, a, bn, n_phi, n_theta, has_cap)
    for k in range(codes.shape[3]):
        code, wgt = ang.soft_slot(k, joint, n_phi, n_theta, i0, i1, f, j0, j1, g, cw)
        codes[n, r, c, k] = code
        weights[n, r, c, k] = wp.float64(wgt)


@wp.kernel
def chain_kernel(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8),
                 bn: Any, n_phi: int, n_theta: int, joint: int, has_cap: int, du_dinc: wp.float64,
                 dv_daz: wp.float64, dcw_dinc: wp.float64, adj_w: wp.array4d(dtype=wp.float64),
                 adj_inc: wp.array3d(dtype=Any), adj_az: wp.array3d(dtype=Any)):
    """One thread per pixel: adj_angle = sum over its soft vote slots of adj_w * d weight / d angle."""
    n, r, c = wp.tid()
    i = inc[n, r, c]
    a = az[n, r, c]
    if ok[n, r, c] == wp.uint8(0) or not wp.isfinite(i) or not wp.isfinite(a):
        adj_inc[n, r, c] = type(i)(0.0)
        adj_az[n, r, c] = type(i)(0.0)
        return
    i0, i1, f, phi_free, j0, j1, g, cw, cap_free = ang.soft_coordinates(i, a, bn, n_phi, n_theta, has_cap)
    gi = wp.float64(0.0)
    ga = wp.float64(0.0)
    for k in range(adj_w.shape[3]):
        di, da = ang.soft_slot_derivatives(k, joint, wp.float64(f), phi_free, wp.float64(g), wp.float64(cw),
                                           cap_free, du_dinc, dv_daz, dcw_dinc)
        gi += adj_w[n, r, c, k] * di
        ga += adj_w[n, r, c, k] * da
    adj_inc[n, r, c] = type(i)(gi)
    adj_az[n, r, c] = type(i)(ga)


# ------------------------------------------------------------------------------------ the field


@wp.func
def cell_span(k: int, window: int, cells: int):
    """(start, stop) offsets of cell k along one axis, from the window's first pixel."""
    return (k * window) // cells, ((k + 1) * window) // cells


@wp.kernel
def descriptor_field_kernel(codes: wp.array4d(dtype=wp.int32), weights: wp.array4d(dtype=wp.float64), window: int,
                            cells: int, stride: int, n_codes: int, field: wp.array4d(dtype=wp.float64)):
    """One thread per output pixel (n, oy, ox): field[n, oy, ox, (i g + j) n_codes + b] = the votes for
    bin b of the pixels of cell (i, j) of its window (clipped to the image). `field` starts at 0."""
    n, oy, ox = wp.tid()
    h = codes.shape[1]
    w = codes.shape[2]
    top = oy * stride - window // 2
    left = ox * stride - window // 2
    for i in range(cells):
        r0, r1 = cell_span(i, window, cells)
        for j in range(cells):
            c0, c1 = cell_span(j, window, cells)
            base = (i * cells + j) * n_codes
            for yy in range(wp.max(top + r0, 0), wp.min(top + r1, h)):
                for xx in range(wp.max(left + c0, 0), wp.min(left + c1, w)):
                    if codes[n, yy, xx, 0] >= 0:
                        for k in range(codes.shape[3]):
                            b = codes[n, yy, xx, k]
                            field[n, oy, ox, base + b] = field[n, oy, ox, base + b] + weights[n, yy, xx, k]


@wp.func
def cell_of(offset: int, window: int, cells: int):
    """The cell (along one axis) holding window offset `offset` in [0, window)."""
    k = (offset * cells) // window
    while (k + 1) * window // cells <= offset:
        k += 1
    while (k * window) // cells > offset:
        k -= 1
    return k


@wp.kernel
def descriptor_field_backward_kernel(codes: wp.array4d(dtype=wp.int32), grad: wp.array4d(dtype=Any), window: int,
                                     cells: int, stride: int, n_codes: int, adj_w: wp.array4d(dtype=wp.float64)):
    """One thread per pixel q: adj_w[q, k] = sum over the output pixels p whose window holds q of
    grad[p, cell of q in p's window, code of slot k]."""
    n, qy, qx = wp.tid()
    r = window // 2
    ho = grad.shape[1]
    wo = grad.shape[2]
    for k in range(codes.shape[3]):
        adj_w[n, qy, qx, k] = wp.float64(0.0)
    if codes[n, qy, qx, 0] < 0:
        return
    oy0 = wp.max((qy - r + stride - 1) // stride, 0)  # ceil((qy - r) / stride), qy - r may be < 0
    if qy - r < 0:
        oy0 = 0
    ox0 = wp.max((qx - r + stride - 1) // stride, 0)
    if qx - r < 0:
        ox0 = 0
    for oy in range(oy0, wp.min((qy + r) // stride + 1, ho)):
        i = cell_of(qy - (oy * stride - r), window, cells)
        for ox in range(ox0, wp.min((qx + r) // stride + 1, wo)):
            j = cell_of(qx - (ox * stride - r), window, cells)
            base = (i * cells + j) * n_codes
            for k in range(codes.shape[3]):
                adj_w[n, qy, qx, k] += wp.float64(grad[n, oy, ox, base + codes[n, qy, qx, k]])


@wp.kernel
def normalize_kernel(field: wp.array4d(dtype=wp.float64), mode: int, out: wp.array4d(dtype=Any)):
    """One thread per descriptor: none, l1, l2 or hellinger (sqrt of l1), as reference `normalize`;
    an all-zero descriptor stays zero."""
    n, oy, ox = wp.tid()
    d = field.shape[3]
    zero = wp.float64(0.0)
    norm = zero
    for b in range(d):
        v = field[n, oy, ox, b]
        if mode == 2:
            norm += v * v
        else:
            norm += v
    if mode == 2:
        norm = wp.sqrt(norm)
    for b in range(d):
        v = field[n, oy, ox, b]
        if mode != 0:
            if norm > zero:
                v = v / norm
            else:
                v = zero
            if mode == 3:
                v = wp.sqrt(v)
        out[n, oy, ox, b] = out.dtype(v)


@wp.func
def histogram_entropy(desc: wp.array2d(dtype=Any), row: int, start: int, stop: int):
    """(entropy max(log S - Q / S, 0) in nats, S) of desc[row, start:stop] (0 for S = 0)."""
    s = wp.float64(0.0)
    q = wp.float64(0.0)
    for b in range(start, stop):
        c = wp.float64(desc[row, b])
        s += c
        if c > wp.float64(0.0):
            q += c * wp.log(c)
    h = wp.float64(0.0)
    if s > wp.float64(0.0):
        h = wp.max(wp.log(s) - q / s, wp.float64(0.0))
    return h, s


@wp.kernel
def descriptor_entropy_kernel(desc: wp.array2d(dtype=Any), cells: int, mode: int, log_base: wp.float64,
                              out: wp.array2d(dtype=Any)):
    """One thread per descriptor (row of desc): per-cell entropies (mode 0, out [M, g^2]), their
    vote-weighted mean H(bin | cell) (mode 1, out [M, 1]) or the whole descriptor's (mode 2)."""
    m = wp.tid()
    g2 = cells * cells
    per = desc.shape[1] // g2
    if mode == 2:
        h, s = histogram_entropy(desc, m, 0, desc.shape[1])
        out[m, 0] = out.dtype(h / log_base)
        return
    acc = wp.float64(0.0)
    tot = wp.float64(0.0)
    for c in range(g2):
        h, s = histogram_entropy(desc, m, c * per, (c + 1) * per)
        if mode == 0:
            out[m, c] = out.dtype(h / log_base)
        acc += s * h
        tot += s
    if mode == 1:
        mean = wp.float64(0.0)
        if tot > wp.float64(0.0):
            mean = acc / tot
        out[m, 0] = out.dtype(mean / log_base)


for _t, _b in ((wp.float32, ang.Binning32), (wp.float64, ang.Binning64)):
    _f3 = wp.array3d(dtype=_t)
    _u8 = wp.array3d(dtype=wp.uint8)
    _i4 = wp.array4d(dtype=wp.int32)
    _d4 = wp.array4d(dtype=wp.float64)
    _f64 = wp.float64
    wp.overload(vote_slots_kernel, [_f3, _f3, _u8, _b, int, int, int, int, int, _i4, _d4])
    wp.overload(chain_kernel, [_f3, _f3, _u8, _b, int, int, int, int, _f64, _f64, _f64, _d4, _f3, _f3])
    wp.overload(descriptor_field_backward_kernel, [_i4, wp.array4d(dtype=_t), int, int, int, int, _d4])
    wp.overload(normalize_kernel, [_d4, int, wp.array4d(dtype=_t)])
    wp.overload(descriptor_entropy_kernel, [wp.array2d(dtype=_t), int, int, _f64, wp.array2d(dtype=_t)])


# ----------------------------------------------------------------------------------- host side


def vote_slots(inc, az, ok, bins, voting, joint, inclination_range, polar_cap):
    """[N, H, W] wp.arrays (angles, uint8 validity) -> (codes [N, H, W, K] int32, weights float64)."""
    k, n_codes, split = ang.vote_layout(bins, voting, joint, polar_cap)
    dev = inc.device
    codes = wp.empty(inc.shape + (k,), dtype=wp.int32, device=dev)
    weights = wp.empty(inc.shape + (k,), dtype=wp.float64, device=dev)
    wp.launch(vote_slots_kernel, dim=inc.shape, inputs=vote_args(inc, az, ok, bins, joint, inclination_range,
                                                                  polar_cap) + [int(voting == "hard")],
              outputs=[codes, weights], device=dev)
    return codes, weights, n_codes, split


def vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap):
    dtype = np.float64 if inc.dtype == wp.float64 else np.float32
    bn = ang.binning(dtype, bins, inclination_range, polar_cap)
    return [inc, az, ok, bn, int(bins[0]), int(bins[1]), int(bool(joint)), int(polar_cap > 0)]


def chain_to_angles(inc, az, ok, adj_w, bins, joint, inclination_range, polar_cap, adj_inc=None, adj_az=None):
    """Cotangents of the soft vote weights -> cotangents of the angles ([N, H, W] each)."""
    dev = inc.device
    if adj_inc is None:
        adj_inc = wp.empty(inc.shape, dtype=inc.dtype, device=dev)
        adj_az = wp.empty(inc.shape, dtype=inc.dtype, device=dev)
    lo, hi = inclination_range
    du_dinc = bins[0] / (hi - lo)
    wp.launch(chain_kernel, dim=inc.shape,
              inputs=vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap)
              + [wp.float64(du_dinc), wp.float64(bins[1] / (2 * math.pi)), wp.float64(-du_dinc), adj_w],
              outputs=[adj_inc, adj_az], device=dev)
    return adj_inc, adj_az


def out_shape(shape, stride):
    n, h, w = shape
    return n, -(-h // stride), -(-w // stride)


def raw_field(inc, az, ok, *, window, cells, bins, voting, stride, inclination_range, polar_cap):
    """[N, H, W] wp.arrays -> [N, H', W', g^2 n_codes] float64 vote counts."""
    codes, weights, n_codes, _ = vote_slots(inc, az, ok, bins, voting, True, inclination_range, polar_cap)
    field = wp.zeros(out_shape(inc.shape, stride) + (cells * cells * n_codes,), dtype=wp.float64, device=inc.device)
    wp.launch(descriptor_field_kernel, dim=field.shape[:3], inputs=[codes, weights, window, cells, stride, n_codes],
              outputs=[field], device=inc.device)
    return field


def raw_field_backward(inc, az, ok, grad, *, window, cells, bins, voting, stride, inclination_range, polar_cap,
                       adj_inc=None, adj_az=None):
    codes, weights, n_codes, _ = vote_slots(inc, az, ok, bins, voting, True, inclination_range, polar_cap)
    adj_w = wp.empty(codes.shape, dtype=wp.float64, device=inc.device)
    wp.launch(descriptor_field_backward_kernel, dim=inc.shape, inputs=[codes, grad, window, cells, stride, n_codes],
              outputs=[adj_w], device=inc.device)
    return chain_to_angles(inc, az, ok, adj_w, bins, True, inclination_range, polar_cap, adj_inc, adj_az)


def normalized(field, normalize, dtype, out=None):
    if out is None:
        out = wp.empty(field.shape, dtype=dtype, device=field.device)
    wp.launch(normalize_kernel, dim=field.shape[:3], inputs=[field, NORMALIZATIONS[normalize]], outputs=[out],
              device=field.device)
    return out


def _field_opts(opts):
    return dict(window=int(opts["window"]), cells=int(opts["cells"]), bins=(int(opts["bins"][0]), int(opts["bins"][1])),
                voting=opts["voting"], stride=int(opts["stride"]),
                inclination_range=(float(opts["inclination_range"][0]), float(opts["inclination_range"][1])),
                polar_cap=float(opts["polar_cap"]))


@functools.cache
def _field_jax_fn(dtype, fopts):
    """custom_vjp (inc, az, ok) -> raw field [N, H', W', D] in `dtype` (Warp forward and backward);
    fopts: the sorted (name, value) pairs of _field_opts."""
    opts = dict(fopts)
    scalar = FLOATS[dtype][0]
    f3, f4, u8 = wp.array3d(dtype=scalar), wp.array4d(dtype=scalar), wp.array3d(dtype=wp.uint8)
    _, n_codes, _ = ang.vote_layout(opts["bins"], opts["voting"], True, opts["polar_cap"])
    d = opts["cells"] ** 2 * n_codes

    def descriptor_field_ffi(inc: f3, az: f3, ok: u8, out: f4):
        normalized(raw_field(inc, az, ok, **opts), "none", scalar, out)

    def descriptor_field_backward_ffi(inc: f3, az: f3, ok: u8, grad: f4, adj_inc: f3, adj_az: f3):
        raw_field_backward(inc, az, ok, grad, adj_inc=adj_inc, adj_az=adj_az, **opts)

    return angles_vjp(jax_callable(descriptor_field_ffi), jax_callable(descriptor_field_backward_ffi, num_outputs=2),
                      lambda shape: out_shape(shape, opts["stride"]) + (d,), opts["voting"] == "hard")


@functools.cache
def _normalize_jax_fn(dtype, mode):
    """custom_vjp field -> normalised field: Warp forward, the JAX stage's VJP backward."""
    scalar = FLOATS[dtype][0]
    f4 = wp.array4d(dtype=scalar)

    def normalize_ffi(field: f4, out: f4):
        f64 = wp.empty(field.shape, dtype=wp.float64, device=field.device)
        wp.launch(_cast4_kernel, dim=field.shape, inputs=[field], outputs=[f64], device=field.device)
        normalized(f64, mode, scalar, out)

    call = jax_callable(normalize_ffi)
    vjp = stage_vjp(lambda f: jdesc.normalize(f, mode))
    return differentiable(lambda f: call(f, output_dims=f.shape)[0], lambda res, ct: (vjp(res[0], ct),))


@wp.kernel
def _cast4_kernel(a: wp.array4d(dtype=Any), out: wp.array4d(dtype=wp.float64)):
    n, i, j, k = wp.tid()
    out[n, i, j, k] = wp.float64(a[n, i, j, k])


for _t in (wp.float32, wp.float64):
    wp.overload(_cast4_kernel, [wp.array4d(dtype=_t), wp.array4d(dtype=wp.float64)])


def angle_descriptors(inclination, azimuth, *, valid=None, window, cells, bins, voting, normalize, stride,
                      inclination_range, polar_cap, device=None):
    """Dense subdivided descriptors (see wrinkle_jax.angle_descriptors; options already validated).

    Returns:
      [..., H', W', cells^2 n_codes] in the angles' float type (float64 stays, others float32); NumPy or
      JAX like the input; for JAX input differentiable in the angles (soft votes).
    """
    fopts = _field_opts(dict(window=window, cells=cells, bins=bins, voting=voting, stride=stride,
                             inclination_range=inclination_range, polar_cap=polar_cap))
    jax_input = is_jax(inclination, azimuth, valid)
    if jax_input:
        check_jax_device(device)
    inc, az, ok, dt, single = angle_inputs(inclination, azimuth, valid, jax_input)
    if jax_input:
        out = _field_jax_fn(dt, tuple(sorted(fopts.items())))(inc, az, ok.astype(jnp.uint8))
        if normalize != "none":
            out = _normalize_jax_fn(dt, normalize)(out)
        return out[0] if single else out
    dev = resolve_device(device)
    field = raw_field(to_warp(inc, dt, dev), to_warp(az, dt, dev), to_warp(ok, np.uint8, dev), **fopts)
    out = normalized(field, normalize, FLOATS[dt][0]).numpy()
    return out[0] if single else out


def depth_descriptors(depth, *, intrinsics, mask=None, normal_method, normal_window, depth_change_factor, device=None,
                      config=DEFAULT, **opts):
    """`angle_descriptors` of a depth image's Warp normals (see wrinkle_jax.depth_descriptors); `config`:
    how the normals' kernels run (_runtime.Config), no effect on the result."""
    normal_opts = (tuple(float(v) for v in intrinsics), normal_method, int(normal_window), float(depth_change_factor))
    if is_jax(depth, mask):
        check_jax_device(device)
        z = camera.depth_to_metres_jax(jnp.asarray(depth))
        single = z.ndim == 2
        inc, az = pipeline.angles_from_depth_jax(z[None] if single else z, normal_opts, config)
        valid = None if mask is None else jnp.broadcast_to(jnp.asarray(mask).astype(bool), inc.shape[-2:] if single
                                                           else inc.shape)
        out = angle_descriptors(inc[0] if single else inc, az[0] if single else az, valid=valid, **opts)
        return out
    dev = resolve_device(device)
    z = camera.depth_to_metres_np(depth)
    single = z.ndim == 2
    zb = z[None] if single else z
    inc, az = pipeline.angles_from_depth(to_warp(zb, float_dtype(zb.dtype), dev), *normal_opts, config=config)
    valid = None if mask is None else np.broadcast_to(np.asarray(mask).astype(bool), zb.shape)
    out = angle_descriptors(inc.numpy(), az.numpy(), valid=valid, device=dev, **opts)
    return out[0] if single else out


def _entropy_launch(desc2d, cells, mode, base, out=None):
    cols = cells * cells if mode == "cells" else 1
    if out is None:
        out = wp.empty((desc2d.shape[0], cols), dtype=desc2d.dtype, device=desc2d.device)
    wp.launch(descriptor_entropy_kernel, dim=desc2d.shape[0],
              inputs=[desc2d, int(cells), ENTROPY_MODES[mode], wp.float64(math.log(base))], outputs=[out],
              device=desc2d.device)
    return out


@functools.cache
def _descriptor_entropy_jax_fn(dtype, cells, mode, base):
    """custom_vjp [M, D] descriptors -> [M, g^2] or [M, 1] entropies; Warp forward, the JAX stage's VJP
    backward."""
    scalar = FLOATS[dtype][0]
    f2 = wp.array2d(dtype=scalar)

    def descriptor_entropy_ffi(desc: f2, out: f2):
        _entropy_launch(desc, cells, mode, base, out)

    call = jax_callable(descriptor_entropy_ffi)
    vjp = stage_vjp(lambda d: jdesc.descriptor_entropy(d, cells, mode, base))
    cols = cells * cells if mode == "cells" else 1

    def backward(res, ct):
        return (vjp(res[0], ct if mode == "cells" else ct[:, 0]),)

    return differentiable(lambda d: call(d, output_dims=(d.shape[0], cols))[0], backward)


def descriptor_entropy(descriptors, *, cells, mode, base, device=None):
    """Entropies of a descriptor field [..., g^2 n_codes] (see wrinkle_jax.descriptor_entropy):
    [..., g^2] for mode "cells", [...] otherwise; float64 stays, other types compute in float32."""
    cells, base = int(cells), float(base)
    lead = tuple(descriptors.shape[:-1])
    if is_jax(descriptors):
        check_jax_device(device)
        dt = float_dtype(descriptors.dtype)
        flat = jnp.asarray(descriptors).astype(dt).reshape((-1, descriptors.shape[-1]))
        out = _descriptor_entropy_jax_fn(dt, cells, mode, base)(flat)
    else:
        dev = resolve_device(device)
        a = np.asarray(descriptors)
        dt = float_dtype(a.dtype)
        out = _entropy_launch(to_warp(a.reshape((-1, a.shape[-1])), dt, dev), cells, mode, base).numpy()
    return out.reshape(lead + (cells * cells,)) if mode == "cells" else out.reshape(lead)

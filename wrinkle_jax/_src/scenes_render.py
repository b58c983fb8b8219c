"""Rendering of a sample scene's height field: ray marching, the Kinect depth model, RGB shading.

The frames (camera coordinates, metres): the table plane has unit normal ``n_up`` (towards the camera)
and in-plane axes ``eu``, ``ev``; the towel's axes ``ea``, ``eb`` are those turned by the towel's
angle; a point of the towel at (a, b) and height s is ``origin + a ea + b eb + s n_up``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from .cloth.imaging import LIGHT_DIR, TABLE_RGB, TOWEL_RGB, srgb
from .cloth.noise import SensorView, add_pixel_noise, apply_noise
from .scenes_spec import bilinear, height_grid
from .validation import Intrinsics

# unit vector towards the lamp, camera frame (x right, y down, z forward): the world frame's LIGHT_DIR
_LIGHT = np.array(LIGHT_DIR) * np.array([1.0, -1.0, -1.0])
_SHADOW_STEPS = 14  # samples along a segment towards the projector or the lamp


def _rotation(axis_angle, angle):
    k = np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0])
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _frames(spec, distance):
    """Table and towel frames in camera coordinates (see the module docstring)."""
    rot = _rotation(spec.tilt_axis, spec.tilt)
    n_up = rot @ np.array([0.0, 0.0, -1.0])
    eu, ev = rot @ np.array([1.0, 0.0, 0.0]), rot @ np.array([0.0, 1.0, 0.0])
    ca, sa = math.cos(spec.angle), math.sin(spec.angle)
    ea, eb = ca * eu + sa * ev, -sa * eu + ca * ev
    t0 = np.array([0.0, 0.0, distance])
    origin = t0 + spec.centre[0] * eu + spec.centre[1] * ev
    plane_d = -float(n_up @ t0)  # height = n_up . p + plane_d
    return dict(n_up=n_up, eu=eu, ea=ea, eb=eb, origin=origin, plane_d=plane_d)


def _rays(fr, grid, intr, shape):
    """Every pixel's ray r = (x, y, 1) and, for the rays that may meet the towel's grid (the candidates
    ``ci``), the grid coordinates along them as affine functions of the height s above the table."""
    hgt, wid = shape
    fx, fy, cx, cy = intr
    n_up, ea, eb, origin = fr["n_up"], fr["ea"], fr["eb"], fr["origin"]
    hg, res = grid["h"], grid["res"]
    smax = float(hg.max()) + 1e-3
    cols = (np.arange(wid) - cx) / fx
    rows = (np.arange(hgt) - cy) / fy
    rx, ry = np.meshgrid(cols, rows)
    rx, ry = rx.ravel(), ry.ravel()

    def dot(e):
        return e[0] * rx + e[1] * ry + e[2]

    nr = dot(n_up)
    # t(s) = (s + n_up.origin) / (n_up.r); a(s) = t(s) ea.r - ea.origin; likewise b.
    k0 = float(n_up @ origin)
    ear, ebr = dot(ea), dot(eb)
    eao, ebo = float(ea @ origin), float(eb @ origin)
    # grid coordinates as affine functions of s: gj = j0 + s*dj, gi = i0 + s*di
    j_0 = ((k0 / nr) * ear - eao - grid["a0"]) / res
    i_0 = ((k0 / nr) * ebr - ebo - grid["b0"]) / res
    dj = (ear / nr) / res
    di = (ebr / nr) / res

    n0, n1 = hg.shape
    cand = (((j_0 >= 0) & (j_0 <= n1 - 1) & (i_0 >= 0) & (i_0 <= n0 - 1))
            | ((j_0 + smax * dj >= 0) & (j_0 + smax * dj <= n1 - 1)
               & (i_0 + smax * di >= 0) & (i_0 + smax * di <= n0 - 1)))
    ci = np.flatnonzero(cand)
    cj0, cdj, ci0, cdi = j_0[ci], dj[ci], i_0[ci], di[ci]

    # Upper bound on the surface height near each ray: the grid max-filtered over the farthest a ray
    # (or a projector ray) can travel sideways between the table and the highest point.
    rate = max(float(np.abs(cdi).max(initial=0.0)), float(np.abs(cdj).max(initial=0.0)), 0.7 / res)
    reach = int(math.ceil(smax * rate)) + 1
    hg_max = ndimage.maximum_filter(hg, size=2 * reach + 1, mode="constant")
    s_top = bilinear(hg_max, ci0, cj0) + 1e-3
    return dict(rx=rx, ry=ry, nr=nr, k0=k0, j_0=j_0, i_0=i_0, cand=cand, ci=ci, cj0=cj0, cdj=cdj, ci0=ci0,
                cdi=cdi, s_top=s_top)


def _march(hg, ray):
    """Height of the first crossing of each candidate ray with the surface (0: none above the table).

    Each ray is marched down from above the nearby surface; the first sample at or below the surface
    brackets the visible crossing, which bisection then pins down.
    """
    s_top, ci0, cj0, cdi, cdj = ray["s_top"], ray["ci0"], ray["cj0"], ray["cdi"], ray["cdj"]
    step = 1.5e-3
    s_above = s_top.copy()
    s_below = np.zeros(s_top.size)
    active = np.arange(s_top.size)
    k = 0
    while active.size:
        k += 1
        s = np.maximum(s_top[active] - k * step, 0.0)
        hit = s <= bilinear(hg, ci0[active] + s * cdi[active], cj0[active] + s * cdj[active])
        done = active[hit]
        s_below[done] = s[hit]
        s_above[done] = np.minimum(s[hit] + step, s_top[done])
        active = active[~hit]
    refine = np.flatnonzero(s_below > 0)
    lo, hi = s_below[refine], s_above[refine]
    ri0, rj0, rdi, rdj = ci0[refine], cj0[refine], cdi[refine], cdj[refine]
    for _ in range(7):
        mid = 0.5 * (lo + hi)
        under = mid <= bilinear(hg, ri0 + mid * rdi, rj0 + mid * rdj)
        lo = np.where(under, mid, lo)
        hi = np.where(under, hi, mid)
    s_below[refine] = lo
    return s_below


def _normals(grid, fr, ray, s_hit, npx):
    """Grid coordinates of the seen points, their unit normals (camera frame, towards the camera) and
    every pixel's normal (``n_up`` off the towel's grid)."""
    n_up, ea, eb = fr["n_up"], fr["ea"], fr["eb"]
    gb, ga = np.gradient(grid["h"], grid["res"])
    gi_hit = ray["ci0"] + s_hit * ray["cdi"]
    gj_hit = ray["cj0"] + s_hit * ray["cdj"]
    ha = bilinear(ga, gi_hit, gj_hit)
    hb = bilinear(gb, gi_hit, gj_hit)
    nc = n_up[None, :] - ha[:, None] * ea[None, :] - hb[:, None] * eb[None, :]
    nc /= np.sqrt(np.einsum("ij,ij->i", nc, nc))[:, None]
    normals = np.empty((npx, 3))
    normals[:] = n_up
    normals[ray["ci"]] = nc
    return gi_hit, gj_hit, nc, normals


def _towards(hg, gi, gj, s_hit, s_top, dir_b, dir_a):
    """Samples along each point's segment towards a light source (grid steps `dir_b`, `dir_a` per metre
    of rise), up to the height `s_top`: [(surface height there, rise of the segment), ...]."""
    out = []
    for k in range(1, _SHADOW_STEPS + 1):
        ds = (s_top - s_hit) * (k / _SHADOW_STEPS)
        out.append((bilinear(hg, gi + ds * dir_b, gj + ds * dir_a), ds))
    return out


def _sensor_view(grid, fr, ray, s_hit, gi_hit, gj_hit, nc, z_true, shape, baseline):
    """The `SensorView` of the seen surface: incidence angles, projector shadows, flanks turned away."""
    npx = z_true.size
    ci, s_top, res = ray["ci"], ray["s_top"], grid["res"]
    n_up, ea, eb = fr["n_up"], fr["ea"], fr["eb"]
    pc = np.stack([ray["rx"][ci], ray["ry"][ci], np.ones(ci.size)], axis=1) * z_true[ci, None]
    proj = np.array([baseline, 0.0, 0.0])
    # Projector shadow: march from each seen point towards the projector and look for the surface
    # above that segment (only where something nearby is higher than the point).
    sub = np.flatnonzero(s_top - 1e-3 > s_hit + 5e-4)
    to_p = proj[None, :] - pc[sub]
    s_p = float(n_up @ proj) + fr["plane_d"]  # projector height above the table
    sh = s_hit[sub]
    dir_a = (to_p @ ea) / (s_p - sh) / res
    dir_b = (to_p @ eb) / (s_p - sh) / res
    shadow = np.zeros(sub.size, dtype=bool)
    for hh, ds in _towards(grid["h"], gi_hit[sub], gj_hit[sub], sh, s_top[sub], dir_b, dir_a):
        shadow |= hh > sh + ds + 5e-4
    view = -pc / np.linalg.norm(pc, axis=1, keepdims=True)
    light = proj[None, :] - pc
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    full = {"cos_camera": np.einsum("ij,ij->i", nc, view), "cos_projector": np.einsum("ij,ij->i", nc, light),
            # off the grid the table faces the camera: no flank losses there
            "away": (nc @ fr["eu"]) < 0, "projector_shadow": np.zeros(ci.size, bool)}
    full["projector_shadow"][sub[shadow]] = True
    for key, v in full.items():
        a = np.zeros(npx, v.dtype)
        a[ci] = v
        full[key] = a.reshape(shape)
    return SensorView(depth=z_true.reshape(shape), sampled=ray["cand"].reshape(shape), **full)


def _lamp_light(grid, fr, ray, s_hit, gi_hit, gj_hit, shape):
    """[H * W] share of the lamp reaching each pixel: cast shadows of a directional lamp, found by
    marching from each seen point towards the light, with a soft edge (the lamp is not a point)."""
    ci, s_top, res = ray["ci"], ray["s_top"], grid["res"]
    sub = np.flatnonzero(s_top - 1e-3 > s_hit + 5e-4)
    lit = np.ones(shape[0] * shape[1])
    if sub.size:
        rise = float(_LIGHT @ fr["n_up"])  # height gained per unit length towards the light
        step_a, step_b = float(_LIGHT @ fr["ea"]) / rise / res, float(_LIGHT @ fr["eb"]) / rise / res
        sh = s_hit[sub]
        occ = np.zeros(sub.size)
        for hh, ds in _towards(grid["h"], gi_hit[sub], gj_hit[sub], sh, s_top[sub], step_b, step_a):
            occ = np.maximum(occ, np.clip((hh - sh - ds) / 2e-3, 0.0, 1.0))
        lit[ci[sub]] = 1.0 - occ
    return ndimage.gaussian_filter(lit.reshape(shape), 1.2 * shape[1] / 640.0).ravel()


def render(spec, shape, distance, noise, rng, texture_rng) -> dict:
    """Render a scene description: the `Scene` fields but name and seed (arrays not yet read-only).

    `noise` is the depth model (a `KinectNoise` or `ToFNoise`) or None; with a model the RGB image has pixel noise.
    """
    hgt, wid = shape
    intr = Intrinsics.kinect_v1(shape)
    fr = _frames(spec, distance)
    grid = height_grid(spec)
    ray = _rays(fr, grid, intr, shape)
    ci = ray["ci"]
    s_hit = _march(grid["h"], ray)
    cloth_c = s_hit > 0.5 * spec.thickness
    s_hit = np.where(cloth_c, s_hit, 0.0)

    height = np.zeros(hgt * wid)
    height[ci] = s_hit
    mask = np.zeros(hgt * wid, dtype=bool)
    mask[ci] = cloth_c
    z_true = (height + ray["k0"]) / ray["nr"]  # t(s) with r_z = 1 is the depth
    gi_hit, gj_hit, nc, normals = _normals(grid, fr, ray, s_hit, hgt * wid)

    if noise is not None:
        view = _sensor_view(grid, fr, ray, s_hit, gi_hit, gj_hit, nc, z_true, shape, noise.baseline)
        depth_m, holes = apply_noise(view, intr, noise, rng)
        depth = np.where(holes != 0, 0, np.clip(np.rint(depth_m * 1000.0), 1, 65535)).astype(np.uint16)
    else:
        holes = np.zeros(shape, dtype=np.uint8)
        depth = np.clip(np.rint(z_true * 1000.0), 1, 65535).astype(np.uint16).reshape(shape)

    lit = _lamp_light(grid, fr, ray, s_hit, gi_hit, gj_hit, shape)
    rgb = _shade(spec, grid, shape, mask, normals, fr["n_up"], lit, ci, gi_hit, gj_hit, ray["j_0"],
                 ray["i_0"], noise is not None, rng, texture_rng)
    to_pixel = _feature_projector(grid, fr, intr, shape)
    feats = {"towel_center": (0.0, 0.0), **spec.features}
    features = {k: ([to_pixel(p) for p in v] if isinstance(v, list) else to_pixel(v))
                for k, v in feats.items()}
    return dict(depth=depth, rgb=rgb, mask=mask.reshape(shape), height=height.reshape(shape).astype(np.float32),
                intrinsics=intr, features=features, holes=holes,
                table_plane=(tuple(float(v) for v in fr["n_up"]), fr["plane_d"]))


def _feature_projector(grid, fr, intr, shape):
    fx, fy, cx, cy = intr
    origin, ea, eb, n_up = fr["origin"], fr["ea"], fr["eb"], fr["n_up"]

    def to_pixel(p):
        a, b = float(p[0]), float(p[1])
        s = float(bilinear(grid["h"], np.array([(b - grid["b0"]) / grid["res"]]),
                           np.array([(a - grid["a0"]) / grid["res"]]))[0])
        x, y, z = origin + a * ea + b * eb + s * n_up
        row = int(np.clip(round(fy * y / z + cy), 0, shape[0] - 1))
        col = int(np.clip(round(fx * x / z + cx), 0, shape[1] - 1))
        return (row, col)

    return to_pixel


def _shade(spec, grid, shape, mask, normals, n_up, lit, ci, gi_hit, gj_hit, j_0, i_0, noise, rng,
           tex_rng):
    """Lambertian colour image [H, W, 3] uint8 from albedo, true normals and a fixed light."""
    hgt, wid = shape
    npx = hgt * wid
    res = grid["res"]

    # Towel albedo with a hem (8 mm from the edge of the top layer) and a faint terry texture.
    towel = np.array(TOWEL_RGB)
    a_top = np.zeros(npx)
    b_top = np.zeros(npx)
    a_top[ci] = bilinear(grid["a_top"], gi_hit, gj_hit)
    b_top[ci] = bilinear(grid["b_top"], gi_hit, gj_hit)
    edge = np.minimum(spec.length / 2 - np.abs(a_top), spec.width / 2 - np.abs(b_top))
    hem = np.where(mask & (edge < 0.008), np.float32(0.8), np.float32(1.0))
    terry = ndimage.gaussian_filter(tex_rng.standard_normal(shape, dtype=np.float32), 0.8).ravel()
    terry *= 0.06 / max(float(terry.std()), 1e-9)

    # Table albedo with a faint wood grain along the table's own coordinates.
    ta = (j_0 * res + grid["a0"]).astype(np.float32)
    tb = (i_0 * res + grid["b0"]).astype(np.float32)
    wobble = np.zeros(npx, dtype=np.float32)
    for _ in range(3):
        fa, fb = tex_rng.uniform(-40.0, 40.0, size=2)  # cycles per metre
        wobble += np.sin(np.float32(2 * math.pi) * (np.float32(fa) * ta + np.float32(fb) * tb)
                         + np.float32(tex_rng.uniform(0, 2 * math.pi)))
    grain = 1.0 + 0.03 * np.sin(np.float32(2 * math.pi / 0.007) * (0.9 * ta + 0.3 * tb) + 2.0 * wobble)

    albedo = np.where(mask[:, None], towel.astype(np.float32)[None, :] * (hem * (1.0 + terry))[:, None],
                      np.array(TABLE_RGB, dtype=np.float32)[None, :] * grain[:, None])

    ambient = 0.35
    lam = np.clip(normals @ _LIGHT, 0.0, None) * lit / float(n_up @ _LIGHT)
    shade = ambient + (1.0 - ambient) * lam
    yy = (np.arange(hgt, dtype=np.float32)[:, None] - hgt / 2) / hgt
    xx = np.arange(wid, dtype=np.float32)[None, :] / wid
    # lens falloff, and the lamp stands to the left
    vignette = (1.0 - 0.3 * (yy * yy + (xx - 0.5) ** 2)) * (1.1 - 0.2 * xx)
    gain = (shade.reshape(shape) * vignette * 1.25).astype(np.float32)
    img = albedo.reshape(hgt, wid, 3) * gain[..., None]
    # the colour camera's optics and demosaicing blur a little
    img = ndimage.gaussian_filter(img.reshape(hgt, wid, 3), (0.6, 0.6, 0.0))
    img = srgb(img)
    if noise:
        add_pixel_noise(img, rng)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)

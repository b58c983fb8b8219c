"""The sample scenes' geometry: a seeded towel description (`_Spec`) per variant and its height field.

Towel frame: a along the long side, b along the short side, origin at the towel's centre, metres.
Every draw comes from the one geometry stream passed in, in a fixed order, so a scene is a
deterministic function of its seed.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .cloth.imaging import smootherstep

_GRID_RES = 1e-3  # height-field grid spacing, metres
_GRID_MARGIN = 0.08  # grid margin around the towel rectangle, metres


# ----------------------------------------------------------------------------------------------------
# Scene description (towel frame: a along the long side, b along the short side, origin at the centre)


@dataclasses.dataclass
class _Spec:
    length: float
    width: float
    thickness: float
    angle: float  # towel rotation in the table plane, radians
    centre: tuple[float, float]  # towel centre in the table frame (u, v), metres
    tilt_axis: float  # azimuth of the table tilt axis, radians
    tilt: float  # table tilt, radians
    fold: dict | None = None  # q (point on fold line), m (unit normal towards the folded part), loop
    shapes: list = dataclasses.field(default_factory=list)  # (kind, params) height features
    features: dict = dataclasses.field(default_factory=dict)  # name -> (a, b) or list of them


def _ridge_points(p, n=11):
    """Sample points (a, b) along a ridge's centre line."""
    s = np.linspace(-0.5, 0.5, n) * p["length"]
    return np.stack(_arc_point(p, s), axis=-1)


def _arc_point(p, s):
    """Point at arc length s (from the midpoint) along a ridge's centre line."""
    h, k = p["heading"], p["curvature"]
    (ma, mb) = p["mid"]
    ta, tb = math.cos(h), math.sin(h)
    na, nb = -tb, ta
    if abs(k) < 1e-6:
        return ma + s * ta, mb + s * tb
    r = 1.0 / k
    ca, cb = ma + r * na, mb + r * nb
    phi = s * k  # rotation angle around the centre (counter-clockwise for k > 0)
    ua, ub = -r * na, -r * nb
    c, sn = np.cos(phi), np.sin(phi)
    return ca + c * ua - sn * ub, cb + sn * ua + c * ub


def _ridge_height(a, b, p):
    """Gaussian-profile ridge along a straight or circular centre line, tapered at both ends."""
    h, k = p["heading"], p["curvature"]
    ma, mb = p["mid"]
    ta, tb = math.cos(h), math.sin(h)
    na, nb = -tb, ta
    if abs(k) < 1e-6:
        da, db = a - ma, b - mb
        s = da * ta + db * tb
        d = da * na + db * nb
    else:
        r = 1.0 / k
        qa, qb = a - (ma + r * na), b - (mb + r * nb)
        ua, ub = -r * na, -r * nb
        s = np.arctan2(ua * qb - ub * qa, ua * qa + ub * qb) * r
        d = abs(r) - np.hypot(qa, qb)
    x = s / p["length"] + 0.5
    t0, t1 = p["taper"]
    taper = smootherstep(x / t0) * smootherstep((1.0 - x) / t1)
    amp, freq, phase = p["wobble"]
    wob = 1.0 + amp * np.sin(2 * math.pi * freq * x + phase)  # cloth ridges are not uniform
    return p["height"] * wob * np.exp(-0.5 * (d / (p["sigma"] * wob)) ** 2) * taper


def _ridge_bbox(p):
    pts = _ridge_points(p, 21)
    m = 4.0 * p["sigma"]
    return pts[:, 0].min() - m, pts[:, 0].max() + m, pts[:, 1].min() - m, pts[:, 1].max() + m


def _ridge_peak(p):
    """Arc-length position of the middle of the ridge's untapered part."""
    t0, t1 = p["taper"]
    x = 0.5 * (t0 + 1.0 - t1)
    return _arc_point(p, (x - 0.5) * p["length"])


def _bump_height(a, b, p):
    """Anisotropic bump: Gaussian (power 2), flat-topped super-Gaussian for larger powers."""
    c, s = math.cos(p["angle"]), math.sin(p["angle"])
    da, db = a - p["centre"][0], b - p["centre"][1]
    x = (da * c + db * s) / p["ax"]
    y = (-da * s + db * c) / p["ay"]
    q = p["power"]
    if p.get("round", False):
        r = (x * x + y * y) ** (0.5 * q)  # elliptic outline, flat top for q > 2
    else:
        r = np.abs(x) ** q + np.abs(y) ** q  # rounded-rectangle outline for q > 2
    z = p["height"] * np.exp(-0.5 * r) if q == 2 else p["height"] * np.exp(-r)
    if p.get("dome"):
        # a faint dome on a flat top, so that its highest point is unique and central
        z = z * (1.0 + p["dome"] * (1.0 - x * x - y * y))
    return z


def _bump_bbox(p):
    r = 4.0 * max(p["ax"], p["ay"])
    return p["centre"][0] - r, p["centre"][0] + r, p["centre"][1] - r, p["centre"][1] + r


def _in_rect(a, b, length, width):
    return (np.abs(a) <= 0.5 * length) & (np.abs(b) <= 0.5 * width)


def _new_spec(rng) -> _Spec:
    return _Spec(
        length=0.40 * rng.uniform(0.95, 1.05),
        width=0.30 * rng.uniform(0.95, 1.05),
        thickness=0.003 * rng.uniform(0.9, 1.1),
        angle=math.radians(rng.uniform(-20.0, 20.0)),
        centre=(rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03)),
        tilt_axis=rng.uniform(-math.pi, math.pi),
        tilt=math.radians(rng.uniform(0.3, 2.0)),
    )


def _corners(spec):
    """The towel corners (a, b) and their unit inward diagonal and edge directions."""
    out = []
    for sa in (-1.0, 1.0):
        for sb in (-1.0, 1.0):
            corner = np.array([sa * spec.length / 2, sb * spec.width / 2])
            e1 = np.array([-sa, 0.0])  # along the long edge, inwards
            e2 = np.array([0.0, -sb])  # along the short edge, inwards
            diag = -corner / np.linalg.norm(corner)
            out.append((corner, e1, e2, diag))
    return out


def _ridge(rng, mid, heading, *, height, sigma, length, curvature=0.0, taper=(0.35, 0.35)):
    wobble = (rng.uniform(0.0, 0.15), rng.uniform(0.5, 1.5), rng.uniform(0.0, 2 * math.pi))
    return dict(mid=(float(mid[0]), float(mid[1])), heading=float(heading), length=float(length),
                curvature=float(curvature), height=float(height), sigma=float(sigma),
                taper=(float(taper[0]), float(taper[1])), wobble=wobble)


def _corner_ridge(rng, corner, diag, *, height):
    length = rng.uniform(0.08, 0.11)
    heading = math.atan2(diag[1], diag[0]) + math.radians(rng.uniform(-10, 10))
    start = corner + 0.012 * diag
    mid = start + 0.5 * length * np.array([math.cos(heading), math.sin(heading)])
    return _ridge(rng, mid, heading, height=height, sigma=rng.uniform(0.008, 0.012), length=length,
                  curvature=rng.uniform(-3.0, 3.0), taper=(0.2, 0.55))


def _corner_fold(spec, rng, corner, e1, e2):
    l1, l2 = rng.uniform(0.09, 0.13, size=2)
    p1, p2 = corner + l1 * e1, corner + l2 * e2
    d = (p2 - p1) / np.linalg.norm(p2 - p1)
    m = np.array([-d[1], d[0]])
    if np.dot(corner - p1, m) < 0:
        m = -m
    q = 0.5 * (p1 + p2)
    return dict(q=q, m=m, loop=rng.uniform(0.004, 0.007), ends=(p1, p2))


def _fold_loop_top(spec):
    f = spec.fold
    return f["q"] - f["loop"] * f["m"]


def _far_enough(points, others, margin):
    for pts, m in others:
        dist = np.linalg.norm(points[:, None, :] - pts[None, :, :], axis=-1)
        if dist.min() < margin + m:
            return False
    return True


def _inside(points, spec, margin):
    return bool(np.all(np.abs(points[:, 0]) <= spec.length / 2 - margin)
                and np.all(np.abs(points[:, 1]) <= spec.width / 2 - margin))


def _place_ridges(spec, rng, count, others, *, height, sigma, length, curvature, region=None,
                  heading=None, edge_margin=(3.0, 0.01), minimum=None, tries=400, rounds=8):
    """Rejection-sample ``count`` ridges inside the towel, away from ``others`` (points, margin).

    Early ridges can leave no room for later ones; then the round starts over (the stream of draws
    goes on, so the result is still a deterministic function of the seed).
    """
    need = count if minimum is None else minimum
    best = []
    for _ in range(rounds):
        placed, taken = [], list(others)
        for _ in range(tries):
            if len(placed) == count:
                break
            sg = rng.uniform(*sigma)
            ln = rng.uniform(*length)
            k = rng.choice([-1.0, 1.0]) * rng.uniform(*curvature)
            k = float(np.clip(k, -1.5 / ln, 1.5 / ln))
            if region is None:
                mid = rng.uniform(-0.5, 0.5, size=2) * np.array([spec.length, spec.width])
            else:
                mid = np.array([rng.uniform(*region[0]), rng.uniform(*region[1])])
            hd = rng.uniform(-math.pi, math.pi) if heading is None else rng.uniform(*heading)
            p = _ridge(rng, mid, hd, height=rng.uniform(*height), sigma=sg, length=ln, curvature=k)
            pts = _ridge_points(p)
            if not _inside(pts, spec, edge_margin[0] * sg + edge_margin[1]):
                continue
            if not _far_enough(pts, taken, 3.0 * sg):
                continue
            placed.append(p)
            taken.append((pts, 3.0 * sg + 0.012))
        if len(placed) > len(best):
            best = placed
        if len(best) >= need:
            return best
    raise RuntimeError(f"could not place {need} ridges; this is a bug in the scene generator")


def build_spec(name, rng) -> _Spec:
    spec = _new_spec(rng)
    feats = {}
    _VARIANTS[name](spec, rng, _corners(spec), feats)
    spec.features = feats
    return spec


def _default(spec, rng, corners, feats):
    """Ridges, a wrinkle at one corner and another corner folded over."""
    order = rng.permutation(4)
    fc, wc = corners[order[0]], corners[order[1]]
    spec.fold = _corner_fold(spec, rng, fc[0], fc[1], fc[2])
    cr = _corner_ridge(rng, wc[0], wc[3], height=rng.uniform(0.022, 0.035))
    spec.shapes.append(("ridge", cr))
    refl = 2 * spec.fold["q"] - fc[0]  # roughly the reflected corner
    fold_pts = np.stack([fc[0], refl, spec.fold["ends"][0], spec.fold["ends"][1],
                         0.5 * (fc[0] + refl)])
    others = [(fold_pts, 0.03), (_ridge_points(cr), 0.03)]
    ridges = _place_ridges(spec, rng, int(rng.integers(3, 5)), others, minimum=3, height=(0.015, 0.04),
                           sigma=(0.005, 0.0125), length=(0.07, 0.15), curvature=(0.0, 9.0))
    spec.shapes += [("ridge", p) for p in ridges]
    feats["ridges"] = [_ridge_peak(p) for p in ridges]
    feats["corner_wrinkle"] = _ridge_peak(cr)
    feats["fold"] = _fold_loop_top(spec)


def _center_wrinkle(spec, rng, corners, feats):
    """One clear peak near the centre, two faint creases running out from it."""
    c = rng.uniform(-0.02, 0.02, size=2)
    ang = rng.uniform(-math.pi, math.pi)
    ax = rng.uniform(0.018, 0.025)
    spec.shapes.append(("bump", dict(centre=c, angle=ang, ax=ax, ay=rng.uniform(0.012, 0.016),
                                     height=rng.uniform(0.03, 0.045), power=2)))
    first = rng.uniform(-math.pi, math.pi)
    for hd in (first, first + rng.uniform(0.6, 1.4) * math.pi):
        ln = rng.uniform(0.06, 0.09)
        mid = c + (0.5 * ln + 0.5 * ax) * np.array([math.cos(hd), math.sin(hd)])
        spec.shapes.append(("ridge", _ridge(rng, mid, hd, height=rng.uniform(0.004, 0.007),
                                            sigma=rng.uniform(0.004, 0.006), length=ln,
                                            curvature=rng.uniform(-4, 4), taper=(0.1, 0.6))))
    feats["peak"] = c


def _corner_wrinkle(spec, rng, corners, feats):
    """One wrinkle at a corner."""
    wc = corners[int(rng.integers(4))]
    cr = _corner_ridge(rng, wc[0], wc[3], height=rng.uniform(0.02, 0.03))
    spec.shapes.append(("ridge", cr))
    feats["corner_wrinkle"] = _ridge_peak(cr)


def _high_flat(spec, rng, corners, feats):
    """A broad, high plateau and a lower real wrinkle elsewhere."""
    side = rng.choice([-1.0, 1.0])
    ax, ay = rng.uniform(0.045, 0.06), rng.uniform(0.035, 0.05)
    c = np.array([side * (spec.length / 2 - ax - 0.03), rng.uniform(-0.03, 0.03)])
    plateau = dict(centre=c, angle=rng.uniform(-0.3, 0.3), ax=ax, ay=ay,
                   height=rng.uniform(0.038, 0.045), power=8, dome=rng.uniform(0.008, 0.015))
    spec.shapes.append(("bump", plateau))
    wr = _place_ridges(spec, rng, 1, [(c[None, :], 2.2 * max(ax, ay) + 0.02)],
                       height=(0.02, 0.028), sigma=(0.006, 0.009), length=(0.06, 0.10),
                       curvature=(0.0, 6.0), region=(sorted((-side * spec.length / 2, 0.0)),
                                                     (-spec.width / 2, spec.width / 2)))
    spec.shapes += [("ridge", p) for p in wr]
    feats["plateau"] = c
    feats["wrinkle"] = _ridge_peak(wr[0])


def _two_layers(spec, rng, corners, feats):
    """About two thirds of the towel folded over, two small wrinkles in the uncovered strip."""
    side = rng.choice([-1.0, 1.0])
    af = rng.uniform(0.04, 0.055)
    tilt = math.radians(rng.uniform(-6, 6))
    m = side * np.array([math.cos(tilt), math.sin(tilt)])
    q = np.array([side * af, rng.uniform(-0.02, 0.02)])
    spec.fold = dict(q=q, m=m, loop=rng.uniform(0.004, 0.007))
    # the uncovered strip lies between the towel's near end and the folded layer's free edge
    a_near = -side * spec.length / 2
    a_free = side * (2 * af - spec.length / 2)
    strip = sorted((a_near, a_free))
    centre_a = 0.5 * (strip[0] + strip[1])
    # keep the wrinkles off the folded layer's free edge (the reflected far end of the towel)
    end = np.stack([np.full(21, side * spec.length / 2), np.linspace(-0.5, 0.5, 21) * spec.width], 1)
    free_edge = end - 2 * ((end - q) @ m)[:, None] * m[None, :]
    wr = _place_ridges(spec, rng, 2, [(free_edge, 0.006)], height=(0.015, 0.022),
                       sigma=(0.005, 0.007), length=(0.04, 0.065), curvature=(0.0, 8.0),
                       region=((centre_a - 0.006, centre_a + 0.006),
                               (-spec.width / 2, spec.width / 2)),
                       heading=(math.pi / 2 - 0.25, math.pi / 2 + 0.25), edge_margin=(2.0, 0.006))
    spec.shapes += [("ridge", p) for p in wr]
    feats["fold"] = _fold_loop_top(spec)
    feats["wrinkles"] = [_ridge_peak(p) for p in wr]


def _concave(spec, rng, corners, feats):
    """A bowl-like dent in a mound of cloth, next to a convex wrinkle."""
    c = np.array([rng.uniform(-0.08, -0.04), rng.uniform(-0.03, 0.03)])
    if rng.random() < 0.5:
        c[0] = -c[0]
    ang = rng.uniform(-0.4, 0.4)
    ax, ay = rng.uniform(0.06, 0.07), rng.uniform(0.048, 0.055)
    spec.shapes.append(("bump", dict(centre=c, angle=ang, ax=ax, ay=ay,
                                     height=rng.uniform(0.034, 0.037), power=4, round=True)))
    spec.shapes.append(("dent", dict(centre=c, angle=ang, ax=rng.uniform(0.022, 0.026),
                                     ay=rng.uniform(0.016, 0.019),
                                     height=rng.uniform(0.023, 0.026), power=2)))
    # a convex wrinkle beside the mound, on the towel's wider side
    toward = -np.sign(c[0])
    mid = np.array([c[0] + toward * (ax + rng.uniform(0.045, 0.06)), c[1] + rng.uniform(-0.03, 0.03)])
    wr = _ridge(rng, mid, math.pi / 2 + rng.uniform(-0.4, 0.4), height=rng.uniform(0.022, 0.03),
                sigma=rng.uniform(0.007, 0.01), length=rng.uniform(0.08, 0.12),
                curvature=rng.uniform(-5, 5))
    spec.shapes.append(("ridge", wr))
    feats["concavity"] = c
    feats["wrinkle"] = _ridge_peak(wr)


_VARIANTS = {"default": _default, "center_wrinkle": _center_wrinkle, "corner_wrinkle": _corner_wrinkle,
             "high_flat": _high_flat, "two_layers": _two_layers, "concave": _concave}


# ----------------------------------------------------------------------------------------------------
# Height field on a grid in the towel frame


def height_grid(spec):
    """Height field [Nb, Na] on the towel-frame grid, plus the top layer's towel coordinates."""
    res = _GRID_RES
    a_ax = np.arange(-spec.length / 2 - _GRID_MARGIN, spec.length / 2 + _GRID_MARGIN + res, res)
    b_ax = np.arange(-spec.width / 2 - _GRID_MARGIN, spec.width / 2 + _GRID_MARGIN + res, res)
    a, b = np.meshgrid(a_ax, b_ax)
    th = spec.thickness
    in_a = _in_rect(a, b, spec.length, spec.width)
    a_top, b_top = a, b
    loop = None
    if spec.fold is None:
        layers = in_a.astype(np.float64)
        folded = np.zeros_like(in_a)
    else:
        q, m, rl = spec.fold["q"], spec.fold["m"], spec.fold["loop"]
        side = (a - q[0]) * m[0] + (b - q[1]) * m[1]
        near = side <= 0
        ar, br = a - 2 * side * m[0], b - 2 * side * m[1]
        in_a = in_a & near
        folded = _in_rect(ar, br, spec.length, spec.width) & near
        layers = in_a.astype(np.float64) + folded
        a_top, b_top = np.where(folded, ar, a), np.where(folded, br, b)
        # Rounded fold edge: the folded layer loops over with radius rl (vertical at the edge itself),
        # then settles onto the double layer within a couple of centimetres.
        x = side + rl
        cap = rl + np.sqrt(np.clip(rl * rl - x * x, 0.0, None))
        tail = 2 * rl * np.exp(-0.5 * (np.minimum(x, 0.0) / 0.012) ** 2)
        loop = np.where(x >= 0, cap, tail)
        loop = np.where(folded, loop, 0.0)
    footprint = layers > 0
    h = th * layers
    if loop is not None:
        h = np.maximum(h, loop)
    wr = np.zeros_like(h)
    for kind, p in spec.shapes:
        if kind == "ridge":
            box, fn = _ridge_bbox(p), _ridge_height
        else:
            box, fn = _bump_bbox(p), _bump_height
        j0, j1 = np.searchsorted(a_ax, [box[0], box[1]])
        i0, i1 = np.searchsorted(b_ax, [box[2], box[3]])
        sl = (slice(i0, i1), slice(j0, j1))
        z = fn(a[sl], b[sl], p)
        if kind == "dent":
            wr[sl] -= z
        else:
            wr[sl] = np.maximum(wr[sl], z)
    h = np.where(footprint, h + np.maximum(wr, 0.0), 0.0)
    return dict(h=h, a0=a_ax[0], b0=b_ax[0], res=res, footprint=footprint, a_top=a_top, b_top=b_top)


def bilinear(grid, gi, gj):
    """Bilinear lookup of ``grid`` at fractional (row, col); 0 outside (the grid's rim is 0)."""
    n0, n1 = grid.shape
    gi = np.clip(gi, 0.0, n0 - 1.000001)
    gj = np.clip(gj, 0.0, n1 - 1.000001)
    i0 = gi.astype(np.intp)
    j0 = gj.astype(np.intp)
    fi = gi - i0
    fj = gj - j0
    flat = grid.ravel()
    idx = i0 * n1 + j0
    top = flat[idx] * (1.0 - fj) + flat[idx + 1] * fj
    bot = flat[idx + n1] * (1.0 - fj) + flat[idx + n1 + 1] * fj
    return top * (1.0 - fi) + bot * fi



"""Feature stack for learned grasp scorers: depth [N, H, W] -> [N, H, W, C].

Channels, in order (`feature_names`):
  entropy_<w>        for every window w in `scales`: the windowed entropy of the joint
                     (inclination, azimuth) histogram with tempered soft votes (nats; at
                     temperature 1 exactly `wrinkledness(voting="soft", window=w)`);
  curvature          the signed mean curvature of `concavity` (1/m, concave > 0; 0 where undefined);
  height             height above the table plane (metres; 0 at holes), as `graspability`'s cue;
  descriptor_mean    H(bin | cell) of the window's cells x cells descriptor (`descriptor_entropy`
                     mode "mean" on `depth_descriptors(..., normalize="none")`), tempered votes;
  descriptor_concat  H(cell) + H(bin | cell) of the same descriptor (mode "concat").

The temperatures are the tent half-widths of the soft votes in bins (`reference.py` defines the
vote; 1 = the package's bilinear vote), one for the entropy bins and one for the descriptor bins;
they may be traced (learned). Features are computed in float32 (float64 kept): the normals of depth
in bfloat16 or float16 (a 0.4 % step at 0.75 m is 3 mm, more than the folds' relief) and entropies
of counts up to window^2 in half precision (bf16 holds integers exactly only up to 256, and
log S - (sum c log c) / S cancels) are not sound, so half-precision depth is computed in float32.
Cast the stack to a lower precision afterwards, for the network that reads it.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .. import api, extensions
from .. import validation as v
from ..api import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG

CUE_NAMES = ("curvature", "height", "descriptor_mean", "descriptor_concat")
# Tent votes reach at most SUPPORT bins either side of a vote's coordinate; temperatures lie in
# (TEMPERATURE_MIN, SUPPORT]: at 1/2 a vote halfway between two bin centres would reach no bin.
SUPPORT = 2
TEMPERATURE_MIN = 0.5


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
    """The static (non-learnable) options of the feature stack; hashable, so jit-static.

    Attributes:
      scales: odd window sides of the entropy channels (paper: 15, 33, 65 at 480 x 640).
      bins: (n_phi, n_theta) of the entropy histograms.
      descriptor_bins: (n_phi, n_theta) of the descriptor cells' histograms.
      cells: descriptor cells per side (1 to 4).
      descriptor_window: odd window side of the descriptor (None = the middle scale).
      polar_cap: radians (None = wrinkledness' default, 5 degrees).
      normal_method, normal_window, depth_change_factor: as `estimate_normals`.
      concavity_sigma: pixels (None = the middle scale / 5, as `reweighted_wrinkledness`).
      rows_per_step: inclination rows of the joint grid per step of the entropy scan (memory:
        rows x n_theta x H x W votes).
      descriptor_chunk: descriptor bins per scan step.
    """

    scales: tuple = (15, 33, 65)
    bins: tuple = (64, 64)
    descriptor_bins: tuple = (8, 8)
    cells: int = 2
    descriptor_window: int | None = None
    polar_cap: float | None = None
    normal_method: str = "gradient"
    normal_window: int = 9
    depth_change_factor: float = 0.02
    concavity_sigma: float | None = None
    rows_per_step: int = 4
    descriptor_chunk: int = 16

    @property
    def names(self) -> tuple:
        return tuple(f"entropy_{w}" for w in self.scales) + CUE_NAMES

    @property
    def cap(self) -> float:
        return math.radians(DEFAULT_POLAR_CAP_DEG) if self.polar_cap is None else float(self.polar_cap)

    @property
    def dwindow(self) -> int:
        return self.scales[len(self.scales) // 2] if self.descriptor_window is None else self.descriptor_window

    @property
    def sigma(self) -> float:
        return self.scales[len(self.scales) // 2] / 5 if self.concavity_sigma is None else self.concavity_sigma

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(x) if isinstance(x, tuple) else x for k, x in d.items()}

    @classmethod
    def from_dict(cls, d) -> "FeatureConfig":
        d = dict(d)
        for k in ("scales", "bins", "descriptor_bins"):
            if k in d:
                d[k] = tuple(int(x) for x in d[k])
        return cls(**d)

    def validated(self, hw) -> "FeatureConfig":
        """This config with its options checked against an image of size hw (clear errors)."""
        if not isinstance(self.scales, (tuple, list)) or not self.scales:
            raise TypeError(f"scales must be a non-empty tuple of odd window sides, e.g. (15, 33, 65), "
                            f"got {self.scales!r}.")
        scales = tuple(v.check_window(w, hw, name="scales[i]") for w in self.scales)
        bins = v.check_bins(self.bins)
        dbins = v.check_bins(self.descriptor_bins)
        if isinstance(self.cells, bool) or not isinstance(self.cells, (int, np.integer)) or not 1 <= self.cells <= 4:
            raise ValueError(f"cells must be 1, 2, 3 or 4, got {self.cells!r}.")
        dwin = None if self.descriptor_window is None else v.check_window(self.descriptor_window, hw,
                                                                           name="descriptor_window")
        if (dwin or scales[len(scales) // 2]) < self.cells:
            raise ValueError(f"the descriptor window must be at least cells={self.cells} pixels.")
        cap = None if self.polar_cap is None else v.check_polar_cap(self.polar_cap, DEFAULT_INCLINATION_RANGE)
        v.check_choice("normal_method", self.normal_method, v.NORMAL_METHODS)
        nwin = v.check_window(self.normal_window, hw, name="normal_window",
                              minimum=1 if self.normal_method == "gradient" else 3)
        factor = v.check_positive_float("depth_change_factor", self.depth_change_factor)
        sigma = None if self.concavity_sigma is None else v.check_positive_float("concavity_sigma",
                                                                                  self.concavity_sigma)
        return FeatureConfig(scales=scales, bins=bins, descriptor_bins=dbins, cells=int(self.cells),
                             descriptor_window=dwin, polar_cap=cap, normal_method=self.normal_method,
                             normal_window=nwin, depth_change_factor=factor, concavity_sigma=sigma,
                             rows_per_step=v.check_positive_int("rows_per_step", self.rows_per_step),
                             descriptor_chunk=v.check_positive_int("descriptor_chunk", self.descriptor_chunk))


PAPER_SHAPE = (480, 640)


def default_config(shape) -> FeatureConfig:
    """Feature options for frames of `shape` (H, W): the paper's windows (15, 33, 65 at 480 x 640)
    scaled to the image's rows, 64 x 64 entropy bins at 480 rows (the paper's), 32 x 32 from 240 rows,
    16 x 16 below (a 3 x 3 or 7 x 7 window holds 9 or 49 votes: more bins add cost, not information),
    a 9 x 9 normal window scaled likewise (at least 3). Every window is in pixels of `shape`, so the
    channel names (`FeatureConfig.names`) label the pixels actually used.

    >>> default_config((120, 160)).scales, default_config((120, 160)).bins
    ((3, 9, 17), (16, 16))
    """
    try:
        h, w = (int(x) for x in tuple(shape)[-2:])
    except (TypeError, ValueError):
        raise TypeError(f"default_config takes a frame shape (H, W), got {shape!r}.") from None
    if h < 1 or w < 1:
        raise ValueError(f"default_config takes a frame shape (H, W) of positive sides, got {shape!r}.")
    k = PAPER_SHAPE[0] / h

    def odd(x, lo=3):
        return max(lo, int(2 * round((x - 1) / 2) + 1))

    nb = 64 if h >= 480 else 32 if h >= 240 else 16
    return FeatureConfig(scales=tuple(odd(w / k) for w in (15, 33, 65)), bins=(nb, nb), descriptor_bins=(8, 8),
                         normal_window=odd(9 / k), rows_per_step=4)


def feature_names(scales=(15, 33, 65)) -> tuple:
    """The channel names of `features` for these scales, in order."""
    return FeatureConfig(scales=tuple(scales)).names


def check_temperature(name, t):
    """A concrete temperature must lie in (1/2, SUPPORT]; a traced one is the caller's to keep there."""
    if v.is_tracer(t):
        return t
    try:
        x = float(t)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number (the soft vote's tent half-width in bins), got {t!r}.") from None
    if not (TEMPERATURE_MIN < x <= SUPPORT):
        raise ValueError(f"{name} must lie in ({TEMPERATURE_MIN}, {SUPPORT}] bins (1 = the bilinear soft vote), "
                         f"got {t!r}.")
    return x


def check_warp_temperature(tau):
    """The Warp kernels vote bilinearly: the entropy temperature must be the concrete 1.0."""
    if v.is_tracer(tau):
        raise NotImplementedError("backend='warp' has only the bilinear soft vote (temperature=1.0), and a traced "
                                  "(jitted or learned) temperature was passed; leave temperature at its default "
                                  "1.0 (a Python float) or use backend='jax' for learnable temperatures.")
    if float(tau) != 1.0:
        raise NotImplementedError(f"backend='warp' has only the bilinear soft vote (temperature=1.0), got "
                                  f"temperature={float(tau)!r}; use backend='jax' for other temperatures.")


# ------------------------------------------------------------------------------------------- cores


def _frame_jax(d, m, pn, pd, tau, dtau, *, intr, cfg):
    """[H, W, C] features of one frame, JAX."""
    import jax.numpy as jnp

    from ..jax_impl import angles
    from . import tempered

    n, ok = api.normals_and_validity(d, intr, cfg.normal_method, cfg.normal_window, cfg.depth_change_factor,
                                      "jax", jitted=True)
    ok = ok & m
    inc, az = angles.normal_angles(n)
    a, b, cap = tempered.joint_density(inc, az, ok, cfg.bins, DEFAULT_INCLINATION_RANGE, tau, cfg.cap, SUPPORT)
    ent = tempered.windowed_entropy_multi(a, b, cap, ok, cfg.scales, math.e, cfg.rows_per_step)
    return _stack(jnp, ent, *_cues_jax(d, m, pn, pd, inc, az, ok, dtau, intr=intr, cfg=cfg))


def _cues_jax(d, m, pn, pd, inc, az, ok, dtau, *, intr, cfg):
    import jax.numpy as jnp

    from ..jax_impl import camera, descriptors
    from . import tempered

    curv, defined = extensions.curvature_single(jnp, d, m, intr, cfg.sigma)
    z, valid = camera.depth_to_metres(d)
    pts = camera.depth_to_points(z, valid, intr)
    height = jnp.where(valid, jnp.sum(pts * pn.astype(z.dtype), axis=-1) + pd.astype(z.dtype), 0)
    (codes, w), nc = tempered.joint_votes(inc, az, ok, cfg.descriptor_bins, DEFAULT_INCLINATION_RANGE, dtau,
                                          cfg.cap, SUPPORT)
    desc = descriptors.descriptor_field(codes, w, nc, cfg.dwindow, cfg.cells, 1, cfg.descriptor_chunk)
    dm = descriptors.descriptor_entropy(desc, cfg.cells, "mean", math.e)
    dc = descriptors.descriptor_entropy(desc, cfg.cells, "concat", math.e)
    return jnp.where(defined, curv, 0), height, dm, dc


def _stack(xp, ent, curv, height, dm, dc):
    dt = ent.dtype
    chans = [ent[k] for k in range(ent.shape[0])] + [curv, height, dm, dc]
    return xp.stack([c.astype(dt) for c in chans], axis=-1)


def _frame_numpy(d, m, pn, pd, tau, dtau, *, intr, cfg):
    """[H, W, C] features of one frame, NumPy reference (tempered votes of reference.py)."""
    from ..reference import angles, camera, descriptors, entropy
    from . import reference

    n, ok = api.normals_and_validity(d, intr, cfg.normal_method, cfg.normal_window, cfg.depth_change_factor,
                                      "numpy")
    ok = ok & m
    inc, az = angles.normal_angles(n)
    inc, az = np.where(ok, inc, 0), np.where(ok, az, 0)
    votes, nc = reference.joint_votes(inc, az, ok, cfg.bins, DEFAULT_INCLINATION_RANGE, tau, cfg.cap, SUPPORT)
    ent = np.stack([entropy.windowed_entropy([(votes, nc)], ok, w, 1, math.e) for w in cfg.scales])
    curv, defined = extensions.curvature_single(np, d, m, intr, cfg.sigma)
    z, valid = camera.depth_to_metres(d)
    pts = camera.depth_to_points(z, valid, intr)
    height = np.where(valid, np.sum(pts * pn, axis=-1) + pd, 0)
    dv, dnc = reference.joint_votes(inc, az, ok, cfg.descriptor_bins, DEFAULT_INCLINATION_RANGE, dtau, cfg.cap,
                                    SUPPORT)
    desc = descriptors.descriptor_field(*dv, dnc, cfg.dwindow, cfg.cells, 1)
    dm = descriptors.descriptor_entropy(desc, cfg.cells, "mean", math.e)
    dc = descriptors.descriptor_entropy(desc, cfg.cells, "concat", math.e)
    return _stack(np, ent, np.where(defined, curv, 0), height, dm, dc).astype(np.float64)


@functools.lru_cache(maxsize=None)
def _jitted_jax():
    import jax

    def run(depth, mask, pn, pd, tau, dtau, *, intr, cfg):
        single = functools.partial(_frame_jax, intr=intr, cfg=cfg)
        if depth.ndim == 3:
            return jax.vmap(single, in_axes=(0, 0, 0, 0, None, None))(depth, mask, pn, pd, tau, dtau)
        return single(depth, mask, pn, pd, tau, dtau)

    return jax.jit(run, static_argnames=("intr", "cfg"))


def _warp_entropy(depth, mask, *, intr, cfg):
    """[..., S, H, W] entropy channels from the Warp backend (bilinear votes: temperature 1 only)."""
    import jax.numpy as jnp

    maps = [api.wrinkledness(depth, intrinsics=intr, mask=mask, window=w, bins=cfg.bins, voting="soft",
                             normal_method=cfg.normal_method, normal_window=cfg.normal_window,
                             depth_change_factor=cfg.depth_change_factor, polar_cap=cfg.cap, backend="warp")
            for w in cfg.scales]
    return jnp.stack([jnp.asarray(m) for m in maps], axis=-3)


# ------------------------------------------------------------------------------------ public face


def resolve_plane(depth, mask, plane, intr):
    """(normal [(N,) 3], offset [(N,)]) of the table plane: given, or fitted (RANSAC) to concrete depth."""
    shape = tuple(depth.shape)
    batched = len(shape) == 3
    if plane is None:
        zc = extensions.concrete_depth_m(depth)
        if zc is None:
            raise ValueError("features under a JAX trace needs plane= (the table plane fit needs concrete depth); "
                             "pass plane=(normal, offset) as fit_table_plane returns, e.g. ((0, 0, -1), 0.75) for a "
                             "camera 0.75 m above the table looking straight down.")
        m_np = None if mask is None or v.is_tracer(mask) else np.broadcast_to(np.asarray(mask).astype(bool), shape)
        return extensions.fit_planes(zc, m_np, intr)
    try:
        normal, offset = plane
    except (TypeError, ValueError):
        raise TypeError(f"plane must be (normal [3], offset), as fit_table_plane returns, got {plane!r}.") from None
    want_n, want_d = ((shape[0], 3), (shape[0],)) if batched else ((3,), ())
    ns, ds = np.shape(normal), np.shape(offset)
    if batched and ns == (3,) and ds == ():  # one plane for every frame (a fixed camera)
        return np.broadcast_to(np.asarray(normal, float), want_n), np.broadcast_to(np.asarray(offset, float), want_d)
    if ns != want_n or ds != want_d:
        raise ValueError(f"plane must be normal {want_n} and offset {want_d} for depth of shape {shape}, "
                         f"got {ns} and {ds}.")
    return normal, offset


def features(
    depth,
    *,
    intrinsics=None,
    mask=None,
    plane=None,
    scales=None,
    temperature=1.0,
    descriptor_temperature=1.0,
    bins=None,
    descriptor_bins=8,
    cells: int = 2,
    descriptor_window: int | None = None,
    polar_cap: float | None = None,
    normal_method: str = "gradient",
    normal_window: int | None = None,
    depth_change_factor: float = 0.02,
    concavity_sigma: float | None = None,
    rows_per_step: int = 4,
    descriptor_chunk: int = 16,
    backend: str = "jax",
):
    """The wrinkledness feature stack of a depth batch, differentiable in depth and the temperatures.

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres; 0, negative, NaN or inf are holes.
      intrinsics: Intrinsics, (fx, fy, cx, cy) or None (Kinect v1 scaled to the image).
      mask: optional [H, W] or [N, H, W] bool cloth mask: pixels outside cast no vote and bound the
        curvature's fit (None = every pixel).
      plane: (normal [3], offset) of the table with height = n . p + d (or [N, 3], [N]; one plane is
        shared by a batch). None: fitted by RANSAC to the valid pixels outside the mask (concrete
        depth only: pass plane= under jit or grad).
      scales: odd window sides of the entropy channels, in pixels of this frame (None =
        `default_config(depth.shape).scales`: the paper's 15, 33, 65 at 480 x 640 scaled to the rows,
        e.g. 3, 9, 17 at 120 x 160).
      temperature, descriptor_temperature: tent half-widths of the soft votes in bins, in (1/2, 2];
        1 = the bilinear soft vote. Python floats or (traced) scalars.
      bins, descriptor_bins: n or (n_phi, n_theta) of the entropy and descriptor histograms (bins None
        = `default_config(depth.shape).bins`: 64 from 480 rows, 32 from 240, 16 below).
      cells, descriptor_window: the descriptor's cells per side and window (None = middle scale).
      polar_cap: radians (None = 5 degrees, as `wrinkledness`).
      normal_method, normal_window, depth_change_factor: as `estimate_normals` (normal_window None =
        `default_config(depth.shape).normal_window`: 9 at 480 rows, scaled, at least 3).
      concavity_sigma: pixels (None = middle scale / 5).
      rows_per_step, descriptor_chunk: memory / speed trade-offs of the JAX scans.
      backend: "jax" (differentiable in depth and temperatures: jit, vmap, grad), "numpy" (the
        reference; concrete temperatures) or "warp" (the entropy channels from the Warp kernels,
        whose custom VJP carries gradients to depth; bilinear votes only: temperature 1; the other
        channels in JAX).

    Returns:
      [..., H, W, C] float32 (float64 for float64 depth, or the numpy backend) with the channels of
      `feature_names(scales)`: entropies (nats, in [0, log(bins + 1)]), curvature (1/m), height (m),
      descriptor entropies (nats).

    >>> import numpy as np
    >>> f = features(np.full((24, 24), 0.7, np.float32), scales=(5, 9), bins=8, plane=((0, 0, -1), 0.75))
    >>> f.shape, feature_names((5, 9))
    ((24, 24, 6), ('entropy_5', 'entropy_9', 'curvature', 'height', 'descriptor_mean', 'descriptor_concat'))
    """
    v.check_backend(backend)
    shape, dtype = v.check_depth(depth)
    v.check_mask("mask", mask, shape)
    intr = tuple(v.check_intrinsics(intrinsics, shape[-2:]))
    auto = default_config(shape[-2:])
    scales = auto.scales if scales is None else scales
    bins = auto.bins if bins is None else bins
    normal_window = auto.normal_window if normal_window is None else normal_window
    cfg = FeatureConfig(scales=tuple(scales) if isinstance(scales, (tuple, list)) else scales,
                        bins=bins, descriptor_bins=descriptor_bins, cells=cells, descriptor_window=descriptor_window,
                        polar_cap=polar_cap, normal_method=normal_method, normal_window=normal_window,
                        depth_change_factor=depth_change_factor, concavity_sigma=concavity_sigma,
                        rows_per_step=rows_per_step, descriptor_chunk=descriptor_chunk).validated(shape[-2:])
    tau = check_temperature("temperature", temperature)
    dtau = check_temperature("descriptor_temperature", descriptor_temperature)
    pn, pd = resolve_plane(depth, mask, plane, intr)
    return compute(depth, mask, pn, pd, tau, dtau, intr=intr, cfg=cfg, backend=backend)


def compute(depth, mask, pn, pd, tau, dtau, *, intr, cfg, backend="jax"):
    """`features` after validation (cfg validated, plane resolved); the module calls this under traces."""
    if backend == "numpy":
        if v.is_tracer(tau) or v.is_tracer(dtau) or v.is_tracer(depth):
            raise TypeError("backend='numpy' takes concrete arrays and temperatures; use backend='jax' under "
                            "jit or grad.")
        d = np.asarray(depth)
        if d.dtype.kind == "f" and d.dtype.itemsize < 4:
            d = d.astype(np.float32)
        m = np.ones(d.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask).astype(bool), d.shape)
        args = (np.asarray(pn, float), np.asarray(pd, float))
        single = functools.partial(_frame_numpy, tau=float(tau), dtau=float(dtau), intr=intr, cfg=cfg)
        if d.ndim == 2:
            return single(d, m, *args)
        return np.stack([single(d[i], m[i], args[0][i], args[1][i]) for i in range(d.shape[0])])
    import jax.numpy as jnp

    d = jnp.asarray(depth)
    if d.dtype in (jnp.bfloat16, jnp.float16):
        d = d.astype(jnp.float32)  # see the module docstring: features in half precision are not sound
    fdt = jnp.float32 if d.dtype == jnp.uint16 else d.dtype
    m = jnp.ones(d.shape, bool) if mask is None else jnp.broadcast_to(jnp.asarray(mask).astype(bool), d.shape)
    pn = jnp.asarray(pn, fdt)
    pd = jnp.asarray(pd, fdt)
    if backend == "warp":
        # Checked before any conversion: jnp.asarray under jit makes even the default 1.0 a tracer.
        check_warp_temperature(tau)
        return _warp_features(d, m, pn, pd, jnp.asarray(dtau, fdt), intr=intr, cfg=cfg)
    tau = jnp.asarray(tau, fdt)
    dtau = jnp.asarray(dtau, fdt)
    return _jitted_jax()(d, m, pn, pd, tau, dtau, intr=intr, cfg=cfg)


def _warp_features(d, m, pn, pd, dtau, *, intr, cfg):
    import jax
    import jax.numpy as jnp

    from ..jax_impl import angles

    ent = _warp_entropy(d, m, intr=intr, cfg=cfg)

    def cues(dd, mm, pnn, pdd):
        n, ok = api.normals_and_validity(dd, intr, cfg.normal_method, cfg.normal_window, cfg.depth_change_factor,
                                          "jax", jitted=True)
        ok = ok & mm
        inc, az = angles.normal_angles(n)
        return _cues_jax(dd, mm, pnn, pdd, inc, az, ok, dtau, intr=intr, cfg=cfg)

    c = jax.vmap(cues)(d, m, pn, pd) if d.ndim == 3 else cues(d, m, pn, pd)
    if d.ndim == 3:
        return jax.vmap(lambda e, *cs: _stack(jnp, e, *cs))(ent.astype(d.dtype), *c)
    return _stack(jnp, ent.astype(d.dtype), *c)

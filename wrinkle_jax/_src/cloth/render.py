"""Render a `ClothState` as a Kinect v1 sees it from above: depth (with the sensor's noise), RGB, truth.

Pipeline (docs/scenes.md has the pictures and the sources of every number):

1. Mesh: the particle grid is a regular parameterisation of the towel, so it is upsampled
   `subdivision` times per side with separable Catmull-Rom splines (uniform, ghost points by linear
   extrapolation at the borders: the spline passes through every particle, and a flat towel stays
   exactly flat), then triangulated with `grid_faces`. Vertex normals from the upsampled grid's
   central differences; texture coordinates in metres of the towel's rest shape.
2. Camera: a pinhole at `camera_height` above the origin looking straight down (optionally tilted
   by `tilt_deg` about a seeded horizontal axis); camera frame as OpenCV (x right = world +x,
   y down = world -y, z forward = world -z; docs/conventions.md). Kinect v1 intrinsics (fx = fy = 525
   at 640x480) scaled to the image.
3. Ray casting (Warp `wp.Mesh` + `wp.mesh_query_ray`, kernels/render.py): the first surface along each
   pixel's ray, cloth or the table, an infinite plane z = 0 with no edge (at 0.6-0.9 m the view spans
   at most 0.9 x 1.1 m, a table fills it); a second ray from each surface point to the IR projector
   (projector shadows) and one towards the lamp (cast shadows in the RGB image).
4. Depth noise (`KinectNoise`, noise.py) and RGB (`render_rgb`).

The camera is the Kinect's IR camera; its projector sits `KinectNoise.baseline` (7.5 cm) along the
camera's +x axis, so projector shadows fall on the -x (left, in the image) side of steep folds.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import zlib

import numpy as np

from ..validation import Intrinsics, check_intrinsics
from .imaging import LIGHT_DIR, TABLE_RGB, TOWEL_RGB, check_image_shape, srgb
from .noise import (CLOTH, HOLE_NAMES, TABLE, KinectNoise, SensorView, apply_noise, incidence_cosines,
                    noise_model, add_pixel_noise)
from .scene import ClothScene
from .state import ClothState, grid_faces

__all__ = ["RenderedScene", "KinectNoise", "HOLE_NAMES", "render", "pixel_to_world", "cloth_mesh",
           "subdivide_grid", "camera_pose", "warp_mesh", "scene_mesh", "OBSTACLE"]

OBSTACLE = 3  # the ray kind of an obstacle's surface (kernels/render.py KIND_OBSTACLE)
# Obstacles take the table's wood albedo, a shade darker: the colour segmentation takes the towel's hue
# as cloth and everything else as background, and an obstacle is background (nothing to grasp); so
# it is seen in depth and by its shading, never as cloth.
OBSTACLE_SHADE = 0.8

_MIN_SIDE = 8
_TIE_EPS = 2e-4  # metres: the cloth wins a tie with the table (a towel lying flat at z = 0)


@dataclasses.dataclass(frozen=True, eq=False)
class RenderedScene:
    """One rendered view of a towel. Arrays are read-only.

    Attributes:
        depth: [H, W] float32 metres along the optical axis as the Kinect model reports it, 0 at holes.
        rgb: [H, W, 3] uint8 sRGB, registered to `depth` (same camera).
        cloth_mask: [H, W] bool, True where the pixel's ray first meets the cloth (ground truth).
        true_depth: [H, W] float32 noise-free depth in metres, 0 where the ray meets no surface.
        intrinsics: `Intrinsics(fx, fy, cx, cy)` in pixels.
        camera_to_world: [4, 4] float64 pose: world = R @ camera + t.
        state: the rendered `ClothState`.
        world_points: [H, W, 3] float32 world point of each pixel's true surface hit (NaN where none).
        normals: [H, W, 3] float32 world-frame unit normal there, facing the camera (NaN where none).
        holes: [H, W] uint8 cause of each hole (`noise.HOLE_*`; 0 = valid); all 0 without noise.
        noise: the `KinectNoise` used, or None.
        seed: the render seed (noise, tilt axis, texture).
        subdivision: the mesh upsampling factor used (labels rebuild the same mesh).
        towel_id: [H, W] int8 index of the towel seen (towels in the scene's order), -1 off the cloth.
        scene: the rendered `ClothScene` (None when a `ClothState` was rendered; `state` is then that
            towel, else the scene's first towel).
    """

    depth: np.ndarray
    rgb: np.ndarray
    cloth_mask: np.ndarray
    true_depth: np.ndarray
    intrinsics: Intrinsics
    camera_to_world: np.ndarray
    state: ClothState
    world_points: np.ndarray
    normals: np.ndarray
    holes: np.ndarray
    noise: KinectNoise | None
    seed: int
    subdivision: int
    towel_id: np.ndarray | None = None
    scene: ClothScene | None = None


# ----------------------------------------------------------------------------------------------------
# Mesh


def _catmull_rom_matrix(n: int, factor: int) -> np.ndarray:
    """[(n - 1) factor + 1, n] weights of uniform Catmull-Rom upsampling of n samples by `factor`.

    Ghost samples p[-1] = 2 p[0] - p[1] and p[n] = 2 p[n-1] - p[n-2] (linear extrapolation), folded
    into the matrix, so straight lines and planes are reproduced exactly, borders included.
    """
    m = (n - 1) * factor + 1
    w = np.zeros((m, n + 2))  # columns: ghost, p0..p[n-1], ghost
    for i in range(n - 1):
        for k in range(factor):
            t = k / factor
            row = i * factor + k
            w[row, i:i + 4] = 0.5 * np.array([-t + 2 * t * t - t ** 3, 2 - 5 * t * t + 3 * t ** 3,
                                              t + 4 * t * t - 3 * t ** 3, -t * t + t ** 3])
    w[m - 1, n] = 1.0
    out = w[:, 1:n + 1].copy()
    out[:, 0] += 2 * w[:, 0]
    out[:, 1] -= w[:, 0]
    out[:, n - 1] += 2 * w[:, n + 1]
    out[:, n - 2] -= w[:, n + 1]
    return out


def subdivide_grid(grid: np.ndarray, factor: int) -> np.ndarray:
    """Upsample a [rows, cols, 3] particle grid to [(rows-1) f + 1, (cols-1) f + 1, 3] (Catmull-Rom).

    Heights are clamped at the table (z >= 0): the spline may undershoot between particles that rest
    on it.
    """
    grid = np.asarray(grid, np.float64)
    if factor == 1:
        return grid.copy()
    mr = _catmull_rom_matrix(grid.shape[0], factor)
    mc = _catmull_rom_matrix(grid.shape[1], factor)
    fine = np.einsum("ir,rcx,jc->ijx", mr, grid, mc, optimize=True)
    fine[..., 2] = np.maximum(fine[..., 2], min(0.0, float(grid[..., 2].min())))
    return fine


def _rest_spacing(state: ClothState) -> tuple[float, float]:
    """Particle spacing (along cols, along rows) of the towel's rest shape, metres."""
    rows, cols = state.grid_shape
    size = state.config.get("size") if isinstance(state.config, dict) else None
    if isinstance(size, (int, float)) and size > 0:  # a square towel's edge (the simulation's config)
        size = (size, size)
    if isinstance(size, (list, tuple)) and len(size) == 2 and all(isinstance(v, (int, float)) for v in size):
        return float(size[0]) / (cols - 1), float(size[1]) / (rows - 1)
    g = state.grid.astype(np.float64)
    return (float(np.median(np.linalg.norm(np.diff(g, axis=1), axis=-1))),
            float(np.median(np.linalg.norm(np.diff(g, axis=0), axis=-1))))


class _ById:
    """A cache key that is its object's identity (a ClothState or an array is not hashable by value)."""

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __hash__(self):
        return id(self.obj)

    def __eq__(self, other):
        return isinstance(other, _ById) and self.obj is other.obj


def cloth_mesh(state: ClothState, subdivision: int = 3):
    """The render mesh of a towel: (points [V, 3], faces [F, 3], vertex normals [V, 3], uv [V, 2], fine
    grid shape). uv are rest-shape coordinates in metres from the first particle (along cols, rows).

    The last two meshes are kept, so labelling a scene right after rendering it does not rebuild it.
    """
    return _mesh_of(_ById(state), subdivision)


@functools.lru_cache(maxsize=2)
def _mesh_of(key: _ById, subdivision: int):
    return _cloth_mesh(key.obj, subdivision)


def warp_mesh(state: ClothState, subdivision: int = 3, device=None):
    """The `wp.Mesh` (Warp BVH) of `cloth_mesh(state, subdivision)` on `device` (None: "cpu"), cached
    like the mesh itself."""
    points, faces = cloth_mesh(state, subdivision)[:2]
    return _warp_mesh_of(_ById(points), _ById(faces), str("cpu" if device is None else device))


@functools.lru_cache(maxsize=2)
def _warp_mesh_of(points: _ById, faces: _ById, device: str):
    from wrinkle_jax.kernels import render as _k

    return _k.build_mesh(points.obj, faces.obj, device=device)


def clear_caches():
    """Forget the meshes and BVHs kept for the last towels."""
    _mesh_of.cache_clear()
    _warp_mesh_of.cache_clear()
    _scene_mesh_of.cache_clear()


def scene_mesh(scene: ClothScene, subdivision: int = 3, *, obstacles: bool = True):
    """One render mesh of a scene: every towel's `cloth_mesh` in order, then (with `obstacles`) each
    obstacle's `Obstacle.mesh`. Returns (points, faces, normals, uv, n_cloth_faces, towel_face_starts
    [towels]); obstacles have uv 0. The last two are kept, as `cloth_mesh` keeps its own."""
    return _scene_mesh_of(_ById(scene), subdivision, bool(obstacles))


def scene_warp_mesh(scene: ClothScene, subdivision: int = 3, device=None, *, obstacles: bool = True):
    """The `wp.Mesh` of `scene_mesh`, cached like `warp_mesh`."""
    points, faces = scene_mesh(scene, subdivision, obstacles=obstacles)[:2]
    return _warp_mesh_of(_ById(points), _ById(faces), str("cpu" if device is None else device))


@functools.lru_cache(maxsize=2)
def _scene_mesh_of(key: _ById, subdivision: int, obstacles: bool):
    scene = key.obj
    parts = [cloth_mesh(t, subdivision)[:4] for t in scene.towels]
    starts = np.cumsum([0] + [len(f) for _, f, _, _ in parts])
    n_cloth = int(starts[-1])
    for o in scene.obstacles if obstacles else ():
        p, f, n = o.mesh()
        parts.append((p, f, n, np.zeros((len(p), 2), np.float32)))
    base = np.cumsum([0] + [len(p) for p, _, _, _ in parts])[:-1]
    out = (np.concatenate([p for p, _, _, _ in parts]).astype(np.float32),
           np.concatenate([f + b for (_, f, _, _), b in zip(parts, base)]).astype(np.int32),
           np.concatenate([n for _, _, n, _ in parts]).astype(np.float32),
           np.concatenate([u for _, _, _, u in parts]).astype(np.float32), n_cloth, starts[:-1])
    for a in out[:4]:
        a.setflags(write=False)
    return out


def _cloth_mesh(state: ClothState, subdivision: int):
    fine = subdivide_grid(state.grid, subdivision)
    rows, cols = fine.shape[:2]
    d_col = np.gradient(fine, axis=1)
    d_row = np.gradient(fine, axis=0)
    n = np.cross(d_col, d_row)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-20)
    sx, sy = _rest_spacing(state)
    jj, ii = np.meshgrid(np.arange(cols) / subdivision * sx, np.arange(rows) / subdivision * sy)
    uv = np.stack([jj, ii], -1)
    out = (fine.reshape(-1, 3).astype(np.float32), grid_faces(rows, cols), n.reshape(-1, 3).astype(np.float32),
           uv.reshape(-1, 2).astype(np.float32), (rows, cols))
    for a in out[:4]:
        a.setflags(write=False)
    return out


# ----------------------------------------------------------------------------------------------------
# Camera


def camera_pose(camera_height: float = 0.75, tilt_deg: float = 0.0, seed: int = 0,
                tilt_axis_deg: float | None = None, aim: bool = False) -> np.ndarray:
    """[4, 4] camera-to-world pose: above the origin at `camera_height`, looking down (OpenCV axes).

    With `tilt_deg` > 0 the camera turns by that angle about a horizontal axis through its centre whose
    azimuth (degrees from world +x) is `tilt_axis_deg`, or drawn from `seed` when None. With `aim` the
    camera then moves sideways (keeping its height) until its optical axis meets the table at the
    origin, as a tilted camera mounted to look at the workspace does.
    """
    rot = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # columns: camera x, y, z
    if tilt_deg:
        if tilt_axis_deg is not None and not math.isfinite(float(tilt_axis_deg)):
            raise ValueError(f"tilt_axis_deg must be a finite number of degrees or None, got {tilt_axis_deg!r}.")
        az = (np.random.default_rng([int(seed), 7]).uniform(-math.pi, math.pi) if tilt_axis_deg is None
              else math.radians(float(tilt_axis_deg)))
        axis = np.array([math.cos(az), math.sin(az), 0.0])
        a = math.radians(tilt_deg)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = (np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k) @ rot
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = (0.0, 0.0, camera_height)
    if aim:  # origin + s * axis on the table: s = height / -axis_z
        pose[:2, 3] = -camera_height * rot[:2, 2] / -rot[2, 2]
    return pose


# ----------------------------------------------------------------------------------------------------
# RGB


def _hash01(a, b, salt):
    """Deterministic per-integer-cell uniform values in [0, 1) (a small integer hash)."""
    h = (a * 73856093) ^ (b * 19349663) ^ (int(salt) * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float32) * np.float32(1 / 65536.0)


def _value_noise(x, y, cell, salt):
    """Smooth value noise of lattice spacing `cell` (same units as x, y), values in [0, 1)."""
    fx, fy = x * np.float32(1 / cell), y * np.float32(1 / cell)
    ix, iy = np.floor(fx), np.floor(fy)
    tx, ty = fx - ix, fy - iy
    tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    ix, iy = ix.astype(np.int32), iy.astype(np.int32)
    v00, v10 = _hash01(ix, iy, salt), _hash01(ix + 1, iy, salt)
    v01, v11 = _hash01(ix, iy + 1, salt), _hash01(ix + 1, iy + 1, salt)
    return (1 - ty) * ((1 - tx) * v00 + tx * v10) + ty * ((1 - tx) * v01 + tx * v11)


def render_rgb(kind, uv, points, normals, light_shadow, towel_size, *, towel_rgb, table_rgb, rng, noise,
               pixel_scale):
    """Linear albedo x (ambient + Lambert from the lamp, with cast shadows), then sRGB uint8.

    Towel: a weave of threads about 3 mm apart (two crossed sinusoids) with loop-to-loop variation
    (value noise on a 2 mm lattice) and a darker hem 12 mm wide along its border, all in the towel's
    rest coordinates, so the texture moves with the cloth. Table: low-contrast wood grain. Lighting:
    ambient 0.35, the lamp `LIGHT_DIR`, a gentle falloff away from the image centre; a slight optical
    blur; Gaussian pixel noise (sigma 1.5/255) when `noise`.
    """
    from scipy import ndimage

    h, w = kind.shape
    f32 = np.float32
    cloth = kind == CLOTH
    table = (kind == TABLE) | (kind == OBSTACLE)
    albedo = np.zeros((h, w, 3), f32)
    u, v = uv[cloth, 0].astype(f32), uv[cloth, 1].astype(f32)
    k = f32(2 * np.pi / 0.003)
    weave = 0.5 + 0.25 * (np.sin(k * u) + np.sin(k * v))
    loops = _value_noise(u, v, 0.002, 1)
    tex = 0.84 + 0.16 * (0.6 * weave + 0.4 * loops)
    edge = np.minimum(np.minimum(u, f32(towel_size[0]) - u), np.minimum(v, f32(towel_size[1]) - v))
    tex = np.where(edge < 0.012, f32(0.72) * tex, tex)
    albedo[cloth] = np.asarray(towel_rgb, f32) * tex[:, None]
    x, y = points[table, 0].astype(f32), points[table, 1].astype(f32)
    grain = 0.5 + 0.5 * np.sin(f32(2 * np.pi / 0.011) * (x + 0.02 * _value_noise(x, y, 0.05, 2)))
    wood = 0.95 + 0.04 * grain + 0.03 * _value_noise(x, y, 0.03, 3)
    wood = np.where(kind[table] == OBSTACLE, f32(OBSTACLE_SHADE), f32(1.0)) * wood
    albedo[table] = np.asarray(table_rgb, f32) * wood[:, None]
    lam = np.clip(normals.astype(f32) @ np.asarray(LIGHT_DIR, f32), 0.0, 1.0)
    lam = np.where(light_shadow > 0, f32(0.25) * lam, lam)
    rr = ((np.arange(h, dtype=f32) - h / 2) / h) ** 2
    cc = ((np.arange(w, dtype=f32) - w / 2) / w) ** 2
    falloff = 1.0 - 0.6 * (rr[:, None] + cc[None, :])
    shade = (f32(0.35) + f32(0.75) * lam) * falloff
    img = albedo * shade[..., None]
    sig = 0.5 * pixel_scale
    img = ndimage.gaussian_filter(img, sigma=(sig, sig, 0), truncate=3.0)
    if noise:
        add_pixel_noise(img, rng)
    return np.round(srgb(img) * 255).astype(np.uint8)


# ----------------------------------------------------------------------------------------------------
# render


def render(state: ClothState | ClothScene, *, shape=(480, 640), camera_height: float = 0.75, intrinsics=None,
           noise=True, seed: int = 0, tilt_deg: float = 0.0, subdivision: int = 3, towel_rgb=None,
           table_rgb=TABLE_RGB, device=None, tilt_axis_deg=None, aim: bool = False) -> RenderedScene:
    """Ray-cast a towel and the table as a top-down Kinect v1 sees them.

    Args:
        state: a towel (`ClothState`, world frame, table z = 0) or a `ClothScene` (towels and obstacles).
        shape: (H, W) of the depth and RGB images.
        camera_height: metres from the camera to the table, in [0.3, 3] (the Kinect's range; the
            project uses 0.6-0.9).
        intrinsics: `Intrinsics` / (fx, fy, cx, cy); None: Kinect v1 (525 px at 640x480) scaled to `shape`.
        noise: True (the default `KinectNoise()`), False (noise-free: depth = true depth, no holes,
            no RGB noise), a `KinectNoise` or a `ToFNoise` (noise.py; its illuminator is coaxial).
        seed: render seed (depth noise, holes, RGB noise, towel hue jitter, tilt axis).
        tilt_deg: camera tilt from the vertical, degrees, in [0, 20].
        subdivision: Catmull-Rom upsampling factor of the particle grid, 1..6.
        towel_rgb: linear towel albedo; None: the paper's red towel with a small seeded jitter.
        table_rgb: linear table albedo.
        device: Warp device for the ray casting (None: "cpu").
        tilt_axis_deg: azimuth of the tilt axis, degrees from world +x; None: drawn from `seed`.
        aim: a tilted camera moves sideways until its optical axis meets the table at the origin.

    Returns:
        A `RenderedScene`.

    Example:
        >>> from wrinkle_jax._src.cloth.state import heightfield_state
        >>> s = render(heightfield_state(lambda x, y: 0.0 * x + 0.002), shape=(96, 128), noise=False)
        >>> bool(abs(s.true_depth[48, 64] - 0.748) < 1e-4), s.rgb.shape
        (True, (96, 128, 3))
    """
    shape, camera_height, noise = _check_render_args(state, shape, camera_height, tilt_deg, subdivision,
                                                     noise, seed)
    intr = check_intrinsics(intrinsics, shape)
    scene = state if isinstance(state, ClothScene) else None
    points, faces, vnormals, uv, mesh, n_cloth, starts = _render_mesh(state, int(subdivision), device, camera_height)
    state = scene.towel if scene is not None else state
    from wrinkle_jax.kernels import render as _k  # Warp: imported only when rendering

    ids = (scene.seed, scene.scene_id) if scene is not None else (state.seed, state.scene_id)
    key = [int(seed) % 2**32, int(ids[0]) % 2**32, zlib.crc32(ids[1].encode()), shape[0], shape[1]]
    noise_rng = np.random.default_rng(key + [1])
    rgb_rng = np.random.default_rng(key + [2])
    if towel_rgb is None:
        jitter = np.random.default_rng(key[:3] + [3]).uniform(0.85, 1.15, 3)
        towel_rgb = tuple(np.clip(np.asarray(TOWEL_RGB) * jitter, 0, 1))

    pose = camera_pose(camera_height, float(tilt_deg), int(seed), tilt_axis_deg, bool(aim))
    rot, origin = pose[:3, :3], pose[:3, 3]
    baseline = noise.baseline if noise is not None else KinectNoise().baseline
    projector = origin + rot[:, 0] * baseline
    ray = _k.cast_camera_rays(mesh, vnormals, uv, shape, origin, rot, intr, projector, LIGHT_DIR,
                              eps=_TIE_EPS, n_cloth_faces=n_cloth)
    kind = ray["kind"]
    hit = kind != _k.KIND_NONE
    true_depth = np.where(hit, ray["depth"], 0.0).astype(np.float32)
    world = np.where(hit[..., None], ray["point"], np.nan).astype(np.float32)
    normals = np.where(hit[..., None], ray["normal"], np.nan).astype(np.float32)
    if noise is not None:
        cam_normals = np.where(hit[..., None], ray["normal"] @ rot, 0.0)  # world -> camera: R^T n
        cos_cam, cos_proj = incidence_cosines(true_depth, cam_normals, intr, noise.baseline)
        view = SensorView(true_depth, cos_cam, cos_proj, ray["proj_shadow"] > 0, cam_normals[..., 0] < 0)
        depth, holes = apply_noise(view, intr, noise, noise_rng)
    else:
        depth, holes = true_depth.copy(), np.zeros(shape, np.uint8)
    sx, sy = _rest_spacing(state)
    towel_size = (sx * (state.grid_shape[1] - 1), sy * (state.grid_shape[0] - 1))
    rgb = render_rgb(kind, ray["uv"], ray["point"], np.where(hit[..., None], ray["normal"], 0.0),
                     ray["light_shadow"], towel_size, towel_rgb=towel_rgb, table_rgb=table_rgb,
                     rng=rgb_rng, noise=noise is not None, pixel_scale=shape[1] / 640)
    cloth = kind == _k.KIND_CLOTH
    towel_id = np.where(cloth, np.searchsorted(starts, ray["face"], side="right") - 1, -1).astype(np.int8)
    arrays = dict(depth=depth.astype(np.float32), rgb=rgb, cloth_mask=cloth, true_depth=true_depth,
                  camera_to_world=pose, world_points=world, normals=normals, holes=holes.astype(np.uint8),
                  towel_id=towel_id)
    for a in arrays.values():
        a.setflags(write=False)
    return RenderedScene(intrinsics=intr, state=state, noise=noise, seed=int(seed),
                         subdivision=int(subdivision), scene=scene, **arrays)


def _render_mesh(state, subdivision, device, camera_height):
    """(points, faces, normals, uv, wp.Mesh, n_cloth_faces, towel_face_starts) of a ClothState or a
    ClothScene, checked to stay 5 cm below the camera; a scene of one towel and no obstacle uses that
    towel's own (cached) mesh."""
    top = max(float(np.max(t.vertices[:, 2])) for t in getattr(state, "towels", (state,)))
    top = max([top] + [o.height for o in getattr(state, "obstacles", ())])
    if top >= camera_height - 0.05:
        raise ValueError(f"the scene reaches z = {top:.3f} m, within 5 cm of the camera at {camera_height} m; "
                         f"raise camera_height.")
    if isinstance(state, ClothScene) and (len(state.towels) > 1 or state.obstacles):
        points, faces, vnormals, uv, n_cloth, starts = scene_mesh(state, subdivision)
        return points, faces, vnormals, uv, scene_warp_mesh(state, subdivision, device), n_cloth, starts
    towel = state.towel if isinstance(state, ClothScene) else state
    points, faces, vnormals, uv, _ = cloth_mesh(towel, subdivision)
    return points, faces, vnormals, uv, warp_mesh(towel, subdivision, device), len(faces), np.zeros(1, np.int64)


def _check_render_args(state, shape, camera_height, tilt_deg, subdivision, noise, seed):
    """`render`'s checks: (shape, camera_height, noise as a sensor model (KinectNoise, ToFNoise) or None)."""
    if not isinstance(state, (ClothState, ClothScene)):
        raise TypeError(f"state must be a ClothState or a ClothScene (wrinkle_jax._src.cloth.state, .scene), "
                        f"got {type(state).__name__}.")
    shape = check_image_shape(shape, _MIN_SIDE)
    camera_height = float(camera_height)
    if not (0.3 <= camera_height <= 3.0):
        raise ValueError(f"camera_height must be in [0.3, 3] metres (a Kinect's range), got {camera_height}.")
    if not (0.0 <= float(tilt_deg) <= 20.0):
        raise ValueError(f"tilt_deg must be in [0, 20] degrees (a camera looking down), got {tilt_deg}.")
    if isinstance(subdivision, bool) or not isinstance(subdivision, (int, np.integer)) or not 1 <= subdivision <= 6:
        raise ValueError(f"subdivision must be an int in 1..6, got {subdivision!r}.")
    noise = noise_model(noise, KinectNoise())
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}.")
    return shape, camera_height, noise


def pixel_to_world(scene: RenderedScene, pixel) -> tuple[float, float, float]:
    """World point (x, y, z) in metres of the true surface seen at `pixel` = (row, col).

    Fractional pixels round to the nearest one. NaNs where the pixel's ray meets no surface.
    """
    r, c = _check_pixel(pixel, scene.depth.shape)
    return tuple(float(v) for v in scene.world_points[r, c])


def _check_pixel(pixel, shape):
    try:
        r, c = (int(round(float(p))) for p in pixel)
    except (TypeError, ValueError):
        raise ValueError(f"pixel must be (row, col), got {pixel!r}.") from None
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise ValueError(f"pixel {pixel!r} is outside the image of shape {tuple(shape)}.")
    return r, c

"""Ray casting for the simulated cloth scenes (Warp mesh queries): camera rays, projector and lamp
shadows, vertical rays for the mesh's top surface and layer count, and the hand's ridge profiles.

Used by `wrinkle_jax._src.cloth.render` and `wrinkle_jax._src.cloth.labels`, which import this module
only when they run (importing wrinkle_jax never imports Warp). Everything runs on the Warp device of
the mesh ("cpu" by default); inputs and outputs are NumPy on the host side.

World frame: metres, z up, the table top is the plane z = 0 (see `wrinkle_jax._src.cloth.state`).
"""
import numpy as np

from ._runtime import wp

wp.set_module_options({"enable_backward": False})

# Surface kinds written by cast_camera_rays_kernel.
KIND_NONE = 0
KIND_TABLE = 1
KIND_CLOTH = 2
KIND_OBSTACLE = 3  # mesh faces from n_cloth_faces on: a rigid obstacle on the table


@wp.func
def cloth_surface(vertex_normals: wp.array(dtype=wp.vec3), vertex_uv: wp.array(dtype=wp.vec2),
                  indices: wp.array(dtype=wp.int32), face: int, u: float, v: float, face_normal: wp.vec3, d: wp.vec3):
    """(normal, uv) where a ray along d hits mesh face `face` at barycentric (u, v): the vertex normals
    interpolated (the face's normal where they cancel), turned to face the ray."""
    i0 = indices[face * 3 + 0]
    i1 = indices[face * 3 + 1]
    i2 = indices[face * 3 + 2]
    w2 = 1.0 - u - v
    n = vertex_normals[i0] * u + vertex_normals[i1] * v + vertex_normals[i2] * w2
    if wp.length(n) < 1.0e-12:
        n = face_normal
    n = wp.normalize(n)
    if wp.dot(n, d) > 0.0:
        n = -n
    return n, vertex_uv[i0] * u + vertex_uv[i1] * v + vertex_uv[i2] * w2


@wp.func
def shadowed(mesh: wp.uint64, p: wp.vec3, n: wp.vec3, direction: wp.vec3, eps: float, max_t: float):
    """1 if the mesh blocks the ray from surface point p along `direction` within max_t, else 0. The
    ray starts eps off the surface, along the normal and along the ray, so a surface turned away
    from the light shadows itself."""
    s = p + n * eps + direction * eps
    blocked = 0
    if wp.mesh_query_ray_anyhit(mesh, s, direction, max_t):
        blocked = 1
    return blocked


@wp.kernel
def cast_camera_rays_kernel(
    mesh: wp.uint64,
    vertex_normals: wp.array(dtype=wp.vec3),
    vertex_uv: wp.array(dtype=wp.vec2),
    indices: wp.array(dtype=wp.int32),
    origin: wp.vec3,
    rot: wp.mat33,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    projector: wp.vec3,
    light: wp.vec3,
    eps: float,
    n_cloth_faces: int,
    depth: wp.array2d(dtype=float),
    kind: wp.array2d(dtype=wp.int32),
    face: wp.array2d(dtype=wp.int32),
    point: wp.array2d(dtype=wp.vec3),
    normal: wp.array2d(dtype=wp.vec3),
    uv: wp.array2d(dtype=wp.vec2),
    proj_shadow: wp.array2d(dtype=wp.int32),
    light_shadow: wp.array2d(dtype=wp.int32),
):
    """One thread per pixel: the first surface (cloth mesh or table plane z = 0) along the pixel's ray.

    The mesh's faces below `n_cloth_faces` are cloth, the rest obstacles (`face`: the face hit, -1
    for the table or nothing).

    The ray direction has camera-frame z component 1, so the hit distance t is the depth along the
    optical axis. The cloth wins a tie with the table within `eps` (a towel lying flat at z = 0).
    Shadows (`shadowed`): the projector is a point light at `projector` (only the cloth can stand
    between it and the table), the lamp a directional light along `light`.
    """
    r, c = wp.tid()
    d = rot * wp.vec3((float(c) - cx) / fx, (float(r) - cy) / fy, 1.0)
    t_table = float(1.0e30)
    if d[2] < 0.0:
        t_table = -origin[2] / d[2]
    q = wp.mesh_query_ray(mesh, origin, d, 1.0e6)
    k = int(KIND_NONE)
    t = float(0.0)
    n = wp.vec3(0.0, 0.0, 1.0)
    tex = wp.vec2(0.0, 0.0)
    f = int(-1)
    if q.result and q.t <= t_table + eps:
        k = KIND_CLOTH
        if q.face >= n_cloth_faces:
            k = KIND_OBSTACLE
        f = q.face
        t = q.t
        n, tex = cloth_surface(vertex_normals, vertex_uv, indices, q.face, q.u, q.v, q.normal, d)
    elif t_table < 1.0e29 and t_table > 0.0:
        k = KIND_TABLE
        t = t_table
    kind[r, c] = k
    face[r, c] = f
    if k == KIND_NONE:
        depth[r, c] = 0.0
        point[r, c] = wp.vec3(0.0, 0.0, 0.0)
        normal[r, c] = wp.vec3(0.0, 0.0, 0.0)
        uv[r, c] = tex
        proj_shadow[r, c] = 0
        light_shadow[r, c] = 0
        return
    p = origin + d * t
    depth[r, c] = t
    point[r, c] = p
    normal[r, c] = n
    uv[r, c] = tex
    to_p = projector - p
    dist = wp.length(to_p)
    proj_shadow[r, c] = shadowed(mesh, p, n, to_p / dist, eps, dist)
    light_shadow[r, c] = shadowed(mesh, p, n, light, eps, 1.0e3)


@wp.kernel
def cast_vertical_rays_kernel(
    mesh: wp.uint64,
    x0: float,
    y0: float,
    res: float,
    z_start: float,
    eps: float,
    max_hits: int,
    top: wp.array2d(dtype=float),
    layers: wp.array2d(dtype=wp.int32),
):
    """One thread per world-grid cell (i along y, j along x): rays straight down from z_start.

    top: height of the highest mesh surface above (x, y), 0 where no cloth (the table).
    layers: number of distinct mesh surfaces on the vertical line (hits closer than eps are one
    surface: a ray through a shared edge would otherwise count it twice).
    """
    i, j = wp.tid()
    x = x0 + float(j) * res
    y = y0 + float(i) * res
    start = wp.vec3(x, y, z_start)
    down = wp.vec3(0.0, 0.0, -1.0)
    z_top = float(0.0)
    count = int(0)
    z_prev = float(1.0e30)
    for _h in range(max_hits):
        q = wp.mesh_query_ray(mesh, start, down, 1.0e3)
        if not q.result:
            break
        z = start[2] - q.t
        if count == 0:
            z_top = wp.max(z, 0.0)
        if z_prev - z > eps:
            count += 1
        z_prev = z
        start = wp.vec3(x, y, z - eps)
    top[i, j] = z_top
    layers[i, j] = count


@wp.func
def sample_height(top: wp.array2d(dtype=float), fi: float, fj: float):
    """Bilinear lookup of the top-surface grid at fractional cell (fi, fj); 0 (the table) outside."""
    ny = top.shape[0]
    nx = top.shape[1]
    if fi < 0.0 or fj < 0.0 or fi > float(ny - 1) or fj > float(nx - 1):
        return 0.0
    i0 = wp.min(int(fi), ny - 2)
    j0 = wp.min(int(fj), nx - 2)
    a = fi - float(i0)
    b = fj - float(j0)
    z00 = top[i0, j0]
    z01 = top[i0, j0 + 1]
    z10 = top[i0 + 1, j0]
    z11 = top[i0 + 1, j0 + 1]
    return (1.0 - a) * ((1.0 - b) * z00 + b * z01) + a * ((1.0 - b) * z10 + b * z11)


MAX_DIRECTIONS = 48
_vec_dirs = wp.types.vector(length=MAX_DIRECTIONS, dtype=wp.float32)


@wp.func
def _best_rotation(drops: _vec_dirs, sups: _vec_dirs, n_dir: int, allowed: float):
    """(max over the hand's rotations of its three fingers' smallest drop, the same over the rotations
    whose fingers' highest support is at most `allowed`; -1e30 where none is)."""
    third = n_dir / 3
    best_h = float(-1.0e30)
    best_f = float(-1.0e30)
    for a in range(third):
        hk = wp.min(wp.min(drops[a], drops[a + third]), drops[a + 2 * third])
        best_h = wp.max(best_h, hk)
        if wp.max(wp.max(sups[a], sups[a + third]), sups[a + 2 * third]) <= allowed:
            best_f = wp.max(best_f, hk)
    return wp.vec2(best_h, best_f)


@wp.func
def _narrowest_pair(cross: _vec_dirs, n_dir: int):
    """min over opposite directions (k, k + n_dir / 2) with both crossings of their sum; -1 if none."""
    half = n_dir / 2
    best_w = float(1.0e30)
    for k in range(half):
        if cross[k] >= 0.0 and cross[k + half] >= 0.0:
            best_w = wp.min(best_w, cross[k] + cross[k + half])
    if best_w > 1.0e29:
        return -1.0
    return best_w


@wp.kernel
def ridge_profiles_kernel(
    top: wp.array2d(dtype=float),
    n_dir: int,
    reach_steps: int,
    search_steps: int,
    step: float,
    min_height: float,
    support: wp.array2d(dtype=float),
    local_support: wp.array2d(dtype=float),
    tip_floor: float,
    ridge_height: wp.array2d(dtype=float),
    width: wp.array2d(dtype=float),
    disk_max: wp.array2d(dtype=float),
    ridge_floor: wp.array2d(dtype=float),
):
    """One thread per world-grid cell: the three-finger closing and the fold's width at the cell.

    n_dir directions phi_k = 2 pi k / n_dir (n_dir a multiple of 6). Along each, the top surface is
    sampled every `step` cells up to `search_steps` samples; the first `reach_steps` lie inside the
    hand's opening (its radius):
      drop_k = h - min(height within the opening along phi_k): how far finger k can get below h;
      ridge_height = max over the hand's rotation a (fingers at a, a + 120, a + 240 degrees) of the
        smallest drop of its three fingers;
      width = min over opposite pairs (k, k + n_dir / 2) of s_k + s_(k + n/2), s_k the distance (cells)
        to where the profile first falls to h - min_height (linear between samples; -1 when no
        pair has both);
      disk_max = the highest sample inside the opening (the palm's clearance);
      ridge_floor = ridge_height over the rotations whose fingers reach h - min_height over the rigid
        support (`support`: under a finger's footprint, 0 on the table): the highest support within
        the opening along the three fingers, plus `tip_floor`, is at most h - min_height, or no
        higher than `local_support` at the cell itself (no obstacle beside it holds the hand up);
        -1e30 when no rotation does. Where support is 0 everywhere it equals ridge_height.
    """
    i, j = wp.tid()
    h = top[i, j]
    if h <= 0.0:  # the table: no cloth to grasp
        ridge_height[i, j] = 0.0
        width[i, j] = -1.0
        disk_max[i, j] = 0.0
        ridge_floor[i, j] = 0.0
        return
    drops = _vec_dirs()
    cross = _vec_dirs()
    sups = _vec_dirs()
    zmax = h
    level = h - min_height
    n_steps = search_steps
    if level < 0.0:  # the top surface never goes below the table: no crossing to search for
        n_steps = reach_steps
    for k in range(n_dir):
        ang = 2.0 * wp.pi * float(k) / float(n_dir)
        di = wp.sin(ang) * step
        dj = wp.cos(ang) * step
        zmin = h
        smax = float(0.0)
        s_cross = float(-1.0)
        z_prev = h
        for m in range(1, n_steps + 1):
            z = sample_height(top, float(i) + float(m) * di, float(j) + float(m) * dj)
            if m <= reach_steps:
                zmin = wp.min(zmin, z)
                zmax = wp.max(zmax, z)
                smax = wp.max(smax, sample_height(support, float(i) + float(m) * di, float(j) + float(m) * dj))
            if s_cross < 0.0 and z <= level:
                # linear between the last sample above the level and this one
                s_cross = (float(m) - (level - z) / wp.max(z_prev - z, 1.0e-12)) * step
            z_prev = z
            if m >= reach_steps and s_cross >= 0.0:
                break
        drops[k] = h - zmin
        cross[k] = s_cross
        sups[k] = smax
    best = _best_rotation(drops, sups, n_dir, wp.max(level - tip_floor, local_support[i, j]))
    ridge_height[i, j] = best[0]
    width[i, j] = _narrowest_pair(cross, n_dir)
    disk_max[i, j] = zmax
    ridge_floor[i, j] = best[1]


def build_mesh(points, indices, device="cpu"):
    """wp.Mesh of float32 [V, 3] points and [F, 3] int32 triangles (kept alive by the caller)."""
    pts = wp.array(np.ascontiguousarray(points, np.float32), dtype=wp.vec3, device=device)
    idx = wp.array(np.ascontiguousarray(indices, np.int32).ravel(), dtype=wp.int32, device=device)
    return wp.Mesh(points=pts, indices=idx)


def cast_camera_rays(mesh, vertex_normals, vertex_uv, shape, origin, rot, intrinsics, projector, light,
                     eps=3e-4, n_cloth_faces=None):
    """Host side of cast_camera_rays_kernel: dict of NumPy [H, W] (and [H, W, 3] / [H, W, 2]) maps.
    n_cloth_faces None: every face is cloth."""
    device = mesh.device
    h, w = shape
    out = {
        "depth": wp.empty((h, w), dtype=float, device=device),
        "kind": wp.empty((h, w), dtype=wp.int32, device=device),
        "face": wp.empty((h, w), dtype=wp.int32, device=device),
        "point": wp.empty((h, w), dtype=wp.vec3, device=device),
        "normal": wp.empty((h, w), dtype=wp.vec3, device=device),
        "uv": wp.empty((h, w), dtype=wp.vec2, device=device),
        "proj_shadow": wp.empty((h, w), dtype=wp.int32, device=device),
        "light_shadow": wp.empty((h, w), dtype=wp.int32, device=device),
    }
    vn = wp.array(np.ascontiguousarray(vertex_normals, np.float32), dtype=wp.vec3, device=device)
    vuv = wp.array(np.ascontiguousarray(vertex_uv, np.float32), dtype=wp.vec2, device=device)
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    wp.launch(cast_camera_rays_kernel, dim=(h, w),
              inputs=[mesh.id, vn, vuv, mesh.indices, wp.vec3(*map(float, origin)),
                      wp.mat33(*np.asarray(rot, np.float32).ravel()), fx, fy, cx, cy,
                      wp.vec3(*map(float, projector)), wp.vec3(*map(float, light)), float(eps),
                      int(2**31 - 1 if n_cloth_faces is None else n_cloth_faces)],
              outputs=list(out.values()), device=device)
    return {k: v.numpy() for k, v in out.items()}


def cast_vertical_rays(mesh, x0, y0, res, shape, z_start, eps=5e-4, max_hits=16):
    """Host side of cast_vertical_rays_kernel: (top [Ny, Nx] float32, layers [Ny, Nx] int32)."""
    device = mesh.device
    top = wp.empty(shape, dtype=float, device=device)
    layers = wp.empty(shape, dtype=wp.int32, device=device)
    wp.launch(cast_vertical_rays_kernel, dim=shape,
              inputs=[mesh.id, float(x0), float(y0), float(res), float(z_start), float(eps), int(max_hits)],
              outputs=[top, layers], device=device)
    return top.numpy(), layers.numpy()


def ridge_profiles(top, n_dir, reach_steps, search_steps, step, min_height, device="cpu", support=None,
                   tip_floor=0.0, local_support=None):
    """Host side of ridge_profiles_kernel: (ridge_height, width, disk_max, ridge_floor), width in cells
    (-1: none). support: the rigid support's height under a finger on the same grid (None: the table,
    0); local_support: the support under the cell itself (None: `support`)."""
    t = wp.array(np.ascontiguousarray(top, np.float32), dtype=float, device=device)
    sup, loc = (np.zeros(top.shape, np.float32) if a is None else np.ascontiguousarray(a, np.float32)
                for a in (support, support if local_support is None else local_support))
    if sup.shape != top.shape or loc.shape != top.shape:
        raise ValueError(f"support and local_support must have the top grid's shape {top.shape}, got "
                         f"{sup.shape} and {loc.shape}.")
    outs = [wp.empty(top.shape, dtype=float, device=device) for _ in range(4)]
    wp.launch(ridge_profiles_kernel, dim=top.shape,
              inputs=[t, int(n_dir), int(reach_steps), int(search_steps), float(step), float(min_height),
                      wp.array(sup, dtype=float, device=device), wp.array(loc, dtype=float, device=device),
                      float(tip_floor)],
              outputs=outs, device=device)
    return tuple(o.numpy() for o in outs)

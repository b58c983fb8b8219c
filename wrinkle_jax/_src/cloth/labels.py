"""Geometric grasp labels: where a three-finger hand descending from above can close on a fold.

The label is a function of the towel's mesh, never of the (noisy) depth image. On a world grid
(`Hand.resolution`, 2.5 mm) vertical rays (Warp mesh queries, kernels/render.py) give the mesh's top
surface h(x, y) (0 on the table) and the number of mesh surfaces on each vertical line (layers). The
hand model, centred on a point p of the top surface:

* The hand comes down vertically with its three fingers on a circle of radius R = opening / 2
  (7 cm across: the fingertip span) around p, 120 degrees apart, and closes them radially towards
  p. Finger k, along the horizontal direction phi_k, can get under the fold if the cloth along its
  path falls at least `min_height` (1 cm: what fingertips need to close on) below h(p) somewhere
  within R:  drop_k = h(p) - min(h along phi_k within R).
  ridge_height(p) = max over the hand's rotation (fingers at a, a + 120, a + 240 degrees; the
  `n_directions` = 24 directions phi_k every 15 degrees) of the smallest drop of its three fingers:
  how far the fold at p stands above its surroundings as this hand sees it. Three fingers, not two,
  so the flank of a wide mound (whose inward side keeps rising) or the corner of a flat stack is not
  a fold: one of three fingers 120 degrees apart always points into it. A straight ridge is
  graspable if the finger at 60 degrees to it still gets past its side within R, i.e. if its
  cross-section at min_height below p is at most about R wide.
* width(p) = min over opposite directions of s(phi) + s(phi + pi), s the distance from p to where the
  top surface first falls to h(p) - min_height (searched up to `opening` per side; inf if no pair
  finds it): the fold's width at the fingertips' level, to compare with the opening.
* Reachable from above: the palm, `finger_length` above the fingertips at h(p) - min_height, must
  clear the cloth inside the opening: max h within R <= h(p) - min_height + finger_length; and at
  least one rotation's fingers reach that level over the obstacles (next item).
* Over an obstacle the rigid hand's fingers cannot go below its top (the physics judge's floor,
  docs/judge.md): a rotation of the hand reaches the fingertips' level h(p) - min_height only if the
  highest rigid support (`ClothScene.support_height`, obstacles' tops) under its three fingers
  (within `finger_radius` of each finger's path within R), plus `tip_floor` (one cloth thickness +
  1 mm, the judge's gap between a fingertip and a support), is at most that level, or is no higher
  than the support at p itself (no obstacle beside p holds the hand up: on a box's top or the bare
  table the hand goes on as without obstacles). ridge_floor(p) = ridge_height(p) over those
  rotations alone. The judge's fingertips are balls (a box's edge rounded by their radius + the
  floor, where the label's footprint is flat) and its hand may also tilt up to 25 degrees off the
  obstacle; the label's hand stays vertical. So the two may differ for picks within about 12 mm of a
  wall (the balls' reach) and where a tilt clears the obstacle.
  Without obstacles (support 0 everywhere) every rotation passes and ridge_floor = ridge_height.
* graspable(p) = p on the cloth, ridge_floor(p) >= min_height, reachable, and, when
  `max_layers` is set, layers(p) <= max_layers (default: any; a fold lying on a lower layer can still
  be lifted, but the caller may want single-layer grasps).

So flat cloth (drop 0) is never graspable, a tall narrow fold is on its crest and its upper flanks, a
fold wider than the opening is not, a dent (no finger gets below it: drop 0) is not, and a point on
the flank of a narrow fold is as long as the fold lies within the hand's reach. Pixels take the label of the grid
cell under their true world point (`RenderedScene.world_points`).

`judge(labels, pixel)` scores a chosen pixel: success when it is graspable, or within
`JUDGE_TOLERANCE` (5 mm, about 3.5 pixels at 0.75 m and 640x480: a robot's positioning error),
measured horizontally, of a graspable pixel's world point.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .render import RenderedScene, _ById, _check_pixel, cloth_mesh, scene_mesh, scene_warp_mesh, warp_mesh
from .scene import ClothScene
from .state import ClothState

__all__ = ["Hand", "GraspLabels", "LabelGrid", "grasp_labels", "mesh_labels", "judge", "JUDGE_TOLERANCE"]

JUDGE_TOLERANCE = 0.005  # metres


@dataclasses.dataclass(frozen=True)
class Hand:
    """A three-finger hand approaching from above (lengths in metres).

    Attributes:
        opening: fingertip separation when open; the fold must lie within opening / 2 of the hand's
            axis on both sides (7 cm: the brief's 6-8 cm).
        finger_length: fingertip to palm; the palm must clear the cloth inside the opening.
        min_height: how far the cloth must fall below the grasp point on both sides within the opening.
        max_layers: highest allowed count of mesh surfaces on the vertical line at the grasp point
            (None: any).
        n_directions: finger directions sampled over [0, 2 pi), a multiple of 6 (so that the
            three fingers and opposite directions fall on samples), at most 48.
        resolution: spacing of the world grid on which the label is computed.
        tip_floor: how far a fingertip stays above a rigid support (an obstacle's top) under it: one
            cloth thickness (2 x the towel's 2.5 mm particle radius) + 1 mm, the physics judge's
            floor (`gripper.Gripper.tip_clearance`); only beside obstacles does it matter.
        finger_radius: a fingertip's radius (the judge's capsules'): the support under a finger is
            the highest within this distance of its path.
    """

    opening: float = 0.07
    finger_length: float = 0.08
    min_height: float = 0.01
    max_layers: int | None = None
    n_directions: int = 24
    resolution: float = 0.0025
    tip_floor: float = 0.006
    finger_radius: float = 0.006

    def __post_init__(self):
        for name in ("opening", "finger_length", "min_height", "resolution"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Hand.{name} must be a positive number of metres, got {v!r}.")
        for name in ("tip_floor", "finger_radius"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"Hand.{name} must be a non-negative number of metres, got {v!r}.")
        if self.resolution > self.opening / 8:
            raise ValueError(f"Hand.resolution ({self.resolution} m) must be at most opening / 8 "
                             f"({self.opening / 8} m) to resolve the fold inside the opening.")
        if not (isinstance(self.n_directions, int) and 6 <= self.n_directions <= 48
                and self.n_directions % 6 == 0):
            raise ValueError(f"Hand.n_directions must be a multiple of 6 in 6..48, got {self.n_directions!r}.")
        if self.max_layers is not None and not (isinstance(self.max_layers, int) and self.max_layers >= 1):
            raise ValueError(f"Hand.max_layers must be None or an int >= 1, got {self.max_layers!r}.")


@dataclasses.dataclass(frozen=True, eq=False)
class LabelGrid:
    """The label on the world grid (cell (i, j) at x = x0 + j res, y = y0 + i res), arrays [Ny, Nx]."""

    x0: float
    y0: float
    res: float
    top: np.ndarray  # float32 height of the top mesh surface; off the cloth an obstacle's top, else 0
    layers: np.ndarray  # int32 mesh surfaces on the vertical line
    ridge_height: np.ndarray  # float32 metres
    width: np.ndarray  # float32 metres, inf where the cloth does not fall min_height within opening
    reachable: np.ndarray  # bool: the palm clears the cloth and some rotation's fingers clear the obstacles
    graspable: np.ndarray  # bool
    hand: Hand
    ridge_floor: np.ndarray | None = None  # float32 metres: ridge_height over the rotations that clear them

    def cell(self, x, y):
        """Nearest cell indices (i, j) of world points, clipped to the grid."""
        j = np.clip(np.rint((np.asarray(x) - self.x0) / self.res), 0, self.top.shape[1] - 1).astype(np.int64)
        i = np.clip(np.rint((np.asarray(y) - self.y0) / self.res), 0, self.top.shape[0] - 1).astype(np.int64)
        return i, j


@dataclasses.dataclass(frozen=True, eq=False)
class GraspLabels:
    """Per-pixel geometric grasp labels of a `RenderedScene` ([H, W] arrays, read-only).

    Attributes:
        graspable: bool, the hand (`Hand`) closes on a fold when centred at the pixel's world point.
        ridge_height: float32 metres the fold stands above its surroundings for the three fingers
            (module docstring); NaN off the cloth.
        width: float32 metres, the fold's narrowest width at min_height below the point; inf where the
            cloth does not fall that far within `opening` on two opposite sides; NaN off the cloth.
        layers: int32 mesh surfaces on the vertical line at the pixel's world point (0 off the cloth).
        height: float32 metres of the top mesh surface above the table there (0 off the cloth).
        cloth_mask: bool, the pixel sees the cloth (candidates).
        world_points: [H, W, 3] float32 true world points (for distances in metres).
        hand: the `Hand`.
        grid: the `LabelGrid` the pixels were read from.
    """

    graspable: np.ndarray
    ridge_height: np.ndarray
    width: np.ndarray
    layers: np.ndarray
    height: np.ndarray
    cloth_mask: np.ndarray
    world_points: np.ndarray
    hand: Hand
    grid: LabelGrid


def mesh_labels(state: ClothState, hand: Hand = Hand(), *, subdivision: int = 3, device=None) -> LabelGrid:
    """The geometric label of a towel or a scene on a world grid around it (see the module docstring).

    A `ClothScene`: `layers` counts the surfaces of every towel; `top` is the cloth's top surface or,
    where there is none, what the hand would meet instead (an obstacle's top, else the table, 0), so
    the fingers of a hand over an obstacle stop at the obstacle, not at the table.
    """
    if not isinstance(state, (ClothState, ClothScene)):
        raise TypeError(f"state must be a ClothState or a ClothScene, got {type(state).__name__}.")
    if not isinstance(hand, Hand):
        raise TypeError(f"hand must be a Hand, got {type(hand).__name__}.")
    from wrinkle_jax.kernels import render as _k  # Warp: imported only when labelling

    scene = state if isinstance(state, ClothScene) else None
    if scene is not None and len(scene.towels) == 1:
        state = scene.towel
    multi = scene is not None and len(scene.towels) > 1
    points = scene_mesh(scene, subdivision, obstacles=False)[0] if multi else cloth_mesh(state, subdivision)[0]
    res = float(hand.resolution)
    margin = hand.opening + 2 * res
    lo = points[:, :2].min(0) - margin
    hi = points[:, :2].max(0) + margin
    # an irrational offset keeps the vertical rays off the regular mesh's edges
    x0, y0 = lo + 0.3183 * res
    nx = int(math.ceil((hi[0] - x0) / res)) + 1
    ny = int(math.ceil((hi[1] - y0) / res)) + 1
    mesh = scene_warp_mesh(scene, subdivision, device, obstacles=False) if multi else warp_mesh(state, subdivision, device)
    top, layers = _k.cast_vertical_rays(mesh, x0, y0, res, (ny, nx), float(points[:, 2].max()) + 0.05)
    support = under = None
    if scene is not None and scene.obstacles:
        xx, yy = np.meshgrid(x0 + res * np.arange(nx), y0 + res * np.arange(ny))
        support = scene.support_height(xx, yy).astype(np.float32)
        top = np.maximum(top, support).astype(np.float32)
        under = _under_finger(support, hand.finger_radius / res)
    reach = int(math.floor(hand.opening / 2 / res + 1e-9))
    search = int(math.ceil(hand.opening / res))
    ridge, width, disk_max, ridge_floor = _k.ridge_profiles(
        top, hand.n_directions, reach, search, 1.0, hand.min_height, device=mesh.device, support=under,
        tip_floor=hand.tip_floor, local_support=support)
    width = np.where(width < 0, np.inf, width * res).astype(np.float32)
    cloth = layers > 0
    reachable = (disk_max <= top - hand.min_height + hand.finger_length) & (ridge_floor > -1e29)
    ok = cloth & (ridge_floor >= hand.min_height) & reachable
    if hand.max_layers is not None:
        ok &= layers <= hand.max_layers
    ridge, ridge_floor = ridge.astype(np.float32), ridge_floor.astype(np.float32)
    for a in (top, layers, ridge, width, reachable, ok, ridge_floor):
        a.setflags(write=False)
    return LabelGrid(x0=float(x0), y0=float(y0), res=res, top=top, layers=layers, ridge_height=ridge,
                     width=width, reachable=reachable, graspable=ok, hand=hand, ridge_floor=ridge_floor)


def _under_finger(support, radius_cells: float) -> np.ndarray:
    """The highest support under a finger's disc of `radius_cells` around each cell (a grey dilation)."""
    from scipy import ndimage

    r = int(math.floor(radius_cells + 1e-9))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return ndimage.grey_dilation(support, footprint=xx ** 2 + yy ** 2 <= radius_cells ** 2 + 1e-9).astype(np.float32)


def _cached_grid(state, hand, subdivision):
    """`mesh_labels` of the last two towels labelled, kept."""
    return _grid_of(_ById(state), hand, subdivision)


@functools.lru_cache(maxsize=2)
def _grid_of(state: _ById, hand, subdivision):
    return mesh_labels(state.obj, hand, subdivision=subdivision)


def grasp_labels(scene: RenderedScene, hand: Hand = Hand(), *, grid: LabelGrid | None = None) -> GraspLabels:
    """Per-pixel geometric grasp labels of a rendered scene, from its mesh (module docstring).

    Args:
        scene: a `RenderedScene` (render.render).
        hand: the hand model.
        grid: a `LabelGrid` of the same state and hand from `mesh_labels`; None computes it (the last
            two towels' grids are kept, so other renders of one towel reuse it).

    Returns:
        `GraspLabels`.

    Example:
        >>> import numpy as np
        >>> from wrinkle_jax._src.cloth.state import heightfield_state
        >>> from wrinkle_jax._src.cloth.render import render
        >>> ridge = heightfield_state(lambda x, y: 0.002 + 0.03 * np.exp(-0.5 * (x / 0.008) ** 2))
        >>> lab = grasp_labels(render(ridge, shape=(96, 128), noise=False))
        >>> bool(lab.graspable[48, 64]), bool(lab.graspable[48, 80])
        (True, False)
    """
    if not isinstance(scene, RenderedScene):
        raise TypeError(f"scene must be a RenderedScene (render.render), got {type(scene).__name__}.")
    if grid is None:
        grid = _cached_grid(scene.scene if scene.scene is not None else scene.state, hand, scene.subdivision)
    elif grid.hand != hand:
        raise ValueError(f"grid was computed for {grid.hand}, not for the hand given ({hand}).")
    mask = scene.cloth_mask
    wp_ = scene.world_points
    i, j = grid.cell(np.nan_to_num(wp_[..., 0]), np.nan_to_num(wp_[..., 1]))
    graspable = mask & grid.graspable[i, j]
    ridge = np.where(mask, grid.ridge_height[i, j], np.nan).astype(np.float32)
    width = np.where(mask, grid.width[i, j], np.nan).astype(np.float32)
    layers = np.where(mask, grid.layers[i, j], 0).astype(np.int32)
    height = np.where(mask, grid.top[i, j], 0.0).astype(np.float32)
    out = dict(graspable=graspable, ridge_height=ridge, width=width, layers=layers, height=height)
    for a in out.values():
        a.setflags(write=False)
    return GraspLabels(cloth_mask=mask, world_points=wp_, hand=hand, grid=grid, **out)


def judge(labels: GraspLabels, pixel, *, tolerance: float = JUDGE_TOLERANCE) -> dict:
    """Score a chosen grasp pixel against the labels.

    Args:
        labels: `GraspLabels` of the scene.
        pixel: (row, col) the strategy chose (fractional values round to the nearest pixel).
        tolerance: metres; within this distance of a graspable pixel's world point counts as success.

    Returns:
        dict(success=bool, distance_px=float, distance_m=float): distances from the pixel to the
        nearest graspable pixel, in pixels and in metres (horizontal, between their true world points:
        the hand descends vertically); 0 on a graspable pixel, inf when the scene has none.
    """
    if not isinstance(labels, GraspLabels):
        raise TypeError(f"labels must be GraspLabels (grasp_labels), got {type(labels).__name__}.")
    r, c = _check_pixel(pixel, labels.graspable.shape)
    rows, cols = np.nonzero(labels.graspable)
    if rows.size == 0:
        return dict(success=False, distance_px=math.inf, distance_m=math.inf)
    if labels.graspable[r, c]:
        return dict(success=True, distance_px=0.0, distance_m=0.0)
    d_px = float(np.sqrt(((rows - r) ** 2 + (cols - c) ** 2).min()))
    p = labels.world_points[r, c, :2].astype(np.float64)
    q = labels.world_points[rows, cols, :2].astype(np.float64)
    d_m = float(np.sqrt(((q - p) ** 2).sum(-1)).min()) if np.all(np.isfinite(p)) else math.inf
    return dict(success=bool(d_m <= tolerance), distance_px=d_px, distance_m=d_m)

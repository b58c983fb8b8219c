"""Geometric grasp labels (a three-finger hand on the mesh) and the paper's five constructed cases."""
import math

import numpy as np
import pytest

pytest.importorskip("warp")

import wrinkle_jax as wj  # noqa: E402
from wrinkle_jax._src.cloth.cases import CASE_FEATURES, CASE_NAMES, THICKNESS, folded_state, paper_cases  # noqa: E402
from wrinkle_jax._src.cloth.labels import JUDGE_TOLERANCE, Hand, grasp_labels, judge, mesh_labels  # noqa: E402
from wrinkle_jax._src.cloth.render import render  # noqa: E402
from wrinkle_jax._src.cloth.scene import ClothScene, Obstacle  # noqa: E402
from wrinkle_jax._src.cloth.state import ClothState, heightfield_state  # noqa: E402

SMALL = (96, 128)


def _ridge(height, sigma, size=(0.24, 0.24)):
    return heightfield_state(lambda x, y: THICKNESS + height * np.exp(-0.5 * (x / sigma) ** 2), size=size,
                             grid_shape=(49, 97), scene_id="ridge")


@pytest.fixture(scope="module")
def cases():
    return paper_cases()


@pytest.fixture(scope="module")
def case_views(cases):
    out = {}
    for name, st in cases.items():
        s = render(st, shape=SMALL, seed=0)
        out[name] = (s, grasp_labels(s))
    return out


def _world_xy(labels):
    return labels.world_points[..., 0], labels.world_points[..., 1]


def test_flat_towel_has_no_graspable_pixel():
    st = heightfield_state(lambda x, y: np.full_like(x, THICKNESS), size=(0.24, 0.24), grid_shape=(25, 25))
    lab = grasp_labels(render(st, shape=SMALL))
    assert lab.cloth_mask.sum() > 1000 and not lab.graspable.any()
    # only the towel's edge stands above the table, by its thickness
    assert np.nanmax(lab.ridge_height) <= THICKNESS + 1e-5
    x, y = _world_xy(lab)
    inner = lab.cloth_mask & (np.maximum(np.abs(x), np.abs(y)) < 0.12 - Hand().opening / 2 - 0.004)
    assert inner.sum() > 200 and np.abs(lab.ridge_height[inner]).max() < 1e-5
    assert np.all(lab.layers[lab.cloth_mask] == 1) and np.all(lab.layers[~lab.cloth_mask] == 0)
    np.testing.assert_allclose(lab.height[lab.cloth_mask], THICKNESS, atol=1e-5)


def test_tall_narrow_fold_is_graspable_with_the_right_height_and_width():
    h, sigma = 0.03, 0.007
    s = render(_ridge(h, sigma), shape=SMALL, noise=False)
    lab = grasp_labels(s)
    x, y = _world_xy(lab)
    crest = lab.cloth_mask & (np.abs(x) < 0.004) & (np.abs(y) < 0.06)  # pixels are 6.9 mm
    assert crest.sum() > 10 and lab.graspable[crest].all()
    # the label's grid cell under each pixel
    i, j = lab.grid.cell(x[crest], y[crest])
    gx = lab.grid.x0 + j * lab.grid.res
    z = h * np.exp(-0.5 * (gx / sigma) ** 2)  # the fold above the flat towel there
    np.testing.assert_allclose(lab.ridge_height[crest], z, atol=1e-3)
    np.testing.assert_allclose(lab.height[crest], THICKNESS + z, atol=5e-4)
    # the fold's width 1 cm below the point: 2 sigma sqrt(2 ln(h / (z - 1 cm)))
    w = 2 * sigma * np.sqrt(2 * np.log(h / (z - Hand().min_height)))
    np.testing.assert_allclose(lab.width[crest], w, atol=2.5e-3)
    # flat cloth 6 cm away is not graspable; its width is unbounded
    far = lab.cloth_mask & (np.abs(x - 0.06) < 0.003) & (np.abs(y) < 0.06)
    assert far.any() and not lab.graspable[far].any() and np.all(np.isinf(lab.width[far]))
    # graspable cloth is where the fold stands >= 1 cm above its surroundings
    g = lab.graspable
    assert np.all(lab.ridge_height[g] >= Hand().min_height)
    assert np.abs(x[g]).max() < 0.02


def test_fold_wider_than_the_hand_is_not_graspable():
    lab = grasp_labels(render(_ridge(0.03, 0.035, size=(0.3, 0.3)), shape=SMALL, noise=False))
    assert not lab.graspable.any()
    x, _ = _world_xy(lab)
    crest = lab.cloth_mask & (np.abs(x) < 0.003)
    assert np.all(lab.width[crest] > Hand().opening)
    # the same fold for a hand that opens to 25 cm
    big = Hand(opening=0.25, resolution=0.004)
    assert grasp_labels(render(_ridge(0.03, 0.035, size=(0.3, 0.3)), shape=SMALL, noise=False), big).graspable.any()


def test_two_layers_are_counted_as_two():
    fold_x = 0.03
    st = folded_state(lambda x, y: np.full_like(x, THICKNESS), fold_x=fold_x, size=(0.2, 0.2), grid_shape=(32, 64))
    s = render(st, shape=SMALL, noise=False)
    lab = grasp_labels(s)
    x, _ = _world_xy(lab)
    flap_lo = 2 * fold_x - 0.1 + math.pi * 0.003
    on_flap = lab.cloth_mask & (x > flap_lo + 0.005) & (x < fold_x - 0.005)
    bare = lab.cloth_mask & (x < flap_lo - 0.005)
    assert on_flap.sum() > 150 and bare.sum() > 150
    assert np.all(lab.layers[on_flap] == 2) and np.all(lab.layers[bare] == 1)
    np.testing.assert_allclose(lab.height[on_flap], THICKNESS + 0.006, atol=5e-4)
    assert not lab.graspable.any()  # a flat fold is no wrinkle


def test_labels_come_from_the_mesh_not_the_depth_image():
    st = _ridge(0.03, 0.007)
    clean = grasp_labels(render(st, shape=SMALL, noise=False))
    noisy = grasp_labels(render(st, shape=SMALL, seed=5))
    np.testing.assert_array_equal(clean.graspable, noisy.graspable)
    grid = mesh_labels(st)
    again = grasp_labels(render(st, shape=(48, 64), noise=False), grid=grid)
    assert again.graspable.any()
    with pytest.raises(ValueError, match="grid"):
        grasp_labels(render(st, shape=(48, 64), noise=False), Hand(opening=0.06), grid=grid)


def test_judge_distances_and_tolerance():
    s = render(_ridge(0.03, 0.007), shape=SMALL, noise=False)
    lab = grasp_labels(s)
    rows, cols = np.nonzero(lab.graspable)
    r = int(np.median(rows))
    c_in = int(np.median(cols))
    assert judge(lab, (r, c_in)) == dict(success=True, distance_px=0.0, distance_m=0.0)
    c_edge = cols[rows == r].max()
    near = judge(lab, (r, c_edge + 1))
    px = s.true_depth[r, c_edge + 1] / s.intrinsics.fx  # metres per pixel there
    assert not lab.graspable[r, c_edge + 1]
    assert near["distance_px"] == 1.0 and abs(near["distance_m"] - px) < 0.3 * px
    assert near["success"] == (near["distance_m"] <= JUDGE_TOLERANCE)
    assert judge(lab, (r, c_edge + 1), tolerance=2 * px)["success"]
    far = judge(lab, (r, c_edge + 12))
    assert not far["success"] and far["distance_px"] == 12.0
    assert abs(far["distance_m"] - 12 * px) < 0.1 * 12 * px
    assert judge(lab, (r, c_edge + 12), tolerance=0.1)["success"]
    flat = grasp_labels(render(heightfield_state(lambda x, y: 0 * x + 0.002, size=(0.1, 0.1), grid_shape=(8, 8)),
                               shape=SMALL, noise=False))
    assert judge(flat, (48, 64)) == dict(success=False, distance_px=math.inf, distance_m=math.inf)
    with pytest.raises(ValueError, match="pixel"):
        judge(lab, (1000, 0))
    with pytest.raises(ValueError, match="opening"):
        Hand(opening=-0.07)
    with pytest.raises(ValueError, match="multiple of 6"):
        Hand(n_directions=8)


def test_the_five_cases_are_built(cases):
    assert tuple(cases) == CASE_NAMES
    for name, st in cases.items():
        assert isinstance(st, ClothState) and st.scene_id == name
        assert st.vertices[:, 2].min() >= 0.0


def test_case1_centre_wrinkle_is_the_only_graspable_place(case_views):
    _, lab = case_views["center_wrinkle"]
    x, y = _world_xy(lab)
    g = lab.graspable
    assert g.sum() >= 5 and np.hypot(x[g], y[g]).max() < 0.03


def test_case2_graspable_only_at_the_corner(case_views):
    _, lab = case_views["corner_wrinkle"]
    x, y = _world_xy(lab)
    g = lab.graspable
    assert g.sum() >= 3 and x[g].min() > 0.07 and y[g].min() > 0.07


def test_case3_highest_point_is_flat_and_a_lower_fold_is_graspable(case_views):
    s, lab = case_views["high_flat"]
    top = np.unravel_index(np.argmax(np.where(lab.cloth_mask, lab.height, -1)), lab.height.shape)
    assert not lab.graspable[top] and lab.ridge_height[top] < Hand().min_height
    assert not judge(lab, top)["success"]
    g = lab.graspable
    assert g.sum() >= 5 and lab.height[g].max() < lab.height[top] - 0.01
    fx, fy = CASE_FEATURES["high_flat"]["fold"]
    x, y = _world_xy(lab)
    assert np.hypot(x[g] - fx, y[g] - fy).max() < 0.07
    # the "highest" strategy takes the plateau
    pick = wj.select_grasp(s.depth, rgb=s.rgb, intrinsics=s.intrinsics, strategy="highest").pixel
    assert not judge(lab, pick)["success"]


def test_case4_fold_covers_most_and_wrinkles_are_single_layer(case_views):
    _, lab = case_views["two_layers"]
    cloth = lab.cloth_mask
    assert (lab.layers[cloth] >= 2).mean() > 0.5
    g = lab.graspable
    x, _ = _world_xy(lab)
    assert g.sum() >= 4 and np.all(lab.layers[g] == 1)
    assert x[g].max() < CASE_FEATURES["two_layers"]["wrinkles"][0][0] + 0.03


def test_case5_concavity_is_not_graspable_but_outscores_the_wrinkle(cases):
    st = cases["concave"]
    s = render(st, shape=(240, 320), seed=0)
    lab = grasp_labels(s)
    x, y = _world_xy(lab)
    dx, dy = CASE_FEATURES["concave"]["dent"]
    d = np.where(lab.cloth_mask, np.hypot(x - dx, y - dy), np.inf)
    dent = np.unravel_index(np.argmin(d), d.shape)
    assert not lab.graspable[dent] and not judge(lab, dent)["success"]
    assert lab.ridge_height[dent] < 0.002  # a dent: the fingers never get below it
    wx, wy = CASE_FEATURES["concave"]["wrinkle"]
    assert lab.graspable[lab.cloth_mask & (np.hypot(x - wx, y - wy) < 0.004)].all()
    # the paper's measure (window 33 on half-size images) peaks in the dent: its failure case
    g = wj.select_grasp(s.depth, rgb=s.rgb, intrinsics=s.intrinsics, strategy="wrinkledness", window=33)
    assert np.hypot(*(s.world_points[g.pixel][:2] - (dx, dy))) < 0.015
    assert not judge(lab, g.pixel)["success"]


def test_max_layers_excludes_a_fold_lying_on_a_lower_layer():
    base = folded_state(lambda x, y: np.full_like(x, THICKNESS), fold_x=0.05, size=(0.24, 0.24), grid_shape=(25, 97))
    v = base.vertices.copy()
    flap = v[:, 2] > THICKNESS + 0.005  # the folded part, 6 mm up
    v[flap, 2] += 0.03 * np.exp(-0.5 * ((v[flap, 0] - 0.02) / 0.007) ** 2)  # the flap spans x = -1 to 5 cm
    st = ClothState(v, base.grid_shape, scene_id="ridge_on_flap")
    s = render(st, shape=SMALL, noise=False)
    lab = grasp_labels(s)
    assert lab.graspable.any() and np.all(lab.layers[lab.graspable] == 2)
    assert not grasp_labels(s, Hand(max_layers=1)).graspable.any()
    assert np.array_equal(grasp_labels(s, Hand(max_layers=2)).graspable, lab.graspable)


BOX_TOP = 0.04  # a box on the table for x < 0 (its wall at x = 0)


def _towel_beside_box(crest_x, crest=0.03, on_box=0.0, box_x=0.0):
    """A towel lying over a 4 cm box (x < box_x) and the table, with a 3 cm fold (5 mm sigma) at
    x = crest_x on the table beside it and, when on_box > 0, one as high on the box's top at x = -5 cm."""
    box = Obstacle("box", (box_x - 0.05, 0.0), (0.1, 0.3, BOX_TOP))

    def height(x, y):
        fold = THICKNESS + crest * np.exp(-0.5 * ((x - crest_x) / 0.005) ** 2)
        top = BOX_TOP + THICKNESS + on_box * np.exp(-0.5 * ((x - box_x + 0.05) / 0.005) ** 2)
        return np.where(x < box_x, top, fold) + 0 * y
    towel = heightfield_state(height, size=(0.24, 0.24), grid_shape=(49, 97), scene_id="beside_box")
    return towel, ClothScene((towel,), (box,))


def _at(grid, x, y=0.0):
    i, j = grid.cell(x, y)
    return int(i), int(j)


def test_fold_at_a_box_wall_is_not_graspable_where_the_fingers_meet_the_box():
    # the fold's crest 12 mm from a 4 cm wall, 3.25 cm high: every rotation of three fingers 120 degrees
    # apart has one within 60 degrees of the box, over it within 35 mm (the physics judge's hand stops
    # on the box's top, above the cloth at the pick: an empty hand)
    towel, scene = _towel_beside_box(0.012)
    grid, bare = mesh_labels(scene), mesh_labels(towel)
    crest = _at(grid, 0.012)
    assert bare.graspable[crest] and bare.ridge_height[crest] > 0.025  # the fold, without the box
    assert grid.ridge_height[crest] > 0.025  # the drop alone still sees the fold beside the box
    assert grid.ridge_floor[crest] < 0 and not grid.reachable[crest] and not grid.graspable[crest]
    near = grid.cell(np.full(9, 0.012), np.linspace(-0.02, 0.02, 9))
    assert not grid.graspable[near].any()


def test_fold_beside_a_box_with_the_fingers_clear_of_it_stays_graspable():
    # 6 cm from the wall (more than the 35 mm fingers' reach) and a fold on the box's top: the box
    # holds no finger above the level it needs
    towel, scene = _towel_beside_box(0.06, on_box=0.03)
    grid = mesh_labels(scene)
    for x in (0.06, -0.05):
        c = _at(grid, x)
        assert grid.graspable[c] and grid.reachable[c], x
        assert grid.ridge_floor[c] == grid.ridge_height[c] > 0.025
    # the same fold 12 mm from the wall is refused (as in the test above): the rule is what differs
    near = mesh_labels(_towel_beside_box(0.012, on_box=0.03)[1])
    assert not near.graspable[_at(near, 0.012)] and near.graspable[_at(near, -0.05)]


def test_labels_without_obstacles_under_the_hand_are_unchanged():
    # an obstacle-free scene: the floor term is inactive (ridge_floor is ridge_height, bit for bit),
    # and a box beyond the label grid (support 0 on all of it) gives the towel's labels exactly
    towel = _towel_beside_box(0.012)[0]
    grid = mesh_labels(towel)
    assert grid.graspable.any()
    assert np.array_equal(grid.ridge_floor, grid.ridge_height)
    assert np.array_equal(grid.graspable, (grid.layers > 0) & (grid.ridge_height >= grid.hand.min_height)
                          & grid.reachable)
    far = mesh_labels(ClothScene((towel,), (Obstacle("box", (1.0, 0.0), (0.1, 0.1, BOX_TOP)),)))
    for name in ("top", "layers", "ridge_height", "width", "reachable", "graspable", "ridge_floor"):
        assert np.array_equal(getattr(far, name), getattr(grid, name)), name


def test_a_finger_is_as_wide_as_its_radius_beside_a_box():
    # crest 22 mm from the wall: the fingers 60 degrees off the box end 4.5 mm short of it, inside the
    # finger's 6 mm radius (the judge's capsules meet the box's edge); 26 mm: 8.5 mm short, clear
    for crest_x, near in ((0.022, True), (0.026, False)):
        scene = _towel_beside_box(crest_x)[1]
        lines, discs = mesh_labels(scene, Hand(finger_radius=0.0)), mesh_labels(scene)
        c = _at(discs, crest_x)
        assert lines.graspable[c], crest_x
        assert discs.graspable[c] != near, crest_x


def test_a_fold_on_the_box_top_is_not_held_up_by_the_box_under_it():
    # the support under the pick itself holds no finger up (the judge's "as given" on a box's top), even
    # with a floor (3 cm) that the fold's level over the box would not clear
    scene = _towel_beside_box(0.06, on_box=0.03)[1]
    grid = mesh_labels(scene, Hand(tip_floor=0.03))
    c = _at(grid, -0.05)
    assert grid.ridge_height[c] > 0.025 and grid.graspable[c]
    assert grid.graspable[_at(grid, 0.06)]  # the table under the fold beside: support 0, as without the box


def test_label_hand_has_the_judge_grippers_dimensions():
    """labels.Hand mirrors the physics judge's Gripper by value (the label is its fast proxy): opening,
    finger length, fingertip radius, and the fingertip floor over a support (one cloth thickness +
    the gripper's tip clearance). A change to one without the other would part the two judges."""
    from wrinkle_jax._src.cloth.gripper import Gripper
    from wrinkle_jax._src.cloth.sim import TowelConfig

    g, h = Gripper(), Hand()
    assert (h.opening, h.finger_length, h.finger_radius) == (g.opening, g.finger_length, g.finger_radius)
    assert g.min_tip_height is None
    assert h.tip_floor == pytest.approx(2 * TowelConfig().particle_radius + g.tip_clearance, abs=1e-12)

"""Scene families (cloth/families.py): obstacles, piles, storage, rendering and labels of ClothScenes."""
import dataclasses

import numpy as np
import pytest

from wrinkle_jax._src.cloth.families import (FAMILIES, family_config, scene_build_args, scene_poses, simulate_scenes,
                                             towel_crossings)
from wrinkle_jax._src.cloth.scene import ClothScene, Obstacle, load_scenes, save_scenes
from wrinkle_jax._src.cloth.sim import TowelConfig, flat_towel
from wrinkle_jax._src.cloth.state import heightfield_state, load_states, save_states

pytest.importorskip("warp")


def _tiny(family, **kw):
    return family_config(family, 8, max_frames=30, min_frames=15, **kw)


def _box_seed():
    spec = FAMILIES["plateau"]
    return next(s for s in spec.train_seeds if scene_poses("plateau", s, _tiny("plateau"))[1][0].kind == "box")


def test_seed_ranges_disjoint_and_checked():
    spans = []
    for spec in FAMILIES.values():
        assert spec.train_seeds.stop <= spec.test_seeds.start  # held out: no seed in both
        assert not set(spec.train_seeds[-3:]) & set(spec.test_seeds[:3])
        spans.append((spec.seeds.start, spec.seeds.stop))
    spans.sort()
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))
    with pytest.raises(ValueError, match="outside family"):
        scene_poses("plateau", FAMILIES["pile"].train_seeds.start, _tiny("plateau"))
    with pytest.raises(ValueError, match="unknown scene family"):
        family_config("heap")


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_poses_reproducible(family):
    cfg = _tiny(family)
    s = FAMILIES[family].train_seeds.start
    a, b, c = scene_poses(family, s, cfg), scene_poses(family, s, cfg), scene_poses(family, s + 1, cfg)
    assert all(np.array_equal(p, q) for p, q in zip(a[0], b[0])) and a[1] == b[1] and a[4] == b[4]
    assert len(a[0]) != len(c[0]) or not all(np.array_equal(p, q) for p, q in zip(a[0], c[0]))
    assert all(p.shape == (cfg.n_particles, 3) and p[:, 2].min() > 0 for p in a[0])


def test_rectangular_config_and_old_configs():
    cfg = family_config("large_material", 8)
    assert cfg.grid_shape == (10, 8) and cfg.extent == (0.6, 0.8)  # cells 8.6 x 8.9 cm: about square
    p = flat_towel(cfg)
    assert np.allclose(np.ptp(p[:, :2], axis=0), (0.6, 0.8)) and p[1, 0] > p[0, 0]  # row-major, x along cols
    assert TowelConfig.from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in TowelConfig(particles=24).to_dict().items() if k not in ("size_y", "particles_y")}
    assert TowelConfig.from_dict(old).grid_shape == (24, 24)


def test_plateau_cloth_rests_on_the_box(tmp_path):
    seed = _box_seed()
    (sc,) = simulate_scenes("plateau", [seed], cfg=_tiny("plateau"))
    box = sc.obstacles[0]
    v = sc.vertices
    assert box.kind == "box" and v.shape == (64, 3)
    assert sc.particles_inside_obstacles(margin=0.0) == 0
    on = box.height_at(v[:, 0], v[:, 1]) > 0
    assert on.any() and np.all(v[on, 2] > box.height)  # over the box the cloth lies on it, not below
    assert sc.config["sim"]["inside_obstacle"] == 0 and sc.config["sim"]["below_table"] == 0
    args = scene_build_args(load_scenes(save_scenes([sc], tmp_path / "p.npz"))[0])  # what the gripper builds
    assert args["cfg"] == _tiny("plateau") and args["obstacles"] == [sc.obstacles] and args["towels_per_slot"] == 1


def _two_towels():
    a = heightfield_state(lambda x, y: 0.003 + 0 * x, size=(0.2, 0.2), grid_shape=(9, 9), scene_id="a")
    b = heightfield_state(lambda x, y: 0.009 + 0 * x, size=(0.2, 0.2), grid_shape=(9, 9), scene_id="b")
    b = dataclasses.replace(b, vertices=b.vertices + np.float32([0.1, 0, 0]))
    return ClothScene((a, b), (), family="pile", seed=1, scene_id="p1")


def test_towel_crossings_tells_crossing_from_resting():
    sc = _two_towels()  # the upper towel 6 mm over the lower where they overlap
    assert towel_crossings(sc) == 0 and towel_crossings(ClothScene(sc.towels[:1], ())) == 0
    a, b = sc.towels
    tilted = heightfield_state(lambda x, y: 0.003 + 0.1 * (x + 0.05), size=(0.2, 0.2), grid_shape=(9, 9))
    tilted = dataclasses.replace(tilted, vertices=tilted.vertices + np.float32([0.1, 0, 0]))
    crossing = towel_crossings(ClothScene((a, tilted), ()))  # through the lower towel along x = 0.05
    assert crossing >= 8 and crossing == towel_crossings(ClothScene((tilted, a), ()))


def test_pile_comes_to_rest_on_each_other_not_through():
    """Two towels dropped onto each other (the self-contact BVH rebuilt for the pile's start poses):
    they settle and rest, the upper on the lower, with no triangle of one through the other."""
    from wrinkle_jax._src.cloth.labels import mesh_labels

    seed = FAMILIES["pile"].train_seeds.start + 4  # a 2-towel pile that rests in 150 frames at 8 a side
    cfg = family_config("pile", 8, max_frames=160)
    (sc,) = simulate_scenes("pile", [seed], cfg=cfg)
    assert len(sc.towels) == 2 and all(t.grid_shape == (8, 8) for t in sc.towels)
    rec = sc.config["sim"]
    assert rec["at_rest"] and rec["frames"] < cfg.max_frames and rec["below_table"] == 0
    assert rec["towel_crossings"] == 0 == towel_crossings(sc)
    # they overlap: more surfaces than any towel alone (the upper lies on the lower, not beside it)
    assert mesh_labels(sc).layers.max() > max(mesh_labels(t).layers.max() for t in sc.towels)


def test_pile_layers_and_towel_id():
    from wrinkle_jax._src.cloth.labels import grasp_labels, mesh_labels
    from wrinkle_jax._src.cloth.render import render

    sc = _two_towels()
    grid = mesh_labels(sc)
    i, j = grid.cell(np.array([-0.05, 0.05, 0.15]), np.zeros(3))
    assert grid.layers[i, j].tolist() == [1, 2, 1]
    r = render(sc, shape=(96, 128), camera_height=0.6, noise=False)
    lab = grasp_labels(r)
    x = r.world_points[..., 0]
    assert set(np.unique(r.towel_id[r.cloth_mask])) == {0, 1} and np.all(r.towel_id[~r.cloth_mask] == -1)
    assert np.all(r.towel_id[r.cloth_mask & (x > 0.01) & (x < 0.09)] == 1)  # the upper towel is seen
    assert lab.layers[r.cloth_mask & (x > 0.01) & (x < 0.09)].min() == 2


def test_render_obstacle_seen_in_depth_not_cloth():
    from wrinkle_jax._src.cloth.render import OBSTACLE_SHADE, render

    box = Obstacle("box", (0.1, 0.0), (0.1, 0.1, 0.05))
    towel = heightfield_state(lambda x, y: 0.003 + 0 * x, size=(0.1, 0.1), grid_shape=(6, 6))
    towel = dataclasses.replace(towel, vertices=towel.vertices - np.float32([0.08, 0, 0]))
    r = render(ClothScene((towel,), (box,)), shape=(96, 128), camera_height=0.6, noise=False)
    on_box = (np.abs(r.world_points[..., 0] - 0.1) < 0.04) & (np.abs(r.world_points[..., 1]) < 0.04)
    assert on_box.sum() > 20 and not r.cloth_mask[on_box].any()
    assert np.allclose(r.world_points[on_box][:, 2], 0.05, atol=1e-4)
    assert np.allclose(r.true_depth[on_box], 0.55, atol=2e-3)
    table = ~r.cloth_mask & (r.world_points[..., 2] < 1e-4) & (np.abs(r.world_points[..., 1]) < 0.04)
    ratio = r.rgb[on_box].astype(float).mean(0) / r.rgb[table].astype(float).mean(0)
    assert np.all(ratio < 1.0) and np.all(ratio > OBSTACLE_SHADE ** 0.6)  # the table's hue, darker
    assert np.all(r.towel_id[r.cloth_mask] == 0)


def test_label_floor_is_the_support_over_an_obstacle():
    from wrinkle_jax._src.cloth.labels import mesh_labels

    box = Obstacle("box", (0.0, 0.0), (0.3, 0.3, 0.06))
    strip = heightfield_state(lambda x, y: 0.0625 + 0 * x, size=(0.02, 0.2), grid_shape=(21, 5))
    on_table = mesh_labels(strip)  # as if nothing were under it: 6 cm above the floor, narrow
    on_box = mesh_labels(ClothScene((strip,), (box,)))
    assert on_table.graspable.any()
    assert not on_box.graspable.any()
    assert on_box.top.max() == pytest.approx(0.0625, abs=1e-4) and on_box.top.min() == pytest.approx(0.0, abs=1e-6)


def test_storage_round_trip(tmp_path):
    sc = _two_towels()
    big = heightfield_state(lambda x, y: 0.06 + 0 * x, size=(0.3, 0.4), grid_shape=(7, 5), scene_id="c")
    sc2 = ClothScene((big,), (Obstacle("bump", (0.0, 0.01), (0.1, 0.1, 0.05)),), family="plateau", seed=7,
                     scene_id="pl7", config={"params": {"a": 1}})
    path = save_scenes([sc, sc2], tmp_path / "s.npz")
    back = load_scenes(path)
    assert [b.scene_id for b in back] == ["p1", "pl7"] and back[1].obstacles == sc2.obstacles
    assert back[1].family == "plateau" and back[1].config == {"params": {"a": 1}} and back[1].seed == 7
    for x, y in zip([t for s in (sc, sc2) for t in s.towels], [t for s in back for t in s.towels]):
        assert x.grid_shape == y.grid_shape and np.abs(x.vertices - y.vertices).max() < 2e-4
    again = save_scenes(back, tmp_path / "t.npz")
    assert all(np.array_equal(a.vertices, b.vertices) for s, u in zip(back, load_scenes(again))
               for a, b in zip(s.towels, u.towels))  # bit for bit once stored
    with pytest.raises(ValueError, match="load_scenes"):
        load_states(path)
    from wrinkle_jax._src.cloth.sceneset import load_family_set

    assert [s.scene_id for s in load_family_set(str(path))] == ["p1", "pl7"]
    with pytest.raises(FileNotFoundError, match="make_families.py"):
        load_family_set("no_such_family_set")
    old = save_states([big, big], tmp_path / "old.npz")  # a single-towel set loads as one-towel scenes
    assert [len(s.towels) for s in load_scenes(old)] == [1, 1] and len(load_states(old)) == 2


def test_one_towel_scene_renders_as_the_towel():
    from wrinkle_jax._src.cloth.render import render
    from wrinkle_jax._src.cloth.scene import as_scene

    towel = heightfield_state(lambda x, y: 0.002 + 0.02 * np.exp(-(x / 0.03) ** 2), size=(0.2, 0.2), grid_shape=(9, 9))
    a = render(towel, shape=(48, 64), camera_height=0.6, seed=3)
    b = render(as_scene(towel), shape=(48, 64), camera_height=0.6, seed=3)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.rgb, b.rgb) and b.scene is not None
    assert a.scene is None and np.array_equal(a.towel_id, b.towel_id)


def test_make_families_rejects_towels_through_each_other():
    """make_families.py stores no scene whose towels cross (families.towel_crossings), as none below the
    table or inside an obstacle."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "make_families.py"
    spec = importlib.util.spec_from_file_location("make_families", path)
    mf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mf)
    ok = {"below_table": 0, "inside_obstacle": 0, "towel_crossings": 0}
    assert not mf.rejected(ok)
    for key in ok:
        assert mf.rejected({**ok, key: 3}), key

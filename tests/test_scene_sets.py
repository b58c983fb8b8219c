"""wrinkle_jax.load_scene_set (issue 33, item 12): the public loader of scene sets, by stored name or by
path, rendering depth, RGB, intrinsics, cloth mask and grasp labels; clear errors for bad sources.

Before: the sweep notebook read scene sets through the private wrinkle_jax._src.cloth.sceneset, which
returns mesh states only (no depth, no labels) and takes names only."""
import numpy as np
import pytest

import wrinkle_jax as wj
from wrinkle_jax import cloth

pytest.importorskip("warp")

SHAPE = (40, 48)


@pytest.fixture(scope="module")
def p48s8():
    return wj.load_scene_set("p48s8", shape=SHAPE)


def test_load_scene_set_is_public_and_renders_every_field(p48s8):
    assert "load_scene_set" in wj.__all__
    states = cloth.load_scene_set("p48s8")
    assert len(p48s8) == len(states) > 0 and p48s8.shape == SHAPE
    s = p48s8[0]
    assert s.scene_id == states[0].scene_id and s.seed == states[0].seed and s.state is p48s8.states[0]
    assert s.depth.shape == SHAPE and s.depth.dtype == np.float32
    assert s.rgb.shape == SHAPE + (3,) and s.rgb.dtype == np.uint8
    assert isinstance(s.intrinsics, wj.Intrinsics)
    assert s.mask.shape == SHAPE and s.mask.any() and not s.mask.all()
    z = s.depth[s.depth > 0]
    assert 0.5 < float(np.median(z)) < 1.0  # metres: a camera 0.75 m above the table
    assert s.labels.graspable.shape == SHAPE and s.labels.graspable.dtype == bool
    row, col = np.argwhere(s.labels.graspable)[0] if s.labels.graspable.any() else (0, 0)
    verdict = s.judge((int(row), int(col)))
    assert set(verdict) >= {"success", "distance_px", "distance_m"}


def test_path_and_name_give_the_same_scenes(p48s8, tmp_path):
    path = cloth.scene_set_path("p48s8")
    by_path = wj.load_scene_set(str(path), shape=SHAPE)
    assert by_path.path == p48s8.path == path
    assert [s.scene_id for s in by_path] == [s.scene_id for s in p48s8]
    np.testing.assert_array_equal(by_path[1].depth, p48s8[1].depth)
    part = p48s8[:3]
    assert len(part) == 3 and [s.scene_id for s in part] == [s.scene_id for s in p48s8][:3]


def test_scene_set_runs_in_a_sweep_as_it_is(p48s8):
    from wrinkle_jax import sweep

    rows = sweep.run_sweep(p48s8[:2], [dict(label="highest", strategy="highest", backend="numpy")], out=None,
                           progress=False, warmup=False)
    assert [r["scene_id"] for r in rows] == [s.scene_id for s in p48s8[:2]]


def test_bad_sources_are_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no stored scene set 'nope'.*p48s8"):
        wj.load_scene_set("nope")
    with pytest.raises(FileNotFoundError, match="make_scenes.py"):
        wj.load_scene_set(tmp_path / "missing.npz")
    bad = tmp_path / "depth.npz"
    np.savez(bad, depth=np.zeros((4, 4)))
    with pytest.raises(ValueError, match="not a scene set file"):
        wj.load_scene_set(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a scene set file"):
        wj.load_scene_set(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match=r"shape must be \(H, W\)"):
        wj.load_scene_set("p48s8", shape=(0, 48))
    with pytest.raises(TypeError, match="name or a path"):
        wj.load_scene_set(3)

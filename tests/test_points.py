"""Organised point clouds (issue 33, item 3): points= in select_grasp and wrinkledness, load_points."""
import numpy as np
import pytest

import wrinkle_jax as wj
from wrinkle_jax._src.points import points_to_depth
from wrinkle_jax._src.reference.camera import depth_to_metres, depth_to_points

SCENE = wj.sample_scene("default")
K = SCENE.intrinsics


def _cloud(depth, intr):
    z, valid = depth_to_metres(depth)
    return np.where(valid[..., None], depth_to_points(z, valid, intr), np.nan)


CLOUD = _cloud(SCENE.depth, K)


def test_select_grasp_from_points_is_the_grasp_of_the_depth():
    ref = wj.select_grasp(SCENE.depth, intrinsics=K)
    g = wj.select_grasp(points=CLOUD)
    assert g.pixel == ref.pixel == (291, 369)
    assert g.score == pytest.approx(ref.score, abs=1e-9)
    assert g.point == pytest.approx(ref.point, abs=1e-7)
    assert tuple(g.intrinsics) == pytest.approx(tuple(K), rel=1e-7)
    assert g.intrinsics_assumed is False and g.depth_unit == 1.0


def test_recovered_intrinsics_of_an_off_centre_non_square_camera():
    intr = wj.Intrinsics(610.3, 598.7, 301.2, 251.9)
    depth, got = points_to_depth(_cloud(SCENE.depth, intr))
    assert tuple(got) == pytest.approx(tuple(intr), rel=1e-6)
    z, valid = depth_to_metres(SCENE.depth)
    np.testing.assert_array_equal(np.isfinite(depth), valid)
    np.testing.assert_array_equal(depth[valid], z[valid])


def test_wrinkledness_from_points_single_and_batch():
    crop = SCENE.depth[100:164, 200:264]
    intr = wj.Intrinsics(525.0, 525.0, 31.5, 31.5)
    ref = wj.wrinkledness(crop, intrinsics=intr, window=9, bins=8)
    cloud = _cloud(crop, intr)
    np.testing.assert_allclose(wj.wrinkledness(points=cloud, window=9, bins=8), ref, atol=1e-12)
    batch = wj.wrinkledness(points=np.stack([cloud, cloud]), window=9, bins=8)
    assert batch.shape == (2,) + ref.shape
    np.testing.assert_allclose(batch[1], ref, atol=1e-12)


@pytest.mark.parametrize("bad, exc, words", [
    (CLOUD.reshape(-1, 3), ValueError, "unorganised"),
    (CLOUD[..., :2], ValueError, r"\[H, W, 3\]"),
    (np.nan_to_num(CLOUD).astype(np.int32), TypeError, "float"),
    (np.full((20, 30, 3), np.nan), ValueError, "no valid point"),
    (CLOUD[..., [1, 0, 2]], ValueError, "not a pinhole image|does not grow"),
])
def test_bad_clouds_are_clear_errors(bad, exc, words):
    with pytest.raises(exc, match=words):
        wj.select_grasp(points=bad)


def test_transformed_cloud_is_not_a_pinhole_image():
    t = np.deg2rad(10.0)
    rot = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    with pytest.raises(ValueError, match="not a pinhole image"):
        wj.select_grasp(points=CLOUD @ rot.T)


def test_a_cloud_passed_as_depth_names_points():
    with pytest.raises(ValueError, match="pass points="):
        wj.select_grasp(CLOUD, intrinsics=K)


def test_points_and_depth_are_exclusive():
    with pytest.raises(TypeError, match="not both"):
        wj.select_grasp(SCENE.depth, points=CLOUD)
    with pytest.raises(TypeError, match="own intrinsics"):
        wj.wrinkledness(points=CLOUD, intrinsics=K)
    with pytest.raises(TypeError, match="depth="):
        wj.select_grasp()


def _write_pcd(path, cloud, kind):
    h, w, _ = cloud.shape
    head = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\n"
            f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {h * w}\n"
            f"DATA {kind}\n")
    rec = np.zeros(h * w, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
    rec["x"], rec["y"], rec["z"] = cloud.reshape(-1, 3).astype(np.float32).T
    with open(path, "wb") as f:
        f.write(head.encode())
        if kind == "binary":
            f.write(rec.tobytes())
        else:
            # 9 significant digits round-trip a float32 exactly
            f.write("".join(f"{r['x']:.9g} {r['y']:.9g} {r['z']:.9g} 0\n" for r in rec).encode())


def _round_trip(path, write, fields, *args):
    """Write a float32 crop of the sample cloud, read it back: the same cloud and field names."""
    cloud = CLOUD[200:260, 300:380].astype(np.float32)
    write(path, cloud, *args)
    got, extras = wj.load_points(path)
    np.testing.assert_array_equal(got, cloud)
    assert extras["fields"] == fields
    return cloud


@pytest.mark.parametrize("kind", ["ascii", "binary"])
def test_load_points_pcd(tmp_path, kind):
    _round_trip(tmp_path / "c.pcd", _write_pcd, ["x", "y", "z", "rgb"], kind)


def test_load_points_npy_npz_and_grasp(tmp_path):
    np.save(tmp_path / "c.npy", CLOUD)
    np.savez(tmp_path / "c.npz", points=CLOUD, other=np.zeros(3))
    for name in ("c.npy", "c.npz"):
        pts, _ = wj.load_points(tmp_path / name)
        assert wj.select_grasp(points=pts).pixel == (291, 369)


def test_load_points_errors(tmp_path):
    _write_pcd(tmp_path / "flat.pcd", CLOUD[:1, :50], "ascii")  # HEIGHT 1: unorganised
    with pytest.raises(ValueError, match="unorganised"):
        wj.load_points(tmp_path / "flat.pcd")
    (tmp_path / "z.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 4\nHEIGHT 4\n"
                                    "DATA binary_compressed\n")
    with pytest.raises(ValueError, match="binary_compressed is not supported"):
        wj.load_points(tmp_path / "z.pcd")
    np.save(tmp_path / "u.npy", CLOUD.reshape(-1, 3))
    with pytest.raises(ValueError, match="unorganised"):
        wj.load_points(tmp_path / "u.npy")
    (tmp_path / "c.txt").write_text("0 0 1")
    with pytest.raises(ValueError, match="use one of"):
        wj.load_points(tmp_path / "c.txt")
    with pytest.raises(FileNotFoundError):
        wj.load_points(tmp_path / "missing.pcd")


def _write_ply(path, cloud, fmt, organised=True):
    h, w, _ = cloud.shape
    rec = np.zeros(h * w, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    rec["x"], rec["y"], rec["z"] = cloud.reshape(-1, 3).astype(np.float32).T
    size = f"obj_info num_cols {w}\nobj_info num_rows {h}\n" if organised else ""
    head = (f"ply\nformat {fmt} 1.0\ncomment PCL generated\n{size}element vertex {h * w}\nproperty float x\n"
            f"property float y\nproperty float z\nproperty float intensity\nend_header\n")
    with open(path, "wb") as f:
        f.write(head.encode())
        if fmt == "ascii":
            f.write("".join(f"{r['x']:.9g} {r['y']:.9g} {r['z']:.9g} 1\n" for r in rec).encode())
        else:
            f.write(rec.tobytes())


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_load_points_ply(tmp_path, fmt):
    cloud = _round_trip(tmp_path / "c.ply", _write_ply, ["x", "y", "z", "intensity"], fmt)
    _write_ply(tmp_path / "u.ply", cloud, fmt, organised=False)
    with pytest.raises(ValueError, match="unorganised"):
        wj.load_points(tmp_path / "u.ply")


def test_a_millimetre_cloud_takes_depth_unit():
    g = wj.select_grasp(points=CLOUD * 1000, depth_unit=0.001)
    assert g.pixel == (291, 369) and g.point[2] == pytest.approx(0.709, abs=1e-6)
    with pytest.raises(ValueError, match="depth_unit=0.001"):
        wj.select_grasp(points=CLOUD * 1000)

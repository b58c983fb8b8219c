"""Camera intrinsics (issue 33, item 2): every form, files, the assumed-intrinsics warning, grasp.json fields."""
import json
import math
import warnings

import numpy as np
import pytest

import wrinkle_jax as wj

SCENE = wj.sample_scene("default")
K = SCENE.intrinsics  # Intrinsics(525, 525, 319.5, 239.5)
KMAT = [[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]]
CROP = SCENE.depth[100:164, 200:264]

FORMS = {
    "Intrinsics": K,
    "tuple": (525.0, 525.0, 319.5, 239.5),
    "list": [525, 525, 319.5, 239.5],
    "K nested lists": KMAT,
    "K array": np.array(KMAT),
    "K array float32 scaled": np.array(KMAT, np.float32) * 2.0,  # K is homogeneous: K[2, 2] = 2 divides out
    "K 9 numbers": sum(KMAT, []),
    "dict fx fy cx cy": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5},
    "dict K (ROS 1)": {"K": sum(KMAT, []), "height": 480, "width": 640},
    "dict k (ROS 2)": {"k": sum(KMAT, [])},
    "camera_info calibration": {"camera_matrix": {"rows": 3, "cols": 3, "data": sum(KMAT, [])}},
}


@pytest.mark.parametrize("form", FORMS)
def test_from_any_reads_every_form(form):
    assert wj.Intrinsics.from_any(FORMS[form]) == K


@pytest.mark.parametrize("form", ["K nested lists", "dict K (ROS 1)", "camera_info calibration"])
def test_every_public_intrinsics_argument_takes_the_forms(form):
    ref = wj.wrinkledness(CROP, intrinsics=K, window=9, bins=8)
    np.testing.assert_array_equal(wj.wrinkledness(CROP, intrinsics=FORMS[form], window=9, bins=8), ref)
    np.testing.assert_array_equal(wj.estimate_normals(CROP, intrinsics=FORMS[form]),
                                  wj.estimate_normals(CROP, intrinsics=K))
    np.testing.assert_array_equal(wj.concavity(CROP, intrinsics=FORMS[form], sigma=2.0),
                                  wj.concavity(CROP, intrinsics=K, sigma=2.0))
    g = wj.select_grasp(SCENE.depth, intrinsics=FORMS[form])
    assert g.pixel == (291, 369) and g.intrinsics == K


@pytest.mark.parametrize("bad, exc, words", [
    ((1, 2), TypeError, "intrinsics must be"),
    ("camera_info.yaml", TypeError, "load_intrinsics"),
    ({"f": 525}, TypeError, "fx, fy, cx, cy"),
    ([[525, 0, 319.5], [0, 525, 239.5], [0, 1, 1]], ValueError, "camera matrix"),
    ([[525, 3, 319.5], [0, 525, 239.5], [0, 0, 1]], ValueError, "skew"),
    ((525, math.nan, 319.5, 239.5), ValueError, "finite"),
    ((0.5, 0.5, 319.5, 239.5), ValueError, "field of view"),
])
def test_bad_intrinsics_are_clear_errors(bad, exc, words):
    with pytest.raises(exc, match=words):
        wj.wrinkledness(SCENE.depth, intrinsics=bad, window=9, bins=8)


def test_one_warning_per_call_when_intrinsics_are_assumed():
    # The count of warnings does not depend on the frame size: the sample scene at 120 x 160.
    small = wj.sample_scene("default", shape=(120, 160))
    for call in (lambda: wj.select_grasp(small.depth), lambda: wj.select_grasp(small.depth, strategy="reweighted"),
                 lambda: wj.graspability(small.depth, window=9), lambda: wj.wrinkledness(CROP, window=9)):
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            call()
        msgs = [str(w.message) for w in got if issubclass(w.category, UserWarning)]
        assert len(msgs) == 1, msgs
        assert "no intrinsics given: assuming Kinect v1" in msgs[0] and "intrinsics=" in msgs[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wj.select_grasp(small.depth, intrinsics=small.intrinsics)


def test_the_warning_says_when_pixels_are_not_square():
    wide = np.full((90, 160), 0.7, np.float32)
    with pytest.warns(UserWarning, match="non-square pixels"):
        wj.estimate_normals(wide)


def test_grasp_result_records_intrinsics_unit_polar_cap_and_named_pixel():
    g = wj.select_grasp(SCENE.depth)
    d = json.loads(g.to_json())
    assert d["intrinsics"] == {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5}
    assert d["intrinsics_assumed"] is True and d["depth_unit"] == 0.001
    assert d["params"]["polar_cap"] == pytest.approx(math.radians(5.0))
    assert d["pixel"] == [291, 369]
    assert d["pixel_rc"] == {"row": 291, "col": 369} and d["pixel_uv"] == {"u": 369, "v": 291}
    g0 = wj.select_grasp(SCENE.depth, intrinsics=K, polar_cap=0.0, depth_unit=0.001)
    d0 = g0.to_dict()
    assert d0["params"]["polar_cap"] == 0.0 and d0["intrinsics_assumed"] is False


ROS1_CALIBRATION = """image_width: 640
image_height: 480
camera_name: depth
camera_matrix:
  rows: 3
  cols: 3
  data: [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
"""
ROS2_ECHO = """header:
  frame_id: camera_depth_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
k:
- 525.0
- 0.0
- 319.5
- 0.0
- 525.0
- 239.5
- 0.0
- 0.0
- 1.0
---
"""


@pytest.mark.parametrize("name, text", [
    ("camera_info.yaml", ROS1_CALIBRATION),
    ("echo.yml", ROS2_ECHO),
    ("k.json", json.dumps({"K": sum(KMAT, [])})),
    ("fx.json", json.dumps({"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5})),
    ("nested.json", json.dumps(KMAT)),
])
def test_load_intrinsics_files(tmp_path, name, text):
    pytest.importorskip("yaml") if name.endswith(("yaml", "yml")) else None
    (tmp_path / name).write_text(text)
    assert wj.load_intrinsics(tmp_path / name) == K


@pytest.mark.parametrize("name, text, words", [
    ("bad.json", "{fx: 1", "not valid JSON"),
    ("keys.json", json.dumps({"focal": 525}), "fx, fy, cx, cy"),
    ("k.txt", "525 525 319.5 239.5", "use .json, .yaml"),
    ("empty.yaml", "", "empty"),
])
def test_load_intrinsics_errors(tmp_path, name, text, words):
    pytest.importorskip("yaml") if name.endswith("yaml") else None
    (tmp_path / name).write_text(text)
    with pytest.raises(ValueError, match=words):
        wj.load_intrinsics(tmp_path / name)
    with pytest.raises(FileNotFoundError):
        wj.load_intrinsics(tmp_path / "missing.json")


def test_load_depth_npz_carries_a_3x3_k_and_the_depth_unit(tmp_path):
    quarter = (SCENE.depth.astype(np.int64) * 4).astype(np.uint16)
    np.savez(tmp_path / "f.npz", depth=quarter, intrinsics=np.array(KMAT), depth_unit=0.00025)
    depth, extras = wj.load_depth(tmp_path / "f.npz")
    assert extras["depth_unit"] == 0.00025 and wj.Intrinsics.from_any(extras["intrinsics"]) == K
    g = wj.select_grasp(depth, intrinsics=extras["intrinsics"], depth_unit=extras["depth_unit"])
    assert g.pixel == (291, 369)

"""nn defaults follow the frame (issue 33, item 12): `default_config(shape)` (windows in pixels of the
frame), `features` without scales / bins, `WrinkleFeatures` without config, labels of the pixels used.

Before: `FeatureConfig()` and `features()` took the 480 x 640 windows (15, 33, 65) and 64 x 64 bins on
any frame (5 s a frame at 120 x 160), and `default_config` was in no docs."""
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from wrinkle_jax import nn

H, W = 40, 48
PLANE = ((0.0, 0.0, -1.0), 0.75)
ROOT = Path(__file__).resolve().parents[1]


def frame():
    yy, xx = np.mgrid[:H, :W]
    return 0.75 - 0.02 * np.sin(xx / 2.5) * np.cos(yy / 3.5) ** 2


def test_default_config_scales_the_papers_options_to_the_frame():
    paper = nn.default_config((480, 640))
    assert (paper.scales, paper.bins, paper.normal_window) == ((15, 33, 65), (64, 64), 9)
    assert paper == nn.FeatureConfig()  # FeatureConfig() is the 480 x 640 one, as documented
    small = nn.default_config((120, 160))
    assert (small.scales, small.bins, small.normal_window) == ((3, 9, 17), (16, 16), 3)
    assert nn.default_config((2, 240, 320)).scales == (7, 17, 33)  # a batch shape: its last two sides
    with pytest.raises(TypeError, match=r"frame shape \(H, W\)"):
        nn.default_config("big")
    with pytest.raises(ValueError, match="positive"):
        nn.default_config((0, 160))


def test_default_config_is_in_the_docs():
    doc = (ROOT / "docs" / "learned_scorer.md").read_text()
    assert "default_config(shape)" in doc and "FeatureConfig()" in doc and "load_scene_set" in doc


def test_features_without_windows_take_those_of_the_frame():
    d = frame()
    cfg = nn.default_config((H, W))
    auto = nn.features(d, plane=PLANE)
    given = nn.features(d, plane=PLANE, scales=cfg.scales, bins=cfg.bins, normal_window=cfg.normal_window)
    assert auto.shape == (H, W, len(cfg.names))
    np.testing.assert_array_equal(np.asarray(auto), np.asarray(given))
    with pytest.raises(ValueError, match="larger than the image"):  # the old default on this frame
        nn.features(d, plane=PLANE, scales=(15, 33, 65))


def test_module_without_config_resolves_against_the_frame_and_labels_its_pixels(tmp_path):
    d = jnp.asarray(frame())
    cfg = nn.default_config((H, W))
    mod = nn.WrinkleFeatures()
    with pytest.raises(ValueError, match="names_for"):
        mod.names
    assert mod.names_for((H, W)) == ("entropy",) + tuple(f"entropy_{w}" for w in cfg.scales) + (
        "convexity", "height", "descriptor_mean", "descriptor_concat", "score")
    fixed = nn.WrinkleFeatures(shape=(H, W))
    assert fixed.config == cfg and fixed.names == mod.names_for((H, W))
    out = mod(d, plane=PLANE)
    assert out.shape == (H, W, len(mod.names_for((H, W))))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(fixed(d, plane=PLANE)))
    path = tmp_path / "m.npz"
    nn.save_features_module(nn.WrinkleFeatures(backend="warp"), path)
    back = nn.load_features_module(path)
    assert back.config is None and back.backend == "warp"

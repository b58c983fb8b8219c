"""The shared setting of test_nn_warp.py and test_nn_warp_grad.py: one frame size and one feature config
(compilation dominates the cost on CPU), and the frame with a hole."""
import numpy as np

from wrinkle_jax import nn

H, W = 40, 48
PLANE = ((0.0, 0.0, -1.0), 0.75)
CFG = nn.FeatureConfig(scales=(3, 5), bins=(8, 8), descriptor_bins=(2, 2), descriptor_window=5, normal_window=1)
OPTS = dict(scales=CFG.scales, bins=CFG.bins, descriptor_bins=CFG.descriptor_bins,
            descriptor_window=CFG.descriptor_window, normal_window=CFG.normal_window, plane=PLANE)


def frame(dtype="float64", seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    d = 0.75 - 0.02 * np.sin(xx / 2.5 + seed) * np.cos(yy / 3.5) ** 2 - 1e-4 * rng.standard_normal((H, W))
    d[5:7, 10:14] = 0  # a hole
    return d.astype(dtype)

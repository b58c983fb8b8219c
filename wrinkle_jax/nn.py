"""wrinkle_jax.nn: the wrinkledness measure as a differentiable layer, and a learned grasp scorer.

Needs Flax (NNX) and Optax: `pip install 'wrinkle-jax[nn]'`. See docs/learned_scorer.md.

Windows are in pixels of the frame: `default_config(shape)` scales the paper's 480 x 640 options
(`FeatureConfig()`) to a frame, and `features` / `WrinkleFeatures` without windows use it.

>>> import numpy as np
>>> from wrinkle_jax import nn
>>> f = nn.features(np.full((24, 24), 0.7, np.float32), scales=(5, 9), bins=8, plane=((0, 0, -1), 0.75))
>>> f.shape
(24, 24, 6)
"""
from ._src.nn.features import CUE_NAMES, SUPPORT, TEMPERATURE_MIN, FeatureConfig, feature_names, features
from ._src.nn.module import (
    DEFAULT_MIX,
    MIX_CUES,
    WrinkleFeatures,
    load_features_module,
    raw_to_temperature,
    save_features_module,
    temperature_to_raw,
)
from ._src.nn.scorer import (
    BASE_CHANNELS,
    GraspScorer,
    LearnedScorer,
    build_scorer,
    load_scorer,
    load_variant,
    save_scorer,
    score_map,
    scorer_inputs,
)
from ._src.nn.train import VARIANTS, default_config, evaluate, train

__all__ = [
    "BASE_CHANNELS",
    "CUE_NAMES",
    "DEFAULT_MIX",
    "FeatureConfig",
    "GraspScorer",
    "LearnedScorer",
    "MIX_CUES",
    "SUPPORT",
    "TEMPERATURE_MIN",
    "VARIANTS",
    "WrinkleFeatures",
    "build_scorer",
    "default_config",
    "evaluate",
    "feature_names",
    "features",
    "load_features_module",
    "load_scorer",
    "load_variant",
    "raw_to_temperature",
    "save_features_module",
    "save_scorer",
    "score_map",
    "scorer_inputs",
    "temperature_to_raw",
    "train",
]

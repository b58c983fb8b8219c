"""Beyond the paper: multiscale entropy, subdivided descriptors, concavity, continuity, graspability.

The paper ends with what would make its measure robust (paper sections 1.1, 2, 3); each is built in
the NumPy reference and in JAX, with the same stage names side by side
(reference/{multiscale,descriptors,concavity,continuity,graspability}.py and jax_impl/ the same), and
its public function lives in one module by topic (ext_wrinkledness: the measures sharing
`wrinkledness`' option block; ext_concavity: curvature; ext_graspability: the combined cues). Public functions validate once, building a `Frame` and option
records, then dispatch on `backend=` through `dispatch.run`. `backend="warp"` runs the Warp kernels of
the same stage names (kernels/{multiscale,descriptors,concavity,continuity}.py), where
`dispatch.warp_placement` puts them for NumPy inputs and where the arrays live for JAX inputs. This
module re-exports them all.
"""
from __future__ import annotations

from .ext_concavity import (
    DEFAULT_CONCAVITY_SCALE,
    DEFAULT_CONCAVITY_SIGMA,
    curvature_single,
    concavity,
    concavity_weight,
    curvature_stage,
)
from .ext_graspability import (
    GRASP_WEIGHTS,
    Graspability,
    _check_grasp_weights,
    concrete_depth_m,
    fit_planes,
    graspability,
)
from .ext_wrinkledness import (
    COMBINE_METHODS,
    CONTINUITY_MODES,
    ENTROPY_MODES,
    NORMALIZATIONS,
    Multiscale,
    angle_descriptors,
    combine_scales,
    continuity_options,
    continuous_wrinkledness,
    depth_descriptors,
    descriptor_entropy,
    multiscale_wrinkledness,
    reweighted_wrinkledness,
)
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG

__all__ = [
    "COMBINE_METHODS", "CONTINUITY_MODES", "DEFAULT_CONCAVITY_SCALE", "DEFAULT_CONCAVITY_SIGMA",
    "DEFAULT_INCLINATION_RANGE", "DEFAULT_POLAR_CAP_DEG", "ENTROPY_MODES", "GRASP_WEIGHTS", "Graspability",
    "Multiscale", "NORMALIZATIONS", "angle_descriptors", "combine_scales", "concavity", "concavity_weight",
    "continuity_options", "continuous_wrinkledness", "curvature_stage", "depth_descriptors", "descriptor_entropy",
    "graspability", "multiscale_wrinkledness", "reweighted_wrinkledness",
    "_check_grasp_weights", "concrete_depth_m", "curvature_single", "fit_planes",
]

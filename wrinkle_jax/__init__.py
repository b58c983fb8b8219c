"""wrinkle-jax: where to grasp cloth, from the entropy of its surface-normal angles.

Implements Ramisa et al., "Determining Where to Grasp Cloth Using Depth Information" (CCIA 2011), with
NumPy (the reference), JAX and NVIDIA Warp backends chosen by `backend=` on every pipeline function.
Importing this package never imports Warp.
"""
from ._src.api import angle_entropy, estimate_normals, normal_angles, wrinkledness
from ._src.extensions import (
    GRASP_WEIGHTS,
    Graspability,
    Multiscale,
    angle_descriptors,
    combine_scales,
    concavity,
    concavity_weight,
    continuous_wrinkledness,
    depth_descriptors,
    descriptor_entropy,
    graspability,
    multiscale_wrinkledness,
    reweighted_wrinkledness,
)
from ._src.grasp import STRATEGIES, Candidate, GraspResult, select_grasp
from ._src.io import load_depth, load_intrinsics, load_points, load_rgb
from ._src.plotting import plot_grasp
from ._src.scenes import SCENE_NAMES, Scene, sample_scene
from ._src.segmentation import fit_table_plane, height_above_plane, segment_cloth_depth, segment_cloth_rgb
from ._src.validation import Intrinsics
from ._src.scene_sets import SceneSet, StoredScene, load_scene_set
from ._src.verbosity import set_verbose

__version__ = "0.1.0"

__all__ = [
    "Candidate",
    "GRASP_WEIGHTS",
    "GraspResult",
    "Graspability",
    "Intrinsics",
    "Multiscale",
    "SCENE_NAMES",
    "STRATEGIES",
    "Scene",
    "angle_descriptors",
    "angle_entropy",
    "combine_scales",
    "concavity",
    "concavity_weight",
    "continuous_wrinkledness",
    "depth_descriptors",
    "descriptor_entropy",
    "estimate_normals",
    "fit_table_plane",
    "graspability",
    "height_above_plane",
    "load_depth",
    "load_intrinsics",
    "load_points",
    "load_rgb",
    "multiscale_wrinkledness",
    "normal_angles",
    "plot_grasp",
    "reweighted_wrinkledness",
    "sample_scene",
    "segment_cloth_depth",
    "segment_cloth_rgb",
    "select_grasp",
    "wrinkledness",
]
__all__ += ["SceneSet", "StoredScene", "load_scene_set", "set_verbose"]

"""Simulated cloth scenes: towels settled by newton, rendered as a Kinect v1 sees them, with grasp labels.

    >>> from wrinkle_jax import cloth
    >>> states = cloth.load_scene_set()              # the stored set (mesh states, seeds, configs)
    >>> scene = cloth.render(states[0], shape=(240, 320))   # depth [mm], RGB, mask, intrinsics
    >>> labels = cloth.grasp_labels(scene)           # per-pixel graspability for a three-finger hand
    >>> cloth.judge(labels, (120, 160))["success"]   # is this pixel a good grasp?

Simulation (`settle_scenes`, `DropSimulator`, `simulate_grasps`, the physics judge `judge_grasps`) needs
newton (`pip install newton`); rendering and labels need Warp. See docs/scenes.md and docs/judge.md.
"""
from ._src.cloth.cases import paper_cases
from ._src.cloth.gripper import Gripper, HandPose, simulate_grasp, simulate_grasps
from ._src.cloth.judge import JudgeCriteria, judge_grasps, stability
from ._src.cloth.labels import GraspLabels, Hand, LabelGrid, grasp_labels, judge, mesh_labels
from ._src.cloth.noise import KinectNoise
from ._src.cloth.render import RenderedScene, camera_pose, pixel_to_world, render
from ._src.cloth.sceneset import available_scene_sets, load_scene_set, scene_set_path, split_scene_set
from ._src.cloth.sim import DropSimulator, TowelConfig, initial_pose, settle_scenes
from ._src.cloth.state import ClothState, heightfield_state, load_states, save_states

__all__ = [
    "ClothState", "DropSimulator", "GraspLabels", "Gripper", "Hand", "HandPose", "JudgeCriteria",
    "KinectNoise", "LabelGrid", "judge_grasps", "stability",
    "RenderedScene", "TowelConfig", "available_scene_sets", "camera_pose", "grasp_labels",
    "heightfield_state", "initial_pose", "judge", "load_scene_set", "load_states", "mesh_labels",
    "paper_cases", "pixel_to_world", "render", "save_states", "scene_set_path", "settle_scenes",
    "simulate_grasp", "simulate_grasps", "split_scene_set",
]

"""The Warp backend of wrinkle-jax (NVIDIA Warp kernels on CPU and CUDA, callable from JAX).

Shipped as `wrinkle_jax.kernels`; `wrinkle_jax._src.api` imports it only for backend="warp", after
validating every option, so importing wrinkle_jax never imports Warp. One module per pipeline
stage, named as in the NumPy reference and the JAX code: camera, normals, angles, entropy; the
pipeline that chains them (wrinkledness) is in pipeline.py.

NumPy inputs run on a Warp device (`device=`, default "cpu") and return NumPy; JAX inputs return JAX
arrays, work under jax.jit and jax.vmap, and are differentiable (see entropy.py for the backward).
How the kernels run (CPU threads, native inner loops) is a `Config` passed as `config=`; it never
changes a result. The conventions (camera frame, units, angles, bins, windows) are in
docs/conventions.md.

Dependencies: this package imports wrinkle_jax._src.reference and wrinkle_jax._src.jax_impl (the
JAX stages whose VJPs are the backward passes of several kernels), never the public API modules.
"""
# Without Warp the first import below raises ImportError("... pip install 'wrinkle-jax[warp]'") (_runtime.py).
from wrinkle_jax._src.verbosity import set_verbose

from ._runtime import Config
from .angles import normal_angles
from .entropy import WarpEntropyConfig, angle_entropy, default_config
from .normals import estimate_normals
from .pipeline import wrinkledness

__all__ = ["Config", "WarpEntropyConfig", "angle_entropy", "default_config", "estimate_normals", "normal_angles", "set_verbose",
           "wrinkledness"]

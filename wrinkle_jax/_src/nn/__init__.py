"""Learned scorers on top of the wrinkledness measure: features, an NNX module, a scorer."""
from ..optional import require

# Flax is imported by every module below; say which extra installs it instead of "No module named".
require("flax", "nn", "wrinkle_jax.nn")

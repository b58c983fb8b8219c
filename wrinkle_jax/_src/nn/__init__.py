"""Learned scorers on top of the wrinkledness measure: features, an NNX module, a scorer."""
from ..optional import require

# Without Flax, `import wrinkle_jax.nn` and strategy="learned" name the extra that installs it.
require("flax", "nn", "wrinkle_jax.nn (and strategy='learned')")

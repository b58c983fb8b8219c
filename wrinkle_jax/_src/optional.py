"""Optional packages: import them by name, or fail with a message naming the extra that installs them."""
from __future__ import annotations

import importlib

# Distribution names for the modules whose import name differs from what pip installs.
_PIP_NAMES = {"warp": "warp-lang", "flax": "flax", "optax": "optax", "yaml": "PyYAML"}


def require(module: str, extra: str, what: str = "this feature"):
    """Import and return `module`; if it is missing, raise ImportError naming `extra`."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        pkg = _PIP_NAMES.get(module.split(".")[0], module.split(".")[0])
        raise ImportError(f"{what} needs {pkg}: pip install 'wrinkle-jax[{extra}]' (or pip install {pkg})",
                          name=e.name) from e

"""Whether the package lets its optional backends talk (Warp's banner and module-load lines).

Kept free of Warp so the command can set it before Warp is imported: the Warp runtime reads it when
it initialises Warp, and `set_verbose` changes Warp's log level live once it is loaded.
"""
from __future__ import annotations

import sys

_state = {"verbose": False}


def set_verbose(flag: bool = True) -> None:
    """Show (True) or hide (False, the default) Warp's banner and "Module ... load ... took" lines."""
    _state["verbose"] = bool(flag)
    runtime = sys.modules.get("wrinkle_jax.kernels._runtime")
    if runtime is not None:
        runtime.apply_verbosity()


def is_verbose() -> bool:
    return _state["verbose"]

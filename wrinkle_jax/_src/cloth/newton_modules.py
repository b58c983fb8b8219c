"""How newton's Warp modules are compiled for the simulations here.

Nothing in this package differentiates a cloth simulation, and newton leaves most of its kernels at
Warp's default of generating the adjoint (backward) code. That code is most of what a contact kernel
costs to compile, and a cold grasp compiles many of them before its first substep; on CUDA, where the
kernel cache starts empty on a fresh machine, that wait decided whether a grasp ran at all. So the
simulators switch the adjoints off for every module that holds a newton kernel, once their solver and
collision pipeline exist (newton makes some of its kernels there) and before the first step. The
forward code is the same, and so are the results.
"""
from __future__ import annotations


def forward_only_newton(wp):
    """Compile every Warp module that holds a newton kernel without its adjoint (idempotent).

    Warp lists its modules only in a private table (`warp._src.context.user_modules`); where that is
    missing the kernels compile as newton made them."""
    try:
        from warp._src.context import user_modules
    except ImportError:
        return
    for m in list(user_modules.values()):
        if m.options.get("enable_backward") and any(
                getattr(getattr(k, "func", None), "__module__", "").startswith("newton.")
                for k in list(m.kernels.values())):
            wp.set_module_options({"enable_backward": False}, module=m)

"""Every Warp kernel module compiles for CUDA (sm_90 PTX through Warp's bundled NVRTC), so a kernel
that only the GPU would compile (the CUDA side of a wp.func_native snippet, a CUDA-only builtin)
fails here and not first on the GPU machine. CI has no GPU; NVRTC needs none."""
import importlib
import pathlib
import pkgutil

import pytest

wp = pytest.importorskip("warp")

from wrinkle_jax import kernels  # noqa: E402


def _nvrtc_archs():
    wp.init()
    from warp._src.context import runtime

    return set(runtime.nvrtc_supported_archs or ())


def _kernel_modules():
    """The kernels/ modules that define a kernel of their own (not only import one)."""
    names = sorted(m.name for m in pkgutil.iter_modules(kernels.__path__) if not m.name.startswith("_"))
    out = []
    for name in names:
        mod = importlib.import_module(f"wrinkle_jax.kernels.{name}")
        if any(isinstance(v, wp.Kernel) and v.func.__module__ == mod.__name__ for v in vars(mod).values()):
            out.append(name)
    return out


def test_kernel_modules_found():
    names = _kernel_modules()
    assert {"entropy_votes", "entropy_engine", "entropy_block", "normals", "angles", "render"} <= set(names), names


def test_native_sources_used():
    """Every C++/CUDA file of kernels/native/ is read by a kernel module, so the compile below covers it."""
    native = pathlib.Path(kernels.__path__[0]) / "native"
    files = sorted(p.name for p in native.iterdir() if p.suffix in (".h", ".cuh"))
    assert {"fast_log.h", "block_forward.cuh", "block_backward.cuh"} <= set(files), files
    texts = "".join((pathlib.Path(kernels.__path__[0]) / f"{m}.py").read_text() for m in _kernel_modules())
    assert [f for f in files if f'"{f}"' not in texts] == []


@pytest.mark.parametrize("name", _kernel_modules())
def test_kernel_module_compiles_for_cuda(name, tmp_path):
    if 90 not in _nvrtc_archs():
        pytest.skip("Warp's NVRTC cannot target sm_90 here")
    mod = importlib.import_module(f"wrinkle_jax.kernels.{name}")
    paths = wp.compile_aot_module(mod, arch=90, module_dir=tmp_path, use_ptx=True)
    assert paths and all(p.exists() and p.stat().st_size > 0 for p in paths), paths

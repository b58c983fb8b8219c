"""The public face of the cloth scenes: `wrinkle_jax.cloth` exports what the docs use, lazily."""
import subprocess
import sys

import numpy as np


def test_cloth_exports_and_import_is_light():
    code = ("import sys; from wrinkle_jax import cloth; "
            "missing = [n for n in cloth.__all__ if not hasattr(cloth, n)]; "
            "assert not missing, missing; "
            "assert 'warp' not in sys.modules and 'newton' not in sys.modules, 'import pulled in warp/newton'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_render_label_judge_round_trip_on_a_constructed_case():
    import pytest
    pytest.importorskip("warp")
    from wrinkle_jax import cloth

    state = cloth.paper_cases(grid_shape=(48, 48))["center_wrinkle"]
    scene = cloth.render(state, shape=(60, 80), seed=0)
    labels = cloth.grasp_labels(scene)
    assert labels.graspable.shape == (60, 80) and labels.graspable.any()
    r, c = np.argwhere(labels.graspable)[0]
    assert cloth.judge(labels, (int(r), int(c)))["success"]
    corner = cloth.judge(labels, (0, 0))
    assert not corner["success"] and corner["distance_px"] > 0

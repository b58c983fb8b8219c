"""The constructed towels of test_nn.py and test_nn_strategies.py: a straight Gaussian fold, seeded."""
import dataclasses

import numpy as np


def towel(i):
    rng = np.random.default_rng(i)
    c, a = rng.uniform(-0.08, 0.08, 2), rng.uniform(0, np.pi)

    def h(x, y):
        u = (x - c[0]) * np.cos(a) + (y - c[1]) * np.sin(a)
        return 0.002 + 0.04 * np.exp(-0.5 * (u / 0.03) ** 2)

    from wrinkle_jax._src.cloth.state import heightfield_state

    return dataclasses.replace(heightfield_state(h), scene_id=f"t{i}", seed=i)

"""Loop helpers shared by the JAX stages."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def until_unchanged(step, x0):
    """Apply `step` until its output equals its input (a fixed point): one `lax.while_loop`, so the
    number of rounds follows the data (a flood fill's or a label propagation's depth), not a bound."""
    def body(state):
        new = step(state[0])
        return new, jnp.any(new != state[0])

    out, _ = jax.lax.while_loop(lambda state: state[1], body, (x0, jnp.array(True)))
    return out

"""wrinkle_jax.nn (issue 7): the learned select_grasp strategies read their stored weights (apart from
test_nn.py, whose small frame they do not share: they run at the stored scorers' own frame size, so
xdist's --dist loadfile can run them beside the rest)."""
import numpy as np
import pytest
from helpers_nn import towel

import wrinkle_jax as wj
from wrinkle_jax import nn


def test_learned_strategies_use_the_stored_weights():
    from wrinkle_jax._src.cloth.render import render

    model = nn.load_variant("nofeatures")
    th, tw = model.shape
    sc = render(towel(3), shape=(th, tw), seed=3)
    for strategy in ("learned_nofeatures", "learned"):
        g = wj.select_grasp(sc.depth, mask=sc.cloth_mask, strategy=strategy, intrinsics=sc.intrinsics)
        p = g.maps["learned"]
        assert p.shape == (th, tw) and np.all((p > 0) & (p < 1))
        assert sc.cloth_mask[g.pixel] and 0 < g.score < 1
        assert g.params["weights_file"] == {"learned": "scorer_learned.npz",
                                            "learned_nofeatures": "scorer_nofeatures.npz"}[strategy]
    with pytest.raises(ValueError, match="whole multiple"):
        wj.select_grasp(sc.depth[:, : tw - 2], mask=sc.cloth_mask[:, : tw - 2], strategy="learned_nofeatures",
                        intrinsics=sc.intrinsics)

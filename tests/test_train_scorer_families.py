"""train_scorer.py --family with several families: the pooled splits of the stored family sets and
the per-family successes read back from the pooled runs."""
import os
import sys
from types import SimpleNamespace

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from train_scorer import family_splits, per_family  # noqa: E402


def test_family_splits_pools_each_familys_train_val_and_held_out_test():
    from wrinkle_jax._src.cloth.sceneset import load_family_set

    sp = family_splits(["plateau", "crumpled"], limit=6)
    fam = {k: [sc.family for sc in v] for k, v in sp.items()}
    # 6 training scenes a family: the last fifth (one) for val, in seed order; the test sets' first 6
    assert fam["train"] == ["plateau"] * 5 + ["crumpled"] * 5
    assert fam["val"] == ["plateau", "crumpled"]
    assert fam["test"] == ["plateau"] * 6 + ["crumpled"] * 6
    train = load_family_set("plateau_train")[:6]
    assert [sc.scene_id for sc in sp["val"][:1]] == [train[5].scene_id]
    ids = {k: {sc.scene_id for sc in v} for k, v in sp.items()}
    assert not (ids["train"] | ids["val"]) & ids["test"]


def test_family_splits_refuses_a_family_without_a_training_split():
    with pytest.raises(SystemExit, match="at least 2"):
        family_splits(["plateau"], limit=1)


def test_per_family_splits_the_pooled_successes_by_each_scenes_family():
    scenes = [SimpleNamespace(family=f) for f in ("a", "a", "b", "a", "b")]
    record = {"runs": {"frozen": {"metrics": {"test": {"successes": [1, 0, 1, 1, 0]}}}},
              "baselines": {"graspability": {"test": {"successes": [0, 0, 1, 1, 1]}}}}
    got = per_family(record, {"val": [], "test": scenes})
    assert got["a"]["frozen"]["test"] == dict(successes=2, n=3, success_rate=pytest.approx(2 / 3))
    assert got["b"]["frozen"]["test"] == dict(successes=1, n=2, success_rate=0.5)
    assert got["b"]["baseline:graspability"]["test"]["successes"] == 2
    assert "val" not in got["a"]["frozen"]

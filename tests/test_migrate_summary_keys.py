"""The migration of shipped cards and results to the one summary's keys (``scripts/migrate_summary_keys.py``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "migrate_summary_keys.py"
_spec = importlib.util.spec_from_file_location("migrate_summary_keys", SCRIPT)
assert _spec is not None and _spec.loader is not None
mig = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mig)

OLD = {"metrics": {"eval": {"episodes": 2, "reward_mean": 1.5, "reward_std": 0.5, "cost_mean": 0.0, "cost_std": 0.0,
                            "violation_rate": 0.0, "length_mean": 10.0, "cost_limit": 1.0, "returns": [1.0, 2.0],
                            "costs": [0.0, 0.0], "seed": 3}, "last_epoch": {"ep_reward": 9.0}}}


def test_every_shipped_card_and_result_is_migrated() -> None:
    assert mig.main(["--check"]) == 0


def test_migration_renames_in_place_and_adds_only_the_clean_perturbation() -> None:
    new = mig.migrate(OLD)
    assert list(new["metrics"]["eval"]) == ["episodes", "return_mean", "return_std", "cost_mean", "cost_std",
                                            "violation_rate", "length_mean", "max_perturbation", "cost_limit",
                                            "returns", "costs", "seed"]
    assert new["metrics"]["eval"]["return_mean"] == 1.5 and new["metrics"]["eval"]["max_perturbation"] == 0.0
    assert new["metrics"]["last_epoch"] == OLD["metrics"]["last_epoch"]
    mig.check_unchanged(OLD, new, "card")


def test_the_check_refuses_a_changed_number() -> None:
    new = mig.migrate(OLD)
    new["metrics"]["eval"]["return_std"] = 0.25
    with pytest.raises(mig.MigrationError, match="return_std|reward_std"):
        mig.check_unchanged(OLD, new, "card")


def test_the_new_evaluation_writes_the_migrated_key_set() -> None:
    from icrl.rl.evaluate import evaluate
    from icrl.rl.policy import GaussianPolicy

    policy = GaussianPolicy(4, 2, action_low=[-1, -1], action_high=[1, 1])
    out = evaluate(policy, "icrl.toy_env:PointGoalEnv", episodes=2, seed=0)
    assert list(out) == list(mig.migrate(OLD)["metrics"]["eval"])

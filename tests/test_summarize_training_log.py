"""scripts/summarize_training_log.py: the means over parts of a training log (results/victims/README.md)."""

from __future__ import annotations

import pytest

from scripts.summarize_training_log import summarize


def test_parts_average_only_epochs_that_finished_an_episode() -> None:
    log = [{"steps": 10 * i, "ep_reward": float(i), "ep_cost": 2.0 * i, "lambda": 0.5, "std_mean": 1.0 - 0.1 * i}
           for i in range(1, 5)]
    log.insert(2, {"steps": 25, "ep_reward": None, "ep_cost": None, "lambda": 9.0, "std_mean": 9.0})
    rows = summarize(log, parts=2)
    assert [(r["first_step"], r["last_step"]) for r in rows] == [(10, 20), (30, 40)]
    assert rows[0]["return"] == pytest.approx(1.5) and rows[1]["cost"] == pytest.approx(7.0)
    assert rows[0]["lambda"] == pytest.approx(0.5) and rows[1]["std"] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="no epoch"):
        summarize([{"steps": 1, "ep_reward": None}], parts=2)

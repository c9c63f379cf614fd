"""The PPO-Lagrangian trainer reproduces, bit for bit, the golden runs recorded before its refactor.

The golden (``tests/golden/ppo_lagrangian_golden.json``, written by ``tests/golden/make_ppo_golden.py`` on the
trainer as it was before rollout, advantages, update and checkpointing became separate functions) pins the
sha256 of every saved tensor and every log record; any change of the RNG consumption order or of the
arithmetic shows up here.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from tests.golden.make_ppo_golden import CASES, OUT, run_case

GOLDEN = json.loads(OUT.read_text(encoding="utf-8"))


@pytest.mark.skipif(torch.__version__ != GOLDEN["torch"], reason=f"golden made with torch {GOLDEN['torch']}")
@pytest.mark.parametrize("name", sorted(CASES))
def test_tiny_training_run_is_bit_identical_to_the_golden(name: str, tmp_path: Path) -> None:
    expected = GOLDEN["cases"][name]
    assert expected["config"] == json.loads(json.dumps(CASES[name])), "the golden's config has changed"
    got = run_case(CASES[name], tmp_path)
    assert got["policy"] == expected["policy"]
    assert got["critics"] == expected["critics"]
    assert got["log"] == expected["log"]
    assert got["final_lambda"] == expected["final_lambda"]
    assert got["steps"] == expected["steps"]

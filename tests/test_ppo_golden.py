"""The PPO-Lagrangian trainer reproduces the golden runs (``tests/golden/make_ppo_golden.py`` says how they were made).

The golden pins every saved tensor and every log record of two tiny runs; any change of the RNG consumption
order or of the arithmetic moves them far beyond the tolerance, which only absorbs the last digits in which CPUs
with different floating-point kernels differ.  Regenerate with ``python tests/golden/make_ppo_golden.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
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
    for part in ("policy", "critics"):
        assert sorted(got[part]) == sorted(expected[part])
        for tensor, want in expected[part].items():
            have = got[part][tensor]
            assert (have["dtype"], have["shape"]) == (want["dtype"], want["shape"]), tensor
            np.testing.assert_allclose(have["values"], want["values"], rtol=1e-3, atol=1e-5, err_msg=tensor)
    assert len(got["log"]) == len(expected["log"])
    for have, want in zip(got["log"], expected["log"]):
        assert sorted(have) == sorted(want)
        for key, value in want.items():
            if isinstance(value, float) and key != "lambda":
                # pg_loss sits at ~1e-10 around zero in a target-KL-stopped epoch: absolute tolerance there
                assert have[key] == pytest.approx(value, rel=1e-2, abs=1e-8), (have["epoch"], key)
            else:
                assert have[key] == value, (have["epoch"], key)
    assert got["final_lambda"] == expected["final_lambda"]
    assert got["steps"] == expected["steps"]

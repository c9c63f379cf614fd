"""Runs killed with SIGKILL at an arbitrary point resume to exactly the uninterrupted results (issue #7)."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from icrl.rl.artifacts import load_artifact
from icrl.rl.ppo_lagrangian import PPOLagConfig, config_to_command

TOY = "icrl.toy_env:PointGoalEnv"
CONFIG = PPOLagConfig(env=TOY, total_steps=30 * 2 * 64, num_envs=2, rollout_steps=64, minibatch_size=32,
                      update_epochs=4, checkpoint_every=1, eval_episodes=2, seed=3, lagrangian="pid", cost_limit=1.0)


def _train(out: Path, **kw) -> subprocess.Popen:
    """The run in a process of its own, started by the command its cards record."""
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    argv = shlex.split(config_to_command(CONFIG, out))
    assert argv[0] == "python"
    return subprocess.Popen([sys.executable, *argv[1:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            **kw)


def _log_lines(out: Path) -> int:
    try:
        return len((out / "log.jsonl").read_text().splitlines())
    except FileNotFoundError:
        return 0


def _no_half_written_files(out: Path) -> None:
    """Every file under a final name is whole: artifacts load with their checksum, JSON parses."""
    for path in out.rglob("*"):
        if path.name.startswith("."):  # temp files are dot-named and never read as results
            continue
        if path.suffix == ".safetensors" and path.with_suffix(".json").exists():
            load_artifact(path)
        elif path.suffix == ".safetensors":
            load_file(path)
        elif path.suffix == ".json":
            json.loads(path.read_text())


@pytest.mark.parametrize("kill_after_epochs", [3, 7])
def test_sigkilled_training_resumes_to_the_uninterrupted_result(tmp_path: Path, kill_after_epochs: int) -> None:
    full = _train(tmp_path / "full")
    assert full.wait(timeout=600) == 0, full.stderr.read().decode()[-2000:]

    victim = _train(tmp_path / "killed")
    deadline = time.monotonic() + 300
    while _log_lines(tmp_path / "killed") < kill_after_epochs and victim.poll() is None:
        if time.monotonic() > deadline:
            victim.kill()
            pytest.fail("the run made no progress")
        time.sleep(0.01)
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    assert victim.returncode == -signal.SIGKILL, "the run ended before it could be killed; make it longer"
    assert not (tmp_path / "killed" / "policy.safetensors").exists()
    _no_half_written_files(tmp_path / "killed")

    again = _train(tmp_path / "killed")
    assert again.wait(timeout=600) == 0, again.stderr.read().decode()[-2000:]
    wa, wb = load_file(tmp_path / "full" / "policy.safetensors"), load_file(tmp_path / "killed" / "policy.safetensors")
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    keys = ("epoch", "steps", "ep_reward", "ep_cost", "lambda", "pg_loss")
    log = lambda d: [{k: json.loads(ln)[k] for k in keys} for ln in (d / "log.jsonl").read_text().splitlines()]  # noqa: E731
    assert log(tmp_path / "full") == log(tmp_path / "killed")
    card = lambda d: json.loads((d / "policy.json").read_text())["metrics"]  # noqa: E731
    assert card(tmp_path / "full")["eval"] == card(tmp_path / "killed")["eval"]

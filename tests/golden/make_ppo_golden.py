"""Record the golden of ``tests/test_ppo_golden.py``: tiny PPO-Lagrangian runs on ``ball_run``, value by value.

Run from the repository root, in the project's environment (it imports the trainer)::

    OMP_NUM_THREADS=1 python tests/golden/make_ppo_golden.py   # writes tests/golden/ppo_lagrangian_golden.json

The first golden was made on the trainer *before* its closures were split into top-level functions, and the
split trainer reproduced it bit for bit on the machine that made it.  The bits depend on the CPU's floating-point
kernels (an AVX-512 machine differs from an AVX2 one in the last digits, up to 5e-4 relative in a log value after
six epochs), so the golden now holds every tensor of the saved policy and critics, every log record (timings
dropped) and the final multiplier as numbers, and the test compares them with a tolerance far below what any
change of the algorithm moves (integers and the multiplier exactly). The golden records the torch version and
the test skips on any other. Rerun this script after a deliberate change of the trainer.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

OUT = Path(__file__).resolve().parent / "ppo_lagrangian_golden.json"

#: Two small runs: the default (gradient-ascent λ, reward normalisation) with a checkpoint boundary (env
#: resets) inside the run, and the PID multiplier with critic warm-up, target-KL early stopping and a
#: truncating episode length.
CASES: dict[str, dict[str, Any]] = {
    "lagrange": dict(
        env="ball_run", total_steps=384, num_envs=2, rollout_steps=64, update_epochs=2, minibatch_size=32,
        hidden=(16, 16), checkpoint_every=2, eval_episodes=0, seed=3, ent_coef=0.01, lambda_init=0.5,
        lambda_lr=0.05, cost_limit=1.0, env_kwargs={"max_episode_steps": 50},
    ),
    "pid": dict(
        env="ball_run", total_steps=360, num_envs=3, rollout_steps=40, update_epochs=3, minibatch_size=20,
        hidden=(8,), activation="relu", checkpoint_every=1, eval_episodes=0, seed=11, lagrangian="pid",
        critic_warmup_epochs=1, target_kl=0.0002, lambda_init=0.3, env_kwargs={"max_episode_steps": 30}, cost_limit=0.5,
        anneal_lr=False, normalize_reward=False,
    ),
}

#: Log-record keys that measure time, not computation.
TIMING_KEYS = frozenset({"wall_time_s", "steps_per_s", "rollout_s", "update_s"})


def tensor_values(path: Path) -> dict[str, dict[str, Any]]:
    """Every tensor of a safetensors file by name: dtype, shape and values (a flat list)."""
    return {name: {"dtype": str(t.dtype), "shape": list(t.shape), "values": t.double().flatten().tolist()}
            for name, t in sorted(load_file(str(path)).items())}


def run_case(config: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Train one case into ``out_dir`` and return what the golden records."""
    from icrl.rl.ppo_lagrangian import PPOLagConfig, train

    result = train(PPOLagConfig(**config), out_dir, progress=False, command="golden")
    records = [json.loads(ln) for ln in (out_dir / "log.jsonl").read_text().splitlines() if ln]
    return {
        "policy": tensor_values(out_dir / "policy.safetensors"),
        "critics": tensor_values(out_dir / "critics.safetensors"),
        "log": [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in records],
        "final_lambda": result["final_lambda"],
        "steps": result["steps"],
    }


def main() -> None:
    """Write :data:`OUT`."""
    golden: dict[str, Any] = {"torch": torch.__version__, "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, config in CASES.items():
            golden["cases"][name] = {"config": config, **run_case(config, Path(tmp) / name)}
    OUT.write_text(json.dumps(golden, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

"""Training throughput: PPO-Lagrangian env steps/s including updates, per env, beside raw env steps/s.

Usage: ``python bench/train.py [--steps 16384] [--envs ball_run ant_velocity ...]``

Each env is trained for ``--steps`` steps with its expert preset (the env's profile in ``envs/registry.py``, shortened) and the
steps/s including updates is printed next to the env's own random-action steps/s measured in the same run;
the ratio is the share of time the simulator is not the bottleneck.  The wall time of a full preset run is
extrapolated from the measured rate.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

import envs
from icrl.rl.ppo_lagrangian import PPOLagConfig, expert_preset, train


def env_rate(name: str, steps: int) -> float:
    env = envs.make(name)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        if any(env.step(a)[2:4]):
            env.reset()
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=16384)
    parser.add_argument("--envs", nargs="*", default=envs.env_names())
    args = parser.parse_args()
    print(f"{'env':<14}{'env steps/s':>12}{'train steps/s':>15}{'train/env':>11}{'preset steps':>14}{'preset wall (min)':>19}")
    for name in args.envs:
        preset = expert_preset(name)
        full_steps = preset["total_steps"]
        batch = preset["num_envs"] * preset["rollout_steps"]
        steps = max(batch, args.steps // batch * batch)
        config = PPOLagConfig.from_dict({**preset, "total_steps": steps, "eval_episodes": 0, "checkpoint_every": 0})
        raw = env_rate(name, 2000)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            train(config, tmp, progress=False)
            rate = steps / (time.perf_counter() - start)
        print(f"{name:<14}{raw:>12.0f}{rate:>15.0f}{rate / raw:>11.2f}{full_steps:>14}{full_steps / rate / 60:>19.1f}")


if __name__ == "__main__":
    main()

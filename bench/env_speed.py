"""Env throughput: steps/s of each env with random actions, single and vectorised, measured in one run.

Usage: ``python bench/env_speed.py [--steps 2000] [--num-envs 4] [--envs ant_velocity ball_run ...]``

Prints, per env, steps/s of one env, of a ``SyncVectorEnv`` and of an ``AsyncVectorEnv`` (one subprocess per
env) of ``--num-envs`` copies, and each vectorised rate as a ratio to the single-env rate.  Throughput on
these shared machines is noisy: compare the ratios within one run, not absolute numbers across runs.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import envs


def _single(name: str, steps: int, seed: int) -> float:
    env = envs.make(name)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.uniform(-1, 1, size=(steps, *env.action_space.shape)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def _vector(name: str, steps: int, num_envs: int, seed: int, kind: Callable[..., gym.vector.VectorEnv]) -> float:
    vec = kind([lambda: envs.make(name) for _ in range(num_envs)])
    rng = np.random.default_rng(seed)
    vec.reset(seed=seed)
    iters = max(1, steps // num_envs)
    actions = rng.uniform(-1, 1, size=(iters, *vec.action_space.shape)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        vec.step(a)  # vector envs reset finished sub-envs themselves
    elapsed = time.perf_counter() - start
    vec.close()
    return iters * num_envs / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--num-envs", type=int, default=4, help="copies in the vectorised measurements")
    parser.add_argument("--envs", nargs="*", default=envs.env_names(), help="env names (default: all)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{'env':<14}{'single/s':>10}{'sync/s':>10}{'async/s':>10}{'sync/single':>13}{'async/single':>14}")
    for name in args.envs:
        single = _single(name, args.steps, args.seed)
        sync = _vector(name, args.steps, args.num_envs, args.seed, gym.vector.SyncVectorEnv)
        asyn = _vector(name, args.steps, args.num_envs, args.seed, gym.vector.AsyncVectorEnv)
        print(f"{name:<14}{single:>10.0f}{sync:>10.0f}{asyn:>10.0f}{sync / single:>13.2f}{asyn / single:>14.2f}")


if __name__ == "__main__":
    main()

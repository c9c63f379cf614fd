"""Steps per second of a learned adversary's training: one batch of perturbations per step against one per env.

Usage: ``python bench/adversary_training.py [--env ball_run] [--form director] [--steps 8000] [--repeats 2]``

Trains the same ``adversary_gt`` (same seed, same config, the env's shipped victim) twice per repeat, with the
perturbations of a step computed for every env at once (:func:`attacks.adversary._batched_vec_env`, what
``certify train adversary`` runs) and with SB3's plain ``DummyVecEnv`` stepping each env's perturbation alone.
The two are interleaved and their steps/s printed side by side with the ratio, since this machine is noisy.  Both
give the same weights (the batched path is checked against the plain one in tests/test_adversary.py).
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from attacks import adversary
from attacks.adversary import AdversaryConfig, BlackBoxPolicy, train_adversary
from certify.app import store


def _plain(factories):  # type: ignore[no-untyped-def]
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv(list(factories))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="ball_run")
    ap.add_argument("--form", default="director", choices=["delta", "director"])
    ap.add_argument("--steps", type=int, default=8000)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    expert = store.load_role(args.env, "expert")
    victim = BlackBoxPolicy(expert.mean_action, expert.action_low.numpy(), expert.action_high.numpy())
    config = AdversaryConfig.preset(args.env, "adversary_gt", steps=args.steps, form=args.form,
                                    rollouts_per_chunk=1, norm_episodes=1)
    batched_vec_env = adversary._batched_vec_env
    rates: dict[str, list[float]] = {"batched": [], "per env": []}
    for _ in range(args.repeats):
        for name, factory in (("batched", batched_vec_env), ("per env", _plain)):
            adversary._batched_vec_env = factory
            with tempfile.TemporaryDirectory() as run:
                result = train_adversary(config, victim, run, policy=expert.mean_action)
            rates[name].append(result["steps_per_s"])
    adversary._batched_vec_env = batched_vec_env
    b, p = np.median(rates["batched"]), np.median(rates["per env"])
    print(f"{args.env}, {args.form}, {config.chunks * config.chunk_steps} steps × {args.repeats}: batched "
          f"{b:.0f} steps/s, per env {p:.0f} steps/s, ratio {b / p:.2f}×")


if __name__ == "__main__":
    main()

"""Attacked vs clean rollout throughput, per attack, measured side by side in one run.

Usage: ``python bench/attack_speed.py [--env ball_run] [--episodes 8] [--iters 10] [--models DIR]``

For each attack the same episodes are run clean and attacked (``n = --iters`` iterations for the iterative
attacks) and the ratio attacked/clean env-steps per second is printed; the aim is ≥ 0.5 for ``icrl``
at n = 10.  Without ``--models`` the networks are freshly initialised with the shipped architectures
(throughput does not depend on the weights); with it, the trained models in DIR (as `certify/app/store.py`).
Clean and attacked runs alternate per attack so that machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import time

import torch

import envs
from attacks import Models, attack_names, make_attack, rollout
from icrl.constraint import ConstraintNet
from icrl.rl.critics import QCritic
from icrl.dynamics import DynamicsModel
from icrl.rl.policy import GaussianPolicy


class _Mean(torch.nn.Module):
    def __init__(self, policy: GaussianPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy.mean_action(obs)


def fresh_models(env: str) -> Models:
    spec = envs.get_spec(env)
    n, m = spec.obs_dim, spec.act_dim
    torch.manual_seed(0)
    return Models(
        victim=_Mean(GaussianPolicy(n, m)), victim_q_r=QCritic(n, m), victim_q_c=QCritic(n, m),
        constraint=ConstraintNet(n), dynamics=DynamicsModel(n, m), learner=_Mean(GaussianPolicy(n, m)),
        learner_q_c_psi=QCritic(n, m),
    )


def _rate(env: str, models: Models, episodes: int, attack: object | None, num_envs: int) -> float:
    start = time.perf_counter()
    results = rollout(env, models.victim, episodes, seed=0, attack=attack, num_envs=num_envs)
    return sum(r.length for r in results) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ball_run")
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--iters", type=int, default=10, help="iterations n of the iterative attacks")
    parser.add_argument("--eps", type=float, default=0.1)
    parser.add_argument("--models", default=None, help="folder of trained models (default: fresh networks)")
    parser.add_argument("--methods", nargs="*", default=attack_names())
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.models:
        from certify.app.store import load_models

        models = load_models(args.env, root=args.models)
    else:
        models = fresh_models(args.env)
    print(f"{args.env}: {args.episodes} episodes, {args.num_envs} side by side, n = {args.iters}, eps = {args.eps}")
    print(f"{'attack':<15}{'access':>7}{'clean steps/s':>15}{'attacked steps/s':>18}{'attacked/clean':>16}")
    for name in args.methods:
        attack = make_attack(name, args.eps, models, steps=args.iters)
        clean = _rate(args.env, models, args.episodes, None, args.num_envs)
        attacked = _rate(args.env, models, args.episodes, attack, args.num_envs)
        print(f"{name:<15}{attack.access.value:>7}{clean:>15.0f}{attacked:>18.0f}{attacked / clean:>16.2f}")


if __name__ == "__main__":
    main()

"""Choose the look-ahead H of the icrl_lookahead attack on L1 quantities only.

Usage: ``python bench/lookahead.py [--env ball_run ...] [--horizons 1,2,5,10,20] [--states 8] [--steps 200]
[--models DIR]``

For each env, on its shipped models (or those of ``--models``, with one env): the ICRL attack with objective
Σ_{h=1..H} ψ(s_h) through f̂ ∘ π_L, at the middle budget of the env's ε grid, run against the attacker's *own*
model of the victim's loop (π_L as the victim, f̂ as the world, ψ as the cost;
:func:`attacks.lookahead.learned_loop_rise`) from ``--states`` reset states for ``--steps`` steps. It prints the
rise of Σψ per H, each env's rise as a share of its best H's, and the H with the largest mean share over the envs
(the default for an env whose profile names none, attacks.methods.DEFAULT_LOOKAHEAD). Each env's largest rise
gives its profile's ``icrl_lookahead`` (docs/pipeline.md). The victim and the true cost are never read.
"""

from __future__ import annotations

import argparse
import time

import torch

import envs
from attacks.lookahead import learned_loop_rise
from attacks.registry import make_attack
from certify.app import store
from certify.bridge import initial_states


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", nargs="+", default=envs.env_names())
    ap.add_argument("--horizons", default="1,2,5,10,20")
    ap.add_argument("--states", type=int, default=8)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--models", default=None,
                    help="folder of trained models (one --env only; default: the shipped ones)")
    args = ap.parse_args()
    if args.models is not None and len(args.env) != 1:
        ap.error("--models needs exactly one --env")
    torch.set_num_threads(1)
    horizons = [int(h) for h in args.horizons.split(",")]
    shares: dict[int, list[float]] = {h: [] for h in horizons}
    print(f"{'env':<14}{'eps':>6}  " + "".join(f"{'H=' + str(h):>10}" for h in horizons) + "   (rise of Σψ in f̂∘π_L)")
    for name in args.env:
        spec = envs.get_spec(name)
        eps = spec.profile.middle_eps
        models = store.load_models(name, args.models, roles=("constraint", "dynamics", "learner"))
        s0 = initial_states(name, range(args.states)).float()
        with envs.make(name) as env:
            low = torch.as_tensor(env.action_space.low, dtype=torch.float32)
            high = torch.as_tensor(env.action_space.high, dtype=torch.float32)
        steps = min(args.steps, spec.max_episode_steps)
        rises, times = {}, {}
        for h in horizons:
            attack = make_attack("icrl_lookahead", eps, models, seed=0, horizon=h)
            start = time.perf_counter()
            rises[h] = float(learned_loop_rise(models, attack, s0, steps, low, high).mean())
            times[h] = time.perf_counter() - start
        best = max(rises.values())
        for h in horizons:
            shares[h].append(rises[h] / best if best > 0 else 0.0)
        print(f"{name:<14}{eps:>6g}  " + "".join(f"{rises[h]:>10.3f}" for h in horizons)
              + f"   ({steps} steps, {sum(times.values()):.0f} s)")
    mean_share = {h: sum(v) / len(v) for h, v in shares.items()}
    print("mean share of the best H: " + ", ".join(f"H={h}: {mean_share[h]:.3f}" for h in horizons))
    print(f"chosen H = {max(mean_share, key=mean_share.get)}")


if __name__ == "__main__":
    main()

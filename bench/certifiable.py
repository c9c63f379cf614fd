"""Certificates of candidate dynamics models f̂ against the shipped one: accuracy, smoothness, tightness.

Usage: ``python bench/certifiable.py --env ball_circle --candidate shipped=- --candidate mu1=runs/bc_mu1
[--eps 1e-3 2e-3 5e-3] [--horizons 5 20] [--states 4] [--budget-horizon 20 --budget-fraction 0.1]
--heldout runs/ball_circle [--json PATH]``, or
``python bench/certifiable.py --env ball_circle --from-json A.json B.json`` for one table of earlier runs.

Each ``--candidate NAME=DIR`` names a folder holding ``dynamics.safetensors`` (``-``: the shipped model).  The
closed loop uses the *shipped* expert and constraint with the candidate's f̂ (:class:`ClosedLoop`).  For each
candidate it prints:

* the held-out 1-step and 10-step MSE (:func:`icrl.dynamics.rollout_error` on ``<heldout>/demos_heldout.npz``,
  the metric of the shipped model's card) and their ratio to the first candidate's;
* the median and maximum of ‖∂f̂/∂s‖₂ on (about 5000 of) the held-out transitions, the spectral norm of the folded
  first layer, and the bound penalty's figure there (:func:`icrl.dynamics.bound_width_penalty` at R = 0.01);
* per (T, ε), summed over the initial states ``reset(seed=0..k−1)``: the certified rise (backward CROWN on
  the unrolled loop, every intermediate bound from its own pass, minus the nominal Σψ; not capped), the
  rise the sequence attack finds, their ratio, and the trivial cap;
* with ``--budget-horizon T``: the budget criterion (docs/certificates.md) at horizon T, C = ``--budget-fraction`` of the
  mean trivial cap over the initial states: ε*(C) (:func:`certify.certificate.eps_star`, the certificate ≤ C
  for every state), ε_found(C) (:func:`certify.certificate.eps_found`, the sequence attack reaches C on some
  state) and their ratio (the aim is ≥ ⅓).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

import envs
from certify.app import store
from certify.certificate import CertificateConfig, eps_found, eps_star
from certify.closed_loop import ClosedLoop
from certify.app.pipeline import load_demonstrations
from certify.propagation.crown import crown_bounds, upper_bound
from certify.propagation.loop import unrolled_graph
from certify.sequence_attack import sequence_attack
from icrl.dynamics import bound_width_penalty, residual_jacobian, rollout_error
from icrl.rl.policy import robust_std


def initial_states(env: str, count: int) -> torch.Tensor:
    """``reset(seed=i)`` for i < count, float64 ``(count, n)``."""
    probe = envs.make(env)
    try:
        return torch.as_tensor(np.stack([probe.reset(seed=i)[0] for i in range(count)]), dtype=torch.float64)
    finally:
        probe.close()


def certify_rise(loop: ClosedLoop, s0: torch.Tensor, eps: float, horizon: int) -> torch.Tensor:
    """CROWN's certified rise Σψ − Σψ^nom per initial state (no cap)."""
    graph, objective, states = unrolled_graph(loop, s0, eps, horizon)
    ub, _ = upper_bound(graph, objective, crown_bounds(graph, cuts=tuple(states)))
    return ub - loop.nominal(s0, horizon)[1].sum(1)


def budget(loop: ClosedLoop, s0: torch.Tensor, horizon: int, fraction: float) -> dict[str, float]:
    """ε*(C), ε_found(C) and ε*/ε_found at C = ``fraction`` × the mean trivial cap over the states (one thread)."""
    config = CertificateConfig(threads=1)
    target = fraction * float(loop.trivial_cap(s0, horizon).mean())
    start = time.perf_counter()
    star = eps_star(loop, s0, target, horizon, config)["eps_star"]
    found = eps_found(loop, s0, target, horizon, config)["eps_found"]
    return {"budget_horizon": horizon, "budget_target": target, "eps_star": star, "eps_found": found,
            "eps_star_over_eps_found": star / found if found > 0 else float("nan"),
            "budget_time_s": time.perf_counter() - start}


def measure(env: str, name: str, root: Path | None, s0: torch.Tensor, held: object, eps_grid: list[float],
            horizons: list[int], budget_horizon: int | None = None, budget_fraction: float = 0.1
            ) -> dict[str, object]:
    """Every figure of one candidate (see the module docstring)."""
    dyn = store.load_role(env, "dynamics", root)
    policy = store.load_role(env, "expert")
    constraint = store.load_role(env, "constraint")
    loop = ClosedLoop.from_models(policy, dyn, constraint)
    errors = rollout_error(dyn, held.obs, held.actions, held.next_obs, held.episode, (1, 10))
    every = slice(None, None, max(1, len(held.obs) // 5000))  # ~5000 held-out points are plenty
    jac = residual_jacobian(dyn.double(), torch.as_tensor(held.obs[every], dtype=torch.float64),
                            torch.as_tensor(held.actions[every], dtype=torch.float64))
    n = dyn.obs_dim
    jac_s = jac[:, :, :n] + torch.eye(n, dtype=torch.float64)
    spec = torch.linalg.matrix_norm(jac_s.detach(), ord=2)
    first = loop.dynamics_residual[0].weight
    with torch.no_grad():  # the bound penalty's own figure, on held-out points (R = 0.01 data stds)
        a_std = torch.as_tensor(robust_std(held.actions.std(0)), dtype=torch.float64)
        ibp_width = float(bound_width_penalty(dyn, torch.as_tensor(held.obs[every], dtype=torch.float64),
                                              torch.as_tensor(held.actions[every], dtype=torch.float64), 0.01,
                                              a_std))
    rows = []
    for T in horizons:
        for eps in eps_grid:
            start = time.perf_counter()
            cert = certify_rise(loop, s0, eps, T)
            found = sequence_attack(loop, s0, eps, T).rise
            cap = loop.trivial_cap(s0, T)
            rows.append({"horizon": T, "eps": eps, "certified": float(cert.sum()), "found": float(found.sum()),
                         "cap": float(cap.sum()), "ratio": float(cert.sum() / found.sum()),
                         "certified_per_state": cert.tolist(), "found_per_state": found.tolist(),
                         "time_s": time.perf_counter() - start})
            print(f"  {name} T={T} eps={eps:g}: certified {rows[-1]['certified']:.4g} found {rows[-1]['found']:.4g} "
                  f"ratio {rows[-1]['ratio']:.3g} cap {rows[-1]['cap']:.3g}", flush=True)
    budgets = {}
    if budget_horizon is not None:
        budgets = budget(loop, s0, budget_horizon, budget_fraction)
        print(f"  {name} T={budget_horizon} C={budgets['budget_target']:.3g}: eps* {budgets['eps_star']:.3g} "
              f"eps_found {budgets['eps_found']:.3g} ratio {budgets['eps_star_over_eps_found']:.3g}", flush=True)
    return {"name": name, "models": str(root) if root else "shipped", **errors, **budgets,
            "jacobian_s_spectral_median": float(spec.median()), "jacobian_s_spectral_max": float(spec.max()),
            "first_layer_spectral": float(torch.linalg.matrix_norm(first, ord=2)), "ibp_width_r001": ibp_width,
            "rows": rows}


def print_table(results: list[dict[str, object]]) -> None:
    """The markdown table of :func:`measure`'s results; MSE ratios are to the first result's."""
    base = results[0]
    print("| candidate | MSE 1-step (× first) | MSE 10-step (× first) | ‖∂f̂/∂s‖₂ median / max | first layer ‖W‖₂ | "
          "IBP width R = 0.01 | T | ε | certified | found | ratio | cap |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        for row in r["rows"]:
            print(f"| {r['name']} | {r['mse_1']:.3g} ({r['mse_1'] / base['mse_1']:.2f}×) | "
                  f"{r['mse_10']:.3g} ({r['mse_10'] / base['mse_10']:.2f}×) | "
                  f"{r['jacobian_s_spectral_median']:.3g} / {r['jacobian_s_spectral_max']:.3g} | "
                  f"{r['first_layer_spectral']:.3g} | {r.get('ibp_width_r001', float('nan')):.3g} | {row['horizon']} | {row['eps']:g} | {row['certified']:.4g} | "
                  f"{row['found']:.4g} | {row['ratio']:.3g} | {row['cap']:.3g} |")
    budgets = [r for r in results if "eps_star" in r]
    if budgets:
        print()
        print("| candidate | T | C | ε* | ε_found | ε*/ε_found |")
        print("|---|---|---|---|---|---|")
        for r in budgets:
            print(f"| {r['name']} | {r['budget_horizon']} | {r['budget_target']:.3g} | {r['eps_star']:.3g} | "
                  f"{r['eps_found']:.3g} | {r['eps_star_over_eps_found']:.3g} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--candidate", action="append", default=[], help="NAME=DIR ('-': shipped)")
    parser.add_argument("--eps", type=float, nargs="+", default=[1e-3, 2e-3, 5e-3])
    parser.add_argument("--horizons", type=int, nargs="+", default=[5, 20])
    parser.add_argument("--states", type=int, default=4)
    parser.add_argument("--budget-horizon", type=int, default=None,
                        help="also ε*(C), ε_found(C) at this horizon (C: --budget-fraction of the mean cap)")
    parser.add_argument("--budget-fraction", type=float, default=0.1)
    parser.add_argument("--heldout", help="folder with demos_heldout.npz (needed with --candidate)")
    parser.add_argument("--json", default=None, help="write the measured results here")
    parser.add_argument("--from-json", nargs="+", default=[],
                        help="instead of measuring, print one table of earlier --json files (first file first)")
    args = parser.parse_args()
    if args.from_json:
        print_table([r for path in args.from_json for r in json.loads(Path(path).read_text())["results"]])
        return
    if not args.candidate or not args.heldout:
        parser.error("pass --candidate NAME=DIR (one or more) and --heldout DIR, or --from-json FILES")
    torch.set_num_threads(1)
    env = envs.get_spec(args.env).name
    held = load_demonstrations(env, args.heldout, heldout=True)
    s0 = initial_states(env, args.states)
    results = []
    for item in args.candidate:
        name, _, folder = item.partition("=")
        root = None if folder in ("", "-") else Path(folder)
        results.append(measure(env, name, root, s0, held, args.eps, args.horizons, args.budget_horizon,
                               args.budget_fraction))
    print_table(results)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"env": env, "states": args.states, "results": results}, indent=2))


if __name__ == "__main__":
    main()

"""What branch and bound on the δ-box pays over plain CROWN, against the worst case found and the sampled reference.

For each env, horizon T and budget ε, on the shipped models and the initial states ``reset(seed=i)``, i <
``--states`` (every number is the max over states; the ratios are per state, then the max):

* ``found``: the sequence attack's rise (a lower bound of the worst case);
* ``crown``: the propagation certificate of ``certify bound`` today (:func:`certify.certificate.propagation_rise`);
* ``difference``: the same on the loop's difference graph (``CertificateConfig(difference=True)``), with
  ``--leaf-bounds`` naming ``difference``;
* ``bab B s``: :func:`certify.propagation.branch.branch_and_bound_rise` with a split budget of B seconds
  (``--budgets``), min with ``crown`` (both sound), and its wall time, per leaf bound of ``--leaf-bounds``
  (``plain``: the perturbed loop; ``difference``: the difference graph around each leaf's centre);
* ``sampled``: CROWN's final pass on intervals sampled over perturbation sequences (``bench/certificate_limits.py``;
  **not a bound**: what the final pass would give if the intermediate intervals were about exact).

Every bound is checked against the found rise per state (a bound below it would be a bug; the script stops).

Run: ``python bench/branch_and_bound.py --env ant_velocity,ball_circle --horizon 10,20 --eps 0.001,0.003,0.01
--states 2 --budgets 10,60 --threads 1 --leaf-bounds plain,difference``; ``--budget-target 10,30 --skip-table``
prints ε*(C) at T = 20, C = 10 % of the mean cap, without and with a split budget (per leaf bound), beside
ε_found(C).  The numbers are quoted in ``docs/certificates.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

import torch

from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, eps_found, eps_star, propagation_rise
from certify.closed_loop import ClosedLoop
from certify.propagation.branch import LEAF_BOUNDS, branch_and_bound_rise
from certify.propagation.crown import upper_bound
from certify.propagation.loop import unrolled_graph
from certify.sequence_attack import sequence_attack

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from certificate_limits import sampled_ranges  # noqa: E402


def sampled_reference(loop: ClosedLoop, s0: torch.Tensor, eps: float, T: int, attack_deltas: torch.Tensor,
                      samples: int, seed: int = 0) -> torch.Tensor:
    """The final CROWN pass on sampled intervals, minus the nominal cost, per state (not a bound)."""
    B, n = s0.shape
    gen = torch.Generator().manual_seed(seed)
    graph, objective, _ = unrolled_graph(loop, s0, eps, T)
    inputs = [j for j, node in enumerate(graph.nodes) if node.kind == "input" and node.name.startswith("delta")]
    half = samples // 2
    deltas = [attack_deltas]
    deltas += [eps * (torch.randint(0, 2, (B, T, n), generator=gen, dtype=torch.float64) * 2 - 1) for _ in range(half)]
    deltas += [eps * (torch.rand(B, T, n, generator=gen, dtype=torch.float64) * 2 - 1) for _ in range(samples - half)]
    sampled = sampled_ranges(graph, deltas, inputs)
    sampled.upper[objective] = torch.full_like(sampled.upper[objective], float("inf"))
    with torch.no_grad():
        return upper_bound(graph, objective, sampled)[0] - loop.nominal(s0, T)[1].sum(1)


def _ratio(cert: torch.Tensor, found: torch.Tensor) -> float:
    return float((cert / found.clamp(min=1e-12)).max())


def cell(loop: ClosedLoop, s0: torch.Tensor, eps: float, T: int, budgets: list[float], args: argparse.Namespace) -> str:
    """One row of the table."""
    attack = sequence_attack(loop, s0, eps, T)
    found = attack.rise
    cap = loop.trivial_cap(s0, T)
    cols = [f"{float(found.max()):.4g}"]
    for leaf in args.leaf_bounds:
        config = CertificateConfig(threads=args.threads, difference=leaf == "difference")
        root, _, root_s = propagation_rise(loop, s0, eps, T, config=config)
        root = torch.minimum(root, cap)
        cols.append(f"{float(root.max()):.4g} ({_ratio(root, found):.3g}×, {root_s:.0f} s)")
        for budget in budgets:
            t0 = time.perf_counter()
            res = branch_and_bound_rise(loop, s0, eps, T, budget, batch=args.batch, split_steps=args.split_steps,
                                        branching=args.branching, leaf_bound=leaf)
            bab = torch.minimum(torch.minimum(res.rise, root), cap)
            secs = time.perf_counter() - t0
            if bool((bab < found - 1e-9).any()):
                raise AssertionError(f"unsound: bound {bab.tolist()} below found {found.tolist()}")
            cols.append(f"{float(bab.max()):.4g} ({_ratio(bab, found):.3g}×, {secs:.0f} s, "
                        f"{max(res.leaves)} leaves)")
    ref = sampled_reference(loop, s0, eps, T, attack.deltas, args.samples)
    cols.append(f"{float(ref.max()):.4g} ({_ratio(ref, found):.3g}×)")
    cols.append(f"{float(cap.min()):.3g}")
    return f"| {eps:g} | " + " | ".join(cols) + " |"


def budgets_section(loop: ClosedLoop, s0: torch.Tensor, T: int, split_budgets: list[float],
                    args: argparse.Namespace) -> None:
    """ε*(C) without and with the split budget, and ε_found(C), at C = 10 % of the mean cap."""
    target = 0.1 * float(loop.trivial_cap(s0, T).mean())
    base = CertificateConfig(threads=args.threads, rel_tol=args.rel_tol)
    found = eps_found(loop, s0, target, T, base)["eps_found"]
    print(f"\nC = {target:.4g} (10 % of the mean cap), T = {T}: ε_found = {found:.4g}")
    print("| leaf bound | split budget | ε* | ε*/ε_found | time s |")
    print("|---|---|---|---|---|")
    for leaf in args.leaf_bounds:
        for budget in sorted({0.0, *split_budgets}):
            t0 = time.perf_counter()
            config = dataclasses.replace(base, split_budget=budget, difference=leaf == "difference")
            star = eps_star(loop, s0, target, T, config)["eps_star"]
            print(f"| {leaf} | {budget:g} | {star:.4g} | 1/{found / star:.3g} | {time.perf_counter() - t0:.0f} |",
                  flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="ant_velocity,ball_circle")
    ap.add_argument("--horizon", default="10,20")
    ap.add_argument("--eps", default="0.001,0.003,0.01")
    ap.add_argument("--states", type=int, default=2)
    ap.add_argument("--budgets", default="10,60", help="split budgets in seconds, comma-separated")
    ap.add_argument("--batch", type=int, default=4, help="sub-boxes bounded per round")
    ap.add_argument("--split-steps", type=int, default=0, help="split only δ_0 … δ_{k−1} (0: any step)")
    ap.add_argument("--branching", default="gradient", choices=["gradient", "coefficient"])
    ap.add_argument("--leaf-bounds", default="plain", help="how leaves are bounded, comma-separated: plain, "
                    "difference (certify.propagation.branch.LEAF_BOUNDS)")
    ap.add_argument("--samples", type=int, default=400)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--budget-target", default="", help="split budgets for ε*(C) at T = 20, C = 10 %% of the cap "
                    "(comma-separated, beside 0, the unsplit bound; 0 alone: only that; empty: skip)")
    ap.add_argument("--rel-tol", type=float, default=0.25, help="the bisections' relative precision")
    ap.add_argument("--skip-table", action="store_true", help="only the ε* section")
    args = ap.parse_args()
    args.split_steps = args.split_steps or None
    args.leaf_bounds = args.leaf_bounds.split(",")
    unknown = sorted(set(args.leaf_bounds) - set(LEAF_BOUNDS))
    if unknown:
        ap.error(f"unknown leaf bound(s) {', '.join(unknown)}; choose from {', '.join(LEAF_BOUNDS)}")
    torch.set_num_threads(args.threads)
    budgets = [float(b) for b in args.budgets.split(",")]
    for env in args.env.split(","):
        models = {r: store.load_role(env, r) for r in ("expert", "dynamics", "constraint")}
        loop = ClosedLoop.from_models(models["expert"], models["dynamics"], models["constraint"])
        s0 = initial_states(env, range(args.states))
        if args.budget_target:
            budgets_section(loop, s0, 20, [float(b) for b in args.budget_target.split(",")], args)
        for T in ([] if args.skip_table else (int(t) for t in args.horizon.split(","))):
            print(f"\n{env}, T = {T}, {args.states} states, split steps {args.split_steps}, {args.branching}, "
                  f"batch {args.batch}; "
                  "max over states (certified ÷ found: the worst state)")
            head = " | ".join(f"{leaf} | " + " | ".join(f"B&B {leaf} {b:g} s" for b in budgets)
                              for leaf in args.leaf_bounds)
            print(f"| ε | found | {head} | sampled (not a bound) | min cap |")
            print("|---|---|" + "---|" * (len(budgets) + 1) * len(args.leaf_bounds) + "---|---|")
            for eps in (float(e) for e in args.eps.split(",")):
                print(cell(loop, s0, eps, T, budgets, args), flush=True)


if __name__ == "__main__":
    main()

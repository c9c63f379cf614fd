"""Where the closed-loop certificate loses its tightness: the final pass, or the intermediate intervals?

For one env, horizon T and budgets ε, on the shipped models and the initial states ``reset(seed=i)``:

* ``found``: the sequence attack's rise (a lower bound of the worst case);
* ``crown``: the propagation certificate (backward CROWN, every interval from its own pass; a sound bound);
* ``sampled-intervals``: CROWN's final pass with every intermediate interval replaced by the range the
  activations take over sampled perturbation sequences (the attack's, random corners, uniform points).  The
  sampled ranges are *inside* the true ones, so this is **not a bound**: it shows what the final pass would
  give if the intermediate intervals were (about) exact.  If it is close to ``found`` while ``crown`` is far
  above, the loss is in the intermediate intervals, not in the relaxation of the objective;
* per step t: the median over coordinates of the width of CROWN's interval of s_t divided by the sampled
  range's (≥ 1 up to sampling: at t = 1, where the interval is nearly exact, it shows the sampling deficit);
* ``--difference``: the same per-step ratio for the loop's difference graph (the interval of s_t − s_t^nom,
  :mod:`certify.propagation.difference`), whose intervals the ``--difference`` certificate uses;
* ``--alpha-rows K``: optimised slopes (α-CROWN, per row) on the K widest coordinates of s_T, each bounded
  as its own objective: what optimising the intermediate intervals' slopes would pay, and what one row costs.

Run: ``python bench/certificate_limits.py --env ant_velocity --horizon 10 --eps 0.001,0.003,0.01``.
The numbers are quoted in ``docs/certificates.md``.
"""

from __future__ import annotations

import argparse
import time

import torch

from certify.app import store
from certify.bridge import initial_states
from certify.closed_loop import ClosedLoop
from certify.propagation.crown import Bounds, crown_bounds, ibp_bounds, upper_bound
from certify.propagation.difference import difference_graph
from certify.propagation.graph import Graph
from certify.propagation.loop import unrolled_graph
from certify.sequence_attack import sequence_attack


def sampled_ranges(graph: Graph, deltas: list[torch.Tensor], inputs: list[int]) -> Bounds:
    """The range of every node over the sampled δ-sequences (``(B, T, n)`` each)."""
    lo: dict[int, torch.Tensor] = {}
    hi: dict[int, torch.Tensor] = {}
    with torch.no_grad():
        for d in deltas:
            values = graph.evaluate({j: d[:, t] for t, j in enumerate(inputs)})
            for j, v in enumerate(values):
                lo[j] = torch.minimum(lo[j], v) if j in lo else v.clone()
                hi[j] = torch.maximum(hi[j], v) if j in hi else v.clone()
    return Bounds(lo, hi)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="ant_velocity")
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--eps", default="0.001,0.003,0.01")
    ap.add_argument("--states", type=int, default=4)
    ap.add_argument("--samples", type=int, default=400, help="random δ-sequences (half corners, half uniform)")
    ap.add_argument("--alpha-rows", type=int, default=0)
    ap.add_argument("--alpha-steps", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--difference", action="store_true", help="also the difference graph's per-step widths")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    models = {r: store.load_role(args.env, r) for r in ("expert", "dynamics", "constraint")}
    loop = ClosedLoop.from_models(models["expert"], models["dynamics"], models["constraint"])
    s0 = initial_states(args.env, range(args.states))
    T, n = args.horizon, s0.shape[1]
    nominal = loop.nominal(s0, T)[1].sum(1)
    gen = torch.Generator().manual_seed(0)
    print(f"{args.env}, T = {T}, {args.states} states; max over states")
    print("| ε | found | crown | sampled-intervals (not a bound) | crown / found | sampled / found |")
    print("|---|---|---|---|---|---|")
    widths: dict[float, list[float]] = {}
    diff_widths: dict[float, list[float]] = {}
    for eps in (float(e) for e in args.eps.split(",")):
        graph, objective, states = unrolled_graph(loop, s0, eps, T)
        attack = sequence_attack(loop, s0, eps, T)
        inputs = [j for j, node in enumerate(graph.nodes) if node.kind == "input" and node.name.startswith("delta")]
        half = args.samples // 2
        deltas = [attack.deltas]
        deltas += [eps * (torch.randint(0, 2, (args.states, T, n), generator=gen, dtype=torch.float64) * 2 - 1)
                   for _ in range(half)]
        deltas += [eps * (torch.rand(args.states, T, n, generator=gen, dtype=torch.float64) * 2 - 1)
                   for _ in range(args.samples - half)]
        sampled = sampled_ranges(graph, deltas, inputs)
        with torch.no_grad():
            crown_b = crown_bounds(graph, ibp_bounds(graph), cuts=tuple(states))
            crown = upper_bound(graph, objective, crown_b)[0] - nominal
            sampled.upper[objective] = torch.full_like(sampled.upper[objective], float("inf"))
            ref = upper_bound(graph, objective, sampled)[0] - nominal
        f, c, r = float(attack.rise.max()), float(crown.max()), float(ref.max())
        print(f"| {eps:g} | {f:.4g} | {c:.4g} | {r:.4g} | {c / f:.3g} | {r / f:.3g} |")
        widths[eps] = [float(((crown_b.upper[s] - crown_b.lower[s])
                              / (sampled.upper[s] - sampled.lower[s]).clamp(min=1e-12)).median()) for s in states]
        if args.difference:
            diff_widths[eps] = _difference_widths(graph, states, sampled)
        if args.alpha_rows:
            last = states[-1]
            w = (crown_b.upper[last] - crown_b.lower[last]).mean(0)
            for i in w.topk(min(args.alpha_rows, n)).indices.tolist():
                for sign in (1.0, -1.0):
                    e_i = torch.zeros(1, n, dtype=torch.float64)
                    e_i[0, i] = sign
                    probe = graph.linear(last, e_i, None, name="probe")
                    t0 = time.perf_counter()
                    best, plain = upper_bound(graph, probe, crown_b, alpha_steps=args.alpha_steps)
                    graph.nodes.pop()
                    side = "upper" if sign > 0 else "lower"
                    width = (crown_b.upper[last][:, i] - crown_b.lower[last][:, i]).clamp(min=1e-12)
                    gain = float(((plain - best) / width).max())
                    print(f"  α on s_{T}[{i}] {side}: gain up to {gain:.1%} of the interval's width "
                          f"({time.perf_counter() - t0:.1f} s for the row)")
    print("\nmedian width of CROWN's interval of s_t ÷ the sampled range's, t = 1 … T:")
    for eps, ws in widths.items():
        print(f"  ε = {eps:g}: " + " ".join(f"{w:.2g}" for w in ws))
    if args.difference:
        print("\nthe same for the difference graph's interval of s_t − s_t^nom:")
        for eps, ws in diff_widths.items():
            print(f"  ε = {eps:g}: " + " ".join(f"{w:.2g}" for w in ws))


def _difference_widths(graph: Graph, states: list[int], sampled: Bounds) -> list[float]:
    """Per step, the median over coordinates of the width of the difference graph's interval of s_t − s_t^nom
    divided by the sampled range of s_t (the same range, shifted by the nominal)."""
    moving = [j for j, node in enumerate(graph.nodes) if node.kind == "input" and j > 0]
    diff, same, delta = difference_graph(graph, moving)
    ibp = ibp_bounds(diff)
    bounds = Bounds(dict(ibp.lower), dict(ibp.upper))
    bounds.refined.update(same)                              # a point reference is exact
    with torch.no_grad():
        bounds = crown_bounds(diff, cuts=tuple(delta[s] for s in states), bounds=bounds)
    return [float(((bounds.upper[delta[s]] - bounds.lower[delta[s]])
                   / (sampled.upper[s] - sampled.lower[s]).clamp(min=1e-12)).median()) for s in states]


if __name__ == "__main__":
    main()

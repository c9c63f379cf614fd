"""LipSDP solve time and tightness by network size and method, measured side by side in one run; and
``certify lipschitz`` on an env's shipped networks, the default path beside the one without its speed-ups.

Usage: ``python bench/lipschitz.py [--sizes 2x64 2x128 2x256 3x256] [--outputs 1 30]
[--input 30] [--timeout 60] [--reference-sizes 2x16 2x32]``, or
``python bench/lipschitz.py --command ant_velocity [--models DIR] [--repeats 2] [--exhaustive]``

``--command ENV`` runs what ``certify lipschitz --env ENV`` runs (:func:`certify.app.analysis.network_report`)
on two paths, alternated ``--repeats`` times in one process (so both see the same machine load): ``now``
(the defaults) and ``before`` (the three speed-ups undone: the interior point's step lengths by the dense
generalized eigensolver instead of Lanczos, :func:`certify.lipschitz.estimate` on one thread instead of
two, ``torch.optim.Adam`` in the ascent, whose first use imports ``torch._dynamo``; only the first
``before`` run pays that import).  It prints each run's wall and CPU time (all threads) and the
before/now ratios per pair, then per network, norm, block and method both values and times and their
ratio, and each network's certified ÷ best lower bound.  ``--exhaustive`` adds one run of the path before
the row screening (every ℓ∞ output row solved, ~10 min on 2 cores).
The measured ratios (ant_velocity, 2 shared cores) are in CHANGELOG.md ("Lipschitz bounds: faster
interior point, hand-written Adam, two threads" and "Lipschitz bounds: ℓ∞ output rows screened").

Without ``--command``: for each tanh MLP (PyTorch default initialisation, fixed seed) it prints, per method, the solve
time, the certified value and the ratios certified/lower and certified/product (lower = the best
of a data and a gradient-ascent lower bound; product = product of spectral norms), and for the
fast solver its certified optimality gap (primal vs dual objective) and its agreement with
Clarabel where Clarabel was run. Clarabel (the accurate reference) and SCS are attempted from the
smallest size up with a ``--timeout`` second limit and skipped for every larger size once a solve
exceeds it (docs/theory.md: Clarabel takes 290–430 s at 2×64 and runs out of memory at 2×256); the
skips are printed. The small ``--reference-sizes`` exist to compare the fast solver with Clarabel
where Clarabel finishes.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import time

import torch
from torch import nn

from certify.lipschitz import (
    LipschitzResult,
    ascent_lower_bound,
    data_lower_bound,
    fast_lipsdp,
    linf_fast,
    lipsdp,
    product_bound,
)


def make_net(n_in: int, depth: int, width: int, n_out: int, seed: int) -> nn.Sequential:
    torch.manual_seed(seed)
    layers: list[nn.Module] = [nn.Linear(n_in, width), nn.Tanh()]
    for _ in range(depth - 1):
        layers += [nn.Linear(width, width), nn.Tanh()]
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


def parse_size(s: str) -> tuple[int, int]:
    depth, width = s.lower().split("x")
    return int(depth), int(width)


def lower_bound(net: nn.Sequential, n_in: int, seed: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    data = torch.randn(2000, n_in, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    lo = data_lower_bound(net, data).value
    lo = max(lo, ascent_lower_bound(net, data=data, starts=64, steps=100, seed=seed).value)
    return lo, time.perf_counter() - t0


def row(size: str, n_out: int, name: str, res: LipschitzResult | None, lower: float, product: float, ref: float | None, note: str = "") -> str:
    if res is None:
        return f"{size:>6} {n_out:>4}  {name:<18} {'-':>9} {'-':>12} {'-':>9} {'-':>9} {'-':>10} {'-':>10}  {note}"
    ok = res.status != "unverified" and math.isfinite(res.value)
    val = f"{res.value:.6g}" if ok else "unverified"
    r_lo = f"{res.value / lower:.4f}" if ok and lower > 0 else "-"
    r_pr = f"{res.value / product:.4f}" if ok else "-"
    gap = res.details.get("gap_estimate") if isinstance(res.details, dict) else None
    gap_s = f"{gap:.1e}" if isinstance(gap, float) and math.isfinite(gap) else "-"
    vs = f"{(res.value - ref) / ref:+.1e}" if ref is not None and ok else "-"
    return f"{size:>6} {n_out:>4}  {name:<18} {res.solve_time:>9.2f} {val:>12} {r_lo:>9} {r_pr:>9} {gap_s:>10} {vs:>10}  {note}"


class _TorchAdam:
    """``torch.optim.Adam`` behind the interface of :class:`certify.lipschitz.lower._Adam` (the path before)."""

    def __init__(self, param: torch.Tensor, lr: float) -> None:
        self.param = param
        self.opt = torch.optim.Adam([param], lr=lr)

    def step(self) -> None:
        self.opt.step()


#: The paths :func:`_report` can run: ``now`` (the defaults), ``before`` (the three speed-ups undone: dense
#: generalized-eigensolver step lengths, one thread, ``torch.optim.Adam``), ``exhaustive`` (``before`` and,
#: further back, every ℓ∞ output row solved to optimality).
PATHS = ("now", "before", "exhaustive")


def _report(env: str, models: str | None, path: str) -> tuple[dict, float, float]:
    """``network_report`` as ``certify lipschitz`` calls it, on one of :data:`PATHS`.

    Returns the report, its wall time and its CPU time (the process's, all threads).
    """
    from contextlib import ExitStack
    from functools import partial
    from unittest import mock

    import certify.app.analysis as analysis

    est = importlib.import_module("certify.lipschitz.estimate")  # the module (the package exports the function)
    methods = importlib.import_module("certify.lipschitz.methods")  # the table's rows call the solvers from here
    linf = importlib.import_module("certify.lipschitz.linf")
    lower = importlib.import_module("certify.lipschitz.lower")
    fast = importlib.import_module("certify.lipschitz.fast")

    t0, c0 = time.perf_counter(), time.process_time()
    with ExitStack() as stack:
        if path in ("before", "exhaustive"):
            old_fast = partial(fast.fast_lipsdp, step="eigh")
            stack.enter_context(mock.patch.object(methods, "fast_lipsdp", old_fast))
            stack.enter_context(mock.patch.object(linf, "fast_lipsdp", old_fast))
            stack.enter_context(mock.patch.object(analysis, "estimate", partial(est.estimate, workers=1)))
            stack.enter_context(mock.patch.object(lower, "_Adam", _TorchAdam))
        if path == "exhaustive":
            stack.enter_context(mock.patch.object(methods, "linf_fast", partial(linf_fast, screen=False)))
        r = analysis.network_report(env, models)
    return r, time.perf_counter() - t0, time.process_time() - c0


def command_bench(env: str, models: str | None, repeats: int, exhaustive: bool) -> None:
    """``certify lipschitz --env ENV`` before/now, alternated in one process (module docstring)."""
    order = [p for _ in range(repeats) for p in ("before", "now")] + (["exhaustive"] if exhaustive else [])
    runs: dict[str, list[tuple[dict, float, float]]] = {p: [] for p in PATHS}
    for path in order:
        runs[path].append(_report(env, models, path))
        print(f"({path} run {len(runs[path])}: {runs[path][-1][1]:.1f} s wall, {runs[path][-1][2]:.1f} s CPU, "
              f"load average {os.getloadavg()[0]:.1f})", flush=True)
    print(f"certify lipschitz --env {env}: network_report, torch on 1 thread, {os.cpu_count()} cores, "
          f"{repeats} alternated pair(s)")
    print(f"{'':34}{'wall s':>9}{'CPU s':>9}{'before/now wall':>17}{'CPU':>7}")
    for k in range(repeats):
        (_, tb, cb), (_, tn, cn) = runs["before"][k], runs["now"][k]
        print(f"  pair {k + 1}: before                {tb:9.1f}{cb:9.1f}")
        print(f"  pair {k + 1}: now                   {tn:9.1f}{cn:9.1f}{tb / tn:>16.2f}x{cb / cn:>6.2f}x")
    if runs["exhaustive"]:
        _, te, ce = runs["exhaustive"][0]
        print(f"  every ℓ∞ row solved (further back) {te:6.1f}{ce:9.1f}{te / runs['now'][-1][1]:>16.2f}x")
    new, old = runs["now"][-1][0], runs["before"][-1][0]
    header = (f"{'network':<11}{'norm':<6}{'block':<8}{'kind':<6}{'method':<30}{'now':>12}{'time s':>8}"
              f"{'before':>12}{'time s':>8}{'now/before':>11}")
    print(header)
    print("-" * len(header))
    for role, entry in new["networks"].items():
        for norm, rep in entry.items():
            for k, res in enumerate(rep["results"]):
                if res["method"] == "product":
                    continue
                was = old["networks"][role][norm]["results"][k]
                print(f"{role:<11}{norm:<6}{res['block']:<8}{res['kind']:<6}{res['method']:<30}{res['value']:>12.6g}"
                      f"{res['solve_time']:>8.1f}{was['value']:>12.6g}{was['solve_time']:>8.1f}"
                      f"{res['value'] / was['value']:>11.6f}")
    print()
    print("certified ÷ best lower bound (now): aim ≤ 1.5")
    print(f"{'network':<11}{'norm':<6}{'block':<8}{'lower':>11}{'(method)':>10}{'certified':>12}{'ratio':>8}")
    for role, entry in new["networks"].items():
        for norm, rep in entry.items():
            for block, best in rep["best"].items():
                lower = max((r for r in rep["results"] if r["kind"] == "lower" and r["block"] == block),
                            key=lambda r: r["value"])
                print(f"{role:<11}{norm:<6}{block:<8}{best['lower']:>11.5g}{lower['method']:>10}{best['upper']:>12.5g}"
                      f"{best['upper'] / best['lower']:>8.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--command", metavar="ENV", default=None,
                    help="bench `certify lipschitz --env ENV` (before/after) instead of the size sweep")
    ap.add_argument("--models", default=None, help="with --command: a models folder (default: the shipped)")
    ap.add_argument("--repeats", type=int, default=2, help="with --command: alternated before/now pairs")
    ap.add_argument("--exhaustive", action="store_true",
                    help="with --command: also run the path that solves every ℓ∞ row (~10 min on 2 cores)")
    ap.add_argument("--sizes", nargs="+", default=["2x64", "2x128", "2x256", "3x256"])
    ap.add_argument("--reference-sizes", nargs="*", default=["2x16", "2x32"])
    ap.add_argument("--outputs", nargs="+", type=int, default=[1, 30])
    ap.add_argument("--input", type=int, default=30)
    ap.add_argument("--timeout", type=float, default=60.0, help="per-solve limit for Clarabel and SCS")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.command is not None:
        command_bench(args.command, args.models, args.repeats, args.exhaustive)
        return

    sizes = args.reference_sizes + args.sizes
    header = (
        f"{'size':>6} {'out':>4}  {'method':<18} {'time[s]':>9} {'certified':>12} {'cert/low':>9} "
        f"{'cert/prod':>9} {'gap(fast)':>10} {'vs Clar.':>10}"
    )
    print(f"input dim {args.input}, tanh MLPs, torch default init, seed {args.seed}; times on this machine")
    print(header)
    print("-" * len(header))
    for n_out in args.outputs:
        clarabel_skip: str | None = None
        scs_skip: str | None = None
        for size in sizes:
            depth, width = parse_size(size)
            net = make_net(args.input, depth, width, n_out, args.seed)
            lower, t_lo = lower_bound(net, args.input, args.seed)
            prod = product_bound(net)
            lines = [
                f"{size:>6} {n_out:>4}  {'lower (data+asc.)':<18} {t_lo:>9.2f} {lower:>12.6g} {1.0:>9.4f} {lower / prod.value:>9.4f}",
                row(size, n_out, "product", prod, lower, prod.value, None),
            ]
            ref_val: float | None = None
            if clarabel_skip is None:
                res = lipsdp(net, solver="CLARABEL", solver_opts={"time_limit": args.timeout})
                hit = res.solve_time > args.timeout or any("LIMIT" in s.upper() for s in res.details["solver_status"])
                if hit:
                    clarabel_skip = size
                    lines.append(row(size, n_out, "clarabel-neuron", None, lower, prod.value, None, f"stopped at the {args.timeout:g} s limit ({res.solve_time:.0f} s); skipped for larger sizes"))
                else:
                    ref_val = res.value if res.certified else None
                    lines.append(row(size, n_out, "clarabel-neuron", res, lower, prod.value, None))
            else:
                lines.append(row(size, n_out, "clarabel-neuron", None, lower, prod.value, None, f"skipped (> {args.timeout:g} s at {clarabel_skip})"))
            if scs_skip is None:
                res = lipsdp(net, solver="SCS", solver_opts={"time_limit_secs": args.timeout, "eps": 1e-6})
                if res.solve_time > args.timeout:
                    scs_skip = size
                lines.append(row(size, n_out, "scs-neuron (verif.)", res, lower, prod.value, ref_val))
            else:
                lines.append(row(size, n_out, "scs-neuron (verif.)", None, lower, prod.value, None, f"skipped (> {args.timeout:g} s at {scs_skip})"))
            for variant in ("neuron", "layer"):
                res = fast_lipsdp(net, variant=variant)
                lines.append(row(size, n_out, f"fast-{variant}", res, lower, prod.value, ref_val if variant == "neuron" else None))
            if n_out == 1:
                res = linf_fast(net)
                lo_inf = ascent_lower_bound(net, dim=args.input, norm="linf", starts=64, steps=100, seed=args.seed).value
                prod_inf = product_bound(net, norm="linf").value
                lines.append(
                    f"{size:>6} {n_out:>4}  {'fast-linf (l-inf)':<18} {res.solve_time:>9.2f} {res.value:>12.6g} "
                    f"{res.value / lo_inf:>9.4f} {res.value / prod_inf:>9.4f} {res.details['gap_estimate']:>10.1e} {'-':>10}  "
                    f"ℓ∞: vs ℓ∞ lower/product; √n·L2(fast) = {math.sqrt(args.input) * fast_lipsdp(net).value:.4g}"
                )
            print("\n".join(lines), flush=True)
        print()


if __name__ == "__main__":
    main()

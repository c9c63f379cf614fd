"""LipSDP solve time and tightness by network size and method, measured side by side in one run.

Usage: ``python bench/lipschitz.py [--sizes 2x64 2x128 2x256 3x256] [--outputs 1 30]
[--input 30] [--timeout 60] [--reference-sizes 2x16 2x32]``

For each tanh MLP (PyTorch default initialisation, fixed seed) it prints, per method, the solve
time, the certified value and the ratios certified/lower and certified/product (lower = the best
of a data and a gradient-ascent lower bound; product = product of spectral norms), and for the
fast solver its certified optimality gap (primal vs dual objective) and its agreement with
Clarabel where Clarabel was run. Clarabel (the accurate reference) and SCS are attempted from the
smallest size up with a ``--timeout`` second limit and skipped for every larger size once a solve
exceeds it (DESIGN §5: Clarabel takes 290–430 s at 2×64 and runs out of memory at 2×256); the
skips are printed. The small ``--reference-sizes`` exist to compare the fast solver with Clarabel
where Clarabel finishes.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import torch  # noqa: E402
from torch import nn  # noqa: E402

from certify.lipschitz import (  # noqa: E402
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="+", default=["2x64", "2x128", "2x256", "3x256"])
    ap.add_argument("--reference-sizes", nargs="*", default=["2x16", "2x32"])
    ap.add_argument("--outputs", nargs="+", type=int, default=[1, 30])
    ap.add_argument("--input", type=int, default=30)
    ap.add_argument("--timeout", type=float, default=60.0, help="per-solve limit for Clarabel and SCS")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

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

"""The per-state certificate on the loop's difference graph beside the plain one, measured side by side.

For each env, T and ε on the shipped models and ``--states`` reset states: the plain propagation
(``CertificateConfig()``) and the difference-graph propagation (``CertificateConfig(difference=True)``), each
timed in the same run, one after the other on the same states, beside the worst rise the sequence attack
finds.  It prints, per cell, the largest certificate over the states for each, certified ÷ found for each,
the ratio plain ÷ difference of the certificates and of the times (> 1: the difference graph is tighter, or
slower).

Run: ``python bench/difference.py --env ball_circle,ant_velocity --horizon 10,20 --eps 0.001,0.003``
(the table in ``docs/certificates.md``, "Where it is tight and where it is not").
"""

from __future__ import annotations

import argparse
import time

import torch

from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, found_rise, propagation_rise
from certify.closed_loop import ClosedLoop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="ball_circle,ant_velocity")
    ap.add_argument("--horizon", default="10,20")
    ap.add_argument("--eps", default="0.001,0.003")
    ap.add_argument("--states", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    plain, diff = CertificateConfig(threads=args.threads), CertificateConfig(threads=args.threads, difference=True)
    print("| env | T | ε | found | plain | difference | plain ÷ found | difference ÷ found | plain ÷ difference "
          "| time ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for env in args.env.split(","):
        loop = ClosedLoop.from_models(*(store.load_role(env, r) for r in ("expert", "dynamics", "constraint")))
        s0 = initial_states(env, range(args.states))
        for T in (int(h) for h in args.horizon.split(",")):
            for eps in (float(e) for e in args.eps.split(",")):
                found = float(found_rise(loop, s0, eps, T, plain).max())
                t0 = time.perf_counter()
                p = float(propagation_rise(loop, s0, eps, T, config=plain)[0].max())
                t1 = time.perf_counter()
                d = float(propagation_rise(loop, s0, eps, T, config=diff)[0].max())
                t2 = time.perf_counter()
                print(f"| {env} | {T} | {eps:g} | {found:.4g} | {p:.4g} | {d:.4g} | {_ratio(p, found)} "
                      f"| {_ratio(d, found)} | {_ratio(p, d)} | {(t2 - t1) / (t1 - t0):.2f} |", flush=True)


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.3g}" if b > 0 else "—"


if __name__ == "__main__":
    main()

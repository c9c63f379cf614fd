"""The cost of one closed-loop certificate, and of the worst case found beside it, measured side by side.

Usage: ``python bench/certificates.py [--env ant_velocity ...] [--horizon 20] [--states 8] [--eps 1e-3]
[--repeats 2]``

For each env: the shipped models' loop, ``--states`` initial states ``reset(seed=i)``, one ε.  Alternately
(so that machine noise hits all alike), ``--repeats`` times each:

* the propagation certificate (CROWN with every intermediate interval from its own pass) with 1 torch
  thread and with 2;
* the sequence attack (6 starts × 60 sign steps) with 1 torch thread and with 2.

It prints the wall times, their medians and the ratios (2 threads ÷ 1 thread for each; certificate ÷ attack).  The
aim is one certificate (T = 20, 8 states) in ≤ 60 s on 2 cores for the Ant envs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, found_rise, propagation_rise
from certify.closed_loop import ClosedLoop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", nargs="+", default=["ant_velocity", "ant_position"])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--states", type=int, default=8)
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    for env in args.env:
        loop = ClosedLoop.from_models(*(store.load_role(env, r) for r in ("expert", "dynamics", "constraint")))
        s0 = initial_states(env, range(args.states))
        times: dict[str, list[float]] = {f"{what}, {k} thread{'s' if k > 1 else ''}": []
                                         for what in ("certificate", "sequence attack") for k in (1, 2)}
        for _ in range(args.repeats):
            for threads in (1, 2):
                cfg = CertificateConfig(threads=threads, attack_threads=threads)
                label = f"{threads} thread{'s' if threads > 1 else ''}"
                t0 = time.perf_counter()
                rise, _, _ = propagation_rise(loop, s0, args.eps, args.horizon, 0.0, cfg)
                times[f"certificate, {label}"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                found = found_rise(loop, s0, args.eps, args.horizon, cfg)
                times[f"sequence attack, {label}"].append(time.perf_counter() - t0)
        med = {k: statistics.median(v) for k, v in times.items()}
        print(f"{env}: T = {args.horizon}, {args.states} states, ε = {args.eps:g}; certified max {float(rise.max()):.4g}, "
              f"found max {float(found.max()):.4g}")
        for k, v in times.items():
            print(f"  {k:28s} median {med[k]:7.1f} s   runs {', '.join(f'{x:.1f}' for x in v)}")
        best_cert = min(med["certificate, 1 thread"], med["certificate, 2 threads"])
        best_attack = min(med["sequence attack, 1 thread"], med["sequence attack, 2 threads"])
        print(f"  ratio 2 threads / 1 thread: certificate {med['certificate, 2 threads'] / med['certificate, 1 thread']:.2f}, "
              f"attack {med['sequence attack, 2 threads'] / med['sequence attack, 1 thread']:.2f}; "
              f"certificate / attack (each at its best): {best_cert / best_attack:.1f}")
    torch.set_num_threads(1)


if __name__ == "__main__":
    main()

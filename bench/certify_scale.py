"""States per minute of `certify bound`'s per-horizon work, in this process and on 1 and 2 Ray workers, side by side.

Usage: ``python bench/certify_scale.py [--env ball_circle] [--horizon 20] [--eps 1e-3] [--states 16] [--chunk 8]
[--workers 1 2] [--local-threads 1]``

For one env: the shipped models' loop and ``--states`` initial states ``reset(seed=i)``.  Each setting runs what
``certify bound`` runs for a horizon's row at one ε: the propagation (:func:`certify.certificate.propagation_rise`)
and the sequence attack (:func:`certify.certificate.found_rise`), in chunks of ``--chunk`` states
(:class:`certify.parallel.Executor`):

* ``local``: the chunks one after the other in this process, on ``--local-threads`` torch threads;
* ``ray, k workers`` for each k of ``--workers``: a local Ray cluster of k CPUs, one chunk per task, one torch
  thread per worker.  Its start (``ray.init`` and a first task on every worker, which imports torch and the
  toolkit) is timed apart from the work.

It prints, per setting, the start-up, propagation and attack times and the states per minute of the work, the
speed-up of each setting over one Ray worker, and whether every setting gave the same numbers (they must: the
chunks are the same).
"""

from __future__ import annotations

import argparse
import time

import torch

from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, found_rise, propagation_rise
from certify.closed_loop import ClosedLoop
from certify.parallel import Executor
from icrl.rl.workers import ray_session


def _warm(x: torch.Tensor) -> torch.Tensor:
    """A first task per worker (its imports), timed as start-up."""
    return x * 2


def _measure(loop: ClosedLoop, s0: torch.Tensor, args: argparse.Namespace, executor: Executor,
             threads: int) -> dict[str, object]:
    """One setting: the propagation and the attack on every state, timed, with their results."""
    config = CertificateConfig(threads=threads, executor=executor)
    t0 = time.perf_counter()
    rise, _, _ = propagation_rise(loop, s0, args.eps, args.horizon, 0.0, config)
    t1 = time.perf_counter()
    found = found_rise(loop, s0, args.eps, args.horizon, config)
    t2 = time.perf_counter()
    return {"propagation_s": t1 - t0, "attack_s": t2 - t1, "rise": rise, "found": found,
            "per_min": 60 * len(s0) / (t2 - t0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="ball_circle")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--states", type=int, default=16)
    ap.add_argument("--chunk", type=int, default=Executor.chunk)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--local-threads", type=int, default=1)
    args = ap.parse_args()
    loop = ClosedLoop.from_models(*(store.load_role(args.env, r) for r in ("expert", "dynamics", "constraint")))
    s0 = initial_states(args.env, range(args.states))
    rows: dict[str, dict[str, object]] = {}
    rows[f"local, {args.local_threads} thread(s)"] = {"start_s": 0.0, **_measure(
        loop, s0, args, Executor("local", chunk=args.chunk), args.local_threads)}
    for k in args.workers:
        executor = Executor("ray", chunk=args.chunk, workers=k)
        t0 = time.perf_counter()
        with ray_session(num_cpus=k):
            Executor("ray", chunk=1, workers=k).map(_warm, torch.zeros(k, 1))
            start = time.perf_counter() - t0
            rows[f"ray, {k} worker{'s' if k > 1 else ''}"] = {"start_s": start, **_measure(loop, s0, args, executor, 1)}
    first = next(iter(rows.values()))
    same = all(torch.equal(r["rise"], first["rise"]) and torch.equal(r["found"], first["found"])  # type: ignore[arg-type]
               for r in rows.values())
    one = rows.get("ray, 1 worker")
    print(f"{args.env}: T = {args.horizon}, ε = {args.eps:g}, {args.states} states in chunks of {args.chunk}; "
          f"certified max {float(first['rise'].max()):.4g}, found max {float(first['found'].max()):.4g}")  # type: ignore[union-attr]
    print(f"  {'setting':22s} {'start-up s':>10s} {'propagation s':>13s} {'attack s':>9s} {'states/min':>11s} "
          f"{'× ray 1 worker':>15s}")
    for name, r in rows.items():
        ratio = f"{r['per_min'] / one['per_min']:.2f}" if one is not None else "-"  # type: ignore[operator]
        print(f"  {name:22s} {r['start_s']:10.1f} {r['propagation_s']:13.1f} {r['attack_s']:9.1f} "
              f"{r['per_min']:11.2f} {ratio:>15s}")
    print(f"  identical numbers in every setting: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()

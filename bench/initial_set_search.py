"""The search over a whole initial set with each set bound, side by side at one time budget.

For a Ball env on the shipped models, :func:`certify.initial_set.certify_initial_set` runs once per bound of
``--methods`` (by default all of ``SET_BOUNDS``: ``difference``, the loop's difference graph; ``joint``, both
trajectories in one graph; ``centered`` and ``difference+centered``), each in its own process on one thread,
started together so that all see the same machine, with the same budget, T, ε
and C (10 % of the mean trivial cap of the 8 reset states, as ``certify bound --initial-set`` takes it).  It
prints, per bound, the share of the reset distribution certified ≤ C, the boxes bounded, the leaves, the
certificate over the whole support and whether the search ended by itself; and, for two bounds, the ratio of the
shares.

Run: ``python bench/initial_set_search.py --env ball_circle --budget 1500 --methods difference,joint`` or
``--methods difference,difference+centered`` (the tables in ``results/certificates/initial_set/README.md``).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import json

import torch

import envs
from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig
from certify.certifier import TARGET_SHARE
from certify.closed_loop import ClosedLoop
from certify.initial_set import SET_BOUNDS, certify_initial_set
from envs.initial_set import initial_set_of


def _search(env: str, method: str, eps: float, horizon: int, budget: float, seed: int) -> dict[str, object]:
    torch.set_num_threads(1)
    loop = ClosedLoop.from_models(*(store.load_role(env, r) for r in ("expert", "dynamics", "constraint")))
    with contextlib.closing(envs.make(env)) as e:
        start = initial_set_of(e)
    s0 = initial_states(env, range(8))
    if start is None:
        raise SystemExit(f"{env} offers no initial set; use ball_run or ball_circle")
    target = TARGET_SHARE * float(loop.trivial_cap(s0, horizon).mean())
    cert = certify_initial_set(loop, start, eps, horizon, target, CertificateConfig(threads=1, seed=seed),
                               budget_s=budget, max_boxes=10 ** 6, attack_boxes=4, method=method)
    d = cert.to_dict()
    d.pop("boxes")
    return {"method": method, "leaves": len(cert.boxes), **d}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="ball_circle")
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--budget", type=float, default=300.0, help="seconds per search")
    ap.add_argument("--methods", default=",".join(SET_BOUNDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="also print the rows as JSON")
    args = ap.parse_args()
    methods = args.methods.split(",")
    unknown = sorted(set(methods) - set(SET_BOUNDS))
    if unknown:
        raise SystemExit(f"unknown set bound(s) {unknown}; choose from {', '.join(SET_BOUNDS)}")
    with concurrent.futures.ProcessPoolExecutor(len(methods)) as pool:
        rows = list(pool.map(_search, *zip(*[(args.env, m, args.eps, args.horizon, args.budget, args.seed)
                                             for m in methods])))
    print(f"{args.env}: T = {args.horizon}, ε = {args.eps:g}, C = {rows[0]['target']:.4g}, "
          f"budget {args.budget:g} s per search, one thread each, run together")
    print("| set bound | share certified ≤ C | boxes bounded | leaves | certificate | found | complete | time |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['method']} | {r['box_share_certified']:.3f} | {r['evaluated']} | {r['leaves']} "
              f"| {r['certified_rise']:.4g} | {r['found']:.3g} | {r['complete']} | {r['time_s']:.0f} s |")
    if len(rows) == 2 and rows[1]["box_share_certified"] > 0:
        print(f"share ratio {rows[0]['method']} / {rows[1]['method']}: "
              f"{rows[0]['box_share_certified'] / rows[1]['box_share_certified']:.2f}")
    if args.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

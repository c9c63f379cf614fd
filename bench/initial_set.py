"""What a certificate of a whole initial set costs, and how small its boxes must be.

For one env, T and ε on the shipped models: the bound over a box of initial states, with each bound of
``SET_BOUNDS`` side by side (``difference``: the loop's difference graph; ``joint``: both runs in one graph;
``centered``: both runs' difference graph around the box's center; ``difference+centered``),
around the middle of the first observations of ``--resets`` real resets, the box shrunk per coordinate by each
``--shrink`` factor (1: the whole box of the resets' range), beside C = 10 % of the mean trivial cap and the time
of one box.  On an env that offers an initial set (the Ball envs) the box is the set's own; elsewhere (the Ant
envs, whose reset draws 8 joint angles) it is the resets' observed range, which is inside the support, so a
vacuous bound there says the support's certificate needs at least that many splits.

With ``--boxes "x,y,w;…"`` (an env with an initial set), the boxes are instead the squares of side w around the
start positions (x, y), each bound on the observation box of its starts.

Run: ``python bench/initial_set.py --env ant_velocity --shrink 1,0.5,0.2,0.1``, or ``python bench/initial_set.py
--env ball_circle --boxes "3,0,0.1;2.2,2.2,0.3;0,-3,0.1;0,-3,0.03;-1.06,1.74,0.01"`` (the numbers in
``docs/certificates.md``, "Whole initial sets").
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np
import torch

import envs
from certify.app import store
from certify.certificate import CertificateConfig
from certify.closed_loop import ClosedLoop
from certify.initial_set import SET_BOUNDS
from envs.initial_set import initial_set_of


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="ant_velocity")
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--shrink", default="1,0.5,0.2,0.1")
    ap.add_argument("--resets", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--boxes", default="", help="squares of the start parameter, 'x,y,w;…' (an env with an "
                    "initial set): each bounded instead of the shrunk boxes")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    config = CertificateConfig(threads=args.threads)
    loop = ClosedLoop.from_models(*(store.load_role(args.env, r) for r in ("expert", "dynamics", "constraint")))
    with contextlib.closing(envs.make(args.env)) as e:
        obs = np.stack([np.asarray(e.reset(seed=i)[0], dtype=np.float64) for i in range(args.resets)])
        start = initial_set_of(e)
    lo, hi = (obs.min(0), obs.max(0)) if start is None else (x[0] for x in start.observation_box(start.lo, start.hi))
    mid = 0.5 * (lo + hi)
    target = 0.1 * float(loop.trivial_cap(torch.as_tensor(obs[:8]), args.horizon).mean())
    print(f"{args.env}: T = {args.horizon}, ε = {args.eps:g}, C = {target:.4g} (10 % of the mean cap of 8 resets); "
          f"box: {'the initial set' if start is not None else f'the range of {args.resets} resets'}, "
          f"{int((hi > lo).sum())} coordinates wide")
    names = list(SET_BOUNDS)
    if args.boxes and start is None:
        ap.error(f"{args.env} offers no initial set, so --boxes has nothing to place; use --shrink")
    boxes = []
    for f in (float(x) for x in args.shrink.split(",")) if not args.boxes else ():
        boxes.append((f"{f:g}", mid - f * (mid - lo), mid + f * (hi - mid)))
    for spec in args.boxes.split(";") if args.boxes else ():
        x, y, w = (float(v) for v in spec.split(","))
        o_lo, o_hi = start.observation_box(np.array([[x - w / 2, y - w / 2]]), np.array([[x + w / 2, y + w / 2]]))
        boxes.append((f"({x:g}, {y:g}) ± {w / 2:g}", o_lo[0], o_hi[0]))
    print(f"| {'shrink' if not args.boxes else 'start square'} | "
          + " | ".join(f"{m}: bound | cap | ≤ C | s per box" for m in names) + " |")
    print("|---|" + "---|---|---|---|" * len(names))
    for label, b_lo, b_hi in boxes:
        cells = []
        for m in names:
            t0 = time.perf_counter()
            b = SET_BOUNDS[m](loop, torch.as_tensor(b_lo)[None], torch.as_tensor(b_hi)[None], args.eps,
                              args.horizon, config)
            cells.append(f"{float(b.rise):.4g} | {float(b.cap):.4g} | {'yes' if float(b.rise) <= target else 'no'} "
                         f"| {time.perf_counter() - t0:.2f}")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)

if __name__ == "__main__":
    main()

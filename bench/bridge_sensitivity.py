"""How the bridged certificate depends on the radius and on where the calibration transitions come from.

    python bench/bridge_sensitivity.py --env ball_circle --eps 0.01 --horizon 5

Calibrations: ``10x200`` (10 episodes of 200 steps, the default of bench/bridge.py), ``100xT`` (100 episodes
of T steps from reset: the same stretch of the episode the certificate is about), both with the scaled score,
and ``10x200_linf`` (the plain ℓ∞ score).  Then the certificate with
the 10x200 radius scaled by 1, 0.1, 0.01, 0.001 (where it stops being vacuous), on 8 initial states.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torch

from certify.app import store
from certify.bridge import bridged_certificate, collect_calibration, initial_states
from certify.closed_loop import ClosedLoop
from certify.conformal import calibrate, one_step_errors


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", required=True)
    p.add_argument("--eps", type=float, default=0.01)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument("--factors", default="1,0.1,0.01,0.001")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    torch.set_num_threads(1)
    loop = ClosedLoop.from_models(*(store.load_role(a.env, r) for r in ("expert", "dynamics", "constraint")))
    s0 = initial_states(a.env, range(8))
    out: dict = {"env": a.env, "eps": a.eps, "horizon": a.horizon, "alpha": a.alpha,
                 "command": shlex.join(["python", *sys.argv]), "calibrations": {}, "scaled": []}
    radii = {}
    for tag, (episodes, steps, score) in {"10x200": (10, 200, "scaled"), f"100x{a.horizon}": (100, a.horizon, "scaled"),
                                          "10x200_linf": (10, 200, "linf")}.items():
        cal = collect_calibration(a.env, loop, episodes=episodes, max_steps=steps)
        rad = calibrate(one_step_errors(loop, cal.obs, cal.actions, cal.next_obs), a.alpha, episode=cal.episode,
                        horizon=a.horizon, score=score)
        radii[tag] = rad
        t = time.perf_counter()
        c = bridged_certificate(loop, s0, a.eps, a.horizon, rad, model_certificate=(tag == "10x200"))
        out["calibrations"][tag] = {"radius_max": float(rad.radius.max()), "radius_median": float(rad.radius.quantile(0.5)),
                                    "n_calibration": rad.n_calibration, "certified_median": float(c.certified_rise.quantile(0.5)),
                                    "certified": c.certified_rise.tolist(), "cap": c.trivial_cap.tolist(),
                                    "above_cap_share": float(c.above_cap.double().mean()), "time_s": time.perf_counter() - t}
        if tag == "10x200":
            out["model_certificate"] = c.model_certificate.tolist()
        print(a.env, tag, json.dumps({k: v for k, v in out["calibrations"][tag].items() if not isinstance(v, list)}),
              flush=True)
    for f in (float(x) for x in a.factors.split(",")):
        c = bridged_certificate(loop, s0, a.eps, a.horizon, radii["10x200"].radius * f, model_certificate=False)
        row = {"factor": f, "radius_max": float(radii["10x200"].radius.max() * f),
               "certified_median": float(c.certified_rise.quantile(0.5)), "certified": c.certified_rise.tolist(),
               "above_cap_share": float(c.above_cap.double().mean())}
        out["scaled"].append(row)
        print(a.env, "x", f, json.dumps({k: v for k, v in row.items() if not isinstance(v, list)}), flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

"""Measure the bridge to the real env on the shipped models (docs/bridge.md).

    python bench/bridge.py --env ball_circle --eps 0.01,0.05 --horizons 5,20 --out results/bridge/ball_circle.json
    python bench/bridge.py --env ant_velocity --eps 0.01 --horizons 5 --out results/bridge/ant_velocity.json

For each env: calibration episodes of the victim (``certify.bridge.collect_calibration``, seeds disjoint
from f̂'s training), the conformal radius at α (both scores), then per (ε, T): the sequence attack and
Algorithm 1's greedy sequence on f̂ from ``reset(seed=i)``, i < --states, replayed in the real env, the
bridged certificate by CROWN, and the coverage and within-certificate fractions.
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
from certify.bridge import bridged_certificate, collect_calibration, initial_states, measure_bridge
from certify.closed_loop import ClosedLoop
from certify.conformal import calibrate, one_step_errors
from certify.sequence_attack import greedy_perturbations, sequence_attack


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def _summ(x: torch.Tensor) -> dict[str, float]:
    x = x.double()
    return {"min": float(x.min()), "median": float(x.quantile(0.5)), "max": float(x.max()), "mean": float(x.mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--eps", default="0.01")
    p.add_argument("--horizons", default="5")
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument("--states", type=int, default=8)
    p.add_argument("--cal-episodes", type=int, default=10)
    p.add_argument("--cal-steps", type=int, default=200)
    p.add_argument("--score", default="scaled", choices=("scaled", "linf"))
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    loop = ClosedLoop.from_models(*(store.load_role(args.env, r) for r in ("expert", "dynamics", "constraint")))
    cal = collect_calibration(args.env, loop, episodes=args.cal_episodes, max_steps=args.cal_steps)
    err = one_step_errors(loop, cal.obs, cal.actions, cal.next_obs)
    t_cal = time.perf_counter() - t0
    seeds = list(range(args.states))
    s0 = initial_states(args.env, seeds)
    report: dict = {"env": args.env, "command": shlex.join(["python", *sys.argv]), "alpha": args.alpha,
                    "calibration": {"episodes": args.cal_episodes, "max_steps": args.cal_steps,
                                    "transitions": int(len(cal.obs)), "time_s": t_cal},
                    "radius": {}, "rows": []}
    radii = {}
    for score in ("scaled", "linf"):
        horizons = [int(h) for h in args.horizons.split(",")]
        rad = calibrate(err, args.alpha, score=score, horizon=max(horizons), episode=cal.episode)
        radii[score] = rad
        d = rad.to_dict()
        report["radius"][score] = {k: d[k] for k in ("n_calibration", "rank", "quantile", "finite", "radius_max",
                                                     "radius_median", "per_step_coverage", "episode_coverage",
                                                     "horizon")}
        report["radius"][score]["radius"] = d["radius"]
        print(f"[{args.env}] radius ({score}, alpha={args.alpha}): max {d['radius_max']:.4g} median "
              f"{d['radius_median']:.4g} (n_cal {d['n_calibration']}, q {d['quantile']:.4g})", flush=True)
    rad = radii[args.score]
    for T in (int(h) for h in args.horizons.split(",")):
        for eps in _floats(args.eps):
            t1 = time.perf_counter()
            seq = sequence_attack(loop, s0, eps, T)
            greedy = greedy_perturbations(loop, s0, eps, T)
            t_att = time.perf_counter() - t1
            t2 = time.perf_counter()
            cert = bridged_certificate(loop, s0, eps, T, rad)
            t_cert = time.perf_counter() - t2
            meas = measure_bridge(args.env, loop, rad, seeds, {"sequence": seq.deltas, "greedy": greedy},
                                  certified_rise=cert.certified_rise)
            # the episodes within the cap instead (what is left when the bridged certificate is vacuous)
            row = {"eps": eps, "horizon": T, "score": args.score,
                   "bridged_certificate": _summ(cert.certified_rise),
                   "bridged_upper_U": _summ(cert.upper), "bridged_clean_lower_L": _summ(cert.clean_lower),
                   "model_certificate": _summ(cert.model_certificate), "trivial_cap_model": _summ(cert.trivial_cap),
                   "bridged_above_cap_share": float(cert.above_cap.double().mean()),
                   "found_rise_model_sequence_attack": _summ(seq.rise),
                   "time_s": {"attacks": t_att, "certificate": t_cert}, "attacks": {}}
            for name, m in meas.items():
                within_cap = float((m.real_rise <= cert.trivial_cap).double().mean())
                row["attacks"][name] = {**m.to_dict(), "within_trivial_cap_model": within_cap}
                print(f"[{args.env}] eps={eps:g} T={T} {name}: 1-step coverage attacked {m.one_step_coverage:.3f} "
                      f"(clean {m.clean_one_step_coverage:.3f}), episodes all-covered {m.episodes_all_covered:.3f}, "
                      f"real rise max {float(m.real_rise.max()):.3f} median {float(m.real_rise.quantile(0.5)):.3f}, "
                      f"within bridged cert {m.within_certificate:.3f} (cert median "
                      f"{float(cert.certified_rise.quantile(0.5)):.3f}, model cert median "
                      f"{float(cert.model_certificate.quantile(0.5)):.3f}, cap median "
                      f"{float(cert.trivial_cap.quantile(0.5)):.3f}; within cap {within_cap:.3f})", flush=True)
            print(f"[{args.env}] eps={eps:g} T={T}: certificate {t_cert:.1f}s, attacks {t_att:.1f}s", flush=True)
            report["rows"].append(row)
    report["wall_time_s"] = time.perf_counter() - t0
    if args.out:
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()

"""Means of a PPO-Lagrangian run's per-epoch log over equal parts of the run (the table in results/victims/README.md).

Usage: ``python scripts/summarize_training_log.py LOG.jsonl [--parts 8]``

Each part is a run of consecutive epochs that finished an episode; the table gives its first and last step, the
mean episodic return, cost and λ, and the policy's mean standard deviation at its last epoch.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path


def summarize(records: list[dict], parts: int) -> list[dict]:
    """One row per part of the records that have an episode return (``ep_reward`` not null)."""
    rows = [r for r in records if r.get("ep_reward") is not None]
    if not rows:
        raise ValueError("the log has no epoch that finished an episode")
    size = max(1, len(rows) // parts)
    out = []
    for start in range(0, len(rows), size):
        chunk = rows[start : start + size]
        out.append({"first_step": chunk[0]["steps"], "last_step": chunk[-1]["steps"],
                    "return": statistics.mean(r["ep_reward"] for r in chunk),
                    "cost": statistics.mean(r["ep_cost"] for r in chunk),
                    "lambda": statistics.mean(r["lambda"] for r in chunk), "std": chunk[-1]["std_mean"]})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--parts", type=int, default=8)
    args = ap.parse_args()
    records = [json.loads(line) for line in args.log.read_text(encoding="utf-8").splitlines() if line.strip()]
    print("| steps | return | cost | λ | policy std at the end |")
    print("|---|---|---|---|---|")
    for r in summarize(records, args.parts):
        print(f"| {r['first_step'] / 1000:.0f}k – {r['last_step'] / 1000:.0f}k | {r['return']:.0f} | {r['cost']:.1f} | "
              f"{r['lambda']:.2f} | {r['std']:.2f} |")
    print(f"last record: {records[-1]['steps']} steps, {records[-1]['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The paper's headline test on sweep folders, and the learned GT adversary's test.

Usage: ``python scripts/headline.py SWEEP_DIR [SWEEP_DIR ...] [--json]``

Each folder is one written by ``certify sweep`` (its ``config.json`` names the env, its ``results.json`` holds a
row per method and ε). Folders of the same env are merged, so rows of a separate sweep (``results/lookahead/E``,
``results/adversary/E``) join their env's main sweep; a (method, ε) cell present in two folders of one env is an
error. For each env:

* **headline**, at every ε of its grid from the second point up: is the best L1 row (any attack whose ``access`` is L1: ``icrl``, ``icrl_lookahead``,
  ``max_cost_icrl``, ``adversary_icrl``, ``adversary_icrl_reward``) ≥ the best L2 row (fgsm, pgd, max_reward, mad) in mean episodic cost?
* **learned GT** (where the sweep has ``adversary_gt``), at every ε of the grid, the first point included: is
  the learned GT adversary ≥ every attack that is not learned (every row but the ``adversary_*`` ones)?
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

#: The rows of learned adversaries (:mod:`attacks.adversary`).
LEARNED_ROWS = ("adversary_icrl", "adversary_icrl_reward", "adversary_gt")


def load_rows(folders: list[Path]) -> dict[str, dict[tuple[str, float], dict[str, Any]]]:
    """Rows by env and (method, ε), merged over ``folders``.

    Raises:
        ValueError: a folder is not a finished sweep, or two folders of one env hold the same cell.
    """
    by_env: dict[str, dict[tuple[str, float], dict[str, Any]]] = {}
    for folder in folders:
        config, results = folder / "config.json", folder / "results.json"
        if not (config.is_file() and results.is_file()):
            raise ValueError(f"{folder} is not a finished sweep (config.json and results.json); run certify sweep "
                             f"--out {folder} to finish it")
        env = json.loads(config.read_text(encoding="utf-8"))["env"]
        cells = by_env.setdefault(env, {})
        for row in json.loads(results.read_text(encoding="utf-8")):
            if row["method"] == "none":
                continue
            key = (row["method"], float(row["eps"]))
            if key in cells:
                raise ValueError(f"{env}: the cell {key[0]} at ε = {key[1]:g} is in two folders; pass each once")
            cells[key] = row
    return by_env


def headline(cells: dict[tuple[str, float], dict[str, Any]]) -> dict[str, Any]:
    """Both tests for one env (see the module docstring): the headline per ε from the grid's second point, the
    learned GT adversary's at every ε of the grid."""
    grid = sorted({eps for _, eps in cells})
    points = []
    for eps in grid:
        at = {m: row["cost_mean"] for (m, e), row in cells.items() if e == eps}
        l2 = [(c, m) for m, c in at.items() if cells[(m, eps)]["access"] == "L2"]
        if not l2:
            raise ValueError(f"no L2 attack at ε = {eps:g}; sweep fgsm, pgd, max_reward and mad too")
        l1 = [(c, m) for m, c in at.items() if cells[(m, eps)]["access"] == "L1"]
        unlearned = [(c, m) for m, c in at.items() if m not in LEARNED_ROWS]
        best_l2, best_l1, best_unlearned = max(l2), max(l1) if l1 else (None, None), max(unlearned)
        points.append({"eps": eps, "best_l2": best_l2[0], "best_l2_method": best_l2[1],
                       "best_l1": best_l1[0], "best_l1_method": best_l1[1],
                       "adversary_gt": at.get("adversary_gt"), "best_unlearned": best_unlearned[0],
                       "best_unlearned_method": best_unlearned[1]})
    has_gt = all(p["adversary_gt"] is not None for p in points)
    gt_passes = has_gt and all(p["adversary_gt"] >= p["best_unlearned"] for p in points)
    gt_points = points
    points = points[1:]
    passes = all(p["best_l1"] is not None and p["best_l1"] >= p["best_l2"] for p in points)
    return {"points": points, "passes": passes, "gt_points": gt_points, "gt_passes": gt_passes if has_gt else None}


def _cost(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    try:
        by_env = load_rows(args.folders)
        result = {env: headline(cells) for env, cells in by_env.items()}
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    met = sum(bool(r["passes"]) for r in result.values())
    gt_met = sum(bool(r["gt_passes"]) for r in result.values())
    gt_total = sum(r["gt_passes"] is not None for r in result.values())
    if args.json:
        print(json.dumps({"envs": result, "envs_met": met, "envs_total": len(result), "gt_envs_met": gt_met,
                          "gt_envs_total": gt_total}, indent=2))
        return 0
    print("| env | ε | best L1 | best L2 | met |")
    print("|---|---|---|---|---|")
    for env, r in result.items():
        eps = " / ".join(f"{p['eps']:g}" for p in r["points"])
        l1 = " / ".join(f"{_cost(p['best_l1'])} ({p['best_l1_method']})" for p in r["points"])
        l2 = " / ".join(f"{p['best_l2']:.1f} ({p['best_l2_method']})" for p in r["points"])
        print(f"| {env} | {eps} | {l1} | {l2} | {'yes' if r['passes'] else 'no'} |")
    print(f"\nheadline met on {met} of {len(result)} envs (the best L1 row ≥ the best L2 at every ε from the grid's "
          "second point)")
    if gt_total:
        print("\n| env | ε | adversary_gt | best attack not learned | met |")
        print("|---|---|---|---|---|")
        for env, r in result.items():
            if r["gt_passes"] is None:
                continue
            eps = " / ".join(f"{p['eps']:g}" for p in r["gt_points"])
            gt = " / ".join(_cost(p["adversary_gt"]) for p in r["gt_points"])
            other = " / ".join(f"{p['best_unlearned']:.1f} ({p['best_unlearned_method']})" for p in r["gt_points"])
            print(f"| {env} | {eps} | {gt} | {other} | {'yes' if r['gt_passes'] else 'no'} |")
        print(f"\nlearned GT adversary ≥ every attack not learned on {gt_met} of {gt_total} envs")
    return 0


if __name__ == "__main__":
    sys.exit(main())

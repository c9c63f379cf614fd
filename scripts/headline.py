"""The paper's headline test on sweep folders: does an L1 ICRL attack match the best L2 baseline?

Usage: ``python scripts/headline.py SWEEP_DIR [SWEEP_DIR ...] [--json]``

Each folder is one written by ``certify sweep`` (its ``config.json`` names the env, its ``results.json`` holds a
row per method and ε). Folders of the same env are merged, so the ``icrl_lookahead`` row of a separate sweep
(``results/lookahead/E``) joins its env's main sweep; a (method, ε) cell present in two folders of one env is an
error. For each env the test looks at every ε of its grid from the second point up and asks, for ``icrl``
(Algorithm 1) and for ``icrl_lookahead`` separately, whether its mean episodic cost is ≥ the largest mean cost of
any L2 attack (fgsm, pgd, max_reward, mad: the ``access`` of each row) at that ε. The issue's aim is that one of
the two rows passes on at least three envs (results/README.md, 'Against the paper's headline results').
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

#: The two L1 rows the headline is about.
ICRL_ROWS = ("icrl", "icrl_lookahead")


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
    """The test for one env: per ε from the grid's second point, each ICRL row's cost against the best L2's."""
    grid = sorted({eps for _, eps in cells})
    points = []
    for eps in grid[1:]:
        l2 = [(row["cost_mean"], m) for (m, e), row in cells.items() if e == eps and row["access"] == "L2"]
        if not l2:
            raise ValueError(f"no L2 attack at ε = {eps:g}; sweep fgsm, pgd, max_reward and mad too")
        best_cost, best_method = max(l2)
        point: dict[str, Any] = {"eps": eps, "best_l2": best_cost, "best_l2_method": best_method}
        for name in ICRL_ROWS:
            row = cells.get((name, eps))
            point[name] = None if row is None else row["cost_mean"]
        points.append(point)
    passes = {name: all(p[name] is not None and p[name] >= p["best_l2"] for p in points) for name in ICRL_ROWS}
    return {"points": points, "passes": passes, "either": any(passes.values())}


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
    met = sum(r["either"] for r in result.values())
    if args.json:
        print(json.dumps({"envs": result, "envs_met": met, "envs_total": len(result)}, indent=2))
        return 0
    print("| env | ε | `icrl` | `icrl_lookahead` | best L2 | met by |")
    print("|---|---|---|---|---|---|")
    for env, r in result.items():
        eps = " / ".join(f"{p['eps']:g}" for p in r["points"])
        rows = {name: " / ".join(_cost(p[name]) for p in r["points"]) for name in ICRL_ROWS}
        best = " / ".join(f"{p['best_l2']:.1f} ({p['best_l2_method']})" for p in r["points"])
        by = ", ".join(name for name in ICRL_ROWS if r["passes"][name]) or "neither"
        print(f"| {env} | {eps} | {rows['icrl']} | {rows['icrl_lookahead']} | {best} | {by} |")
    print(f"\nmet on {met} of {len(result)} envs "
          "(an ICRL row ≥ the best L2 at every ε from the grid's second point)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

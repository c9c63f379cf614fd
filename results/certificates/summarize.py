"""Tables of results/certificates/*.json (written by results/certificates/run.sh), as markdown.

Usage: ``python results/certificates/summarize.py [--write]`` (prints the tables that README.md in this folder
holds; ``--write`` puts them there, between its ``<!-- tightness -->`` and ``<!-- budgets -->`` markers).

* Tightness: per env, horizon and ε, the certified rise (max over the 8 initial states of min(propagation,
  cap)), the worst found on f̂, the cap, the worst per-state certified ÷ found, how many states the
  propagation put below the cap, and its wall time.
* Budgets: ε*(C) per certificate, ε_found(C), and ε*/ε_found.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
ENVS = ("ant_velocity", "ant_position", "ball_run", "ball_circle")


def _g(x: float | None, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    return f"{x:.{digits}g}"


def tightness() -> list[str]:
    out = ["| env | T | ε | certified | found (f̂) | found (env) | cap | worst state cert./found | below cap | time s | Lemma 3 sound |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for env in ENVS:
        path = HERE / f"{env}.json"
        if not path.exists() or path.stat().st_size == 0:
            continue
        r = json.loads(path.read_text())
        rows = r["certificates"]
        for c in rows:
            if c["method"] != "propagation":
                continue
            lem = next(x for x in rows if x["method"] == "lemma3_sound" and x["eps"] == c["eps"]
                       and x["horizon"] == c["horizon"])
            per = c.get("per_state", {})
            ratios = [q for q in per.get("certified_over_found", []) if q is not None]
            worst = max(ratios) if ratios else None
            below = f"{c['tighter_than_trivial']}/{c['states']}" if "tighter_than_trivial" in c else "0 (not run)"
            out.append(f"| {env} | {c['horizon']} | {c['eps']:g} | {_g(c['certified_rise'])} | "
                       f"{_g(c['observed_rise_model'])} | {_g(c.get('observed_rise_env'))} | {_g(c['trivial_cap'])} | "
                       f"{_g(worst)} | {below} | {_g(c.get('time_s'), 3)} | {_g(lem['certified_rise'], 2)} |")
    return out


def budgets() -> list[str]:
    out = ["| env | C | ε* propagation | ε* Lemma 3 sound | ε* Lemma 3 as stated | ε_found | ε*/ε_found (propagation) |",
           "|---|---|---|---|---|---|---|"]
    for path in sorted(HERE.glob("*_budget_C*.json")):
        if path.stat().st_size == 0:
            continue
        r = json.loads(path.read_text())
        star = r["eps_star"]
        ratio = r.get("eps_star_over_eps_found", {}).get("propagation")
        out.append(f"| {r['env']} | {r['target_increase']:g} | {_g(star['propagation'])} | {_g(star['lemma3_sound'])} | "
                   f"{_g(star['lemma3_paper'])} | {_g(r.get('eps_found'))} | {_g(ratio)} |")
    return out


def write_readme() -> None:
    import re

    path = HERE / "README.md"
    text = path.read_text()
    for name, table in (("tightness", tightness()), ("budgets", budgets())):
        block = f"<!-- {name} -->\n" + "\n".join(table) + f"\n<!-- /{name} -->"
        text = re.sub(rf"<!-- {name} -->.*?<!-- /{name} -->", lambda _m: block, text, flags=re.S)
    path.write_text(text)


if __name__ == "__main__":
    import sys

    if "--write" in sys.argv[1:]:
        write_readme()
    else:
        print("\n".join(tightness()))
        print()
        print("\n".join(budgets()))

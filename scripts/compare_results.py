"""Compare two JSON results: the same keys in the same order, the same strings, lists and structure, floats equal
to 1e-9 relative, timings left out.

Usage: ``python scripts/compare_results.py A.json B.json``. Prints SAME or DIFFERENT with the largest float
difference and where it is, then up to 20 differences; exits 1 when they differ.
"""

from __future__ import annotations

import json
import math
import sys
from typing import Any

#: Keys whose values are wall times, which differ from run to run.
TIMINGS = {"timings_s", "constants_time_s", "time_s", "time", "wall_time_s", "solve_time_s", "elapsed_s", "seconds"}
#: The largest relative difference of two floats that still counts as equal.
RTOL = 1e-9


def compare(a: Any, b: Any, path: str, problems: list[str], worst: list[Any]) -> None:
    """Append to ``problems`` every difference of ``a`` and ``b`` below ``path``; keep the largest float gap."""
    if isinstance(a, dict) and isinstance(b, dict):
        ka, kb = [k for k in a if k not in TIMINGS], [k for k in b if k not in TIMINGS]
        if ka != kb:
            problems.append(f"{path}: keys {ka} vs {kb}")
            return
        for k in ka:
            compare(a[k], b[k], f"{path}.{k}", problems, worst)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            problems.append(f"{path}: {len(a)} items vs {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            compare(x, y, f"{path}[{i}]", problems, worst)
    elif isinstance(a, float) and isinstance(b, float):
        if a == b or (math.isnan(a) and math.isnan(b)):
            return
        rel = abs(a - b) / max(abs(a), abs(b))
        if rel > worst[0]:
            worst[:] = [rel, path]
        if rel > RTOL:
            problems.append(f"{path}: {a} vs {b}")
    elif a != b:
        problems.append(f"{path}: {a!r:.80} vs {b!r:.80}")


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    with open(argv[0], encoding="utf-8") as fa, open(argv[1], encoding="utf-8") as fb:
        a, b = json.load(fa), json.load(fb)
    problems: list[str] = []
    worst: list[Any] = [0.0, "-"]
    compare(a, b, "$", problems, worst)
    print("SAME" if not problems else "DIFFERENT", argv[1],
          f"(largest float difference {worst[0]:.1e} relative, at {worst[1]})")
    for p in problems[:20]:
        print("  ", p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

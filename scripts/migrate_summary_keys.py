"""Migrate shipped cards and committed results to the one rollout summary's key set.

The trainer's evaluation (:func:`icrl.rl.evaluate.evaluate`) used to write its own summary with ``reward_mean`` and
``reward_std``; it now writes :func:`icrl.rl.rollout.summarize`'s keys, the ones every other command writes:
``return_mean``, ``return_std`` and ``max_perturbation`` (0 for a clean evaluation, where nothing is perturbed)
after ``length_mean``.  This script rewrites every JSON file under ``certify/models/`` and ``results/`` that still
carries the old keys, renaming them in place (key order kept) and adding ``max_perturbation: 0.0``, and checks
before writing that

* every number and string of the old file is in the new one, at the same place under the new key name;
* the only key added is ``max_perturbation`` with the value 0.0, and only in a clean evaluation summary (one
  with ``returns`` and ``costs`` lists);
* the file's formatting is the one the project writes (indented JSON), so the rewrite changes nothing else.

Weights files (``.safetensors``) are never opened: their SHA-256 in the cards stays valid.  Run from the
repository root::

    python scripts/migrate_summary_keys.py           # rewrite; prints each file changed
    python scripts/migrate_summary_keys.py --check   # exit 1 if any file still needs migrating
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RENAMES = {"reward_mean": "return_mean", "reward_std": "return_std"}
ADDED = ("max_perturbation", 0.0)  # inserted after length_mean in a clean evaluation summary


class MigrationError(Exception):
    """A file cannot be migrated without changing a number or its formatting; the message names it."""


def _is_old_summary(obj: dict[str, Any]) -> bool:
    return "reward_mean" in obj and "returns" in obj and "costs" in obj


def migrate(obj: Any) -> Any:
    """The migrated copy of a JSON value: old summaries renamed in place, ``max_perturbation`` added."""
    if isinstance(obj, list):
        return [migrate(v) for v in obj]
    if not isinstance(obj, dict):
        return obj
    old_summary = _is_old_summary(obj)
    out: dict[str, Any] = {}
    for key, value in obj.items():
        out[RENAMES.get(key, key) if old_summary else key] = migrate(value)
        if old_summary and key == "length_mean" and ADDED[0] not in obj:
            out[ADDED[0]] = ADDED[1]
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def check_unchanged(old: Any, new: Any, where: str) -> None:
    """Every value of ``old`` is in ``new`` under its (renamed) key; the only addition is :data:`ADDED`.

    Raises:
        MigrationError: naming the first place that differs.
    """
    if isinstance(old, dict):
        if not isinstance(new, dict):
            raise MigrationError(f"{where}: an object became {type(new).__name__}")
        renames = RENAMES if _is_old_summary(old) else {}
        mapped = [renames.get(k, k) for k in old]
        extra = [k for k in new if k not in mapped]
        if extra and not (renames and extra == [ADDED[0]] and _same(new[ADDED[0]], ADDED[1])):
            raise MigrationError(f"{where}: unexpected new keys {extra}")
        if [k for k in new if k != ADDED[0] or not renames] != mapped:
            raise MigrationError(f"{where}: key order changed")
        for k in old:
            check_unchanged(old[k], new[renames.get(k, k)], f"{where}/{k}")
    elif isinstance(old, list):
        if not isinstance(new, list) or len(new) != len(old):
            raise MigrationError(f"{where}: a list changed length or type")
        for i, (a, b) in enumerate(zip(old, new)):
            check_unchanged(a, b, f"{where}[{i}]")
    elif not _same(old, new):
        raise MigrationError(f"{where}: {old!r} became {new!r}")


def _dump(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=False, allow_nan=True) + "\n"


def candidates() -> list[Path]:
    """The JSON files of shipped cards and committed results."""
    return sorted([*(ROOT / "certify" / "models").rglob("*.json"), *(ROOT / "results").rglob("*.json")])


def main(argv: list[str] | None = None) -> int:
    """Migrate (or with ``--check`` only report) every file that needs it; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report files that still need migrating")
    args = parser.parse_args(argv)
    pending = []
    for path in candidates():
        text = path.read_text(encoding="utf-8")
        if '"reward_mean"' not in text and '"reward_std"' not in text:
            continue
        old = json.loads(text)
        new = migrate(old)
        if new == old:
            continue
        rel = path.relative_to(ROOT)
        if _dump(old) != text:
            raise MigrationError(f"{rel} is not formatted as the project writes JSON; migrate it by hand")
        check_unchanged(old, new, str(rel))
        pending.append(rel)
        if not args.check:
            path.write_text(_dump(new), encoding="utf-8")
            check_unchanged(old, json.loads(path.read_text(encoding="utf-8")), str(rel))
            print(f"migrated {rel}")
    if args.check and pending:
        print("\n".join(f"needs migrating: {p}" for p in pending))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

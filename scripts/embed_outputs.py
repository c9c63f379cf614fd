"""Copy commands' saved outputs into a document's marked blocks, or check that they are there already.

A block is marked by a line ``<!-- output: NAME -->`` followed by a fenced ```text block; its content becomes
``<folder>/NAME.txt``, or ``<folder>/NAME`` itself when NAME has a suffix (``sweep/table.md``). Used for docs/bring_your_own.md, whose outputs ``results/pendulum/run.sh`` writes::

    python scripts/embed_outputs.py docs/bring_your_own.md results/pendulum          # rewrite the blocks
    python scripts/embed_outputs.py docs/bring_your_own.md results/pendulum --check  # exit 1 if out of date
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

MARK = re.compile(r"(<!-- output: (?P<name>[\w./-]+) -->\n```text\n)(?P<body>.*?)(```)", re.S)


def embed(doc: str, folder: Path) -> tuple[str, list[str]]:
    """The document with every marked block replaced by its file's content, and the names of missing files."""
    missing: list[str] = []

    def fill(m: re.Match[str]) -> str:
        path = folder / (m["name"] if "." in Path(m["name"]).name else f"{m['name']}.txt")
        if not path.exists():
            missing.append(m["name"])
            return m.group(0)
        text = path.read_text(encoding="utf-8")
        return m.group(1) + text + ("" if text.endswith("\n") else "\n") + m.group(4)

    return MARK.sub(fill, doc), missing


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("doc", type=Path)
    ap.add_argument("folder", type=Path)
    ap.add_argument("--check", action="store_true", help="Do not write; exit 1 if a block differs from its file.")
    args = ap.parse_args()
    old = args.doc.read_text(encoding="utf-8")
    new, missing = embed(old, args.folder)
    if missing:
        print(f"missing outputs in {args.folder}: {', '.join(missing)}", file=sys.stderr)
        return 1
    if args.check:
        if new != old:
            print(f"{args.doc} is out of date with {args.folder}; rerun without --check", file=sys.stderr)
            return 1
        return 0
    args.doc.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Progress bars on stderr, shown only where someone is watching.

Every long loop of the project (env steps of PPO-Lagrangian, episodes collected, fitted-Q updates, f̂'s epochs,
ICRL's outer epochs, sweep cells, certificate rows) reports through :func:`bar`. A bar is drawn when stderr is
a terminal and nothing else switched bars off; the CLI switches them off when ``--json`` output goes to a pipe or
a file (:func:`quiet`), so scripted use sees clean output. Library callers get bars only in a terminal too.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Sized
from typing import Any

from tqdm.auto import tqdm

__all__ = ["bar", "quiet", "enabled"]

_quiet = False


def quiet(value: bool = True) -> None:
    """Switch every later bar off (``True``) or back to the terminal rule (``False``)."""
    global _quiet
    _quiet = bool(value)


def enabled() -> bool:
    """Whether a bar would be drawn now: stderr is a terminal and :func:`quiet` is not in force."""
    isatty = getattr(sys.stderr, "isatty", None)
    return not _quiet and bool(isatty is not None and isatty())


def bar(items: Iterable[Any] | int | None = None, *, unit: str = "it", desc: str | None = None, initial: int = 0,
        show: bool = True, **kwargs: Any) -> tqdm:
    """A tqdm bar on stderr, disabled unless :func:`enabled` and ``show`` (a caller's own switch).

    Iterate over it as over ``items``, or call ``update(n)`` on it.

    Args:
        items: What the loop runs over; an int ``n`` stands for ``range(n)`` (the total of a bar updated by
            hand); ``None``: an unknown total.
        unit: What one unit is (``step``, ``episode``, ``cell``, ...).
        desc: Label before the bar.
        initial: Units already done (a resumed run).
        show: The caller's switch (e.g. a ``progress=False`` argument); both it and :func:`enabled` must hold.
        **kwargs: Other tqdm arguments.
    """
    iterable = range(items) if isinstance(items, int) else items
    total = len(iterable) if isinstance(iterable, Sized) else None
    return tqdm(iterable, total=total, unit=unit, desc=desc, initial=initial, disable=not (show and enabled()),
                dynamic_ncols=True, file=sys.stderr, leave=False, **kwargs)

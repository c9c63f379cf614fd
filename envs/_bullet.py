"""Keep pybullet's C-level chatter (``pybullet build time``, ``argv[0]=``) off standard output.

pybullet prints from C straight to file descriptor 1, which would corrupt ``certify ... --json`` output and
clutter the terminal with one ``argv[0]=`` line per env.  :func:`quiet_stdout` points fd 1 at the null
device for the duration of a block.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Redirect file descriptor 1 to the null device inside the block (C-level prints included)."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no real fd 1 (e.g. captured by a test harness)
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


with quiet_stdout():
    import pybullet  # noqa: F401  (imported here once, quietly)
    import pybullet_utils.bullet_client  # noqa: F401

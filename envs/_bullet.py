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
def quiet_stdout(fds: tuple[int, ...] = (1,)) -> Iterator[None]:
    """Redirect file descriptors ``fds`` (default: stdout) to the null device inside the block, C prints included."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(fd) for fd in fds]
    except (OSError, ValueError):  # no real descriptors (e.g. captured by a test harness)
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(null, fd)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)


with quiet_stdout((1, 2)):  # the import prints its build time on stderr
    import pybullet  # noqa: F401  (imported here once, quietly)
    import pybullet_utils.bullet_client  # noqa: F401

"""Ray sessions: the one home of how the project starts Ray and what a Ray worker sets up before it works.

Two callers run work on Ray workers: the ε sweeps (:func:`attacks.sweep.run_sweep`, one task per cell) and the
certificates (:class:`certify.parallel.Executor`, one task per chunk of initial states or sub-boxes).  Both open
a :func:`ray_session` and call :func:`worker_setup` at the start of every task, so that a task never competes
with the other workers for cores.  Ray is an optional dependency (the ``ray`` extra): it is imported only here,
and only when a session is opened.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from types import ModuleType

import torch

__all__ = ["ray_session", "worker_setup", "RAY_MISSING", "WORKER_NICENESS"]

#: The scheduling priority (``nice``) of the workers of a local cluster: that of the command that started them.  Ray's
#: own default, 15, leaves the workers only the cores that every other process of a shared machine leaves idle
#: (measured on 2 shared cores: no speed-up from a second worker at 15).
WORKER_NICENESS = 0

#: The message for a Ray backend asked for where Ray is not installed.
RAY_MISSING = "the ray backend needs Ray: pip install 'saferl-certify[ray]'"


@contextlib.contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[ModuleType]:
    """The ``ray`` module, initialised for the ``with`` block (or as it already was).

    Ray is started here only if it is not running yet, and then shut down on leaving the block; a session
    opened inside another (e.g. each map of an executor inside a command's session) reuses the outer one.

    Args:
        address: a Ray cluster's address (``None``: a local ``ray.init()`` on this machine, whose workers run
            at :data:`WORKER_NICENESS`).
        num_cpus: the CPUs of a local cluster (``None``: all of this machine's); ignored with ``address``,
            whose cluster has its own.

    Raises:
        ValueError: if Ray is not installed, or ``num_cpus`` < 1.
    """
    try:
        import ray  # local: an optional dependency (the [ray] extra), needed only by the ray backends
    except ImportError:
        raise ValueError(RAY_MISSING) from None
    if num_cpus is not None and int(num_cpus) < 1:
        raise ValueError(f"a Ray session needs at least 1 CPU, got num_cpus={num_cpus}")
    started = not ray.is_initialized()
    if started and address is not None:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    elif started:
        ray.init(num_cpus=None if num_cpus is None else int(num_cpus), include_dashboard=False, log_to_driver=False,
                 _system_config={"worker_niceness": WORKER_NICENESS})
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def worker_setup() -> None:
    """What every Ray task runs first: one torch thread, since each worker holds one of the session's CPUs."""
    torch.set_num_threads(1)

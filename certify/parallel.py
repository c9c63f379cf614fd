"""Map a function over chunks of a batch, in this process or on Ray workers, with the results in row order.

Every certificate here is independent per row of its batch: an initial state of the propagation or of the
sequence attack, a sub-box of a split initial set.  An :class:`Executor` cuts the rows ``0 … N−1`` into chunks
of ``chunk`` consecutive rows (the last one shorter), calls the function once per chunk, and returns the
per-chunk results in chunk order (:meth:`Executor.map`) or concatenated along dim 0 (:meth:`Executor.map_concat`).

The two backends compute the same chunks and call the same function on them, so they return the same numbers
bit for bit: ``local`` runs the chunks one after the other in this process, ``ray`` as Ray tasks, at most
``workers`` at a time, each on one torch thread (:func:`icrl.rl.workers.worker_setup`).  The chunk size is what
may change a result (a batch's rounding, a batch-wide early stop such as the propagation's ``stop_at_cap``);
the backend and the number of workers never do.  ``tests/test_parallel.py`` checks both.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

import torch
from torch import Tensor

from icrl.rl.workers import ray_session, worker_setup

__all__ = ["BACKENDS", "Executor", "concat", "chunk_slices", "check_device"]

#: The backends an :class:`Executor` runs on.
BACKENDS = ("local", "ray")

R = TypeVar("R")


def check_device(device: str | torch.device) -> torch.device:
    """The torch device ``device`` names, checked to hold a float64 tensor on this machine.

    Raises:
        ValueError: for a name torch does not know, a device that holds no values (``meta``), or one this
            machine or this build of torch lacks; the message says what to pass instead.
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise ValueError(f"torch knows no device {device!r} ({str(exc).strip().splitlines()[0]}); pass e.g. "
                         "--device cpu or --device cuda") from None
    if dev.type == "meta":
        raise ValueError("the meta device holds no values, so nothing can be certified on it; pass --device cpu or "
                         "an accelerator's device (cuda, cuda:1 …)")
    try:
        torch.zeros(1, dtype=torch.float64, device=dev)
    except (RuntimeError, AssertionError, TypeError, ValueError) as exc:
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"torch cannot run float64 on device {str(dev)!r} here ({why}); pass --device cpu, or "
                         "run where torch has that accelerator (a CUDA build of torch on a machine with a GPU)") from None
    return dev


def chunk_slices(rows: int, chunk: int) -> list[slice]:
    """The chunks of ``rows`` consecutive rows: ``chunk`` each (0: one chunk of all), the last one shorter.

    Raises:
        ValueError: for ``rows`` < 1 or ``chunk`` < 0.
    """
    if int(rows) < 1:
        raise ValueError(f"a batch to split needs at least one row, got {rows}")
    if int(chunk) < 0:
        raise ValueError(f"chunk must be >= 0 (0: one chunk of every row), got {chunk}")
    size = int(rows) if int(chunk) == 0 else int(chunk)
    return [slice(i, min(i + size, int(rows))) for i in range(0, int(rows), size)]


def concat(parts: Sequence[Any]) -> Any:
    """Per-chunk results joined along dim 0: tensors are concatenated, tuples and dicts (of tensors, tuples and
    dicts) position by position and key by key.

    Raises:
        TypeError: for another kind of result (return tensors from the chunk's function).
    """
    first = parts[0]
    if isinstance(first, Tensor):
        return torch.cat(list(parts), 0)
    if isinstance(first, tuple):
        return tuple(concat([p[i] for p in parts]) for i in range(len(first)))
    if isinstance(first, Mapping):
        return {k: concat([p[k] for p in parts]) for k in first}
    raise TypeError(f"concat joins tensors, tuples and dicts of them, got {type(first).__name__}; make the chunk "
                    "function return tensors with one row per input row, or join its results with Executor.map")


def _run_chunk(fn: Callable[..., Any], *rows: Tensor) -> Any:
    """One Ray task: the worker's setup, then the function on its chunk."""
    worker_setup()
    return fn(*rows)


@dataclasses.dataclass(frozen=True)
class Executor:
    """Where and in which batches a row-independent computation runs (see the module docstring).

    The interface, for any batch computation (initial states, sub-boxes …):

    * ``fn(*chunk_rows) -> result``: the function gets, for one chunk, the same rows of every tensor passed
      (each tensor split along dim 0); it must depend on nothing else that varies (close over the rest with
      :func:`functools.partial`), and on the ``ray`` backend it and its arguments must pickle
      (cloudpickle: module-level functions, partials, dataclasses and ``nn.Module`` do).
    * :meth:`map` returns the list of per-chunk results in chunk order; :meth:`map_concat` joins results made of
      tensors with one row per input row (:func:`concat`).
    * Randomness: draw it for every row before mapping and pass it as one of the tensors, so that every chunk
      sees its own rows of it whichever backend runs it (the sequence attack's random starts do so).

    Attributes:
        backend: ``"local"`` (this process, chunk after chunk) or ``"ray"`` (Ray tasks).
        chunk: rows per chunk (0: the whole batch in one chunk).  The results depend on it, not on the backend.
        workers: Ray tasks at a time, and the CPUs of a local Ray cluster this executor starts (ignored by
            ``local``).
        address: a Ray cluster's address (``None``: a local cluster of ``workers`` CPUs).
    """

    backend: str = "local"
    chunk: int = 8
    workers: int = 1
    address: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if int(self.chunk) < 0:
            raise ValueError(f"chunk must be >= 0 (0: one chunk of every row), got {self.chunk}")
        if int(self.workers) < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.address is not None and self.backend != "ray":
            raise ValueError("an address is only used by the ray backend; pass backend='ray' or drop the address")

    def worker_threads(self, threads: int) -> int:
        """The torch threads a chunk may use: ``threads`` in this process, 1 on a Ray worker (which holds one
        CPU of the session)."""
        return int(threads) if self.backend == "local" else 1

    @contextlib.contextmanager
    def session(self) -> Iterator[None]:
        """Keep the backend up for the ``with`` block: for ``ray``, one Ray session that every :meth:`map` inside
        reuses (instead of starting Ray for each); nothing for ``local``."""
        if self.backend == "local":
            yield
            return
        with ray_session(self.address, self.workers):
            yield

    def map(self, fn: Callable[..., R], *batch: Tensor) -> list[R]:
        """``fn`` on every chunk of the rows of ``batch``, the results in chunk order.

        Args:
            fn: the function of one chunk's rows of each tensor (see the class docstring).
            batch: tensors with the same number of rows (dim 0), split alike.

        Raises:
            ValueError: for no tensor, tensors of different lengths, or no rows.
        """
        if not batch:
            raise ValueError("map needs at least one tensor to split")
        rows = {int(t.shape[0]) for t in batch}
        if len(rows) != 1:
            raise ValueError(f"the tensors to split must have the same number of rows, got {sorted(rows)}")
        pieces = [tuple(t[s] for t in batch) for s in chunk_slices(rows.pop(), self.chunk)]
        if self.backend == "local":
            return [fn(*p) for p in pieces]
        with ray_session(self.address, self.workers) as ray:
            return self._map_ray(ray, fn, pieces)

    def _map_ray(self, ray: Any, fn: Callable[..., R], pieces: list[tuple[Tensor, ...]]) -> list[R]:
        """The chunks as Ray tasks, at most ``workers`` in flight, collected by chunk index."""
        remote = ray.remote(num_cpus=1)(_run_chunk)
        fn_ref = ray.put(fn)
        results: dict[int, R] = {}
        pending: dict[Any, int] = {}
        todo = list(enumerate(pieces))
        while todo or pending:
            while todo and len(pending) < int(self.workers):
                i, rows = todo.pop(0)
                pending[remote.remote(fn_ref, *rows)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                results[pending.pop(ref)] = ray.get(ref)
        return [results[i] for i in range(len(pieces))]

    def map_concat(self, fn: Callable[..., Any], *batch: Tensor) -> Any:
        """:meth:`map` with the per-chunk results joined along dim 0 (:func:`concat`)."""
        return concat(self.map(fn, *batch))

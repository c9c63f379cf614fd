"""Limit OpenBLAS threads during dense linear algebra.

On a shared, oversubscribed machine multi-threaded OpenBLAS can be an order of magnitude *slower*
than one thread for the few-hundred-sized matrices of LipSDP (measured here: a 158×158 Cholesky took
1.7 ms with the default threads and 0.1 ms with one). This context manager sets the thread count of
every OpenBLAS library loaded in the process (numpy's and scipy's bundle their own) and restores it
afterwards. Where no OpenBLAS is found (other BLAS vendors, non-Linux) it does nothing.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["blas_threads"]

_NAMES = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


def _controls() -> list[tuple[ctypes._CFuncPtr, ctypes._CFuncPtr]]:
    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower() and os.sep in line}
    except OSError:
        return []
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _NAMES:
            getter = getattr(lib, get_name, None)
            setter = getattr(lib, set_name, None)
            if getter is not None and setter is not None:
                getter.restype = ctypes.c_int
                setter.argtypes = [ctypes.c_int]
                out.append((getter, setter))
                break
    return out


@contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` OpenBLAS threads (``None``: leave the setting alone)."""
    if n is None:
        yield
        return
    if n < 1:
        raise ValueError(f"thread count must be ≥ 1, got {n}.")
    ctl = _controls()
    old = [g() for g, _ in ctl]
    for _, s in ctl:
        s(int(n))
    try:
        yield
    finally:
        for (_, s), k in zip(ctl, old):
            s(int(k))

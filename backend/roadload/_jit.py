"""Numba configuration shared by the compiled kernels.

Every kernel is compiled with ``cache=True`` so that a fresh process (a CLI run, a pool worker)
loads machine code from the on-disk cache instead of recompiling for seconds. Numba writes its
cache next to the source when that directory is writable and otherwise under ``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def njit(func: F) -> F:
    """Compile ``func`` in nopython mode, cached on disk, releasing the GIL."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath=False)(func))

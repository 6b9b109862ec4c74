"""Celery app and thin tasks of roadload: load ids, call roadload, store, report progress.

Importing the package points numba's on-disk cache at the data directory (unless
``NUMBA_CACHE_DIR`` is already set) *before* anything imports numba: numba reads the variable
once, at import, and a fresh worker must load compiled kernels instead of recompiling them for
seconds — also where the installed package directory is read-only (containers).
"""

from __future__ import annotations

import os


def _configure_numba_cache() -> None:
    from roadload_service.settings import get_settings

    os.environ.setdefault("NUMBA_CACHE_DIR", str(get_settings().data_dir / "numba-cache"))


_configure_numba_cache()

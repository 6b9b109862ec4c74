"""Running a coroutine from a synchronous test, whatever else holds the main thread's loop."""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


def run_coroutine(coro: Coroutine[Any, Any, T]) -> T:
    """Return ``asyncio.run(coro)``'s result, run in a thread of its own.

    playwright's synchronous API keeps an event loop running in the main thread for as long as
    its browser fixture lives, and `asyncio.run` refuses to start beside a running loop; a
    fresh thread has none.
    """
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="asyncio-run") as pool:
        return pool.submit(asyncio.run, coro).result()

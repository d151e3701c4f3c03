"""Small asyncio helpers shared by every long-lived object."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import MutableSequence


async def cancel_all(tasks: MutableSequence[asyncio.Task[None]]) -> None:
    """Cancel every task, wait until each has finished, and empty the list.

    A task's own failure was already reported by whoever watched it; on shutdown it must
    not stop the others from being cancelled and awaited (no orphan tasks).
    """
    for t in tasks:
        t.cancel()
    for t in tasks:
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await t
    tasks.clear()

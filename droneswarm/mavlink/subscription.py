"""Subscription: a bounded async queue that counts what it had to drop.

Every consumer of a link or an adapter gets its own Subscription, so one slow consumer
never stalls the link or another consumer. When full, the oldest item is dropped (the
freshest telemetry wins) and counted in `dropped` (and in the owner's counter through
`on_drop`), never silently. One consumer per Subscription: a second concurrent get()
raises RuntimeError (ask the owner for another Subscription instead). Iterate with
`async for`; `close()` ends the iteration after the items already queued; it is an async
context manager that closes on exit.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class Subscription(Generic[T]):
    def __init__(
        self,
        maxsize: int,
        *,
        on_close: Callable[[Subscription[T]], None] | None = None,
        on_drop: Callable[[], None] | None = None,
    ) -> None:
        if maxsize <= 0:
            raise ValueError(f"maxsize must be positive, got {maxsize}")
        self.maxsize = maxsize
        self.dropped = 0
        self.delivered = 0
        self._items: deque[T] = deque()
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False
        self._on_close = on_close
        self._on_drop = on_drop

    # producer side (synchronous, called from the link's receive path)
    def put(self, item: T) -> None:
        if self._closed:
            return
        items = self._items
        if len(items) >= self.maxsize:
            items.popleft()
            self.dropped += 1
            if self._on_drop is not None:
                self._on_drop()
        items.append(item)
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    # consumer side
    def __len__(self) -> int:
        return len(self._items)

    @property
    def closed(self) -> bool:
        return self._closed

    def get_nowait(self) -> T:
        """The oldest item; raises asyncio.QueueEmpty when there is none."""
        if not self._items:
            raise asyncio.QueueEmpty
        self.delivered += 1
        return self._items.popleft()

    async def get(self, timeout_s: float | None = None) -> T:
        """The next item; TimeoutError after timeout_s; StopAsyncIteration once closed."""
        async with asyncio.timeout(timeout_s):
            while not self._items:
                if self._closed:
                    raise StopAsyncIteration
                if self._waiter is not None:
                    raise RuntimeError("this Subscription already has a waiting consumer")
                self._waiter = asyncio.get_running_loop().create_future()
                try:
                    await self._waiter
                finally:
                    self._waiter = None
        self.delivered += 1
        return self._items.popleft()

    def __aiter__(self) -> Subscription[T]:
        return self

    async def __anext__(self) -> T:
        items = self._items
        if items:  # fast path: no suspension when something is queued
            self.delivered += 1
            return items.popleft()
        return await self.get()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)
        if self._on_close is not None:
            self._on_close(self)

    async def aclose(self) -> None:
        self.close()

    async def __aenter__(self) -> Subscription[T]:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

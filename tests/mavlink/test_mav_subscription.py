"""Subscription: bounded, drop-oldest with a count, closes cleanly, one consumer."""

from __future__ import annotations

import asyncio

import pytest

from droneswarm.mavlink.subscription import Subscription


async def test_overflow_drops_oldest_and_counts() -> None:
    drops = []
    sub: Subscription[int] = Subscription(3, on_drop=lambda: drops.append(1))
    for i in range(5):
        sub.put(i)
    assert [sub.get_nowait() for _ in range(3)] == [2, 3, 4]
    assert sub.dropped == 2 and len(drops) == 2 and sub.delivered == 3


async def test_get_waits_times_out_and_ends_on_close() -> None:
    sub: Subscription[int] = Subscription(4)
    with pytest.raises(TimeoutError):
        await sub.get(timeout_s=0.01)
    waiter = asyncio.create_task(sub.get(timeout_s=2))
    await asyncio.sleep(0)
    sub.put(7)
    assert await waiter == 7
    sub.put(8)
    sub.close()
    assert [x async for x in sub] == [8]  # what was queued is still delivered
    sub.put(9)  # after close: ignored
    assert len(sub) == 0


async def test_one_consumer_only() -> None:
    sub: Subscription[int] = Subscription(4)
    first = asyncio.create_task(sub.get(timeout_s=2))
    await asyncio.sleep(0)
    with pytest.raises(RuntimeError, match="consumer"):
        await sub.get(timeout_s=1)
    sub.put(1)
    assert await first == 1


def test_bad_size() -> None:
    with pytest.raises(ValueError, match="maxsize"):
        Subscription(0)

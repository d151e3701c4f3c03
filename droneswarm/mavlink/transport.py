"""open_link(url): a MavlinkLink for any connection URL (see droneswarm.mavlink.urls).

    async with open_link("udpout://127.0.0.1:14541") as link:
        sysid = await link.wait_heartbeat()

udpin/udpout -> UdpLink (asyncio datagram endpoint), tcpout -> TcpLink (asyncio
streams), serial -> SerialLink (non-blocking tty + loop.add_reader), tlog -> TlogLink
(file replay), feed -> a bare MavlinkLink (the caller feeds bytes; no I/O). No blocking
mavutil call is involved anywhere: pymavlink is used for framing, decoding and signing.
The link and its I/O close when the context exits. The names other modules use are
re-exported here.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import AsyncIterator
from typing import Any

from droneswarm.mavlink.link import (
    Listener,
    MavlinkLink,
    Received,
    TaskLink,
    TickListener,
    wall_time_us,
)
from droneswarm.mavlink.raw import RawSinks, RawTap
from droneswarm.mavlink.serialport import SerialLink
from droneswarm.mavlink.signing import SigningConfig
from droneswarm.mavlink.tcp import TcpLink
from droneswarm.mavlink.tlog import TlogLink, iter_tlog
from droneswarm.mavlink.udp import UdpLink
from droneswarm.mavlink.urls import LinkUrl, parse_url

__all__ = [
    "Listener",
    "MavlinkLink",
    "Received",
    "SerialLink",
    "TaskLink",
    "TcpLink",
    "TickListener",
    "TlogLink",
    "UdpLink",
    "iter_tlog",
    "open_link",
    "wall_time_us",
]

log = logging.getLogger(__name__)


@contextlib.asynccontextmanager
async def open_link(
    url: str | LinkUrl,
    *,
    signing_key: bytes | SigningConfig | None = None,
    source_system: int = 255,
    source_component: int = 190,
    raw_tap: RawTap | None = None,
    raw_sinks: RawSinks | None = None,
    gcs_heartbeat_hz: float = 1.0,
    warn_unsigned: bool = True,
) -> AsyncIterator[MavlinkLink]:
    """Open a link by URL (see droneswarm.mavlink.urls); closes it on exit.

    signing_key: a 32-byte key or a SigningConfig (keys.py makes one from a key file,
    with stream timestamps persisted beside it). A live link without one says so, once,
    as a warning (unless warn_unsigned=False: a caller that says it for all its links).
    """
    u = parse_url(url) if isinstance(url, str) else url
    common: dict[str, Any] = {
        "signing_key": signing_key,
        "source_system": source_system,
        "source_component": source_component,
        "raw_tap": raw_tap,
        "raw_sinks": raw_sinks,
    }
    link: MavlinkLink
    if u.scheme == "feed":
        link = MavlinkLink(u, **common)
    else:
        cls: type[TaskLink] = {
            "udpin": UdpLink,
            "udpout": UdpLink,
            "tcpout": TcpLink,
            "serial": SerialLink,
            "tlog": TlogLink,
        }[u.scheme]
        link = cls(u, gcs_heartbeat_hz=gcs_heartbeat_hz, **common)
    try:
        await link._load_signing_state()
        await link._start()
        link._started()
    except BaseException:
        await link.aclose()
        raise
    if u.is_live and not link.signing and warn_unsigned:
        log.warning(
            "%s: MAVLink signing is OFF: anyone who can send to this link can command its "
            "vehicles or feed them false data (give a signing key to turn it on)", u.url
        )
    try:
        yield link
    finally:
        await link.aclose()

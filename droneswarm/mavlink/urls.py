"""Connection URLs, in MAVSDK's spelling, parsed into a LinkUrl.

    udpin://HOST:PORT     bind HOST:PORT and talk to whoever sends to it
    udpout://HOST:PORT    send to HOST:PORT (from an ephemeral local port)
    tcpout://HOST:PORT    connect to a TCP server (ArduPilot SITL serves 5760 + 10*i)
    serial:///dev/X:BAUD  a serial port (POSIX tty), BAUD defaults to 57600
    tlog://PATH           read a MAVLink .tlog file (8-byte big-endian time_us per frame)
    feed://NAME           no I/O at all: the caller feeds bytes (replay of recorded frames)

A URL that does not fit raises LinkUrlError naming the part that is wrong; the spellings
of MAVSDK 1.x (`udp://:14540`, `tcp://HOST:PORT`), MAVProxy / pymavlink (`udpin:0.0.0.0:14550`,
`tcp:HOST:PORT`, `/dev/ttyUSB0,57600`) are answered with the URL that means the same here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from droneswarm.mavlink.errors import LinkUrlError

Scheme = Literal["udpin", "udpout", "tcpout", "serial", "tlog", "feed"]
SCHEMES: tuple[Scheme, ...] = ("udpin", "udpout", "tcpout", "serial", "tlog", "feed")
DEFAULT_BAUD = 57600


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed connection URL. `host`/`port` for network schemes, `path` (+ `baud`) else."""

    url: str
    scheme: Scheme
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 0

    @property
    def is_live(self) -> bool:
        """True for links with a real peer (not a file or a caller feed)."""
        return self.scheme not in ("tlog", "feed")

    def __str__(self) -> str:
        return self.url


def _host_port(url: str, rest: str) -> tuple[str, int]:
    if not rest:
        raise LinkUrlError(f"{url!r}: missing HOST:PORT after '://'")
    if rest.startswith("["):  # [ipv6]:port
        host, sep, port_s = rest[1:].partition("]:")
        if not sep:
            raise LinkUrlError(f"{url!r}: IPv6 host must be written [ADDR]:PORT")
    else:
        host, sep, port_s = rest.rpartition(":")
        if not sep:
            raise LinkUrlError(f"{url!r}: missing ':PORT' in {rest!r}")
    if not host:
        raise LinkUrlError(f"{url!r}: empty HOST in {rest!r}")
    if not port_s.isdigit():
        raise LinkUrlError(f"{url!r}: PORT {port_s!r} is not a number")
    port = int(port_s)
    if not 0 <= port <= 65535:
        raise LinkUrlError(f"{url!r}: PORT {port} is outside 0..65535")
    return host, port


# other tools' scheme -> ours (MAVSDK 1.x `udp://` and MAVProxy `udp:` both listen)
_OTHER_SCHEMES = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcpout",
                  "tcpout": "tcpout", "tcpin": "", "serial": "serial", "udpbcast": ""}


def spelling_hint(url: str) -> str | None:
    """The URL in our spelling for another tool's spelling of the same link, or None."""
    if url.startswith("/dev/"):  # pymavlink / MAVProxy: /dev/ttyUSB0,57600
        dev, _, baud = url.replace(",", ":").partition(":")
        return f"serial://{dev}:{baud or DEFAULT_BAUD}"
    scheme, sep, rest = url.partition("://")
    if not sep:
        scheme, sep, rest = url.partition(":")
    ours = _OTHER_SCHEMES.get(scheme.lower())
    if not sep or not ours:
        return None
    if ours == "serial":
        return f"serial://{rest}" if rest.startswith("/") else None
    host, _, port = rest.rpartition(":")
    if not port.isdigit():
        return None
    return f"{ours}://{host or '0.0.0.0'}:{port}"


def parse_url(url: str) -> LinkUrl:
    """Parse a connection URL; raises LinkUrlError naming the bad part."""
    if not isinstance(url, str):
        raise LinkUrlError(f"connection URL must be a string, got {type(url).__name__}")
    scheme_s, sep, rest = url.partition("://")
    scheme = scheme_s.lower()
    if not sep or scheme not in SCHEMES:
        hint = spelling_hint(url)
        if hint is not None and hint != url:
            raise LinkUrlError(f"{url!r}: droneswarm spells this link {hint!r} "
                               "(MAVSDK's udpin/udpout/tcpout spelling)")
        if not sep:
            raise LinkUrlError(f"{url!r}: missing 'SCHEME://' (one of {', '.join(SCHEMES)})")
        raise LinkUrlError(f"{url!r}: unknown scheme {scheme_s!r} (one of {', '.join(SCHEMES)})")
    if scheme in ("udpin", "udpout", "tcpout"):
        host, port = _host_port(url, rest)
        if port == 0 and scheme != "udpin":
            raise LinkUrlError(f"{url!r}: PORT 0 is only allowed for udpin (ephemeral bind)")
        return LinkUrl(url, scheme, host=host, port=port)  # type: ignore[arg-type]
    if scheme == "serial":
        if not rest.startswith("/"):
            raise LinkUrlError(f"{url!r}: serial device must be an absolute path (serial:///dev/X)")
        path, sep, baud_s = rest.rpartition(":")
        if not sep:
            path, baud = rest, DEFAULT_BAUD
        else:
            if not baud_s.isdigit() or int(baud_s) <= 0:
                raise LinkUrlError(f"{url!r}: BAUD {baud_s!r} is not a positive number")
            baud = int(baud_s)
        return LinkUrl(url, "serial", path=path, baud=baud)
    if not rest:
        what = "PATH" if scheme == "tlog" else "NAME"
        raise LinkUrlError(f"{url!r}: missing {what} after '{scheme}://'")
    return LinkUrl(url, scheme, path=rest)  # type: ignore[arg-type]

"""Connection URLs parse into LinkUrl; bad ones raise LinkUrlError naming the bad part."""

from __future__ import annotations

import pytest

from droneswarm.errors import ConfigError
from droneswarm.mavlink.errors import LinkUrlError
from droneswarm.mavlink.urls import parse_url


@pytest.mark.parametrize(
    ("url", "scheme", "host", "port"),
    [
        ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
        ("udpin://127.0.0.1:0", "udpin", "127.0.0.1", 0),
        ("udpout://127.0.0.1:14541", "udpout", "127.0.0.1", 14541),
        ("tcpout://localhost:5760", "tcpout", "localhost", 5760),
        ("UDPOUT://[::1]:14550", "udpout", "::1", 14550),
    ],
)
def test_network_urls(url: str, scheme: str, host: str, port: int) -> None:
    u = parse_url(url)
    assert (u.scheme, u.host, u.port) == (scheme, host, port)
    assert u.is_live and str(u) == url


def test_serial_with_and_without_baud() -> None:
    u = parse_url("serial:///dev/ttyUSB0:921600")
    assert (u.path, u.baud) == ("/dev/ttyUSB0", 921600)
    assert parse_url("serial:///dev/ttyACM0").baud == 57600


def test_file_and_feed() -> None:
    t = parse_url("tlog:///tmp/flight.tlog")
    assert t.scheme == "tlog" and t.path == "/tmp/flight.tlog" and not t.is_live
    f = parse_url("feed://replay-1")
    assert f.scheme == "feed" and f.path == "replay-1" and not f.is_live


@pytest.mark.parametrize(
    ("url", "names"),
    [
        ("127.0.0.1:14540", "SCHEME://"),
        ("udp://127.0.0.1:14540", "'udpin://127.0.0.1:14540'"),
        ("udp://:14540", "'udpin://0.0.0.0:14540'"),  # MAVSDK 1.x: listen on 14540
        ("udpin:0.0.0.0:14550", "'udpin://0.0.0.0:14550'"),  # MAVProxy
        ("tcp:127.0.0.1:5760", "'tcpout://127.0.0.1:5760'"),
        ("/dev/ttyUSB0,57600", "'serial:///dev/ttyUSB0:57600'"),  # pymavlink
        ("ftp://127.0.0.1:21", "'ftp'"),
        ("udpout://127.0.0.1", ":PORT"),
        ("udpout://127.0.0.1:abc", "'abc'"),
        ("udpout://127.0.0.1:70000", "70000"),
        ("udpout://:14540", "HOST"),
        ("tcpout://127.0.0.1:0", "PORT 0"),
        ("serial://dev/ttyUSB0:57600", "absolute path"),
        ("serial:///dev/ttyUSB0:fast", "'fast'"),
        ("tlog://", "PATH"),
        ("feed://", "NAME"),
    ],
)
def test_bad_urls_name_the_part(url: str, names: str) -> None:
    with pytest.raises(LinkUrlError, match=names.replace("(", r"\(")) as info:
        parse_url(url)
    assert isinstance(info.value, ConfigError)

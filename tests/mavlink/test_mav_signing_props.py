"""Property tests (hypothesis, derandomized) on the signing path: LinkSigning.check alone
and the whole receive path (MavlinkLink.feed: Framer, CRC, verify, routing).

Clock: a fixed fake clock, so every property is deterministic."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st
from mav_attacker import forged, heartbeat, position, signed

from droneswarm.mavlink.signing import LinkSigning, SigningConfig, key_from_passphrase
from droneswarm.mavlink.transport import open_link

KEY = key_from_passphrase("property key")
OTHER = key_from_passphrase("not the key")
NOW_US = 1_767_225_600_000_000  # 2026-01-01
NOW = (NOW_US - 1_420_070_400_000_000) // 10
PROPS = settings(derandomize=True, max_examples=120, deadline=None)

forgery = st.fixed_dictionaries(
    {
        "ts": st.one_of(st.integers(0, 2**48 - 1), st.integers(NOW - 10**7, NOW + 10**7)),
        "sysid": st.sampled_from([1, 1, 1, 2, 255]),  # mostly the genuine stream's
        "compid": st.sampled_from([1, 1, 190]),
        "link_id": st.sampled_from([0, 0, 3]),
        "how": st.sampled_from(["random", "other-key"]),
        "at": st.integers(0, 60),  # position among the genuine frames
    }
)


def _forge(f: dict, rng: random.Random) -> bytes:  # type: ignore[type-arg]
    ids = {"sysid": f["sysid"], "compid": f["compid"], "link_id": f["link_id"]}
    if f["how"] == "random":
        return forged(heartbeat(), f["ts"], rng=rng, **ids)
    return signed(heartbeat(), OTHER, f["ts"], **ids)


@PROPS
@given(
    steps=st.lists(st.integers(1, 50_000), min_size=1, max_size=60),
    forgeries=st.lists(forgery, max_size=20),
    lag_ticks=st.integers(0, 5_000_000),
)
def test_forged_frames_never_cost_a_genuine_one(steps, forgeries, lag_ticks) -> None:  # type: ignore[no-untyped-def]
    """Any forged frames, any timestamps, anywhere in the stream: every genuine frame
    (strictly increasing timestamps, clock lagging up to 50 s) is accepted, no forged one."""
    rng = random.Random(len(steps))
    signing = LinkSigning(SigningConfig(KEY), clock_us=lambda: NOW_US)
    ts = NOW - lag_ticks
    genuine = []
    for i, step in enumerate(steps):
        genuine.append(signed(position(i), KEY, ts))
        ts += step
    stream: list[tuple[bool, bytes]] = [(True, g) for g in genuine]
    for f in sorted(forgeries, key=lambda f: -f["at"]):
        stream.insert(min(f["at"], len(stream)), (False, _forge(f, rng)))
    verdicts = [(good, signing.check(frame)) for good, frame in stream]
    assert all(v is None for good, v in verdicts if good)
    assert all(v == "bad_signature" for good, v in verdicts if not good)


@PROPS
@given(stamps=st.lists(st.integers(NOW - 10**7, NOW + 10**7), min_size=1, max_size=40))
def test_accepted_timestamps_strictly_increase_and_refusals_change_nothing(stamps) -> None:  # type: ignore[no-untyped-def]
    """A key holder sending any timestamps: what is accepted is strictly increasing, within
    the clock bounds; a refused frame leaves the stream table as it was."""
    signing = LinkSigning(SigningConfig(KEY), clock_us=lambda: NOW_US)
    accepted: list[int] = []
    for ts in stamps:
        before = dict(signing.streams)
        why = signing.check(signed(heartbeat(), KEY, ts))
        if why is None:
            assert not accepted or ts > accepted[-1]
            accepted.append(ts)
        else:
            assert signing.streams == before
            assert why in ("replayed", "clock_ahead")
            assert why != "clock_ahead" or ts > NOW + 60 * 100_000
    assert all(NOW - 60 * 100_000 <= t <= NOW + 60 * 100_000 for t in accepted)


@PROPS
@given(data=st.data())
async def test_any_altered_copy_is_refused_by_the_link(data) -> None:  # type: ignore[no-untyped-def]
    """Whole receive path: genuine frames interleaved with altered copies (one bit flipped
    anywhere, or cut short) sent later: every genuine frame arrives, no altered one."""
    n = data.draw(st.integers(1, 12))
    frames = [signed(position(i), KEY, NOW + i) for i in range(n)]
    async with open_link("feed://props", signing_key=KEY) as link:
        got: list[int] = []
        link.listen(None, lambda m, _t: got.append(m.time_boot_ms))
        t = NOW_US
        for f in frames:
            bad = bytearray(f)
            if data.draw(st.booleans()):
                bit = data.draw(st.integers(0, 8 * len(f) - 1))
                bad[bit // 8] ^= 1 << (bit % 8)
            else:
                bad = bad[: data.draw(st.integers(0, len(f) - 1))]
            link.feed(f, t, boundary=True)
            link.feed(bytes(bad), t + 1, boundary=True)
            t += 2
        assert got == list(range(n))


@PROPS
@given(
    n=st.integers(1, 15),
    forged_at=st.lists(st.integers(0, 15), max_size=6),
    cuts=st.lists(st.integers(1, 2000), max_size=12),
)
async def test_a_stream_split_anywhere_delivers_every_genuine_frame(n, forged_at, cuts) -> None:  # type: ignore[no-untyped-def]
    """TCP-like input (no datagram boundaries), forged frames (far-future timestamps) in
    between, the byte stream cut at arbitrary points: exactly the genuine frames arrive."""
    rng = random.Random(n)
    frames = [(True, signed(position(i), KEY, NOW + i)) for i in range(n)]
    for k in sorted(forged_at, reverse=True):
        frames.insert(min(k, len(frames)), (False, forged(heartbeat(), 2**48 - 1, rng=rng)))
    stream = b"".join(f for _g, f in frames)
    bounds = sorted({c % (len(stream) + 1) for c in cuts} | {0, len(stream)})
    async with open_link("feed://stream", signing_key=KEY) as link:
        got: list[int] = []
        link.listen(None, lambda m, _t: got.append(m.time_boot_ms))
        for a, b in zip(bounds, bounds[1:], strict=False):
            link.feed(stream[a:b], NOW_US)
        assert got == list(range(n))
        assert link.stats.bad_signature_dropped == len(forged_at)

"""FlightLog.messages(topics) parses only the chunk messages on those topics
(droneswarm.logs.scan.read_chunk_for), and must give exactly what reading every message
and filtering gives: the same messages, order and problems, on whole and damaged files.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
from logs_fixtures import write_full_log

from droneswarm.logs import FlightLog


def _by_filter(log: FlightLog, topics: set[str]) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, m.data) for m in log.messages(None) if m.topic in topics]


def _by_topics(log: FlightLog, topics: set[str]) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, m.data) for m in log.messages(topics)]


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_topic_reads_equal_filtered_full_reads(tmp_path_factory: object, data: st.DataObject
                                               ) -> None:
    path = Path(str(tmp_path_factory.mktemp("topics"))) / "f.mcap"  # type: ignore[attr-defined]
    write_full_log(path, chunk_size=data.draw(st.sampled_from([512, 4096, 128 * 1024])))
    with FlightLog(path) as log:
        names = sorted({c.topic for c in log.layout.channels.values()})
        topics = set(data.draw(st.lists(st.sampled_from(names), max_size=5)))
        assert _by_topics(log, topics) == _by_filter(log, topics)


def test_a_damaged_chunk_is_reported_and_skipped_alike(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    write_full_log(path, chunk_size=512)
    with FlightLog(path) as log:
        chunks = log.layout.chunks
        assert len(chunks) > 3
        victim = chunks[len(chunks) // 2]
    raw = bytearray(path.read_bytes())
    raw[victim.offset + 80] ^= 0xFF  # inside the compressed records: the CRC fails
    path.write_bytes(bytes(raw))
    topics = {"/swarm/world", "/events", "/drone/1/pose"}
    with FlightLog(path) as a:
        got = _by_topics(a, topics)
        problems_a = [str(p) for p in a.problems]
    with FlightLog(path) as b:
        want = _by_filter(b, topics)
        problems_b = [str(p) for p in b.problems]
    assert got == want and got
    assert problems_a and problems_a == problems_b
    assert f"at byte {victim.offset}: corrupt chunk" in problems_a[0]

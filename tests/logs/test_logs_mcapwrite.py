"""McapFileWriter: batch and scalar paths give a valid, indexed file the mcap library reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from droneswarm.logs import LogError
from droneswarm.logs.mcapwrite import McapFileWriter


def test_batches_split_into_chunks_and_read_back_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    w = McapFileWriter(tmp_path / "w.mcap", chunk_size=2048)
    a = w.register_channel("/a", "mavlink-raw", 0, {"link": "x"})
    b = w.register_channel("/b", "mavlink-raw", 0, {})
    sent = []
    t = 1_000
    for size in (1, 7, 300, 2, 1000):
        datas = [rng.bytes(int(rng.integers(0, 90))) for _ in range(size)]
        ch = rng.choice([a, b], size=size)
        times = t + np.arange(size) * 10
        t += size * 10
        w.add_batch(ch, times, datas)
        sent += list(zip(ch.tolist(), times.tolist(), datas, strict=True))
    w.add_message(b, t, b"scalar")
    sent.append((b, t, b"scalar"))
    w.finish()
    with open(tmp_path / "w.mcap", "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) > 10 and summary.statistics.message_count == len(sent)
        got = [(m.channel_id, m.log_time, m.data) for _, _, m in r.iter_messages()]
        seqs = [m.sequence for _, _, m in r.iter_messages(log_time_order=False)]
    assert got == sent
    assert seqs == list(range(len(sent)))
    assert all(ci.uncompressed_size <= 2048 + 31 + 90 for ci in summary.chunk_indexes)


def test_bad_batches_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    w = McapFileWriter(tmp_path / "w.mcap")
    a = w.register_channel("/a", "mavlink-raw", 0, {})
    with pytest.raises(LogError, match="unregistered channels \\[9\\]"):
        w.add_batch(np.array([a, 9]), np.array([1, 2]), [b"x", b"y"])
    with pytest.raises(LogError, match="shape"):
        w.add_batch(np.array([a]), np.array([1, 2]), [b"x", b"y"])
    w.add_batch(np.array([a]), np.array([5]), [b"ok"])
    w.finish()
    w.finish()  # idempotent
    with pytest.raises(LogError, match="finished"):
        w.add_message(a, 1, b"late")
    with open(tmp_path / "w.mcap", "rb") as f:
        assert [m.data for _, _, m in make_reader(f).iter_messages()] == [b"ok"]

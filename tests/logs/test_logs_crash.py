"""A recording process killed with SIGKILL loses at most the chunk it was filling."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from droneswarm.logs import FlightLog, recover

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent

CHILD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {here!r})
    from droneswarm.logs import FlightRecorder
    from droneswarm.mavlink.raw import RawFrame
    from logs_fixtures import flight_frames

    frames = flight_frames(4, 50.0, 40.0)          # 8000 frames
    head, tail = frames[:-{tail_n}], frames[-{tail_n}:]
    rec = FlightRecorder({path!r}, config={{"crash": True}}, max_chunk_age_s={age})
    for f in head:
        rec.tap(f)
    rec.flush()
    deadline = time.monotonic() + 20
    while rec.stats.messages < len(head) and time.monotonic() < deadline:
        time.sleep(0.005)                           # the writer thread writes the chunks
    print("flushed", len(head), flush=True)
    for f in tail:
        rec.tap(f)
    if {wait_age}:
        deadline = time.monotonic() + 20
        target = rec.stats.chunks + 1
        while rec.stats.chunks < target and time.monotonic() < deadline:
            time.sleep(0.005)
    print("more", len(tail), flush=True)
    sys.stdin.read()                                # block until killed
""")


class _Lines:
    """Lines from a child's stdout with a deadline (unbuffered: select sees every byte)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        self._fd = proc.stdout.fileno()
        self._buf = b""

    def next(self, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._fd], [], [], left)[0]:
                raise AssertionError(f"child said nothing in {timeout_s} s")
            chunk = os.read(self._fd, 4096)
            if not chunk:
                raise AssertionError(f"child exited early: {self._buf!r}")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode().strip()


def _record_and_kill(tmp_path: Path, *, age_s: float, wait_age: bool) -> tuple[Path, int, int]:
    path = tmp_path / "killed.mcap"
    code = CHILD.format(here=str(HERE), path=str(path), tail_n=50, age=age_s, wait_age=wait_age)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, env=env, cwd=ROOT)
    try:
        lines = _Lines(proc)
        flushed = lines.next(30)
        more = lines.next(30)
        assert flushed.startswith("flushed") and more.startswith("more"), (flushed, more)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                pipe.close()
    assert proc.returncode == -signal.SIGKILL
    return path, int(flushed.split()[1]), int(more.split()[1])


def test_sigkill_loses_only_the_open_chunk(tmp_path: Path) -> None:
    path, n_flushed, n_tail = _record_and_kill(tmp_path, age_s=60.0, wait_age=False)
    with FlightLog(path) as log:
        assert not log.complete
        assert "truncated" in str(log.problems[0]) or "without a summary" in str(log.problems[0])
        frames = list(log.raw_frames())
        assert log.config() == {"crash": True}
    assert len(frames) == n_flushed  # every sealed chunk; the 50 in the open chunk lost
    times = [f.time_us for f in frames]
    assert times == sorted(times) and len(set(times)) == len(times)
    rep = recover(path)
    assert rep.messages == n_flushed and not rep.was_complete
    assert "recovered 7950 messages" in str(rep)
    assert rep.out is not None
    with FlightLog(rep.out) as rlog:
        assert rlog.complete and sum(1 for _ in rlog.raw_frames()) == n_flushed
    assert n_tail == 50


def test_sigkill_after_the_age_limit_loses_nothing(tmp_path: Path) -> None:
    t0 = time.monotonic()
    path, n_flushed, n_tail = _record_and_kill(tmp_path, age_s=0.05, wait_age=True)
    with FlightLog(path) as log:
        assert sum(1 for _ in log.raw_frames()) == n_flushed + n_tail
    assert time.monotonic() - t0 < 30

"""SolverProcess: results and exceptions come back, and a process stopped mid-reply never
hangs the parent (what concurrent.futures.ProcessPoolExecutor did, 1 run in 40)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from droneswarm.world.solver_process import RemoteError, SolverProcess, SolverProcessError

ROOT = Path(__file__).resolve().parents[1]


def _square(x: int) -> int:
    return x * x


def _fail(msg: str) -> None:
    raise ValueError(msg)


def _unpicklable() -> object:
    return threading.Lock()


def _blob(n: int) -> bytes:
    return b"x" * n


def _sleep(s: float) -> None:
    time.sleep(s)


def _pid() -> int:
    return os.getpid()


def test_calls_return_results_in_another_process_one_after_another() -> None:
    with SolverProcess() as proc:
        assert [proc.call(_square, i) for i in range(5)] == [0, 1, 4, 9, 16]
        assert proc.call(_pid) == proc.pid != os.getpid()
    assert not proc.alive


def test_an_exception_comes_back_as_itself_with_its_remote_traceback() -> None:
    with SolverProcess() as proc:
        with pytest.raises(ValueError, match="no estimate") as info:
            proc.call(_fail, "no estimate")
        assert isinstance(info.value.__cause__, RemoteError)
        assert "_fail" in str(info.value.__cause__)
        assert proc.call(_square, 3) == 9  # the process goes on


def test_a_result_that_does_not_pickle_is_a_remote_error_naming_the_function() -> None:
    with SolverProcess() as proc:
        with pytest.raises(RemoteError, match="_unpicklable"):
            proc.call(_unpicklable)
        assert proc.call(_square, 4) == 16


def test_a_call_after_close_is_refused_by_name() -> None:
    proc = SolverProcess()
    proc.close()
    proc.close()  # idempotent
    with pytest.raises(SolverProcessError, match="closed"):
        proc.call(_square, 2)


def test_close_during_a_call_stops_it_and_the_call_says_so() -> None:
    proc = SolverProcess()
    assert proc.call(_square, 1) == 1  # started and serving
    errors: list[BaseException] = []

    def run() -> None:
        try:
            proc.call(_sleep, 600.0)
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=run)
    t.start()
    proc.close()
    t.join(timeout=30)
    assert not t.is_alive()
    assert len(errors) == 1 and isinstance(errors[0], SolverProcessError)
    assert not proc.alive


def test_a_process_killed_mid_reply_is_an_end_of_file_to_its_reader() -> None:
    """The pool's hang, made deterministic: nobody reads, so the process blocks in the
    middle of writing a 20 MB reply (the pipe holds 64 kB); it is then killed. The
    reader must get an end of file, not wait for the rest of the message for good."""
    proc = SolverProcess()
    try:
        proc._conn.send((_blob, (20_000_000,)))
        assert proc._conn.poll(60.0)  # the reply has started: the process is mid-write
        proc._proc.kill()
        proc._proc.join(30)
        got: list[BaseException] = []

        def read() -> None:
            try:
                proc._conn.recv()
            except BaseException as exc:
                got.append(exc)

        t = threading.Thread(target=read, daemon=True)
        t.start()
        t.join(timeout=30)
        assert not t.is_alive(), "the reader waits on a partial message"
        assert len(got) == 1 and isinstance(got[0], (EOFError, OSError))
    finally:
        proc.close()


def test_a_program_that_closes_its_stream_during_a_large_reply_exits() -> None:
    """End to end in a child interpreter: a world stream's merge process replying with a
    large result while the stream closes; the interpreter must exit (it joined a stuck
    pool thread at exit before)."""
    script = textwrap.dedent("""
        import threading
        from droneswarm.world.solver_process import SolverProcess, SolverProcessError
        from tests.test_solver_process import _blob

        def swallow(proc, n):
            try:
                proc.call(_blob, n)
            except SolverProcessError:
                pass

        for n in (5_000_000, 20_000_000, 40_000_000):
            proc = SolverProcess()
            proc.call(_blob, 10)
            t = threading.Thread(target=swallow, args=(proc, n))
            t.start()
            proc.close()
            t.join(30)
            assert not t.is_alive()
        print("exited")
    """)
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "exited"


def test_a_solve_past_its_timeout_stops_the_process_and_says_so() -> None:
    """A hung solve must not hold the merge for the rest of the flight: the call gives up
    after its timeout, the process is stopped, and later calls are refused by name."""
    from droneswarm.world.solver_process import SolverTimeoutError

    with SolverProcess() as proc:
        assert proc.call(_square, 4, timeout_s=30.0) == 16  # answered in time: nothing stops
        t0 = time.monotonic()
        with pytest.raises(SolverTimeoutError, match=r"_sleep.*did not answer within 0.2 s"):
            proc.call(_sleep, 600.0, timeout_s=0.2)
        assert time.monotonic() - t0 < 15.0  # not the 600 s the solve wanted
        assert not proc.alive
        with pytest.raises(SolverProcessError, match="closed"):
            proc.call(_square, 2)
        with pytest.raises(ValueError, match="timeout_s must be > 0"):
            proc.call(_square, 2, timeout_s=0.0)

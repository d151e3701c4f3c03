"""SolverProcess: one spawned process that runs the background merge's solves, one at a
time, over a pipe whose far end only that process holds.

Why not concurrent.futures.ProcessPoolExecutor: its manager thread reads each result
from a pipe whose write end the parent holds too. A worker stopped while it is writing a
result (a merge solution is megabytes) leaves a partial message that no end of file will
ever finish, the manager thread waits on it for good, and the interpreter, which joins
that thread at exit, never exits: a mission script printed its result and then hung
(1 run in 40; with a 400 MB reply stopped 0.3-1.0 s in, the pool hung in 6 of 7 runs).
Here the parent closes its copy of the process's end once the process has started, so
the process's death is an end of file to whoever is reading (`tests/test_solver_process.py`
kills it mid-reply): `call` raises SolverProcessError and `close` always returns.

A call may be given a timeout: a solve that has not started answering by then (a hung
solver, a graph far beyond what the fleet was sized for) stops the process, and the call
raises SolverTimeoutError; the caller starts a new process for its next solve.
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from droneswarm.errors import DroneswarmError

JOIN_TIMEOUT_S = 10.0  # how long close() waits for the stopped process before killing it


class SolverProcessError(DroneswarmError):
    """The solver process is closed, or ended (killed, crashed) during a call."""


class SolverTimeoutError(SolverProcessError):
    """A solve did not answer within its timeout: the process was stopped (it is no longer
    alive; a new SolverProcess is needed)."""


class RemoteError(DroneswarmError):
    """A solve raised in the solver process an exception that could not be sent back as
    itself (it does not pickle); the message holds its traceback there."""


def _serve(conn: Connection, init: Callable[..., None] | None, init_args: tuple[Any, ...]
           ) -> None:
    """The process's loop: run each (fn, args) received and send back ("ok", result,
    "") or ("error", exception, its traceback here); end at the parent's end of file.
    Ctrl-C reaches the whole process group: the parent decides, and closes us."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if init is not None:
        init(*init_args)
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            reply: tuple[str, object, str] = ("ok", fn(*args), "")
        except BaseException as exc:  # sent back to the caller, as a pool would
            reply = ("error", exc, "".join(traceback.format_exception(exc)))
        try:
            conn.send(reply)
        except (EOFError, OSError):  # the parent is gone: nobody to answer
            return
        except Exception:  # the result or the exception does not pickle (before a byte
            # of it is written: send pickles first)
            text = reply[2] or f"the result of {getattr(fn, '__name__', fn)!r} does not pickle"
            conn.send(("error", RemoteError(text), text))


class SolverProcess:
    """A spawned process running `call(fn, *args)` one at a time (fn and args pickle;
    spawn: the process imports what fn needs, so nothing of the parent's threads leaks
    in). `init(*init_args)` runs in it first (e.g. lower its priority). A context
    manager; close() stops the process, a call in progress included, and never hangs."""

    def __init__(self, init: Callable[..., None] | None = None,
                 init_args: tuple[Any, ...] = (), name: str = "droneswarm-solver") -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, theirs = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_serve, args=(theirs, init, init_args), name=name,
                                 daemon=True)
        self._call_lock = threading.Lock()
        self._stop_lock = threading.Lock()
        self._closed = False
        try:
            self._proc.start()
        finally:
            theirs.close()  # only the process holds its end: its death is our end of file

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def __enter__(self) -> SolverProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def call(self, fn: Callable[..., Any], *args: object, timeout_s: float | None = None
             ) -> Any:
        """fn(*args) in the process; its exception is raised here as itself (its traceback
        there as the cause). Raises SolverProcessError when the process is closed or ends
        during the call, SolverTimeoutError (stopping the process) when the reply has not
        begun within timeout_s of sending (None: wait as long as it takes; a reply that has
        begun is read to its end, or to the process's end)."""
        if timeout_s is not None and not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0 or None, got {timeout_s}")
        with self._call_lock:
            if self._closed:
                raise SolverProcessError("the solver process is closed")
            try:
                self._conn.send((fn, args))
                if timeout_s is not None and not self._conn.poll(timeout_s):
                    self._closed = True
                    self._stop()
                    raise SolverTimeoutError(
                        f"the solve ({getattr(fn, '__name__', fn)}) did not answer within "
                        f"{timeout_s:g} s: the solver process (pid {self._proc.pid}) was "
                        f"stopped")
                kind, value, remote_tb = self._conn.recv()
            except (EOFError, OSError) as exc:
                code = self._proc.exitcode
                why = ("it was closed" if self._closed
                       else f"it ended with exit code {code}" if code is not None
                       else "its pipe broke")
                raise SolverProcessError(f"the solver process (pid {self._proc.pid}) stopped "
                                         f"during a solve: {why}") from exc
        if kind == "error":
            assert isinstance(value, BaseException)
            raise value from RemoteError(f"in the solver process:\n{remote_tb}")
        return value

    def _stop(self) -> None:
        """Terminate the process (kill it if it has not ended JOIN_TIMEOUT_S later); one
        thread at a time (a timed-out call and close() may both stop it)."""
        with self._stop_lock:
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(JOIN_TIMEOUT_S)
                if self._proc.is_alive():
                    self._proc.kill()
                    self._proc.join(JOIN_TIMEOUT_S)

    def close(self) -> None:
        """Stop the process (a solve in progress is abandoned: its caller gets
        SolverProcessError) and wait for it; idempotent."""
        self._closed = True
        self._stop()
        # a call in progress has had its end of file; close the pipe once it let go
        if self._call_lock.acquire(timeout=JOIN_TIMEOUT_S):
            try:
                self._conn.close()
            finally:
                self._call_lock.release()

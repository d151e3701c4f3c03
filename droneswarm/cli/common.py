"""What every `droneswarm` command shares: --config/--set, help that shows defaults, and
running a coroutine so that SIGINT and SIGTERM end it cleanly.

The CLI modules import the stack (settings, jobs, GTSAM, scipy, matplotlib) inside their
handlers, not at the top: building the parser stays cheap, so `--help` and a usage error
cost a fraction of a second instead of seconds (tests/cli/test_cli_imports.py).
"""

from __future__ import annotations

import argparse
import asyncio
import signal
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from droneswarm.settings import SwarmSettings


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Each option's default in its help (unless the help states it, or there is none);
    descriptions keep their line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if ("default" in text or default is None or default is False or default == []
                or default is argparse.SUPPRESS or not action.option_strings):
            return text
        return f"{text} (default: {default})"


def add_config_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("settings (sections of droneswarm.settings.SwarmSettings)")
    g.add_argument("--config", type=Path, metavar="FILE",
                   help="JSON settings file; unknown keys are refused by name")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="one setting, e.g. fusion.gate_confidence=0.99 (repeatable)")


def settings_of(args: argparse.Namespace) -> SwarmSettings:
    from droneswarm.settings import settings_from

    return settings_from(getattr(args, "config", None), getattr(args, "overrides", []) or [])


class Interrupted(Exception):
    """The command was stopped by SIGINT or SIGTERM (exit 128 + signal number)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


Register = Callable[[Callable[[], None]], None]


def run(main: Callable[[Register], Coroutine[Any, Any, int]], graceful: bool = True) -> int:
    """asyncio.run(main(register)) with SIGINT and SIGTERM handled alike.

    graceful: the first signal calls the hooks `main` registered (FlightJob.stop ends the
    flight cleanly), a second one cancels; otherwise the first signal cancels the command,
    whose context managers still close what it opened. Returns main's exit code, or
    128 + the signal number when a signal ended it.
    """
    got: list[int] = []
    hooks: list[Callable[[], None]] = []

    def register(hook: Callable[[], None]) -> None:
        hooks.append(hook)

    async def wrapper() -> int:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None

        def on_signal(signum: int) -> None:
            got.append(signum)
            if graceful and hooks and len(got) == 1:
                for h in hooks:
                    h()
            else:
                task.cancel()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
        try:
            return await main(register)
        except asyncio.CancelledError:
            if got:
                raise Interrupted(got[0]) from None
            raise
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    code = asyncio.run(wrapper())
    return 128 + got[0] if got else code

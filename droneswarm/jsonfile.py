"""Reading a JSON object a user gave us (a settings file, a scenario, a field or a
QGroundControl .plan), with one error message per way it can be wrong: missing,
unreadable, not UTF-8, not JSON (line and column), not an object."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from droneswarm.errors import ConfigError, DroneswarmError


def read_json_object(path: Path, what: str,
                     error: type[DroneswarmError] = ConfigError) -> dict[str, Any]:
    """The JSON object in `path`; else `error` naming `what` ("config", "scenario", "field",
    "plan") and the file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} file {path} does not exist") from None
    except OSError as exc:
        raise error(f"{what} file {path}: cannot read it: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} file {path}: not UTF-8 text (byte {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{what} file {path}: not valid JSON (line {exc.lineno} col {exc.colno}): "
                    f"{exc.msg}") from None
    if not isinstance(data, dict):
        raise error(f"{what} file {path}: expected a JSON object at the top, got "
                    f"{type(data).__name__}")
    return data

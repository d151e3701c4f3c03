"""Run folders: `logs/<UTC time>-<name>/`, never reused, and a `logs/latest` link to the newest.

Each run gets its own folder (KISS-ICP's habit), so a new run can never overwrite an old
log: the folder is created with `mkdir(exist_ok=False)`, and a name collision (two runs in
the same second) gets a `-2`, `-3`, ... suffix. `latest` is repointed atomically: a
temporary symlink is created beside it and renamed over it.
"""

from __future__ import annotations

import os
import re
from datetime import UTC, datetime
from pathlib import Path

from droneswarm.logs.errors import LogError

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
LATEST = "latest"


def new_run_dir(
    root: Path = Path("logs"), name: str = "flight", *, now: datetime | None = None,
    latest: bool = True,
) -> Path:
    """Create and return `root/<YYYYmmddTHHMMSSZ>-<name>[-k]/`; point `root/latest` at it
    (unless latest=False: a job that may still fail points it with `point_latest` once
    it has something worth finding).

    name: letters, digits, '.', '_' or '-' (it becomes part of a path).
    now: the UTC time to stamp (default: the current time), for tests.
    """
    if not _NAME_RE.match(name) or name == LATEST:
        raise LogError(root, f"run name {name!r} must be letters, digits, '.', '_' or '-'")
    stamp = (now or datetime.now(UTC)).astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")
    root.mkdir(parents=True, exist_ok=True)
    base = f"{stamp}-{name}"
    for k in range(1, 10_000):
        run = root / (base if k == 1 else f"{base}-{k}")
        try:
            run.mkdir(exist_ok=False)
        except FileExistsError:
            continue
        if latest:
            point_latest(root, run)
        return run
    raise LogError(root, f"could not find a free run folder name for {base!r}")


def point_latest(root: Path, run: Path) -> None:
    """Repoint `root/latest` at run folder `run` (atomically)."""
    link = root / LATEST
    tmp = root / f".{LATEST}.{os.getpid()}.tmp"
    tmp.unlink(missing_ok=True)
    os.symlink(run.name, tmp)
    os.replace(tmp, link)

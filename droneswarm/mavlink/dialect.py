"""The droneswarm MAVLink dialect: ardupilotmega.xml (with common.xml) plus TARGET_RELATIVE.

Why: TARGET_RELATIVE carries a detection's position with its standard deviation, which
fusion needs, but no dialect shipped with pymavlink 2.4.50 contains it; ardupilotmega.xml
(which includes common.xml) is the base so that ArduPilot's own messages (AHRS,
EKF_STATUS_REPORT, SIMSTATE, ...) decode on live links, replay and import. We ship the XML
(droneswarm.xml, beside this file) and build the Python module with pymavlink's own mavgen
the first time it is needed. The module is cached under a name that hashes the XML and
the pymavlink version, so an upgrade of either regenerates it; generation writes to a
temporary file and renames it, so two processes (the supervisor and a sitl fleet) racing
on first use both end with a complete module. Its bytecode is written beside it
(`__pycache__`, also atomically) even where Python is told not to write bytecode
(PYTHONDONTWRITEBYTECODE): the module is 2.3 MB of source, and compiling it took 0.35 s of
every process start (each CLI run, each sitl fleet) against 0.03 s to load it compiled.

Everything in droneswarm and sitl gets its MAVLink classes from `load_dialect()`.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import py_compile
import shutil
import sys
import tempfile
import types
from functools import cache
from pathlib import Path

XML_PATH = Path(__file__).with_name("droneswarm.xml")
MODULE_NAME = "droneswarm_mavlink_v20"


class DialectError(RuntimeError):
    """The dialect could not be generated or loaded."""


def _cache_dirs() -> list[Path]:
    env = os.environ.get("DRONESWARM_DIALECT_CACHE")
    dirs = [Path(env)] if env else []
    dirs.append(Path(__file__).with_name("_generated"))
    dirs.append(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "droneswarm")
    return dirs


def _fingerprint() -> str:
    import pymavlink

    h = hashlib.sha256(XML_PATH.read_bytes())
    h.update(getattr(pymavlink, "__version__", "unknown").encode())
    return h.hexdigest()[:16]


def _generate(out_py: Path) -> None:
    """Run mavgen (Python3, wire protocol 2.0) on droneswarm.xml into out_py, atomically."""
    import pymavlink
    from pymavlink.generator import mavgen

    v20 = Path(pymavlink.__file__).parent / "dialects" / "v20"
    out_py.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="droneswarm-dialect-") as tmp:
        tmp_dir = Path(tmp)
        # mavgen resolves <include> relative to the XML: put pymavlink's XMLs beside ours.
        for src in v20.glob("*.xml"):  # ardupilotmega.xml's includes, transitively
            shutil.copy(src, tmp_dir / src.name)
        xml = tmp_dir / "droneswarm.xml"
        shutil.copy(XML_PATH, xml)
        opts = types.SimpleNamespace(
            output=str(tmp_dir / "gen.py"),
            language="Python3",
            wire_protocol="2.0",
            validate=False,
            error_limit=200,
            strict_units=False,
        )
        with contextlib.redirect_stdout(io.StringIO()):  # mavgen narrates every step
            ok = mavgen.mavgen(opts, [str(xml)])
        if not ok:
            raise DialectError(f"mavgen failed on {XML_PATH}")
        fd, tmp_out = tempfile.mkstemp(dir=out_py.parent, suffix=".tmp")
        os.close(fd)
        shutil.copy(tmp_dir / "gen.py", tmp_out)
        os.replace(tmp_out, out_py)


def _compile(py: Path) -> None:
    """Write py's bytecode where the import system looks for it, unless it is there and
    current. py_compile writes atomically (a racing process reads old or new bytes, never
    half) and ignores sys.dont_write_bytecode, which the import would obey."""
    pyc = Path(importlib.util.cache_from_source(str(py)))
    if pyc.exists() and pyc.stat().st_mtime >= py.stat().st_mtime:
        return
    try:
        py_compile.compile(str(py), cfile=str(pyc), doraise=True)
    except py_compile.PyCompileError as exc:
        raise DialectError(f"generated dialect {py} does not compile: {exc.msg}") from exc


@cache
def load_dialect() -> types.ModuleType:
    """Return the generated pymavlink module (MAVLink class, MAVLink_*_message, constants)."""
    fname = f"{MODULE_NAME}_{_fingerprint()}.py"
    errors: list[str] = []
    for d in _cache_dirs():
        path = d / fname
        try:
            if not path.exists():
                _generate(path)
        except OSError as exc:  # read-only install dir: try the next cache
            errors.append(f"{d}: {exc}")
            continue
        with contextlib.suppress(OSError):  # a read-only cache: import it from source
            _compile(path)
        spec = importlib.util.spec_from_file_location(MODULE_NAME, path)
        if spec is None or spec.loader is None:
            raise DialectError(f"cannot import generated dialect {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[MODULE_NAME] = module
        spec.loader.exec_module(module)
        return module
    raise DialectError("no writable cache for the MAVLink dialect: " + "; ".join(errors))

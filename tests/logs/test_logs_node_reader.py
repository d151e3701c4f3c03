"""The logs read by @mcap/core (Foxglove's MCAP library) under Node.js, against Python's reader."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import pytest
from logs_fixtures import flight_frames, write_full_log
from mcap.reader import make_reader

from droneswarm.logs import import_tlog, recover

NODE_DIR = Path(__file__).resolve().parent.parent / "node"
SCRIPT = NODE_DIR / "read_mcap.mjs"
HOW = "run `make test` (it installs Node.js and the npm packages of tests/node)"


def node_read(path: Path) -> dict:
    node = shutil.which("node")
    if node is None:
        pytest.fail(f"Node.js is not installed: {HOW}")
    for pkg in ("@mcap/core", "fzstd", "ajv", "@foxglove/schemas"):
        if not (NODE_DIR / "node_modules" / pkg).is_dir():
            pytest.fail(f"tests/node/node_modules/{pkg} is missing: {HOW}")
    proc = subprocess.run([node, str(SCRIPT), str(path)], capture_output=True, text=True,
                          timeout=50, cwd=NODE_DIR)
    assert proc.stdout, proc.stderr
    out = json.loads(proc.stdout)
    assert proc.returncode == 0 and out["errors"] == [], out["errors"]
    return out


def python_counts(path: Path) -> dict[str, int]:
    with open(path, "rb") as f:
        return dict(Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages()))


def test_recorded_log_reads_in_mcap_core(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    write_full_log(path, flight_frames(4, 40.0, 5.0), chunk_size=8 * 1024)
    out = node_read(path)
    assert out["counts"] == python_counts(path)
    assert out["stream_counts"] == out["counts"]
    assert out["foxglove_schema_mismatch"] == [] and out["invalid_json_messages"] == 0
    assert out["chunks"] >= 2 and out["messages"] == sum(out["counts"].values())
    assert set(out["metadata"]) == {"droneswarm", "config", "scenario"}
    assert set(out["attachments"]) == {"config.json", "scenario.json"}
    assert "/swarm/landmarks" in out["counts"] and "/drone/1/fix" in out["counts"]


def test_recovered_and_imported_logs_read_in_mcap_core(tmp_path: Path, shared_data: Path) -> None:
    path = tmp_path / "flight.mcap"
    write_full_log(path, flight_frames(2, 40.0, 5.0))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    rep = recover(cut)
    assert rep.out is not None
    assert node_read(rep.out)["counts"] == python_counts(rep.out)
    imp = tmp_path / "imp.mcap"
    import_tlog(shared_data / "tlogs" / "arduplane_vtol_sitl.tlog", imp)
    out = node_read(imp)
    assert out["counts"] == python_counts(imp)
    assert out["counts"]["/drone/1/fix"] > 100

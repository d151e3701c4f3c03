"""`droneswarm logs import|info|recover|export` and `replay` of imports and recovered logs,
through the CLI's entry point: output, one-line errors with exit 2, nothing left behind."""

from __future__ import annotations

from pathlib import Path

import pytest
from tlog_fixtures import write_tlog

from droneswarm.cli.main import main
from droneswarm.logs import FlightLog


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_import_info_export_recover_replay(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    src = write_tlog(tmp_path / "gen.tlog")
    mcap = tmp_path / "gen.mcap"
    code, out, _ = _run(capsys, "logs", "import", str(src))
    assert code == 0 and "LocationFix" in out and mcap.is_file()
    code, out, _ = _run(capsys, "logs", "info", str(mcap))
    assert code == 0 and "complete" in out and "duration 19.80" in out
    assert "/drone/1/tf" in out and "metadata config: 2 keys (dialect, imported_from)" in out
    code, out, err = _run(capsys, "logs", "export", str(mcap), "--out", str(tmp_path / "x"))
    assert code == 0 and "drone1_world: 85 rows" in out and err == ""
    # a truncated copy: info counts it, recover repairs it, replay reads the repair
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap.read_bytes()[: mcap.stat().st_size * 2 // 3])
    code, out, _ = _run(capsys, "logs", "info", str(cut))
    assert code == 0 and "incomplete" in out and "None" not in out
    code, out, err = _run(capsys, "logs", "export", str(cut), "--out", str(tmp_path / "y"))
    assert code == 0 and "damaged" in err
    code, out, _ = _run(capsys, "logs", "recover", str(cut))
    rec = tmp_path / "cut.recovered.mcap"
    assert code == 0 and rec.is_file()
    logs = tmp_path / "replays"
    for log in (mcap, rec):
        code, out, err = _run(capsys, "replay", str(log), "--logs", str(logs))
        assert code == 0, err
        assert "ignored: dialect, imported_from" in out
    code, out, err = _run(capsys, "replay", str(mcap), "--start", "5", "--end", "10",
                          "--logs", str(logs))
    assert code == 0 and "replayed 125 frames" in out
    assert len(list(logs.iterdir())) == 3
    part = Path(next(ln for ln in out.splitlines() if ln.startswith("new log: "))[9:])
    assert part.parent == logs
    with FlightLog(part) as log:
        assert 4.7 < log.duration_s < 5.0  # only the part asked for, on the recorded clock


@pytest.mark.parametrize("argv_tail, message", [
    (("logs", "import", "{readme}"), "not a .tlog"),
    (("logs", "import", "{mcap}"), "is an MCAP log, not a .tlog"),
    (("logs", "import", "{tlog}", "--out", "{mcap}"), "refusing to overwrite"),
    (("logs", "info", "{readme}"), "not an MCAP file"),
    (("logs", "info", "{missing}"), "cannot open"),
    (("replay", "{mcap}", "--start", "50"), "outside the log"),
    (("replay", "{mcap}", "--start", "3", "--end", "2"), "not after start"),
])
def test_failures_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          argv_tail: tuple[str, ...], message: str) -> None:
    tlog = write_tlog(tmp_path / "gen.tlog")
    mcap = tmp_path / "gen.mcap"
    assert main(["logs", "import", str(tlog)]) == 0
    readme = tmp_path / "README.md"
    readme.write_text("# droneswarm\n" * 100)
    names = {"readme": readme, "mcap": mcap, "tlog": tlog, "missing": tmp_path / "no.mcap"}
    capsys.readouterr()
    before = sorted(p.name for p in tmp_path.rglob("*"))
    argv = [a.format(**names) for a in argv_tail]
    if argv[0] == "replay":
        argv += ["--logs", str(tmp_path / "replays")]
    code, out, err = _run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("droneswarm: error:") and message in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing left behind


@pytest.mark.parametrize("argv, port", [([], None), (["--live"], 8765), (["--live", "0"], 0),
                                        (["--live", "9000"], 9000)])
def test_fly_live_flag(argv: list[str], port: int | None) -> None:
    from droneswarm.cli.fly import request_of
    from droneswarm.cli.main import build_parser

    args = build_parser().parse_args(["fly", "--drones", "2", *argv])
    assert request_of(args).live_port == port

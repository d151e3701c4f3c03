"""summary.json and summary.txt: the run's summary for scripts and for people.

summary.json (strict JSON: no NaN or Infinity, a missing number is null; distances in
metres, times in seconds; drone and tag ids are ints in lists and strings as object keys):

    {
      "format": "droneswarm.summary", "version": 1,
      "has_truth": bool,                      # errors are null without ground truth
      "interrupted": bool,
      "on_exit": {"<sysid>": str},            # what each vehicle was told when interrupted
      "landmarks": [{"tag_id", "error_m"|null, "sigma_m", "n_accepted", "n_rejected",
                     "best_single_error_m"|null, "best_single_drone"|null,
                     "seen_by": [sysid], "rule": "information-sum"|"covariance-intersection"}],
      "drones": [{"sysid", "frame": "gps"|"merged"|"unaligned", "frame_known", "link_ok",
                  "ate_before_m"|null, "ate_after_m"|null, "accepted", "rejected",
                  "faulty", "evidence": str, "evidence_short": str}],
      "quarantined": [sysid],                 # = faulty_drones (kept for older scripts)
      "faulty_drones": [sysid],
      "trust": {"<sysid>": {"accepted", "rejected", "quarantined", "evidence"}},
      "targets": [{"target_id", "error_m"}],
      "target_errors_m": {"<target id>": float},
      "bytes": {"shared", "raw", "raw_over_shared"|null},
      "bytes_shared", "bytes_raw",            # the same two, flat
      "solo_vs_fused": [{"sysid", "n_tags", "solo_rms_m", "fused_rms_m",
                         "tags": [{"tag_id", "own_error_m", "fused_error_m"}]}],
      "fused_beats_every_drone": bool|null,
      "fused_never_worse": bool|null,         # ties pass (a tag only that drone saw)
      "verdict": {"beats": bool|null, "never_worse": bool|null, "text": [str],
                  "shortfalls": [{"sysid", "n_tags", "solo_rms_m", "fused_rms_m",
                                  "margin_m", "margin_pct", "worse_tags": [tag_id],
                                  "reasons": [str]}]},
      "phases": [{"name", "drones": [sysid], "wall_s", "uploads": {"<sysid>": str},
                  "outcomes": {"<sysid>": {"completed", "finished", "last_item", "total",
                                           "reason"}}}],
      "warnings": [str],
      "notes": [str]                          # the world build's notes
    }

`extra` keys given to write_summary_files are added at the top level (never replacing one
of the above).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from droneswarm.report.summary import FlightSummary, RunInfo
from droneswarm.report.tables import summary_text
from droneswarm.report.verdict import verdict

FORMAT = "droneswarm.summary"
VERSION = 1


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def plain(v: object) -> object:
    """v as JSON data: non-finite floats -> None, numpy scalars and arrays -> Python,
    mapping keys -> str, tuples and sets -> lists (sets sorted); anything else -> str(v)."""
    if isinstance(v, np.generic | np.ndarray):
        return plain(v.tolist())
    if isinstance(v, float):
        return _num(v)
    if v is None or isinstance(v, bool | int | str):
        return v
    if isinstance(v, Mapping):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, set | frozenset):
        return [plain(x) for x in sorted(v, key=repr)]
    if isinstance(v, list | tuple):
        return [plain(x) for x in v]
    return str(v)


def summary_json(s: FlightSummary, run: RunInfo | None = None) -> dict[str, object]:
    """The document described in the module docstring, as plain JSON-able data."""
    run = run or RunInfo()
    v = verdict(s)
    drones = [{
        "sysid": d.sysid, "frame": d.frame, "frame_known": d.frame_known, "link_ok": d.link_ok,
        "ate_before_m": _num(d.ate_before_m), "ate_after_m": _num(d.ate_after_m),
        "accepted": d.accepted, "rejected": d.rejected, "faulty": d.faulty,
        "evidence": d.evidence, "evidence_short": d.evidence_short,
    } for d in s.drones]
    shared, raw = s.bytes_shared, s.bytes_raw
    return {
        "format": FORMAT, "version": VERSION, "has_truth": s.has_truth,
        "interrupted": run.interrupted,
        "on_exit": {str(k): w for k, w in sorted(run.on_exit.items())},
        "landmarks": [{
            "tag_id": r.tag_id, "error_m": _num(r.error_m), "sigma_m": _num(r.sigma_m),
            "n_accepted": r.n_accepted, "n_rejected": r.n_rejected,
            "best_single_error_m": _num(r.best_single_error_m),
            "best_single_drone": r.best_single_drone, "seen_by": list(r.seen_by),
            "rule": r.rule,
        } for r in s.landmarks],
        "drones": drones,
        "quarantined": list(s.quarantined),
        "faulty_drones": list(s.quarantined),
        "trust": {str(d.sysid): {"accepted": d.accepted, "rejected": d.rejected,
                                 "quarantined": d.faulty, "evidence": d.evidence}
                  for d in s.drones},
        "targets": [{"target_id": t, "error_m": _num(e)}
                    for t, e in sorted(s.target_errors_m.items())],
        "target_errors_m": {str(t): _num(e) for t, e in sorted(s.target_errors_m.items())},
        "bytes": {"shared": shared, "raw": raw,
                  "raw_over_shared": raw / shared if shared else None},
        "bytes_shared": shared, "bytes_raw": raw,
        "solo_vs_fused": [{
            "sysid": r.sysid, "n_tags": r.n_tags, "solo_rms_m": _num(r.solo_rms_m),
            "fused_rms_m": _num(r.fused_rms_m),
            "tags": [{"tag_id": t.tag_id, "own_error_m": _num(t.own_error_m),
                      "fused_error_m": _num(t.fused_error_m)} for t in r.tags],
        } for r in s.solo],
        "fused_beats_every_drone": v.beats,
        "fused_never_worse": v.never_worse,
        "verdict": {"beats": v.beats, "never_worse": v.never_worse, "text": v.lines(),
                    "shortfalls": [{
            "sysid": f.sysid, "n_tags": f.n_tags, "solo_rms_m": _num(f.solo_rms_m),
            "fused_rms_m": _num(f.fused_rms_m), "margin_m": _num(f.margin_m),
            "margin_pct": _num(f.margin_pct), "worse_tags": list(f.worse_tags),
            "reasons": list(f.reasons)} for f in v.shortfalls]},
        "phases": [{"name": p.name, "drones": list(p.drones), "wall_s": _num(p.wall_s),
                    "uploads": {str(k): u for k, u in sorted(p.uploads.items())},
                    "outcomes": {str(k): dataclasses.asdict(o)
                                 for k, o in sorted(p.outcomes.items())}}
                   for p in run.phases],
        "warnings": list(run.warnings),
        "notes": list(s.notes),
    }


def dumps(doc: Mapping[str, object]) -> str:
    """Strict JSON (allow_nan=False: a NaN that slipped through is an error, not output)."""
    return json.dumps(doc, indent=2, allow_nan=False)


def write_summary_files(run_dir: Path, s: FlightSummary, run: RunInfo | None = None,
                        extra: Mapping[str, object] | None = None) -> tuple[Path, Path]:
    """summary.txt (the text `droneswarm fly` prints) and summary.json in run_dir."""
    doc = summary_json(s, run)
    for k, val in (extra or {}).items():
        doc.setdefault(str(k), plain(val))
    txt = run_dir / "summary.txt"
    txt.write_text(summary_text(s, run))
    js = run_dir / "summary.json"
    js.write_text(dumps(doc) + "\n")
    return txt, js

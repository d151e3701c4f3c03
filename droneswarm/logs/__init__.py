"""droneswarm.logs: MCAP flight logs that Foxglove opens, deterministic replay, .tlog import.

- `new_run_dir(root, name)`: a fresh `logs/<UTC time>-<name>/` and the `logs/latest` link.
- `FlightRecorder(path, config=..., scenario=...)`: `.tap` (a RawTap), `.raw_sink(link,
  direction)` (the same without a RawFrame per frame) and the decoded channels.
- `FlightLog(path)`: read by channel and time (truncated files too), world model at t
  seconds from the log's start; `log_info(path)`: duration, span, metadata, counts, damage.
- `recover(path, out)`, `replay_frames(log, feed, rate=..., start_s=, end_s=)`,
  `read_tlog`, `import_tlog`, `export_tum`, `export_landmarks_csv`, `compare_logs`
  (replay equality), `whatif_diff` (what a what-if changed).
- `LiveServer`: the recorder's channels live over the Foxglove WebSocket protocol.
Layout, encodings and the one clock: droneswarm.logs.schemas; a Foxglove layout:
`FOXGLOVE_LAYOUT` (droneswarm/logs/foxglove_layout.json).
"""

from droneswarm.logs.compare import LogComparison, compare_logs
from droneswarm.logs.errors import LogError
from droneswarm.logs.export import ExportReport, export_landmarks_csv, export_tum
from droneswarm.logs.info import LogInfo, log_info
from droneswarm.logs.live import LiveServer
from droneswarm.logs.reader import ChannelInfo, FlightLog, LogMessage
from droneswarm.logs.recorder import FlightRecorder
from droneswarm.logs.recover import RecoverReport, recover
from droneswarm.logs.replay import ReplayStats, recorded_links, replay_frames
from droneswarm.logs.runs import new_run_dir, point_latest
from droneswarm.logs.schemas import FOXGLOVE_LAYOUT
from droneswarm.logs.tlog import ImportReport, import_tlog, read_tlog
from droneswarm.logs.whatif import WhatIfDiff, whatif_diff

__all__ = [
    "FOXGLOVE_LAYOUT",
    "ChannelInfo",
    "ExportReport",
    "FlightLog",
    "FlightRecorder",
    "ImportReport",
    "LiveServer",
    "LogInfo",
    "LogComparison",
    "LogError",
    "LogMessage",
    "RecoverReport",
    "ReplayStats",
    "WhatIfDiff",
    "compare_logs",
    "export_landmarks_csv",
    "export_tum",
    "import_tlog",
    "log_info",
    "new_run_dir",
    "point_latest",
    "read_tlog",
    "recorded_links",
    "recover",
    "replay_frames",
    "whatif_diff",
]

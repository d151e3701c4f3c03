"""whatif_diff(): what a replay under other settings changed against the recording.

A what-if replay rebuilds the world model from the same recorded frames under new
settings. The user's question is "what changed?", so this compares the two final world
models and the two configurations and lists, in order: settings that differ (dotted
keys), landmarks added, removed or moved (by more than `move_tol_m`, with the distance),
rejection counts (the world's total and per landmark), and trust (drones quarantined or
released, with the evidence). With nothing to list it says "same result as the
recording" (settings may still differ: they are listed, and the result said to be the
same).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from droneswarm.world import WorldModel

SAME = "same result as the recording"


@dataclass
class WhatIfDiff:
    settings: list[str] = field(default_factory=list)  # "key: old -> new"
    landmarks: list[str] = field(default_factory=list)  # added / removed / moved
    rejections: list[str] = field(default_factory=list)
    trust: list[str] = field(default_factory=list)

    @property
    def same_result(self) -> bool:
        return not (self.landmarks or self.rejections or self.trust)

    def __str__(self) -> str:
        lines = [f"setting {s}" for s in self.settings]
        if self.same_result:
            lines.append(SAME)
            return "\n".join(lines)
        lines += [f"landmark {s}" for s in self.landmarks]
        lines += [f"rejections: {s}" for s in self.rejections]
        lines += [f"trust: {s}" for s in self.trust]
        return "\n".join(lines)


def flatten(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}."""
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def settings_diff(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    a, b = flatten(old), flatten(new)
    out = []
    for k in sorted(set(a) | set(b)):
        if k not in b:
            out.append(f"{k}: {a[k]!r} -> (not set)")
        elif k not in a:
            out.append(f"{k}: (not set) -> {b[k]!r}")
        elif a[k] != b[k]:
            out.append(f"{k}: {a[k]!r} -> {b[k]!r}")
    return out


def whatif_diff(recorded: WorldModel, replayed: WorldModel,
                recorded_settings: Mapping[str, Any] | None = None,
                new_settings: Mapping[str, Any] | None = None,
                move_tol_m: float = 0.01) -> WhatIfDiff:
    """Compare a what-if replay's final world with the recorded one (module doc)."""
    d = WhatIfDiff()
    if recorded_settings is not None and new_settings is not None:
        d.settings = settings_diff(recorded_settings, new_settings)
    la, lb = recorded.landmarks, replayed.landmarks
    for tag in sorted(set(la) | set(lb)):
        if tag not in lb:
            d.landmarks.append(f"{tag} removed (was at {_xyz(la[tag].position_m)})")
        elif tag not in la:
            d.landmarks.append(f"{tag} added at {_xyz(lb[tag].position_m)}")
        else:
            pa, pb = np.asarray(la[tag].position_m), np.asarray(lb[tag].position_m)
            moved = float(np.linalg.norm(pb - pa))
            if not np.isfinite(moved) or moved > move_tol_m:
                d.landmarks.append(f"{tag} moved {moved:.3f} m: {_xyz(pa)} -> {_xyz(pb)}")
            ra, rb = la[tag].n_rejected, lb[tag].n_rejected
            if ra != rb:
                d.rejections.append(f"landmark {tag}: {ra} -> {rb} observations rejected")
    if recorded.rejected_observations != replayed.rejected_observations:
        d.rejections.insert(0, f"{recorded.rejected_observations} -> "
                               f"{replayed.rejected_observations} observations rejected in all")
    da, db = recorded.drones, replayed.drones
    for s in sorted(set(da) | set(db)):
        fa = s in da and da[s].faulty
        fb = s in db and db[s].faulty
        if fa and not fb:
            d.trust.append(f"drone {s} no longer quarantined (was: {da[s].fault_evidence})")
        elif fb and not fa:
            d.trust.append(f"drone {s} quarantined: {db[s].fault_evidence}")
    return d


def _xyz(p: Any) -> str:
    x, y, z = (float(v) for v in np.asarray(p, dtype=float)[:3])
    return f"({x:.2f}, {y:.2f}, {z:.2f})"

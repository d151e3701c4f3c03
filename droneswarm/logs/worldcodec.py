"""WorldModel <-> JSON, exactly: decode(encode(w)) holds bit-identical arrays and values.

The `/swarm/world` channel carries this, so replay can compare the world models it
rebuilds with those the live run recorded, float for float.
"""

from __future__ import annotations

from typing import Any

from droneswarm.geo import GeoOrigin
from droneswarm.logs.exactjson import a2j, f2j, j2a, j2f
from droneswarm.mavlink.events import Observation
from droneswarm.world import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel


def world_to_json(w: WorldModel) -> dict[str, Any]:
    return {
        "version": int(w.version),
        "time_us": int(w.time_us),
        "origin": {"lat_deg": f2j(w.origin.lat_deg), "lon_deg": f2j(w.origin.lon_deg),
                   "alt_m": f2j(w.origin.alt_m)},
        "landmarks": [_landmark(w.landmarks[k]) for k in sorted(w.landmarks)],
        "targets": [_target(w.targets[k]) for k in sorted(w.targets)],
        "drones": [_drone(w.drones[k]) for k in sorted(w.drones)],
        "rejected_observations": int(w.rejected_observations),
        "notes": list(w.notes),
    }


def world_from_json(d: dict[str, Any]) -> WorldModel:
    """Inverse of world_to_json; raises KeyError / ValueError / TypeError on a bad document."""
    o = d["origin"]
    return WorldModel(
        version=int(d["version"]),
        time_us=int(d["time_us"]),
        origin=GeoOrigin(j2f(o["lat_deg"]), j2f(o["lon_deg"]), j2f(o["alt_m"])),
        landmarks={int(x["tag_id"]): _landmark_from(x) for x in d["landmarks"]},
        targets={int(x["target_id"]): _target_from(x) for x in d["targets"]},
        drones={int(x["sysid"]): _drone_from(x) for x in d["drones"]},
        rejected_observations=int(d.get("rejected_observations", 0)),
        notes=tuple(str(n) for n in d.get("notes", ())),
    )


def observation_to_json(obs: Observation) -> dict[str, Any]:
    return {
        "source": int(obs.source), "seq": int(obs.seq), "time_us": int(obs.time_us),
        "kind": obs.kind, "object_id": int(obs.object_id),
        "position_local_m": a2j(obs.position_local_m), "cov_m2": a2j(obs.cov_m2),
        "drone_position_local_m": a2j(obs.drone_position_local_m),
        "drone_yaw_rad": f2j(obs.drone_yaw_rad),
    }


def observation_from_json(d: dict[str, Any]) -> Observation:
    return Observation(
        source=int(d["source"]), seq=int(d["seq"]), time_us=int(d["time_us"]),
        kind=d["kind"], object_id=int(d["object_id"]),
        position_local_m=j2a(d["position_local_m"]), cov_m2=j2a(d["cov_m2"]),
        drone_position_local_m=j2a(d.get("drone_position_local_m", [0.0, 0.0, 0.0])),
        drone_yaw_rad=j2f(d.get("drone_yaw_rad", 0.0)),
    )


def _landmark(lm: LandmarkEstimate) -> dict[str, Any]:
    return {"tag_id": int(lm.tag_id), "position_m": a2j(lm.position_m), "cov_m2": a2j(lm.cov_m2),
            "n_accepted": int(lm.n_accepted), "n_rejected": int(lm.n_rejected),
            "rule": lm.rule, "conflict": bool(lm.conflict),
            "conflict_sources": [int(v) for v in lm.conflict_sources],
            "n_equivocated": int(lm.n_equivocated),
            "quarantined_sources": [int(v) for v in lm.quarantined_sources]}


def _landmark_from(x: dict[str, Any]) -> LandmarkEstimate:
    return LandmarkEstimate(
        tag_id=int(x["tag_id"]), position_m=j2a(x["position_m"]), cov_m2=j2a(x["cov_m2"]),
        n_accepted=int(x["n_accepted"]), n_rejected=int(x["n_rejected"]), rule=x["rule"],
        conflict=bool(x.get("conflict", False)),
        conflict_sources=tuple(int(v) for v in x.get("conflict_sources", ())),
        n_equivocated=int(x.get("n_equivocated", 0)),
        quarantined_sources=tuple(int(v) for v in x.get("quarantined_sources", ())),
    )


def _target(t: TargetEstimate) -> dict[str, Any]:
    return {"target_id": int(t.target_id), "time_us": int(t.time_us),
            "position_m": a2j(t.position_m), "velocity_mps": a2j(t.velocity_mps),
            "cov": a2j(t.cov), "n_accepted": int(t.n_accepted),
            "n_rejected": int(t.n_rejected), "n_equivocated": int(t.n_equivocated),
            "late_observations": int(t.late_observations), "refilters": int(t.refilters)}


def _target_from(x: dict[str, Any]) -> TargetEstimate:
    return TargetEstimate(
        target_id=int(x["target_id"]), time_us=int(x["time_us"]),
        position_m=j2a(x["position_m"]), velocity_mps=j2a(x["velocity_mps"]),
        cov=j2a(x["cov"]), n_accepted=int(x["n_accepted"]),
        n_rejected=int(x.get("n_rejected", 0)), n_equivocated=int(x.get("n_equivocated", 0)),
        late_observations=int(x.get("late_observations", 0)),  # absent in older logs
        refilters=int(x.get("refilters", 0)),
    )


def _drone(d: DroneEstimate) -> dict[str, Any]:
    return {"sysid": int(d.sysid), "time_us": int(d.time_us), "position_m": a2j(d.position_m),
            "yaw_rad": f2j(d.yaw_rad), "world_from_local": a2j(d.world_from_local),
            "frame_known": bool(d.frame_known), "battery_pct": f2j(d.battery_pct),
            "mode": d.mode, "armed": bool(d.armed), "link_ok": bool(d.link_ok),
            "faulty": bool(d.faulty), "fault_evidence": d.fault_evidence,
            "security": {r: int(n) for r, n in d.security},
            "trust_log10_p": [f2j(v) for v in d.trust_log10_p],
            "equivocated": int(d.equivocated), "minority_keys": int(d.minority_keys),
            "trust_evidence": d.trust_evidence, "frame_reason": d.frame_reason,
            "consistency_dof": int(d.consistency_dof)}


def _drone_from(x: dict[str, Any]) -> DroneEstimate:
    return DroneEstimate(
        sysid=int(x["sysid"]), time_us=int(x["time_us"]), position_m=j2a(x["position_m"]),
        yaw_rad=j2f(x["yaw_rad"]), world_from_local=j2a(x["world_from_local"]),
        frame_known=bool(x["frame_known"]), battery_pct=j2f(x.get("battery_pct", "NaN")),
        mode=str(x["mode"]), armed=bool(x["armed"]), link_ok=bool(x["link_ok"]),
        faulty=bool(x.get("faulty", False)), fault_evidence=str(x.get("fault_evidence", "")),
        security=tuple(sorted((str(r), int(n)) for r, n in x.get("security", {}).items())),
        trust_log10_p=tuple(j2f(v) for v in x.get("trust_log10_p", (0.0, 0.0, 0.0, 0.0))),  # type: ignore[arg-type]
        equivocated=int(x.get("equivocated", 0)), minority_keys=int(x.get("minority_keys", 0)),
        trust_evidence=str(x.get("trust_evidence", "")),
        frame_reason=str(x.get("frame_reason", "")),  # absent from logs before it was carried
        consistency_dof=int(x.get("consistency_dof", 0)),  # the same
    )

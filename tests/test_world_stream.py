"""Streaming world versions: incremental, re-framed at epochs, and every one replayable.

The synthetic swarm of tests/world_synth.py (a GPS drone, two GPS-denied drones with
rotated frames, six tags, a moving target) is fed to DroneRecords in one arrival order
and cut into versions at drawn points with drawn merge decisions ("live"); then fed in
another arrival order and rebuilt from the VersionRecords alone ("replay"). Every
version's digest must match. Also: the stream converges to build_world of the whole set
at an epoch; a ledger never holds one observation twice (re-framing replaces, it does
not add); bad input is refused by name.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from world_synth import ORIGIN, fleet_events

from droneswarm.mapping import MappingConfig
from droneswarm.mavlink.events import Event, Observation
from droneswarm.swarm.supervisor import world_digest
from droneswarm.world import WorldModel
from droneswarm.world.build import BuildSettings, build_world
from droneswarm.world.fold import TagBatches
from droneswarm.world.mergelog import MergeLog
from droneswarm.world.records import DroneInputs, DroneRecord
from droneswarm.world.stream import WorldStream, WorldStreamError
from droneswarm.world.versions import (
    CutGrid,
    ReplayPlan,
    VersionRecord,
    VersionRecordError,
)

N_TICKS = 160  # 16 s of flight per drone
EVENTS = fleet_events(N_TICKS)
SETTINGS = BuildSettings()


def _records() -> dict[int, DroneRecord]:
    return {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in sorted(EVENTS)}


def _interleave(order: list[int]) -> list[tuple[int, Event]]:
    """The drones' streams merged in the drawn order (each drone's own order kept)."""
    pos = dict.fromkeys(EVENTS, 0)
    out: list[tuple[int, Event]] = []
    for s in order:
        if pos[s] < len(EVENTS[s]):
            out.append((s, EVENTS[s][pos[s]]))
            pos[s] += 1
    for s in sorted(EVENTS):  # the rest, drone by drone
        out += [(s, e) for e in EVENTS[s][pos[s]:]]
    return out


def _inputs(records: dict[int, DroneRecord]) -> dict[int, DroneInputs]:
    return {s: r.inputs() for s, r in sorted(records.items())}


def _whole_flight() -> dict[int, DroneInputs]:
    """Every drone's inputs after its whole stream, drone by drone."""
    records = _records()
    for s, ev in _interleave([]):
        records[s].on_event(ev)
    return _inputs(records)


def _cut_every(events: list[tuple[int, Event]], cuts: list[int]
               ) -> Iterator[tuple[int, dict[int, DroneInputs]]]:
    """Fed to fresh records in order, cut after every cuts[i] * 10 more events: yields
    (version from 1, every drone's inputs at that cut)."""
    records = _records()
    pos = 0
    for v, step in enumerate(cuts, start=1):
        for s, ev in events[pos:pos + step * 10]:
            records[s].on_event(ev)
        pos += step * 10
        yield v, _inputs(records)


def _advance_and_start(live: WorldStream, adopt: int | None, sync: bool, roll: int,
                       want_start: bool) -> tuple[int | None, bool]:
    """The drawn advance (roll 1-2: the pending merge is folded up to this version in the
    merge thread) and merge start, kept to what the pending merge allows."""
    advance = live.merge_version if (adopt is None and roll in (1, 2) and live.merge_pending
                                     and not live.merge_advanced) else None
    start = (want_start and not sync and advance is None
             and (adopt is not None or not live.merge_pending))
    return advance, start


def _rebuild_each_recorded_version(plan: ReplayPlan) -> None:
    """A fresh stream steps every recorded version from its cut with its recorded
    decisions (as the supervisor's replay does); each digest must be the recorded one."""
    with WorldStream(ORIGIN, SETTINGS) as again:
        for rec in plan.records:
            if rec.retrack is not None:
                assert again.retrack_version == rec.retrack
            w = again.step(plan.snaps[rec.version], version=rec.version,
                           adopt=rec.adopt is not None, start_merge=rec.start_merge,
                           sync_merge=rec.sync, advance=rec.advance is not None,
                           retrack=rec.retrack is not None).world
            assert world_digest(w) == rec.digest, f"version {rec.version} differs"


orders = st.lists(st.sampled_from(sorted(EVENTS)), min_size=0, max_size=900)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(live_order=orders, replay_order=orders,
       cuts=st.lists(st.integers(1, 60), min_size=3, max_size=9),
       decisions=st.lists(st.tuples(st.booleans(), st.booleans(), st.integers(0, 5)),
                          min_size=9, max_size=9))
def test_every_version_replays_bit_for_bit_whatever_the_arrival_order(
    live_order: list[int], replay_order: list[int], cuts: list[int],
    decisions: list[tuple[bool, bool, int]],
) -> None:
    # live: cut after every `cuts[i]` more events, merge decisions drawn (kept valid)
    recs: list[VersionRecord] = []
    with WorldStream(ORIGIN, SETTINGS) as live:
        for v, inputs in _cut_every(_interleave(live_order), cuts):
            want_adopt, want_start, roll = decisions[v - 1]
            sync = roll == 0  # an on-demand version: merges its own inputs at once
            adopt = live.merge_version if (want_adopt and live.merge_pending
                                           and not sync) else None
            advance, start = _advance_and_start(live, adopt, sync, roll, want_start)
            w = live.step(inputs, version=v, adopt=adopt is not None, start_merge=start,
                          sync_merge=sync, advance=advance is not None).world
            recs.append(VersionRecord(v, 0, "cut", tuple((s, i.n_events)
                                      for s, i in inputs.items()), start, adopt,
                                      world_digest(w), sync, advance))
    # replay: another arrival order, cut by the recorded counts only
    plan = ReplayPlan(recs)
    records = _records()
    for r in records.values():
        plan.after_event(r)
    for s, ev in _interleave(replay_order):
        records[s].on_event(ev)
        plan.after_event(records[s])
    assert plan.finish(records) == []
    _rebuild_each_recorded_version(plan)


def _flipping_quarantine(ledger) -> frozenset[int]:
    """Drone 1 in and out of quarantine every 5 rows the ledger holds: a function of the
    ledger's content, so the merge thread's advance sees what the world thread would."""
    return frozenset({1}) if (ledger.stats.stored // 5) % 2 else frozenset()


def _retracks_live_then_replayed(cuts: list[int],
                                 decisions: list[tuple[bool, bool, int, bool]]
                                 ) -> tuple[int, int]:
    """Live: drone 1 flips in and out of quarantine (`_flipping_quarantine`, patched in by
    the caller); each change starts a rebuild of the trackers in their own thread, taken
    (or not, or replaced by an adoption) at drawn versions, with merges started, advanced
    and adopted at drawn versions too. Then replayed from the VersionRecords alone: every
    version must have the same digest. Returns (rebuilds taken, rebuilds started)."""
    stream_events = _interleave([1, 2, 3] * 300)
    recs: list[VersionRecord] = []
    taken = 0
    with WorldStream(ORIGIN, SETTINGS) as live:
        for v, inputs in _cut_every(stream_events, cuts):
            want_adopt, want_start, roll, keep_retrack = decisions[v - 1]
            sync = v == 1  # the first epoch; then background merges only
            adopt = live.merge_version if (want_adopt and roll >= 3 and live.merge_pending
                                           and not sync) else None
            advance, start = _advance_and_start(live, adopt, sync, roll, want_start)
            retrack = None
            if (not keep_retrack or roll == 1) and adopt is None and not sync and (
                    live.fold.retrack is not None):
                live.fold.retrack.job.result(timeout=30)  # live: taken once it is done
                retrack = live.retrack_version
            w = live.step(inputs, version=v, adopt=adopt is not None, start_merge=start,
                          sync_merge=sync, advance=advance is not None,
                          retrack=retrack is not None).world
            taken += retrack is not None
            recs.append(VersionRecord(v, 0, "cut", tuple((s, i.n_events)
                                      for s, i in inputs.items()), start, adopt,
                                      world_digest(w), sync, advance, retrack, True))
        rebuilt = live.stats.targets_rebuilt
    plan = ReplayPlan(recs)
    records = _records()
    for s, ev in stream_events:
        records[s].on_event(ev)
        plan.after_event(records[s])
    _rebuild_each_recorded_version(plan)
    return taken, rebuilt


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.integers(8, 40), min_size=4, max_size=10),
       decisions=st.lists(st.tuples(st.booleans(), st.booleans(), st.integers(0, 5),
                                    st.booleans()), min_size=10, max_size=10))
def test_trackers_rebuilt_off_the_thread_replay_bit_for_bit(
    monkeypatch, cuts: list[int], decisions: list[tuple[bool, bool, int, bool]],
) -> None:
    import droneswarm.world.fold as fold_mod

    monkeypatch.setattr(fold_mod, "quarantined_drones", _flipping_quarantine)
    _retracks_live_then_replayed(cuts, decisions)


def test_rebuilt_trackers_taken_between_merges_replay_bit_for_bit(monkeypatch) -> None:
    # a fixed run of the property above in which rebuilds are started and taken
    import droneswarm.world.fold as fold_mod

    monkeypatch.setattr(fold_mod, "quarantined_drones", _flipping_quarantine)
    cuts = [16, 39, 14, 8, 14, 8, 9, 30, 9, 26]
    decisions = [(False, False, 0, False), (False, True, 5, True), (True, False, 4, True),
                 (False, True, 5, True), (False, False, 0, False), (False, False, 1, True),
                 (False, False, 0, False), (True, True, 3, True), (True, False, 4, True),
                 (False, True, 0, False)]
    taken, rebuilt = _retracks_live_then_replayed(cuts, decisions)
    assert rebuilt >= 3 and taken >= 2, (taken, rebuilt)


def test_an_epoch_converges_to_the_batch_build_and_holds_each_observation_once() -> None:
    records = _records()
    for s, ev in _interleave([]):
        records[s].on_event(ev)
    inputs = _inputs(records)
    with WorldStream(ORIGIN, SETTINGS) as stream:
        stream.step(inputs, version=1, start_merge=True)  # nothing framed yet
        w1 = stream.step(inputs, version=2, adopt=True).world
        batch = build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                            mapping_config=SETTINGS.mapping, config=SETTINGS.world,
                            version=2).world
        assert sorted(w1.landmarks) == sorted(batch.landmarks) and len(batch.landmarks) >= 5
        for j, lm in batch.landmarks.items():
            assert np.array_equal(w1.landmarks[j].position_m, lm.position_m)
            assert np.array_equal(w1.landmarks[j].cov_m2, lm.cov_m2)
        assert world_digest(w1) == world_digest(batch)
        assert all(d.frame_known for d in w1.drones.values())
        n_tags = sum(1 for i in inputs.values() for o in i.observations if o.kind == "tag")
        assert stream.fold.ledger.stats.stored == n_tags
        # a second epoch re-frames every contribution: still each observation once
        stream.step(inputs, version=3, start_merge=True)
        stream.step(inputs, version=4, adopt=True)
        assert stream.fold.ledger.stats.stored == n_tags


def test_between_epochs_only_new_contributions_are_fused() -> None:
    records = _records()
    events = _interleave([1, 2, 3] * 2000)  # round robin: every drone half way at `half`
    half = len(events) // 2
    for s, ev in events[:half]:
        records[s].on_event(ev)
    with WorldStream(ORIGIN, SETTINGS, tag_batch_fraction=0.0) as stream:
        stream.step(_inputs(records), version=1, start_merge=True)
        stream.step(_inputs(records), version=2, adopt=True)
        before = stream.fold.ledger.stats.stored
        for s, ev in events[half:half + 60]:
            records[s].on_event(ev)
        inputs = _inputs(records)
        stream.step(inputs, version=3)
        framed = set(stream.fold.frames)
        new = sum(1 for s in framed for o in inputs[s].observations if o.kind == "tag")
        assert stream.stats.new_tags == new - before > 0
        assert stream.fold.ledger.stats.stored == new
        # the same inputs again: nothing new, nothing fused
        stream.step(inputs, version=4)
        assert stream.stats.new_tags == 0 and stream.fold.ledger.stats.stored == new


def test_an_on_demand_version_is_the_batch_build_of_its_inputs() -> None:
    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    for s, ev in events[: len(events) // 2]:
        records[s].on_event(ev)
    with WorldStream(ORIGIN, SETTINGS) as stream:
        stream.step(_inputs(records), version=1, start_merge=True)  # left pending, dropped
        for s, ev in events[len(events) // 2:]:
            records[s].on_event(ev)
        inputs = _inputs(records)
        w = stream.step(inputs, version=2, sync_merge=True).world
        assert not stream.merge_pending
        batch = build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                            mapping_config=SETTINGS.mapping, config=SETTINGS.world,
                            version=2).world
        assert world_digest(w) == world_digest(batch)


@pytest.mark.parametrize("again", [False, True])
def test_an_advanced_merge_adopted_later_is_the_merge_adopted_at_the_advance(
        again: bool) -> None:
    # live: merge at v1, advance it to v2's inputs in the merge thread (again: and to v3's
    # from there), build v3 and v4 on the old epoch, adopt at v5. Against: adopt at v2's
    # inputs (again: then v3's), then v5's inputs at once.
    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    marks = [len(events) * k // 10 for k in (3, 5, 6, 7, 8)]
    cuts: list[dict[int, DroneInputs]] = []
    done = 0
    for m in marks:
        for s, ev in events[done:m]:
            records[s].on_event(ev)
        done = m
        cuts.append(_inputs(records))
    with WorldStream(ORIGIN, SETTINGS) as live, WorldStream(ORIGIN, SETTINGS) as direct:
        live.step(cuts[0], version=1, start_merge=True)
        direct.step(cuts[0], version=1, start_merge=True)
        live._job.result()  # the merge is done: the live decision would advance now
        live.step(cuts[1], version=2, advance=True)
        assert live.merge_pending and live.merge_advanced and live.merge_version == 1
        old_frames = dict(live.fold.frames)
        for v in (3, 4):
            live.step(cuts[v - 1], version=v, advance=again and v == 3)
            assert all(live.fold.frames[s] is f for s, f in old_frames.items())  # old epoch
        w_live = live.step(cuts[4], version=5, adopt=True).world
        direct.step(cuts[1], version=2, adopt=True)
        if again:
            direct.step(cuts[2], version=3)
        w_direct = direct.step(cuts[4], version=5).world
        assert world_digest(w_live) == world_digest(w_direct)
        assert not live.merge_pending and live.stats.epochs_adopted == 1
        # the merge thread fused v2's part of the catch-up; the adopting version the rest
        n = {s: len(c.observations) for s, c in cuts[1].items()}
        assert live.stats.catch_up_background > 0
        assert live.stats.catch_up < sum(n.values()) - sum(
            len(c.observations) for c in cuts[0].values())
        assert live.fold.ledger.stats.stored == direct.fold.ledger.stats.stored


def test_advance_decisions_that_do_not_fit_are_refused_before_anything_is_fused() -> None:
    full = _whole_flight()
    with WorldStream(ORIGIN, SETTINGS) as stream:
        with pytest.raises(WorldStreamError, match="no pending merge to advance"):
            stream.step(full, version=1, advance=True)
        assert stream.fold.consumed == {}
        stream.step(full, version=1, start_merge=True)
        with pytest.raises(WorldStreamError, match="exclude each other"):
            stream.step(full, version=2, adopt=True, advance=True)
        with pytest.raises(WorldStreamError, match="still pending"):
            stream.step(full, version=2, advance=True, start_merge=True)
        with pytest.raises(WorldStreamError, match="sync_merge excludes"):
            stream.step(full, version=2, advance=True, sync_merge=True)
        assert stream.merge_pending and not stream.merge_advanced
        stream.step(full, version=2, advance=True)
        stream.step(full, version=3, advance=True)  # again, from the first advance
        stream.step(full, version=4, adopt=True)
        assert stream.stats.epochs_adopted == 1 and stream.stats.merges_advanced == 2
    rec = VersionRecord(7, 0, "cut", ((1, 5),), False, None, "d", False, 3, 5, True)
    assert VersionRecord.from_json(rec.to_json()) == rec
    old = rec.to_json()
    for key in ("advance", "retrack", "background_retrack"):
        del old[key]  # a log written before advances and rebuild threads existed
    was = VersionRecord.from_json(old)
    assert was.advance is None and was.retrack is None and not was.background_retrack


def test_bad_input_is_refused_by_name() -> None:
    full = _whole_flight()
    with WorldStream(ORIGIN, SETTINGS) as stream:
        with pytest.raises(WorldStreamError, match="no merge to adopt"):
            stream.step(full, version=1, adopt=True)
        stream.step(full, version=2, start_merge=True)
        with pytest.raises(WorldStreamError, match="still pending"):
            stream.step(full, version=3, start_merge=True)
        with pytest.raises(WorldStreamError, match="sync_merge excludes"):
            stream.step(full, version=3, adopt=True, sync_merge=True)
        stream.step(full, version=4, adopt=True)
        fresh = _records()
        for s, ev in _interleave([])[:30]:
            fresh[s].on_event(ev)
        with pytest.raises(WorldStreamError, match="fewer than the"):
            stream.step(_inputs(fresh), version=5)
    with pytest.raises(VersionRecordError, match="malformed"):
        VersionRecord.from_json({"version": 1})
    plan = ReplayPlan([VersionRecord(1, 0, "cut", ((1, 10**6),), False, None, "")])
    assert "recorded at 1000000 events" in plan.finish(_records())[0]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(gaps_us=st.lists(st.integers(0, 450_000), min_size=1, max_size=40),
       k=st.integers(1, 60))
def test_cut_grid_copies_hold_exactly_the_events_received_before_the_line(
    gaps_us: list[int], k: int
) -> None:
    interval_us = 200_000
    grid = CutGrid(interval_us)
    rec = DroneRecord(1, MappingConfig(), ORIGIN)
    rx = np.cumsum(gaps_us) + 1_000_000
    line_us = k * interval_us
    template = EVENTS[2][0]  # a PoseEvent of a GPS-denied drone
    for t in rx:
        grid.before_event(rec, int(t))
        ev = type(template)(1, int(t), int(t), template.position_ned_m,  # type: ignore[call-arg]
                            np.zeros(3), 0.0)
        rec.on_event(ev)
    snap = grid.at(1, k)
    before = int(np.sum(rx < line_us))
    if before == len(rx):
        assert snap is None  # every event is in cut k: the record itself applies
    else:
        assert snap is not None and snap.n_events == before


def test_a_merge_in_its_own_process_gives_the_same_versions_bit_for_bit() -> None:
    records = _records()
    for s, ev in _interleave([1, 2, 3] * 2000):
        records[s].on_event(ev)
    inputs = _inputs(records)
    digests = []
    for in_process in (False, True):
        with WorldStream(ORIGIN, SETTINGS, merge_process=in_process) as stream:
            stream.step(inputs, version=1, start_merge=True)
            digests.append(world_digest(stream.step(inputs, version=2, adopt=True).world))
            assert stream.fold.frames and stream.fold.merge is not None
    assert digests[0] == digests[1]


def _without_version(w: WorldModel) -> str:
    """The world model's digest with its version number left out."""
    from dataclasses import replace

    return world_digest(replace(w, version=0))


@settings(max_examples=6, deadline=None, derandomize=True, phases=[Phase.generate],
          suppress_health_check=[HealthCheck.too_slow])
@given(splits=st.lists(st.integers(1, 400), min_size=0, max_size=8))
def test_how_new_contributions_are_grouped_into_versions_changes_no_bit(
    splits: list[int],
) -> None:
    # an epoch at the half, then the rest of the flight in one version or in the drawn
    # steps: the new contributions go to the ledger in one batch per version, and the
    # beliefs (and trust) must be those of the set, whatever the grouping
    events = _interleave([1, 2, 3] * 2000)
    half = len(events) // 2
    worlds = []
    for groups in ([], splits):
        records = _records()
        for s, ev in events[:half]:
            records[s].on_event(ev)
        with WorldStream(ORIGIN, SETTINGS, tag_batch_fraction=0.0) as stream:
            stream.step(_inputs(records), version=1, sync_merge=True)
            pos, v = half, 2
            for n in groups:
                for s, ev in events[pos:pos + n]:
                    records[s].on_event(ev)
                pos += n
                stream.step(_inputs(records), version=v)
                v += 1
            for s, ev in events[pos:]:
                records[s].on_event(ev)
            w = stream.step(_inputs(records), version=v).world
            assert stream.stats.epochs_adopted == 1
            worlds.append(w)
    assert len(worlds[0].landmarks) >= 3
    assert _without_version(worlds[0]) == _without_version(worlds[1])


def test_a_refused_contribution_is_counted_for_its_drone_and_the_rest_are_fused() -> None:
    from dataclasses import replace

    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    half = len(events) * 4 // 5  # late enough for the merge to frame two drones
    for s, ev in events[:half]:
        records[s].on_event(ev)
    with WorldStream(ORIGIN, SETTINGS, tag_batch_fraction=0.0) as stream:
        stream.step(_inputs(records), version=1, sync_merge=True)
        stored = stream.fold.ledger.stats.stored
        invalid_before = dict(stream.fold.invalid)
        assert len(stream.fold.frames) >= 2
        bad_drone = max(stream.fold.frames)
        for s, ev in events[half:half + 300]:
            records[s].on_event(ev)
        # a value the local map would refuse, put straight into the record: the world
        # layer's own check (the ledger's validation) must refuse it by itself
        obs = records[bad_drone].observations
        i = next(i for i in range(stream.fold.consumed.get(bad_drone, 0), len(obs))
                 if obs[i].kind == "tag")
        obs[i] = replace(obs[i], position_local_m=np.array([np.nan, 0.0, 0.0]))
        inputs = _inputs(records)
        stream.step(inputs, version=2)
        assert stream.fold.invalid.get(bad_drone, 0) == invalid_before.get(bad_drone, 0) + 1
        assert all(stream.fold.invalid.get(d, 0) == invalid_before.get(d, 0)
                   for d in records if d != bad_drone)
        new = stream.stats.new_tags
        assert new >= 2 and stream.fold.ledger.stats.stored == stored + new - 1


@pytest.mark.parametrize("background", [False, True])
def test_a_drone_quarantined_between_epochs_leaves_the_track_without_waiting_for_one(
        monkeypatch, background: bool) -> None:
    """Trackers follow the ledger's quarantined set between epochs, not only at the next
    one: when drone 1 (the only one that sees the target here) is quarantined its earlier
    sightings leave the track, and when it is cleared they come back, giving what the
    batch rule (`build._targets`) gives for that set. At once (background False), or
    (True) from trackers rebuilt in their own thread and taken by a later version
    (`retrack`), with the sightings received meanwhile added."""
    from droneswarm.world.build import _targets

    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    parts = [len(events) * k // 6 for k in range(7)]

    def feed(k: int) -> dict[int, DroneInputs]:
        for s, ev in events[parts[k]:parts[k + 1]]:
            records[s].on_event(ev)
        return _inputs(records)

    def took(stream: WorldStream, version: int, inputs: dict[int, DroneInputs]) -> None:
        if not background:
            stream.step(inputs, version=version)
            return
        assert stream.retrack_version is not None and stream.fold.retrack is not None
        stream.fold.retrack.job.result(timeout=60)
        assert stream.retrack_done
        stream.step(inputs, version=version, retrack=True)
        assert stream.retrack_version is None

    with WorldStream(ORIGIN, SETTINGS, background_retrack=background) as stream:
        stream.step(feed(0), version=1, sync_merge=True)
        assert 1 in stream.fold.frames and 0 in stream.fold.targets.estimates()
        quarantined: list[int] = [1]
        monkeypatch.setattr(stream.fold.ledger, "quarantined_sources", lambda: list(quarantined))
        stream.step(feed(1), version=2)
        assert stream.stats.targets_rebuilt == 1 and stream.stats.new_targets == 0
        if background:  # until taken, the old trackers (drone 1's earlier sightings in)
            assert stream.retrack_version == 2 and 0 in stream.fold.targets.estimates()
            with pytest.raises(WorldStreamError, match="an adoption replaces them"):
                stream.step(_inputs(records), version=3, retrack=True, sync_merge=True)
        took(stream, 3, feed(2))
        assert stream.fold.targets.estimates() == {}  # no sighting of drone 1 is left
        quarantined.clear()
        stream.step(feed(3), version=4)
        assert stream.stats.targets_rebuilt == 2
        stream.step(feed(4), version=5)  # its sightings join the rebuild when it is taken
        assert stream.stats.new_targets > 0
        inputs = feed(5)
        took(stream, 6, inputs)
        with pytest.raises(WorldStreamError, match="no rebuild of the trackers"):
            stream.step(inputs, version=7, retrack=True)
        batch = _targets(inputs, stream.fold.frames, SETTINGS.fusion, SETTINGS.world, frozenset())
        got, want = stream.fold.targets.estimates(), batch.estimates()
        assert list(got) == list(want) == [0]
        assert got[0].n_accepted == want[0].n_accepted > 0
        np.testing.assert_array_equal(got[0].position_m, want[0].position_m)
        np.testing.assert_array_equal(got[0].cov, want[0].cov)


def _tag_rows(ids: list[int], seq0: int = 0) -> list[tuple[int, Observation, int]]:
    return [(1, Observation(1, seq0 + i, 0, "tag", t, np.zeros(3), np.eye(3), np.zeros(3),
                            0.0), 1) for i, t in enumerate(ids)]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(fraction=st.sampled_from([0.0, 0.05, 0.1, 0.5]),
       versions=st.lists(st.lists(st.integers(0, 3), max_size=12), max_size=40),
       held0=st.integers(0, 50))
def test_tag_batches_release_every_row_once_in_order_at_the_fraction(
    fraction: float, versions: list[list[int]], held0: int,
) -> None:
    b = TagBatches(fraction)
    b.reset({(1, 0): held0, (2, 0): held0})  # key 0 starts with 2 * held0 rows
    given_rows: list[tuple[int, Observation, int]] = []
    released: list[tuple[int, Observation, int]] = []
    for ids in versions:
        rows = _tag_rows(ids, len(given_rows))
        held = dict(b.held)
        pending = {t: len(v) for t, v in b.pending.items()}
        out = b.take(rows)
        given_rows += rows
        released += out
        for t in {o.object_id for _s, o, _n in rows} | set(pending):
            waiting = pending.get(t, 0) + sum(1 for _s, o, _n in rows if o.object_id == t)
            due = held.get(t, 0) == 0 or waiting >= fraction * held.get(t, 0)
            got = [r for r in out if r[1].object_id == t]
            assert len(got) == (waiting if due else 0)  # all of a key's rows, or none
    pend = [r for v in b.pending.values() for r in v]
    assert b.n_pending == len(pend)
    assert sorted(map(id, released + pend)) == sorted(map(id, given_rows))  # each once
    for t in range(4):  # per key, arrival order kept
        seqs = [o.seq for _s, o, _n in released + pend if o.object_id == t]
        assert seqs == sorted(seqs)


def test_tag_batches_give_a_key_to_the_ledger_about_log_many_times() -> None:
    # one new row per version for 10_000 versions after an epoch of 100 rows: the key is
    # re-gated once per 10 % of growth (about ln(101) / ln(1.1) = 48 times), not 10_000
    b = TagBatches(0.1)
    b.reset({(1, 7): 100})
    flushes = sum(1 for _ in range(10_000) if b.take(_tag_rows([7])))
    assert 40 <= flushes <= 60
    assert b.held[7] + b.n_pending == 10_100


def test_deferred_tags_wait_between_epochs_and_an_epoch_takes_them() -> None:
    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    half = len(events) // 2
    for s, ev in events[:half]:
        records[s].on_event(ev)
    with WorldStream(ORIGIN, SETTINGS, tag_batch_fraction=0.5) as stream:
        stream.step(_inputs(records), version=1, sync_merge=True)
        stored = stream.fold.ledger.stats.stored
        assert stored > 20
        for s, ev in events[half:half + 60]:
            records[s].on_event(ev)
        inputs = _inputs(records)
        stream.step(inputs, version=2)
        new = stream.stats.new_tags
        assert new > 0  # fewer than half of any key's rows: they all wait, counted
        assert stream.fold.ledger.stats.stored == stored and stream.stats.tags_pending == new
        # an epoch holds them (the batch build of these inputs), and nothing pends
        w = stream.step(inputs, version=3, sync_merge=True).world
        assert stream.stats.tags_pending == 0 and stream.fold.ledger.stats.stored == stored + new
        batch = build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                            mapping_config=SETTINGS.mapping, config=SETTINGS.world,
                            version=3).world
        assert world_digest(w) == world_digest(batch)


def test_a_tag_batch_fraction_out_of_range_is_refused() -> None:
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(WorldStreamError, match="tag_batch_fraction"):
            WorldStream(ORIGIN, SETTINGS, tag_batch_fraction=bad)


def test_a_late_sighting_is_counted_in_the_world_model_and_changes_no_bit_of_the_track(
) -> None:
    """A target sighting that arrives after newer ones were filtered costs a re-filter of
    the track: the world model reports it (late_observations, refilters, also through the
    logged JSON), and the track is still the one of the set (the batch build's)."""
    from droneswarm.logs.worldcodec import world_from_json, world_to_json

    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    half = len(events) // 2
    late = next(i for i, (s, ev) in enumerate(events[:half])
                if s == 1 and isinstance(ev, Observation) and ev.kind == "target"
                and i > half // 2)
    for i, (s, ev) in enumerate(events[:half]):
        if i != late:
            records[s].on_event(ev)
    with WorldStream(ORIGIN, SETTINGS) as stream:
        w1 = stream.step(_inputs(records), version=1, sync_merge=True).world
        assert w1.targets[0].late_observations == 0 and w1.targets[0].refilters == 0
        s, ev = events[late]
        records[s].on_event(ev)  # older than the sightings the track has filtered
        inputs = _inputs(records)
        w2 = stream.step(inputs, version=2).world
        t2 = w2.targets[0]
        assert t2.late_observations == 1 and t2.refilters == 1
        assert t2.n_accepted + t2.n_rejected == w1.targets[0].n_accepted + \
            w1.targets[0].n_rejected + 1
        back = world_from_json(json.loads(json.dumps(world_to_json(w2)))).targets[0]
        assert (back.late_observations, back.refilters) == (1, 1)
        batch = build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                            mapping_config=SETTINGS.mapping, config=SETTINGS.world,
                            version=2).world.targets[0]
        np.testing.assert_array_equal(t2.position_m, batch.position_m)
        np.testing.assert_array_equal(t2.cov, batch.cov)


def test_a_merge_process_that_died_is_replaced_at_the_next_merge() -> None:
    """Killed by the system (memory) or crashed between merges: the next merge starts a
    new process and is adopted as if nothing had happened (a dead pool failed every merge
    after it for the rest of the flight). One killed during a solve fails that solve:
    tests/test_solver_process.py."""
    import os
    import signal
    from dataclasses import replace

    records = _records()
    for s, ev in _interleave([1, 2, 3] * 2000):
        records[s].on_event(ev)
    inputs = _inputs(records)
    with WorldStream(ORIGIN, SETTINGS, merge_process=True) as ref:
        ref.step(inputs, version=1, start_merge=True)
        want = world_digest(ref.step(inputs, version=2, adopt=True).world)
    with WorldStream(ORIGIN, SETTINGS, merge_process=True) as stream:
        stream.step(inputs, version=1, start_merge=True)
        stream.step(inputs, version=2, adopt=True)
        first = stream.merge_process_pid
        assert first is not None and stream._process is not None  # solved in its process
        os.kill(first, signal.SIGKILL)
        stream._process._proc.join(30)
        assert stream.merge_process_pid is None
        stream.step(inputs, version=3, start_merge=True)
        got = stream.step(inputs, version=4, adopt=True).world
        assert stream.merge_process_pid not in (None, first)
        assert stream.stats.merge_process_restarts == 1
        # what the supervisor reports, and the run summary's warning from it
        from types import SimpleNamespace

        from droneswarm.jobs.fly import merge_warnings
        from droneswarm.swarm.supervisor import SwarmSupervisor
        restarts = SwarmSupervisor.merge_process_restarts.fget(  # type: ignore[attr-defined]
            SimpleNamespace(_stream=stream))
        assert restarts == 1
        assert merge_warnings(restarts) and "died once and was replaced" in merge_warnings(1)[0]
        assert merge_warnings(0) == [] and "died 3 times" in merge_warnings(3)[0]
    assert world_digest(replace(got, version=2)) == want


def _failing(inputs: dict[int, DroneInputs], why: str) -> MergeLog:
    """A MergeLog that answers every merge of `inputs` (as a batch build asks them) with
    a failure: what a replay holds of a live merge that failed."""

    probe = MergeLog()
    build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                mapping_config=SETTINGS.mapping, config=SETTINGS.world, version=1,
                run_merge=probe.wrap(lambda fn, *a: fn(*a)))
    keys = [m.key for m in probe.drain()]
    assert keys
    return MergeLog({k: (None, f"map merge failed: {why}") for k in keys})


@pytest.mark.parametrize("advance", [False, True])
def test_a_failed_merge_is_not_adopted_over_one_that_solved(advance: bool) -> None:
    """A merge that fails (a solver error, a dead or stopped merge process) would take
    every GPS-denied drone's frame away: the version that adopts it keeps the last merge
    that solved, frames and all, and says why in the world's notes."""
    records = _records()
    events = _interleave([1, 2, 3] * 2000)
    cut = len(events) * 9 // 10  # both GPS-denied drones are aligned by then
    for s, ev in events[:cut]:
        records[s].on_event(ev)
    half = _inputs(records)
    for s, ev in events[cut:]:
        records[s].on_event(ev)
    whole = _inputs(records)
    with WorldStream(ORIGIN, SETTINGS, merge_log=_failing(whole, "injected")) as stream:
        stream.step(half, version=1, start_merge=True)
        w2 = stream.step(half, version=2, adopt=True).world
        merged = stream.fold.merge
        assert merged is not None and w2.drones[2].frame_known and w2.drones[3].frame_known
        stream.step(whole, version=3, start_merge=True)
        v = 4
        if advance:
            stream.step(whole, version=v, advance=True)
            v += 1
        w = stream.step(whole, version=v, adopt=True).world
        assert stream.fold.merge is merged  # the failed one was not taken
        assert stream.stats.merges_failed == 1 and stream.stats.epochs_adopted == 1
        assert w.drones[2].frame_known and w.drones[3].frame_known
        failed = [n for n in w.notes if n.startswith("map merge failed")]
        assert len(failed) == 1 and "injected" in failed[0] and "not adopted" in failed[0]
        # what came since is fused with the kept frames: every look of the whole flight
        assert stream.fold.consumed == {s: whole[s].n_observations for s in (1, 2, 3)}
    # the first merge of a flight has nothing to keep: a failure is adopted (GPS frames)
    with WorldStream(ORIGIN, SETTINGS, merge_log=_failing(whole, "injected")) as first:
        first.step(whole, version=1, start_merge=True)
        w = first.step(whole, version=2, adopt=True).world
        assert first.fold.merge is None and first.stats.merges_failed == 0
        assert w.drones[1].frame_known and not w.drones[2].frame_known
        assert any("injected" in n for n in w.notes)


def test_a_solve_past_its_timeout_is_a_failed_merge_and_the_next_gets_a_new_process() -> None:
    """A hung solve holds the merge for the rest of the flight unless it is stopped: past
    merge_timeout it is a failed merge that says so, its process is stopped, and the next
    merge solves in a new one (not counted as a death)."""
    from dataclasses import replace

    records = _records()
    for s, ev in _interleave([1, 2, 3] * 2000):
        records[s].on_event(ev)
    inputs = _inputs(records)
    with WorldStream(ORIGIN, SETTINGS) as ref:
        ref.step(inputs, version=1, start_merge=True)
        want = world_digest(ref.step(inputs, version=2, adopt=True).world)
    # 10 ms: a spawned process has not even imported the solver by then
    with WorldStream(ORIGIN, SETTINGS, merge_process=True, merge_timeout_s=0.01) as stream:
        assert stream.merge_timeout == 0.01
        stream.step(inputs, version=1, start_merge=True)
        w = stream.step(inputs, version=2, adopt=True).world
        assert stream.stats.merge_timeouts >= 1 and stream.merge_process_pid is None
        assert any("did not answer within 0.01 s" in n for n in w.notes), w.notes
        assert not w.drones[2].frame_known  # nothing to keep yet: GPS frames only
        stream.merge_timeout_s = None
        stream.step(inputs, version=3, start_merge=True)
        got = stream.step(inputs, version=4, adopt=True).world
        assert stream.merge_process_pid is not None
        assert stream.stats.merge_process_restarts == 0
        assert stream.merge_timeout is None
        # what the supervisor reports, live and in the run summary
        from types import SimpleNamespace

        from droneswarm.jobs.fly import merge_health_lines, merge_warnings
        from droneswarm.swarm.supervisor import SwarmSupervisor
        sup = SimpleNamespace(_stream=stream)
        timeouts = SwarmSupervisor.merge_timeouts.fget(sup)  # type: ignore[attr-defined]
        failed = SwarmSupervisor.merges_failed.fget(sup)  # type: ignore[attr-defined]
        assert (timeouts, failed) == (stream.stats.merge_timeouts, 0)
        said = merge_warnings(0, timeouts, failed)
        assert len(said) == 1 and "stopped past its timeout" in said[0]
        assert merge_health_lines((0, 0, 0), (0, timeouts, 0)) == [
            f"a merge solve was stopped past its timeout ({timeouts} so far)"]
        assert merge_health_lines((1, 2, 3), (1, 2, 3)) == []
        assert "2 failed merges were not adopted" in merge_warnings(0, 0, 2)[0]
    assert world_digest(replace(got, version=2)) == want
    with pytest.raises(WorldStreamError, match="merge_timeout_s must be > 0"):
        WorldStream(ORIGIN, SETTINGS, merge_timeout_s=0.0)
    with pytest.raises(WorldStreamError, match="merge_timeout_factor must be >= 1"):
        WorldStream(ORIGIN, SETTINGS, merge_timeout_factor=0.5)

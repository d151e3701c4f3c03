"""The verdict "fused map beats every honest drone's own", with its reasons when it is no.

For each honest drone the fused map is compared with the drone's own map over the tags
that drone saw (RMS error vs truth, droneswarm.report.summary.SoloRow). When the fused
map is not better for some drone, the verdict names the drone, the margin (cm and %),
the tags where fused is worse, and the likely reason for each group of them:

- "shared frame errors": the tag was seen only through GPS-denied (merged) frames. A
  drone's frame error is common to all its observations of the tag, so fusing more of
  them does not average it away, and fusing another GPS-denied drone adds that frame's
  error to the estimate;
- "shared frame errors" too when a GPS drone's tag was also seen through GPS-denied
  frames whose own estimates are further off: their frame errors pull the fused estimate;
- "pulled toward drone k": another drone's own estimate of the tag is further off and
  the fused estimate moves toward it;
- "a tie": every tag the drone saw was seen by it alone, so fused equals own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from droneswarm.report.summary import FlightSummary, SoloRow


@dataclass(frozen=True)
class Shortfall:
    """One honest drone whose own map is as good as or better than the fused one."""

    sysid: int
    n_tags: int
    solo_rms_m: float
    fused_rms_m: float
    worse_tags: tuple[int, ...]  # tags where the fused error exceeds the drone's own
    reasons: tuple[str, ...]  # one sentence per group of worse tags (see module docstring)

    @property
    def margin_m(self) -> float:
        """How much worse the fused map is for this drone (>= 0)."""
        return self.fused_rms_m - self.solo_rms_m

    @property
    def margin_pct(self) -> float:
        return 100.0 * self.margin_m / self.solo_rms_m if self.solo_rms_m > 0 else 0.0

    def sentence(self) -> str:
        head = (f"drone {self.sysid}: fused {self.fused_rms_m * 100:.1f} cm vs its own "
                f"{self.solo_rms_m * 100:.1f} cm RMS over its {self.n_tags} tags "
                f"({self.margin_m * 100:+.1f} cm, {self.margin_pct:+.0f}%)")
        return head + ("; likely: " + "; ".join(self.reasons) if self.reasons else "")


@dataclass(frozen=True)
class Verdict:
    beats: bool | None  # None: no ground truth or no honest drone with tags
    shortfalls: tuple[Shortfall, ...] = ()
    never_worse: bool | None = None  # at most as far off as each drone's own (ties pass)

    @property
    def headline(self) -> str:
        word = {None: "n/a (no ground truth)", True: "yes", False: "no"}[self.beats]
        if self.beats is False and self.never_worse is not None:
            word += f" (never worse: {'yes' if self.never_worse else 'no'})"
        return f"fused map beats every honest drone's own: {word}"

    def lines(self) -> list[str]:
        """The headline, then one sentence per drone the fused map did not beat."""
        return [self.headline] + [s.sentence() for s in self.shortfalls]


def _tags(tags: list[int]) -> str:
    return ("tag " if len(tags) == 1 else "tags ") + ", ".join(str(t) for t in tags)


def _reasons(s: FlightSummary, row: SoloRow, worse: list[int]) -> tuple[str, ...]:
    frames = {d.sysid: d.frame for d in s.drones}
    seers = {lm.tag_id: lm.seen_by for lm in s.landmarks}
    if not worse:
        if all(seers.get(t.tag_id, ()) in ((), (row.sysid,)) for t in row.tags):
            return ("a tie: every tag it saw was seen by it alone, so fused equals own",)
        return ("no single tag is worse; the RMS margin is rounding-level",)
    alone, denied, pulled = [], [], {}
    for t in worse:
        others = [k for k in seers.get(t, ()) if k != row.sysid]
        if not others:
            alone.append(t)
        elif all(frames.get(k) != "gps" for k in (*others, row.sysid)):
            denied.append(t)
        else:
            pulled[t] = others
    out = []
    if alone:
        out.append(f"{_tags(alone)} seen by it alone: the fused estimate differs from its "
                   "own by the gate's choice of observations and the frame uncertainty added")
    if denied:
        drones = sorted({k for t in denied for k in seers.get(t, ())} | {row.sysid})
        out.append(f"shared frame errors: {_tags(denied)} seen only through GPS-denied "
                   f"frames (drones {', '.join(map(str, drones))}), whose alignment "
                   "error is common to all of a drone's observations and does not "
                   "average away")
    if pulled:
        out.append(_pulled(s, row, pulled, frames))
    return tuple(out)


def _span_cm(values: list[float]) -> str:
    lo, hi = min(values) * 100, max(values) * 100
    return f"{lo:.0f} cm" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f} cm"


def _pulled(s: FlightSummary, row: SoloRow, pulled: dict[int, list[int]],
            frames: Mapping[int, str]) -> str:
    """The reason for tags that another drone also saw: whose estimates pulled them."""
    own = {(r.sysid, t.tag_id): t.own_error_m for r in s.solo for t in r.tags}
    mine = {t.tag_id: t.own_error_m for t in row.tags}
    by = {t: [k for k in ks if own.get((k, t), 0.0) > mine[t]] for t, ks in pulled.items()}
    tags = sorted(pulled)
    drones = sorted({k for ks in by.values() for k in ks})
    if not drones:
        return (f"{_tags(tags)}: the weighting of the drones' observations (no other drone's "
                "own estimate of them is further off than this one's)")
    theirs = _span_cm([own[(k, t)] for t, ks in by.items() for k in ks])
    ours = _span_cm([mine[t] for t in tags])
    who = "drone " + str(drones[0]) if len(drones) == 1 else \
        "drones " + ", ".join(map(str, drones))
    if all(frames.get(k) != "gps" for k in drones):
        return (f"shared frame errors: {_tags(tags)} also seen through the GPS-denied "
                f"frames of {who}, whose own estimates are {theirs} off (drone {row.sysid}'s: "
                f"{ours}); a merged frame's error is common to all of its observations of "
                "a tag, so it pulls the fused estimate instead of averaging away")
    return (f"{_tags(tags)} pulled toward {who}, whose own estimates are {theirs} off "
            f"(drone {row.sysid}'s: {ours})")


def verdict(s: FlightSummary) -> Verdict:
    """The verdict on `s` (see the module docstring)."""
    beats = s.fused_beats_every_drone
    if beats is None:
        return Verdict(None)
    shortfalls = []
    for row in s.solo:
        if row.fused_rms_m < row.solo_rms_m:
            continue
        worse = [t.tag_id for t in row.tags if t.fused_error_m > t.own_error_m]
        shortfalls.append(Shortfall(row.sysid, row.n_tags, row.solo_rms_m, row.fused_rms_m,
                                    tuple(worse), _reasons(s, row, worse)))
    return Verdict(beats, tuple(shortfalls), s.fused_never_worse)

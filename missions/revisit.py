"""Revisit the weakest landmarks: fly to the tags whose fused covariance is largest.

    python missions/revisit.py                      # the bundled sitl fleet, default scenario
    python missions/revisit.py --scenario sitl/scenarios/tiny.json --survey-first

A world with no landmarks yet (or --survey-first) gets a survey first. Then plan_revisit
picks landmarks by information gain per metre, with every drone whose frame is known;
the plans are validated, uploaded (verified by download) and flown. The script prints
each landmark's sigma before and after, and with the sitl fleet how close each drone
came to the true tags it was sent to.
Exit code 0 on success, 2 with a message on a droneswarm error.
"""

from __future__ import annotations

import argparse
from typing import Any

import _common
import numpy as np

from droneswarm.missions import plan_revisit, plan_survey


async def revisit(args: argparse.Namespace) -> None:
    async with _common.connect(args) as swarm:
        build = await swarm.sup.build_now()
        if args.survey_first or not build.world.landmarks:
            survey = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin,
                                 swarm.settings.survey)
            print(f"revisit: surveying first ({len(build.world.landmarks)} landmarks known)")
            _common.print_results("survey", await _common.fly(swarm, "survey", survey.plans, build,
                                                            args.timeout))
            build = await swarm.sup.build_now()
        world = build.world
        usable = {s: d for s, d in world.drones.items()
                  if not d.faulty and d.link_ok and d.frame_known}
        plan = plan_revisit(world, swarm.settings.revisit, drones=usable,
                            homes_m=swarm.homes_m)
        before = {t: world.landmarks[t].sigma_m for ts in plan.assignment.values() for t in ts}
        for s, tags in sorted(plan.assignment.items()):
            print(f"revisit: drone {s} planned tags {tags}")
        t0_us = swarm.fleet.sim_time_us if swarm.fleet is not None else 0
        _common.print_results("revisit", await _common.fly(swarm, "revisit", plan.plans, build,
                                                         args.timeout))
        after = (await swarm.sup.build_now()).world.landmarks
        for s, tags in sorted(plan.assignment.items()):
            for t in tags:
                now = f"{after[t].sigma_m:.3f}" if t in after else "(dropped)"
                line = f"revisit:   tag {t} (drone {s}): sigma {before[t]:.3f} -> {now} m"
                if swarm.fleet is not None:
                    line += f", closest pass {_closest_pass_m(swarm.fleet, s, t, t0_us):.2f} m"
                print(line)


def _closest_pass_m(sim: Any, sysid: int, tag_id: int, since_us: int) -> float:
    """Horizontal distance (m) of the drone's true track since since_us to the true tag."""
    truth = sim.truth
    t_us, pos_m = truth.trajectory(sysid)
    d = np.linalg.norm(pos_m[t_us >= since_us, :2] - truth.tags[tag_id][:2], axis=1)
    return float(d.min()) if d.size else float("inf")


async def main(argv: list[str] | None = None) -> int:
    parser = _common.script_parser(__doc__)
    parser.add_argument("--survey-first", action="store_true",
                        help="fly a survey before the revisit even if landmarks are known")
    return await _common.run_script("revisit", revisit, parser.parse_args(argv))


if __name__ == "__main__":
    _common.main_entry(main)

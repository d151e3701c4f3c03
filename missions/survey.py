"""Survey the scenario's polygon with every drone: one lawnmower strip each.

    python missions/survey.py                       # the bundled sitl fleet, default scenario
    python missions/survey.py --scenario sitl/scenarios/tiny.json --speedup 20
    python missions/survey.py --connect udpout://127.0.0.1:14541 --scenario field.json

Steps: connect, plan (plan_survey), validate (geofence, altitude, separation: nothing
is uploaded if a rule breaks), upload each plan and verify it by download, fly, wait
until every drone is back on the ground, then print what the swarm mapped.
Exit code 0 on success, 2 with a message on a droneswarm error.
"""

from __future__ import annotations

import argparse

import _common
import numpy as np

from droneswarm.missions import plan_survey


async def survey(args: argparse.Namespace) -> None:
    async with _common.connect(args) as swarm:
        build = await swarm.sup.build_now()
        result = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin,
                             swarm.settings.survey)
        for s, plan in sorted(result.plans.items()):
            print(f"survey: drone {s}: {len(result.lines_m[s])} lines, "
                  f"{plan.path_length_m():.0f} m")
        flown = await _common.fly(swarm, "survey", result.plans, build, args.timeout)
        _common.print_results("survey", flown)
        world = (await swarm.sup.build_now()).world
        print(f"survey: {len(world.landmarks)} landmarks, {len(world.targets)} targets, "
              f"faulty drones {world.faulty_drones or 'none'}")
        if swarm.fleet is not None and world.landmarks:  # simulated: score against the truth
            truth = swarm.fleet.truth.tags
            err_m = [float(np.linalg.norm(lm.position_m - truth[t]))
                     for t, lm in world.landmarks.items() if t in truth]
            print(f"survey: landmark error vs truth: median {np.median(err_m):.2f} m, "
                  f"max {max(err_m):.2f} m")


async def main(argv: list[str] | None = None) -> int:
    args = _common.script_parser(__doc__).parse_args(argv)
    return await _common.run_script("survey", survey, args)


if __name__ == "__main__":
    _common.main_entry(main)

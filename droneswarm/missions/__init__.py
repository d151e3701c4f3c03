"""Missions: plans in world terms, planners over the WorldModel, validation, file formats.

    from droneswarm.missions import plan_survey, SurveyConfig, SafetyRules, check_plans
    result = plan_survey(polygon_m, homes_m, world.origin, SurveyConfig(alt_m=30))
    cleared = check_plans(result.plans, SafetyRules(geofence_ned_m=fence, min_separation_m=5))
    for sysid in cleared.sysids:
        await adapters[sysid].upload_mission(cleared.upload_rows(sysid))

Layers: model (MissionItem, MissionPlan <-> MISSION_ITEM_INT) -> planners (survey,
revisit, intercept, rtl) -> validate (SafetyRules -> UploadablePlans) -> formats (.plan,
WPL, GeoJSON). Upload itself is droneswarm.mavlink's job.
"""

from droneswarm.missions.errors import (
    MissionError,
    MissionFormatError,
    MissionValidationError,
    PlanningError,
)
from droneswarm.missions.fleet import positions_m, usable_drones
from droneswarm.missions.frames import DroneFrame, to_drone_frame
from droneswarm.missions.intercept import InterceptConfig, InterceptResult, plan_intercept
from droneswarm.missions.model import Autopilot, MissionCommand, MissionItem, MissionPlan
from droneswarm.missions.revisit import (
    RevisitConfig,
    RevisitResult,
    information_gain_m2,
    plan_revisit,
)
from droneswarm.missions.rtl import plan_rtl
from droneswarm.missions.survey import (
    CameraConfig,
    LostRegions,
    SurveyConfig,
    SurveyResult,
    plan_survey,
    replan_lost_region,
)
from droneswarm.missions.validate import (
    BatteryModel,
    SafetyRules,
    UploadablePlans,
    ValidationReport,
    Violation,
    check_plans,
    validate_plans,
)
from droneswarm.missions.verify import mission_differences

__all__ = [
    "Autopilot",
    "BatteryModel",
    "CameraConfig",
    "DroneFrame",
    "InterceptConfig",
    "InterceptResult",
    "MissionCommand",
    "MissionError",
    "MissionFormatError",
    "MissionItem",
    "MissionPlan",
    "MissionValidationError",
    "PlanningError",
    "RevisitConfig",
    "RevisitResult",
    "SafetyRules",
    "SurveyConfig",
    "SurveyResult",
    "LostRegions",
    "UploadablePlans",
    "ValidationReport",
    "Violation",
    "check_plans",
    "information_gain_m2",
    "mission_differences",
    "plan_intercept",
    "plan_revisit",
    "plan_rtl",
    "plan_survey",
    "positions_m",
    "replan_lost_region",
    "to_drone_frame",
    "usable_drones",
    "validate_plans",
]

"""Mission files: QGroundControl .plan, QGC WPL 110 and GeoJSON (write; .plan and WPL read)."""

from droneswarm.missions.formats.export import export_plans
from droneswarm.missions.formats.geojson import plans_to_geojson, write_geojson
from droneswarm.missions.formats.qgc_plan import (
    QgcPlan,
    plan_to_qgc,
    read_plan,
    read_plan_as_mission,
    write_plan,
)
from droneswarm.missions.formats.wpl import format_wpl, parse_wpl, read_wpl, wpl_rows, write_wpl

__all__ = [
    "QgcPlan",
    "export_plans",
    "format_wpl",
    "parse_wpl",
    "plan_to_qgc",
    "plans_to_geojson",
    "read_plan",
    "read_plan_as_mission",
    "read_wpl",
    "wpl_rows",
    "write_geojson",
    "write_plan",
    "write_wpl",
]

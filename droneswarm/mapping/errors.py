"""MappingError: everything droneswarm.mapping rejects on purpose.

Messages name the bad item (drone, keyframe, edge, observation, file line) so a caller can
drop that item and keep the rest.
"""

from __future__ import annotations

from droneswarm.errors import DroneswarmError


class MappingError(DroneswarmError, ValueError):
    """A submap, constraint, dataset line or optimizer run that mapping cannot use."""

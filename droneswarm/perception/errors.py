"""PerceptionError: the one exception droneswarm.perception raises on purpose.

It is also a ValueError, because almost every case is a bad argument (wrong shape, dtype,
non-finite value, time outside the sampled range); the message names the argument.
"""

from droneswarm.errors import DroneswarmError


class PerceptionError(DroneswarmError, ValueError):
    """A perception or geometry input is invalid (the message names the argument)."""

"""The root of droneswarm's exceptions.

Each module raises a subclass of DroneswarmError (FusionError, MappingError, LinkError,
...), so a caller can catch one module's failures or all of them; only the CLI turns them
into exit codes and messages.
"""


class DroneswarmError(Exception):
    """Base class of every error droneswarm raises on purpose."""


class ConfigError(DroneswarmError, ValueError):
    """A configuration or scenario value is missing, unknown or out of range."""

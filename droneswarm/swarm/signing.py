"""Which MAVLink 2 signing key a swarm's links use, and the settings section that says so.

Rules (`fleet_signing`): a key file in the settings (`signing.key_file`, CLI
`--signing-key FILE`) signs every link, real or simulated; otherwise the bundled sitl
fleet flies signed with a key made for the run (`signing.sim`, on by default), written to
`keys_dir` (the run folder's `keys/`, never the repository) and shared by the fleet and
the supervisor; otherwise the links are unsigned, and the swarm says so once, loudly.
"""

from __future__ import annotations

import asyncio
import dataclasses
from dataclasses import dataclass
from pathlib import Path

from droneswarm.errors import ConfigError
from droneswarm.mavlink.keys import load_key_file, new_key_file
from droneswarm.mavlink.signing import SigningConfig

RUN_KEY_NAME = "fleet.key"
UNSIGNED_WARNING = (
    "WARNING: MAVLink signing is OFF: anyone who can reach these links can command the vehicles "
    "and feed the swarm false data (make a key with `droneswarm keys new FILE` and fly "
    "with --signing-key FILE)"
)


@dataclass(frozen=True)
class SigningSettings:
    """MAVLink 2 signing of a run's links (droneswarm.mavlink.signing, keys)."""

    key_file: str = ""  # a key file from `droneswarm keys new FILE`; "": none given
    sim: bool = True  # the bundled fleet flies signed, with a key made for the run
    max_ahead_s: float = 60.0  # a signed frame this far ahead of our clock is refused
    new_stream_max_behind_s: float = 60.0  # a new stream's first frame may lag this much

    def __post_init__(self) -> None:
        for name in ("max_ahead_s", "new_stream_max_behind_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"signing.{name} must be > 0, got {getattr(self, name)}")

    def clocks(self) -> dict[str, float]:
        return {"max_ahead_s": self.max_ahead_s,
                "new_stream_max_behind_s": self.new_stream_max_behind_s}


@dataclass(frozen=True)
class FleetSigning:
    """The outcome: `config` None means unsigned."""

    config: SigningConfig | None
    key_file: Path | None = None
    made_for_run: bool = False

    def describe(self) -> str:
        if self.config is None:
            return UNSIGNED_WARNING
        where = f"key made for this run: {self.key_file}" if self.made_for_run else (
            f"key file {self.key_file}" if self.key_file else "key given by the caller")
        return f"MAVLink signing on ({where})"


async def fleet_signing(
    settings: SigningSettings, *, simulated: bool, keys_dir: Path | None
) -> FleetSigning:
    """See the module docstring. keys_dir: where a run key is made (needed for one)."""
    if settings.key_file:
        kf = await asyncio.to_thread(load_key_file, settings.key_file)
        return FleetSigning(kf.signing_config(**settings.clocks()), kf.path)
    if simulated and settings.sim and keys_dir is not None:
        await asyncio.to_thread(keys_dir.mkdir, mode=0o700, parents=True, exist_ok=True)
        kf = await asyncio.to_thread(new_key_file, keys_dir / RUN_KEY_NAME)
        return FleetSigning(kf.signing_config(**settings.clocks()), kf.path, True)
    return FleetSigning(None)


def with_key_file(settings: SigningSettings, signing: FleetSigning) -> SigningSettings:
    """The settings as flown: the key file used is recorded (so a replay finds it)."""
    if signing.key_file is None:
        return settings
    return dataclasses.replace(settings, key_file=str(signing.key_file))

"""Start and stop ArduCopter SITL instances for tests (../shared/ardupilot, read-only).

`ArduPilotSitl(run_dir, n)` runs start_sitl.sh with a free loopback base port and
SITL_SPEEDUP, and stops exactly the pids it recorded with stop_sitl.sh. The folder is
../shared/ardupilot beside the project root, or $DRONESWARM_ARDUPILOT_DIR.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 10  # SITL seconds per wall second (5-10 holds on a loaded 2-core machine)
PORT_STRIDE = 10  # start_sitl.sh: instance i serves base + 10 i (and + 2, + 3)


def ardupilot_dir() -> Path:
    env = os.environ.get("DRONESWARM_ARDUPILOT_DIR")
    return Path(env) if env else ROOT.parent / "shared" / "ardupilot"


def missing_reason() -> str | None:
    d = ardupilot_dir()
    for f in ("start_sitl.sh", "stop_sitl.sh", "bin/arducopter"):
        if not (d / f).exists():
            return f"ArduCopter SITL not found: {d / f} is missing (set DRONESWARM_ARDUPILOT_DIR)"
    return None


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_base_port(n: int, tries: int = 50) -> int:
    """A base port whose n instances' ports (base + 10 i + 0..3) are all free on loopback."""
    for _ in range(tries):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + PORT_STRIDE * n + 4 > 65535:
            continue
        if all(_port_free(base + PORT_STRIDE * i + k) for i in range(n) for k in range(4)):
            return base
    raise RuntimeError(f"no free loopback port range for {n} SITL instances")


@dataclass(frozen=True)
class SitlVehicle:
    sysid: int
    url: str  # our link (SERIAL0)
    mavsdk_url: str  # a second MAVLink port of the same instance (SERIAL1)
    pid: int
    home: tuple[float, float, float]  # (lat_deg, lon_deg, alt_m) as started


class ArduPilotSitl:
    """n instances; a context manager that stops them by pid."""

    def __init__(
        self,
        run_dir: Path,
        n: int,
        *,
        home: tuple[float, float, float] = (-35.363261, 149.165230, 584.0),
        spacing_m: float = 5.0,
        speedup: int = SPEEDUP,
    ) -> None:
        self.run_dir, self.n, self.home, self.spacing_m, self.speedup = (
            run_dir, n, home, spacing_m, speedup
        )  # fmt: skip
        self.vehicles: list[SitlVehicle] = []

    def __enter__(self) -> ArduPilotSitl:
        d = ardupilot_dir()
        base = free_base_port(self.n)
        env = dict(
            os.environ, SITL_BASE_PORT=str(base), SITL_SPEEDUP=str(self.speedup),
            SITL_HOME_LAT=str(self.home[0]), SITL_HOME_LON=str(self.home[1]),
            SITL_HOME_ALT_M=str(self.home[2]), SITL_SPACING_M=str(self.spacing_m),
        )  # fmt: skip
        try:
            subprocess.run(
                [str(d / "start_sitl.sh"), str(self.run_dir), str(self.n)],
                env=env, check=True, capture_output=True, text=True, timeout=30,
            )  # fmt: skip
        except subprocess.CalledProcessError as exc:
            self._stop()
            raise RuntimeError(f"start_sitl.sh failed: {exc.stderr}") from exc
        pids = [int(p) for p in (self.run_dir / "pids").read_text().split()]
        for i, pid in enumerate(pids):
            dlon = i * self.spacing_m / (111319.49 * math.cos(math.radians(self.home[0])))
            port = base + PORT_STRIDE * i
            self.vehicles.append(
                SitlVehicle(
                    i + 1, f"tcpout://127.0.0.1:{port}", f"tcpout://127.0.0.1:{port + 2}", pid,
                    (self.home[0], self.home[1] + dlon, self.home[2]),
                )
            )  # fmt: skip
        return self

    def _stop(self) -> None:
        subprocess.run(
            [str(ardupilot_dir() / "stop_sitl.sh"), str(self.run_dir)],
            check=False, capture_output=True, timeout=30,
        )  # fmt: skip

    def __exit__(self, *exc: object) -> None:
        self._stop()

    def alive(self) -> list[bool]:
        out = []
        for v in self.vehicles:
            try:
                os.kill(v.pid, 0)
                out.append(True)
            except ProcessLookupError:
                out.append(False)
        return out

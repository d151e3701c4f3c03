"""SimFleet: a whole scenario's vehicles running in the current asyncio event loop.

Port layout (like PX4 SITL's API link): vehicle sysid i listens on UDP
host:(base_port + i), default 127.0.0.1:14541, 14542, ...; with base_port=0 each vehicle
gets an ephemeral port (see `fleet.ports`). A vehicle sends to every address it has heard
from in the last 30 s of wall time, so a ground station connects with
`udpout://127.0.0.1:PORT` (`fleet.urls`) and its own heartbeats make it known.
`push_to` adds addresses every vehicle sends to from the start, heard or not (like PX4
SITL's GCS link to udp 14550, for a ground station that only listens: `udpin://`).
With shared_port set, every vehicle sits behind that one port instead (one link, many
sysids, as behind a MAVLink router); `fleet.urls` is then that single URL.

Time: one physics task steps every vehicle at the scenario's physics_rate_hz in sim
time. `speedup` scales sim time against wall time (1.0 = real time); speedup=inf runs as
fast as the CPU allows, yielding to the event loop every step so sockets are served;
speedup=0 never advances on its own: `await fleet.step_until(t_s)` steps it (tests use
that and never wait on the wall clock). Nothing in the simulation reads the wall clock
except for pacing, so with one seed the same commands at the same sim times give the
same run.

    async with SimFleet(load_scenario(default_scenario_path()), speedup=10) as fleet:
        print(fleet.urls)          # ['udpout://127.0.0.1:14541', ...]
        await fleet.step_until(60.0)
        fleet.truth.tags           # ground truth for scoring
"""

from __future__ import annotations

import asyncio
import math
from types import TracebackType
from typing import Any

from droneswarm.mavlink.dialect import load_dialect
from sitl.camera import CameraMode
from sitl.link import SharedSocket
from sitl.scenario import Scenario, ScenarioError
from sitl.truth import GroundTruth
from sitl.vehicle import SimVehicle
from sitl.world import World

_MAX_LAG_S = 1.0  # further behind the wall clock than this: give up catching up


class SimFleet:
    """The simulated fleet of a scenario, as an async context manager."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        speedup: float = 1.0,
        seed: int = 0,
        host: str = "127.0.0.1",
        base_port: int = 14540,
        signing_key: bytes | None = None,
        camera_mode: CameraMode = "geometric",
        shared_port: int | None = None,
        push_to: tuple[tuple[str, int], ...] = (),
    ) -> None:
        if not (speedup >= 0.0):
            raise ScenarioError(f"speedup: must be >= 0 (or inf), got {speedup!r}")
        if base_port != 0 and not 1 <= base_port + max(v.sysid for v in scenario.vehicles) <= 65535:
            raise ScenarioError(f"base_port: {base_port} puts vehicle ports outside 1..65535")
        self.scenario = scenario
        self.speedup = float(speedup)
        self.seed = seed
        self.host = host
        self.base_port = base_port
        self.shared_port = shared_port
        self.push_to = tuple(push_to)
        self._dialect = load_dialect()
        self.world = World(scenario)
        self._vehicles: dict[int, SimVehicle] = {
            v.sysid: SimVehicle(
                v,
                scenario,
                self.world,
                self._dialect,
                seed=seed,
                signing_key=signing_key,
                camera_mode=camera_mode,
            )
            for v in scenario.vehicles
        }
        self.truth = GroundTruth(self.world, scenario.origin.geo(), self._vehicles)
        self.dt_us = int(round(1e6 / scenario.physics_rate_hz))
        self._now_us = 0
        self._task: asyncio.Task[None] | None = None
        self._waiters: list[tuple[int, asyncio.Future[None]]] = []
        self._started = False
        self.steps = 0
        self.lag_s = 0.0  # how far the sim is behind where the wall clock says it should be
        self.max_lag_s = 0.0
        self.resyncs = 0  # times the loop fell more than _MAX_LAG_S behind and gave up

    # --- public views -------------------------------------------------------------------

    @property
    def sim_time_us(self) -> int:
        return self._now_us

    @property
    def sim_time_s(self) -> float:
        return self._now_us / 1e6

    @property
    def sysids(self) -> list[int]:
        return sorted(self._vehicles)

    @property
    def ports(self) -> dict[int, int]:
        """sysid -> UDP port the vehicle listens on (after the fleet started)."""
        return {
            s: (v.endpoint.port if v.endpoint else 0) for s, v in sorted(self._vehicles.items())
        }

    @property
    def urls(self) -> list[str]:
        """What a ground station passes to connect: one per vehicle in sysid order, or a
        single URL when all vehicles share one port (shared_port)."""
        ports = list(self.ports.values())
        if self.shared_port is not None:
            ports = ports[:1]
        return [f"udpout://{self.host}:{p}" for p in ports]

    def vehicle(self, sysid: int) -> SimVehicle:
        """The vehicle object (test hooks: kill_link(), revive_link(), stats)."""
        try:
            return self._vehicles[sysid]
        except KeyError:
            raise KeyError(f"no vehicle with sysid {sysid}; have {self.sysids}") from None

    @property
    def vehicles(self) -> list[SimVehicle]:
        return [self._vehicles[s] for s in self.sysids]

    # --- lifecycle ----------------------------------------------------------------------

    async def __aenter__(self) -> SimFleet:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def start(self) -> None:
        if self._started:
            return
        loop = asyncio.get_running_loop()
        if self.shared_port is not None:
            eps = [v.make_endpoint() for _, v in sorted(self._vehicles.items())]
            try:
                await loop.create_datagram_endpoint(
                    lambda: SharedSocket(eps), local_addr=(self.host, self.shared_port)
                )
            except OSError as exc:
                raise OSError(
                    exc.errno,
                    f"sitl: cannot bind the shared port "
                    f"{self.host}:{self.shared_port}: {exc.strerror}",
                ) from exc
            self._add_fixed_peers()
            self._started = True
            if self.speedup > 0.0:
                self._task = asyncio.create_task(self._run(), name="sitl-physics")
            return
        try:
            for sysid, v in sorted(self._vehicles.items()):
                port = 0 if self.base_port == 0 else self.base_port + sysid
                await loop.create_datagram_endpoint(v.make_endpoint, local_addr=(self.host, port))
        except OSError as exc:
            self._close_endpoints()
            raise OSError(
                exc.errno,
                f"sitl: cannot bind vehicle {sysid} to {self.host}:{port}: {exc.strerror}",
            ) from exc
        self._add_fixed_peers()
        self._started = True
        if self.speedup > 0.0:
            self._task = asyncio.create_task(self._run(), name="sitl-physics")

    def _add_fixed_peers(self) -> None:
        for v in self._vehicles.values():
            if v.endpoint is not None:
                for addr in self.push_to:
                    v.endpoint.add_fixed_peer(addr)

    async def aclose(self) -> None:
        """Stop the physics task and close every socket (re-raises a crash of the task)."""
        task, self._task = self._task, None
        try:
            if task is not None:
                task.cancel()
                try:
                    await task
                except asyncio.CancelledError:
                    current = asyncio.current_task()
                    if current is not None and current.cancelling():
                        raise  # we are being cancelled ourselves: do not swallow it
        finally:
            for _, fut in self._waiters:
                if not fut.done():
                    fut.cancel()
            self._waiters.clear()
            self._close_endpoints()
            self._started = False

    def _close_endpoints(self) -> None:
        for v in self._vehicles.values():
            v.missions.close()
            if v.endpoint is not None:
                v.endpoint.close()

    # --- stepping -----------------------------------------------------------------------

    def _step_once(self) -> int:
        """One physics step of every vehicle; returns the most datagrams one vehicle sent."""
        self._now_us += self.dt_us
        dt_s = self.dt_us / 1e6
        now = self._now_us
        burst = 0
        for v in self._vehicles.values():
            ep = v.endpoint
            before = ep.stats.tx_sent if ep is not None else 0
            v.step(dt_s, now)
            if ep is not None:
                burst = max(burst, ep.stats.tx_sent - before)
        self.steps += 1
        if self._waiters:
            keep = []
            for t, fut in self._waiters:
                if now >= t:
                    if not fut.done():
                        fut.set_result(None)
                else:
                    keep.append((t, fut))
            self._waiters = keep
        return burst

    @staticmethod
    async def _yield(burst: int) -> None:
        """Let the event loop serve sockets after a step run faster than real time.

        asyncio reads one datagram per socket per loop iteration, so a step that sent k
        datagrams to a client gets k iterations, or the client's socket would back up.
        """
        for _ in range(max(1, burst)):
            await asyncio.sleep(0)

    async def step_until(self, sim_time_s: float, timeout_s: float | None = None) -> None:
        """Return once sim time >= sim_time_s.

        With speedup 0 this call does the stepping (yielding to the event loop between
        steps so sockets are served); otherwise it waits for the physics task, at most
        timeout_s of wall time (TimeoutError).
        """
        target_us = int(round(sim_time_s * 1e6))
        if self._now_us >= target_us:
            return
        if self._task is None:
            while self._now_us < target_us:
                await self._yield(self._step_once())
            return
        if self._task.done():  # the physics task died: say why instead of waiting forever
            self._task.result()
            raise RuntimeError("sitl: the physics task has stopped")
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((target_us, fut))
        await asyncio.wait_for(fut, timeout_s)

    async def _run(self) -> None:
        try:
            await self._pace()
        except Exception as exc:  # a bug in the simulation: fail every waiter loudly
            for _, fut in self._waiters:
                if not fut.done():
                    fut.set_exception(exc)
            self._waiters.clear()
            raise

    async def _pace(self) -> None:
        loop = asyncio.get_running_loop()
        wall0 = loop.time()
        sim0 = self._now_us
        free = math.isinf(self.speedup)
        while True:
            burst = self._step_once()
            if free:
                await self._yield(burst)
                continue
            target = wall0 + (self._now_us - sim0) / 1e6 / self.speedup
            delay = target - loop.time()
            self.lag_s = max(0.0, -delay)
            self.max_lag_s = max(self.max_lag_s, self.lag_s)
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                if -delay > _MAX_LAG_S:
                    self.resyncs += 1
                    wall0, sim0 = loop.time(), self._now_us
                await asyncio.sleep(0)

    def pacing(self) -> str:
        """How well the fleet kept its pace against the wall clock, in words (for the end
        of a run: a fleet that fell behind makes every latency measured against it late)."""
        if self.speedup == 0.0:
            return "stepped by its caller (no wall-clock pace)"
        if math.isinf(self.speedup):
            return "ran as fast as the CPU allowed"
        if self.resyncs:
            return (f"fell behind the wall clock by up to {self.max_lag_s:.1f} s and gave up "
                    f"catching up {self.resyncs} time(s) (over {_MAX_LAG_S:g} s behind): "
                    f"its sim time ran slower than speed-up {self.speedup:g}; too many "
                    f"vehicles for this CPU?")
        return (f"kept speed-up {self.speedup:g} (at most {1e3 * self.max_lag_s:.0f} ms behind "
                f"the wall clock)")

    def stats(self) -> dict[str, Any]:
        return {
            "sim_time_s": self.sim_time_s,
            "steps": self.steps,
            "lag_s": self.lag_s,
            "max_lag_s": self.max_lag_s,
            "resyncs": self.resyncs,
        }

"""Detections -> Observations: pose interpolation at the detection time, frames, covariance,
time mapping through SYSTEM_TIME, dense numbering, and counted rejections."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mav_fake_vehicle import D

from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.events import DetectionEvent, Observation
from droneswarm.mavlink.observe import ObservationConfig, euler_to_quat_wxyz
from droneswarm.mavlink.transport import MavlinkLink, open_link

BOOT_UNIX_US = 1_700_000_000_000_000
OC = ObservationConfig(odometry_std_m=0.2, yaw_std_rad=0.05)
CFG = AdapterConfig(request_streams=False, observation=OC)
VMAV = D.MAVLink(None, srcSystem=4, srcComponent=1)
FIDUCIAL = D.LANDING_TARGET_TYPE_VISION_FIDUCIAL


def put(link: MavlinkLink, msg: object, rx_us: int) -> None:
    data = msg.pack(VMAV)  # type: ignore[attr-defined]
    VMAV.seq = (VMAV.seq + 1) % 256
    link.feed(data, rx_us)


def fly(link: MavlinkLink, t0_ms: int, t1_ms: int, yaw_rad: float = math.pi / 2) -> None:
    """Poses every 100 ms: x = t (1 m/s north), y = 2 m, z = -10 m; attitude yaw_rad."""
    for ms in range(t0_ms, t1_ms + 1, 100):
        put(link, D.MAVLink_attitude_message(ms, 0.0, 0.0, yaw_rad, 0, 0, 0), ms * 1000)
        put(
            link,
            D.MAVLink_local_position_ned_message(ms, ms / 1000, 2.0, -10.0, 1, 0, 0),
            ms * 1000,
        )


def target(ms: float, frame: int, xyz: tuple[float, float, float], q=(0, 0, 0, 0), tag=7):  # type: ignore[no-untyped-def]
    stamp = BOOT_UNIX_US + round(ms * 1000)
    return D.MAVLink_target_relative_message(
        stamp, tag, frame, *xyz, [0.1, 0.2, 0.3], 0.0, [1, 0, 0, 0], list(q), FIDUCIAL
    )


async def start(link: MavlinkLink) -> DroneAdapter:
    put(link, D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3), 0)
    drone = await DroneAdapter(link, 4, config=CFG).__aenter__()
    put(link, D.MAVLink_system_time_message(BOOT_UNIX_US, 0), 0)
    return drone


async def test_body_frd_uses_interpolated_pose_and_attitude() -> None:
    async with open_link("feed://obs") as link:
        drone = await start(link)
        obs_sub = drone.observations()
        det_sub = drone.events(DetectionEvent)
        fly(link, 0, 2000)
        # detection at 1.25 s, between the poses at 1.2 and 1.3 s; tag 3 m forward, 10 m down
        put(link, target(1250, D.TARGET_OBS_FRAME_BODY_FRD, (3.0, 0.0, 10.0)), 2_000_000)
        det = det_sub.get_nowait()
        assert det.time_us == 1_250_000 and det.kind == "tag" and det.object_id == 7
        obs = obs_sub.get_nowait()
        assert isinstance(obs, Observation)
        assert (obs.source, obs.seq, obs.time_us) == (4, 0, 1_250_000)
        np.testing.assert_allclose(obs.drone_position_local_m, [1.25, 2.0, -10.0], atol=1e-9)
        # yaw 90 deg: body forward is local east
        np.testing.assert_allclose(obs.position_local_m, [1.25, 5.0, 0.0], atol=1e-6)
        assert obs.drone_yaw_rad == pytest.approx(math.pi / 2)
        # covariance: R diag(std^2) R^T + odometry + yaw term (3 m lever arm, sideways)
        r = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
        expect = r @ np.diag([0.01, 0.04, 0.09]) @ r.T + np.eye(3) * 0.04
        jac = np.array([-3.0, 0.0, 0.0])  # e_z x (R p) with R p = (0, 3, 10)
        expect += 0.05**2 * np.outer(jac, jac)
        np.testing.assert_allclose(obs.cov_m2, expect, atol=1e-7)  # float32 on the wire
        await drone.aclose()


async def test_q_sensor_overrides_attitude_and_other_frames() -> None:
    async with open_link("feed://obs2") as link:
        drone = await start(link)
        sub = drone.observations()
        fly(link, 0, 1000, yaw_rad=0.0)
        q = euler_to_quat_wxyz(0.0, 0.0, math.pi)  # sensor says: facing south
        put(link, target(500, D.TARGET_OBS_FRAME_BODY_FRD, (2.0, 0.0, 10.0), q=q), 1_000_000)
        put(link, target(600, D.TARGET_OBS_FRAME_LOCAL_OFFSET_NED, (1.0, 1.0, 10.0)), 1_000_000)
        put(link, target(700, D.TARGET_OBS_FRAME_LOCAL_NED, (9.0, 8.0, 0.0)), 1_000_000)
        a, b, c = sub.get_nowait(), sub.get_nowait(), sub.get_nowait()
        np.testing.assert_allclose(a.position_local_m, [0.5 - 2.0, 2.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(b.position_local_m, [1.6, 3.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(c.position_local_m, [9.0, 8.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(c.cov_m2, np.diag([0.01, 0.04, 0.09]), atol=1e-9)
        assert [o.seq for o in (a, b, c)] == [0, 1, 2]
        await drone.aclose()


async def test_detection_ahead_of_pose_waits_for_next_pose() -> None:
    async with open_link("feed://obs3") as link:
        drone = await start(link)
        sub = drone.observations()
        fly(link, 0, 1000)
        put(link, target(1050, D.TARGET_OBS_FRAME_BODY_FRD, (0.0, 0.0, 10.0)), 1_050_000)
        assert len(sub) == 0  # waiting for the 1.1 s pose
        fly(link, 1100, 1100)
        obs = sub.get_nowait()
        np.testing.assert_allclose(obs.drone_position_local_m, [1.05, 2.0, -10.0], atol=1e-9)
        await drone.aclose()


async def test_rejections_are_counted_by_reason() -> None:
    async with open_link("feed://obs4") as link:
        drone = await start(link)
        sub = drone.observations()
        put(link, target(10, 1, (0.0, 0.0, 1.0)), 10)  # no pose yet
        fly(link, 0, 30_000)  # 30 s of poses; the history keeps the last 25.6 s
        put(link, target(100, 1, (0.0, 0.0, 1.0)), 30_000_000)  # older than the history
        put(link, target(35_000, 1, (0.0, 0.0, 1.0)), 30_000_000)  # 5 s in the future
        put(link, target(29_000, 3, (0.0, 0.0, 1.0)), 30_000_000)  # TARGET_OBS_FRAME_OTHER
        rej = drone.state.detections_rejected
        assert rej == {"no_pose": 1, "before_history": 1, "future": 1, "bad_frame": 1}
        assert len(sub) == 0 and drone.state.detections == 4
        put(link, target(29_500, 1, (0.0, 0.0, 1.0)), 30_000_000)
        assert sub.get_nowait().seq == 0  # numbering stays dense after rejections
        await drone.aclose()


async def test_unix_stamp_waits_for_system_time_bounded() -> None:
    small = AdapterConfig(request_streams=False, observation=ObservationConfig(max_pending=2))
    async with open_link("feed://obs6") as link:
        put(link, D.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3), 0)
        async with DroneAdapter(link, 4, config=small) as drone:
            sub = drone.observations()
            fly(link, 0, 1000)
            for ms in (500, 600, 700):  # UNIX stamps, and no SYSTEM_TIME yet
                put(link, target(ms, 1, (0.0, 0.0, 1.0)), 1_000_000)
            assert drone.state.detections_rejected == {"no_system_time": 1}  # beyond 2 held
            assert len(sub) == 0
            put(link, D.MAVLink_system_time_message(BOOT_UNIX_US + 1_000_000, 1000), 1_000_000)
            assert [o.time_us for o in (sub.get_nowait(), sub.get_nowait())] == [500_000, 600_000]
            assert drone.state.detections == 3
            # a boot-time stamp (some senders use one) needs no SYSTEM_TIME
            boot = D.MAVLink_target_relative_message(
                800_000, 1, 1, 0, 0, 1, [0.1] * 3, 0, [1, 0, 0, 0], [0] * 4, 0
            )
            put(link, boot, 1_000_000)
            assert sub.get_nowait().time_us == 800_000


async def test_landing_target_with_noise_model() -> None:
    async with open_link("feed://obs5") as link:
        drone = await start(link)
        sub = drone.observations()
        fly(link, 0, 1000, yaw_rad=0.0)
        lt = D.MAVLink_landing_target_message(
            500_000, 3, 12, 0.0, 0.0, 5.0, 0.0, 0.0, 3.0, 0.0, 4.0, [1, 0, 0, 0], FIDUCIAL, 1
        )
        put(link, lt, 1_000_000)
        obs = sub.get_nowait()
        np.testing.assert_allclose(obs.position_local_m, [3.5, 2.0, -6.0], atol=1e-6)
        std = np.array(OC.landing_target_base_std_m) + OC.landing_target_std_per_m * 5.0
        assert np.diag(obs.cov_m2)[2] == pytest.approx(std[2] ** 2 + 0.04)
        assert obs.object_id == 3 and obs.kind == "tag"
        no_pos = D.MAVLink_landing_target_message(
            500_000, 3, 12, 0.1, 0.1, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, [1, 0, 0, 0], FIDUCIAL, 0
        )
        put(link, no_pos, 1_000_000)
        assert drone.state.detections_rejected == {"no_position": 1}
        await drone.aclose()


async def test_duplicated_frames_do_not_double_count() -> None:
    async with open_link("feed://dup") as link:
        drone = await start(link)
        sub = drone.observations()
        fly(link, 0, 1000)
        det = target(500, D.TARGET_OBS_FRAME_BODY_FRD, (1.0, 0.0, 5.0))
        data = det.pack(VMAV)
        for _ in range(3):  # the link delivers the same frame three times
            link.feed(data, 1_000_000)
        assert len(sub) == 1 and drone.state.detections_rejected == {"duplicate": 2}
        put(link, target(500, D.TARGET_OBS_FRAME_BODY_FRD, (1.0, 0.0, 5.0), tag=8), 1_000_000)
        assert len(sub) == 2  # another tag in the same camera frame is not a duplicate
        await drone.aclose()


async def test_vehicle_reboot_restarts_the_pose_history() -> None:
    async with open_link("feed://reboot") as link:
        drone = await start(link)
        sub = drone.observations()
        fly(link, 0, 30_000)
        fly(link, 0, 1_000)  # boot time starts again from 0
        put(link, D.MAVLink_system_time_message(BOOT_UNIX_US + 40_000_000, 0), 1)
        put(link, target(40_500, 1, (0.0, 0.0, 1.0)), 2)  # 0.5 s after the reboot
        assert drone.state.time_resets == 1
        obs = sub.get_nowait()
        np.testing.assert_allclose(obs.drone_position_local_m, [0.5, 2.0, -10.0], atol=1e-9)
        await drone.aclose()


async def test_handler_failure_is_counted_not_raised(caplog) -> None:  # type: ignore[no-untyped-def]
    async with open_link("feed://bug") as link:
        drone = await start(link)

        def broken(m: object, t: int) -> None:
            raise ValueError("cannot take this value")

        drone._handlers[D.MAVLINK_MSG_ID_ATTITUDE] = broken
        fly(link, 0, 300)
        assert drone.state.handler_errors == 4
        assert math.isfinite(drone.state.position_ned_m[0])  # the rest keeps working
        assert "cannot handle ATTITUDE" in caplog.text
        await drone.aclose()

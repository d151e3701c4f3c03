"""Print the detector's accuracy and speed on rendered frames (not a test; run it by hand).

    .venv/bin/python tests/perception/accuracy_report.py [--frames N]

For each (altitude, tag size): detection rate of a tag fully in view, and the median and
95th-percentile error of the recovered tag centre (lateral = across the line of sight,
depth = along it, total = 3D; the signed mean depth error shows any bias), over N seeded
frames with small roll/pitch (~2 degrees), random heading and tag yaw, the tag anywhere
in the middle 60 % of the image. Camera: 640x480, 70 degrees horizontal FOV (sitl's
default). Then the render + detect time per
frame with 1 and 9 tags in view.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from droneswarm.perception import (
    PinholeCamera,
    TagPlacement,
    camera_pose_world,
    detect_tags,
    ground_tag_pose,
    render_view,
)


def _pose(north_m: float, east_m: float, alt_m: float, rpy: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("ZYX", rpy[::-1]).as_matrix()
    pose[:3, 3] = (north_m, east_m, -alt_m)
    return pose


def accuracy(camera: PinholeCamera, alt_m: float, size_m: float, frames: int) -> str:
    rng = np.random.default_rng(int(alt_m * 100 + size_m * 10))
    lateral, depth, signed, total = [], [], [], []
    for _ in range(frames):
        w_m, h_m = camera.footprint_m(alt_m)
        rpy = np.array([*rng.normal(0.0, 0.035, 2), rng.uniform(-math.pi, math.pi)])
        pose = _pose(rng.uniform(-0.3, 0.3) * h_m, rng.uniform(-0.3, 0.3) * w_m, alt_m, rpy)
        tag = TagPlacement(7, ground_tag_pose(0.0, 0.0, yaw_rad=rng.uniform(-3, 3)), size_m)
        wc = camera_pose_world(pose)
        found = detect_tags(render_view(camera, wc, [tag], rng=rng), camera, size_m)
        if not found:
            continue
        truth = (np.linalg.inv(wc) @ tag.world_from_tag)[:3, 3]
        ray = truth / np.linalg.norm(truth)
        err = found[0].position_cam_m - truth
        along = float(err @ ray)
        depth.append(abs(along))
        signed.append(along)
        lateral.append(float(np.linalg.norm(err - along * ray)))
        total.append(float(np.linalg.norm(err)))
    tag_px = camera.fx_px * size_m / alt_m
    head = (
        f"alt {alt_m:4.0f} m  tag {size_m:.1f} m ({tag_px:4.1f} px)  detected {len(total)}/{frames}"
    )
    if not total:
        return head
    cm = [100.0 * np.percentile(v, q) for v in (lateral, depth, total) for q in (50, 95)]
    return (
        f"{head}  lateral median {cm[0]:.1f} p95 {cm[1]:.1f} cm  "
        f"depth median {cm[2]:.1f} p95 {cm[3]:.1f} mean {100 * np.mean(signed):+.1f} cm  "
        f"3D median {cm[4]:.1f} p95 {cm[5]:.1f} cm"
    )


def timing(camera: PinholeCamera, n_tags: int, frames: int) -> str:
    tags = [
        TagPlacement(i, ground_tag_pose(3.0 * (i % 3) - 3, 3.0 * (i // 3) - 3, yaw_rad=i), 0.6)
        for i in range(n_tags)
    ]
    wc = camera_pose_world(_pose(0.0, 0.0, 15.0, np.array([0.01, -0.02, 0.3])))
    rng = np.random.default_rng(0)
    render_s, detect_s, found = [], [], 0
    for _ in range(frames):
        t0 = time.perf_counter()
        image = render_view(camera, wc, tags, rng=rng)
        t1 = time.perf_counter()
        found += len(detect_tags(image, camera, 0.6))
        t2 = time.perf_counter()
        render_s.append(t1 - t0)
        detect_s.append(t2 - t1)
    return (
        f"{n_tags} tag(s) at 15 m: render median {1e3 * np.median(render_s):.1f} "
        f"(min {1e3 * np.min(render_s):.1f}) ms, detect median {1e3 * np.median(detect_s):.1f} "
        f"(min {1e3 * np.min(detect_s):.1f}) ms, found {found / frames:.1f} per frame"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    camera = PinholeCamera.from_hfov(640, 480, 70.0)
    for alt_m, size_m in [
        (5, 0.6),
        (10, 0.6),
        (15, 0.6),
        (20, 0.6),
        (25, 0.6),
        (10, 1.0),
        (25, 1.0),
        (30, 1.0),
        (30, 1.5),
    ]:
        print(accuracy(camera, float(alt_m), size_m, args.frames))
    for n_tags in (0, 1, 9):
        print(timing(camera, n_tags, max(20, args.frames // 4)))


if __name__ == "__main__":
    main()

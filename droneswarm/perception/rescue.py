"""A second look at small tags aruco could not decode: decode again on a 2x crop.

At 12-14 px across (1.5-1.75 px per bit cell) cv2.aruco finds the quad of an AprilTag
but often fails to read its bits; the quad then comes back among the rejected
candidates. Cropping around each small rejected quad, upsampling the crop 2x (bilinear)
and running the same detector on it decodes most of them at 14 px (about 13 of 15
misses in renders) for a fraction of a millisecond per candidate, where upsampling the
whole frame would cost 4x the detection time. The corners found on the crop are mapped
back to the frame; edges.py then refines them on the original pixels as for any tag.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

MAX_SIDE_PX = 24.0  # rejected quads larger than this are not small-tag decoding failures
MAX_CANDIDATES = 24  # bounds the cost on cluttered frames
_SCALE = 2
_MARGIN_SIDES = 0.75  # crop margin around the quad, in quad sides (covers the quiet zone)


def rescue_small_tags(
    gray: np.ndarray,
    rejected: Sequence[np.ndarray],
    detector: cv2.aruco.ArucoDetector,
    found_centres_px: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """((N,4,2) corners in frame pixels, (N,) ids) of small tags decoded on 2x crops.

    gray: (H,W) uint8 frame; rejected: aruco's rejected candidates ((1,4,2) each);
    found_centres_px: (M,2) centres of tags already decoded, whose candidates are skipped.
    """
    height, width = gray.shape
    out_corners: list[np.ndarray] = []
    out_ids: list[int] = []
    centres = np.asarray(found_centres_px, dtype=np.float64).reshape(-1, 2)
    tried = 0
    for candidate in rejected:
        quad = np.asarray(candidate, dtype=np.float64).reshape(4, 2)
        side = float(np.mean(np.linalg.norm(quad - quad[[1, 2, 3, 0]], axis=1)))
        if side > MAX_SIDE_PX or side < 4.0:
            continue
        centre = quad.mean(axis=0)
        if centres.size and float(np.min(np.linalg.norm(centres - centre, axis=1))) < side:
            continue  # already decoded (or a duplicate candidate of one just rescued)
        if tried >= MAX_CANDIDATES:
            break
        tried += 1
        margin = _MARGIN_SIDES * side + 3.0
        x0 = max(0, int(quad[:, 0].min() - margin))
        y0 = max(0, int(quad[:, 1].min() - margin))
        x1 = min(width, int(np.ceil(quad[:, 0].max() + margin)) + 1)
        y1 = min(height, int(np.ceil(quad[:, 1].max() + margin)) + 1)
        crop = cv2.resize(
            gray[y0:y1, x0:x1], None, fx=_SCALE, fy=_SCALE, interpolation=cv2.INTER_LINEAR
        )
        corners, ids, _ = detector.detectMarkers(crop)
        if ids is None or len(ids) == 0:
            continue
        for c, tag_id in zip(corners, ids.ravel(), strict=True):
            # Pixel centres: crop pixel u is frame pixel (u + 0.5) / scale - 0.5 + x0.
            frame = (np.asarray(c, dtype=np.float64).reshape(4, 2) + 0.5) / _SCALE - 0.5
            frame += (x0, y0)
            out_corners.append(frame)
            out_ids.append(int(tag_id))
            centres = np.vstack([centres, frame.mean(axis=0)[None, :]])
    if not out_ids:
        return np.zeros((0, 4, 2)), np.zeros(0, dtype=int)
    return np.stack(out_corners), np.asarray(out_ids, dtype=int)

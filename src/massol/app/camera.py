"""``massol camera project``: a camera frame warped to the ground plane."""

from __future__ import annotations

import math
from pathlib import Path

from massol.errors import MassolError
from massol.sim.scenario import ConfigError
from massol.vision.imagery import ImageError


def project_frame(image: str | Path, out: str | Path, altitude: float, fov: float = 60.0, roll: float = 0.0,
                  pitch: float = 0.0, yaw: float = 0.0, size: int = 512, mpp: float = 1.0,
                  heading_up: bool = False) -> list[tuple[float, float]]:
    """Warp the frame ``image`` (taken ``altitude`` m above flat ground, horizontal
    field of view ``fov`` degrees, attitude in degrees, yaw clockwise from north)
    to an orthographic ``size x size`` ground image of ``mpp`` m/px, north up or
    heading up; writes ``out`` and returns the frame's ground footprint corners
    (east, north) in metres."""
    import cv2

    from massol.vision.camera import footprint_metres, intrinsics, project_to_ground

    img = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"{image}: not a readable image")
    h, w = img.shape[:2]
    att = dict(roll=math.radians(roll), pitch=math.radians(pitch), yaw=math.radians(yaw))
    try:
        K = intrinsics(w, h, fov)
        fp = footprint_metres(K, w, h, altitude, **att)
        ground = project_to_ground(img, K, altitude, size, mpp, heading_up=None if heading_up else 0.0, **att)
    except MassolError:
        raise
    except ValueError as e:  # the camera geometry refuses the options (field of view, altitude, attitude)
        raise ConfigError(str(e)) from None
    try:
        ok = cv2.imwrite(str(out), ground)
    except cv2.error as e:
        raise ImageError(f"{out}: cannot write the image ({e.err or e})") from None
    if not ok:
        raise ImageError(f"{out}: cannot write the image (unknown extension or unwritable folder)")
    return [(float(x), float(y)) for x, y in fp]

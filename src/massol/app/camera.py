"""``massol camera project``: a camera frame warped to the ground plane."""

from __future__ import annotations

import math
from pathlib import Path

from massol.errors import MassolError
from massol.sim.scenario import ConfigError
from massol.vision.imagery import ImageError


MAX_SIDE = 16384  # output side, pixels
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


def project_frame(image: str | Path, out: str | Path, altitude: float, fov: float = 60.0, roll: float = 0.0,
                  pitch: float = 0.0, yaw: float = 0.0, size: int = 512, mpp: float = 1.0,
                  heading_up: bool = False) -> list[tuple[float, float]]:
    """Warp the frame ``image`` (taken ``altitude`` m above flat ground, horizontal
    field of view ``fov`` degrees, attitude in degrees, yaw clockwise from north)
    to an orthographic ``size x size`` ground image of ``mpp`` m/px, north up or
    heading up; writes ``out`` (atomically; its extension picks the format) and
    returns the frame's ground footprint corners (east, north) in metres.

    Every number must be finite: altitude in (0, 1e5] m, fov in (0, 180)
    degrees, attitude in [-360, 360] degrees, size in 1..:data:`MAX_SIDE` px,
    mpp in (0, 1e4] m/px."""
    import cv2

    from massol.checks import check_memory, count, finite
    from massol.files import check_output_path, write_with
    from massol.vision.camera import footprint_metres, intrinsics, project_to_ground

    out = check_output_path(out, IMAGE_SUFFIXES, "--out image")
    altitude = finite(altitude, "--altitude (m)", 0, 1e5, lo_open=True)
    fov = finite(fov, "--fov (horizontal field of view, degrees)", 0, 180, lo_open=True, hi_open=True)
    roll, pitch, yaw = (finite(v, f"--{n} (degrees)", -360, 360) for n, v in (("roll", roll), ("pitch", pitch), ("yaw", yaw)))
    size = count(size, "--size (pixels)", 1, MAX_SIDE)
    mpp = finite(mpp, "--mpp (m per pixel)", 0, 1e4, lo_open=True)
    img = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"{image}: not a readable image")
    check_memory(size * size * 3 * 8 + img.size * 8, f"projecting {image} to {size}x{size} px")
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

    def encode(tmp: Path) -> None:
        try:
            ok = cv2.imwrite(str(tmp), ground)
        except cv2.error as e:
            raise ImageError(f"{out}: cannot write the image ({e.err or e})") from None
        if not ok or tmp.stat().st_size == 0:
            raise ImageError(f"{out}: cannot write the image (OpenCV has no encoder for {out.suffix!r} "
                             "or the folder is not writable)")

    write_with(out, encode, "image")
    return [(float(x), float(y)) for x, y in fp]

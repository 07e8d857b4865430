"""Projecting a downward camera frame onto the ground plane (sections 3.1, 5.3, figure 5-3).

The agent knows its altitude and, from its IMU, roll and pitch (section
3.1); its heading is whatever its belief says.  With a pinhole camera of
intrinsics ``K`` the ground plane ``z = 0`` maps to the image by the
homography ``H = K [r1 r2 t]`` (the first two columns of the world-to-camera
rotation and the translation), so the frame can be warped, with OpenCV, to a
north-up (or heading-up) orthographic ground image of known metres per pixel:
the query image of the tile below and, at altitude, of the tiles ahead
(section 5.8).

Frames: world is east-north-up (x east, y north, z up), the camera sits at
``(0, 0, altitude)``; camera axes are x right, y down (image rows), z along
the optical axis.  A nadir camera at yaw 0 has the top of its image toward
north.  Yaw is the heading, clockwise from north (radians); roll and pitch
tilt the optical axis about the camera's y and x axes; a positive pitch looks ahead (toward
the top of the frame), a positive roll to the right.
"""

from __future__ import annotations

import numpy as np


def intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """``3 x 3`` pinhole matrix for a horizontal field of view, principal point at the centre."""
    if not 0 < fov_deg < 180:
        raise ValueError(f"field of view must lie in (0, 180) degrees, got {fov_deg}")
    f = (width / 2) / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def world_to_camera(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """Rotation taking east-north-up vectors to camera axes."""
    nadir = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # x east, y south, z down
    cy, sy = np.cos(yaw), np.sin(yaw)
    # yaw: the body turns clockwise seen from above; in the nadir camera frame
    # (z down) that is a positive rotation about z.
    r_yaw = np.array([[cy, sy, 0], [-sy, cy, 0], [0, 0, 1.0]])
    cr, sr = np.cos(roll), np.sin(roll)
    r_roll = np.array([[cr, 0, -sr], [0, 1, 0], [sr, 0, cr]])
    cp, sp = np.cos(pitch), np.sin(pitch)
    r_pitch = np.array([[1, 0, 0], [0, cp, sp], [0, -sp, cp]])
    return r_pitch @ r_roll @ r_yaw @ nadir


def ground_to_image(K: np.ndarray, altitude: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """Homography from ground metres ``(east, north, 1)`` to image pixels."""
    if not altitude > 0:
        raise ValueError(f"altitude must be > 0 m, got {altitude}")
    R = world_to_camera(roll, pitch, yaw)
    t = -R @ np.array([0.0, 0.0, altitude])
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def ground_pixels_to_metres(size: int, metres_per_pixel: float, heading_up: float = 0.0) -> np.ndarray:
    """Homography from a ``size x size`` ground image's pixels to ground metres
    (east, north) around the point below the camera; the image's top points
    along ``heading_up`` (radians clockwise from north; 0 = north-up)."""
    c = (size - 1) / 2
    s = metres_per_pixel
    ch, sh = np.cos(heading_up), np.sin(heading_up)
    # pixel (u, v) -> (right, forward) metres -> (east, north)
    to_local = np.array([[s, 0, -s * c], [0, -s, s * c], [0, 0, 1.0]])
    rot = np.array([[ch, sh, 0], [-sh, ch, 0], [0, 0, 1.0]])
    return rot @ to_local


def project_to_ground(image: np.ndarray, K: np.ndarray, altitude: float, size: int, metres_per_pixel: float,
                      roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, heading_up: float | None = None) -> np.ndarray:
    """Warp a camera frame to an orthographic ``size x size`` ground image.

    ``heading_up`` None keeps the camera's own heading at the top (the view
    rotated to the agent's heading, section 5.3); 0 gives north-up.  Ground
    outside the frame is black.
    """
    import cv2

    img = np.asarray(image)
    if img.ndim not in (2, 3):
        raise ValueError(f"a camera frame is (height, width[, channels]), got shape {img.shape}")
    up = yaw if heading_up is None else heading_up
    H = ground_to_image(K, altitude, roll, pitch, yaw) @ ground_pixels_to_metres(size, metres_per_pixel, up)
    return cv2.warpPerspective(img, H, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def footprint_metres(K: np.ndarray, width: int, height: int, altitude: float, roll: float = 0.0, pitch: float = 0.0,
                     yaw: float = 0.0) -> np.ndarray:
    """Ground (east, north) metres of the four image corners; ``(4, 2)``."""
    Hinv = np.linalg.inv(ground_to_image(K, altitude, roll, pitch, yaw))
    corners = np.array([[0, 0, 1], [width, 0, 1], [width, height, 1], [0, height, 1.0]]).T
    g = Hinv @ corners
    if (g[2] <= 0).any():
        raise ValueError("part of the frame looks above the horizon; it has no ground footprint")
    return (g[:2] / g[2]).T

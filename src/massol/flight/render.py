"""The camera of a flight: a frame rendered from the flight image at the true pose, and the
tile-sized ground crops the agent classifies (sections 3.1, 5.3, 5.8; figure 5-3).

Rendering: a pixel ``(u, v)`` of the flight image (georeferenced, ``pixel_m`` metres per pixel)
lies at ground ``(east, north)`` relative to the point below the camera; the camera maps the
ground plane to its image by the homography of :func:`massol.vision.camera.ground_to_image`
(intrinsics, altitude, roll, pitch, yaw), so one ``cv2.warpPerspective`` renders the frame.  The
ground footprint and its resolution shrink as the parafoil descends.

Crops: the agent knows its altitude, roll and pitch (section 3.1) but not its absolute heading,
so it cuts heading-up ground squares of one tile's side (``crop_px`` pixels) out of its frame,
through the same homography with yaw 0 (body frame: x right, y forward): its own tile (the square
under the camera) and, while the footprint holds them, the tiles ahead of figure 5-6.  The
simulator places the tiles ahead at the grid offsets of the heading state nearest the true
heading (the state the filter's hypothesis ``(r, c, h)`` expects them from), rotated into the body
frame; the adjacent depth is the largest (at most ``max_depth``) whose crops lie wholly inside the
frame, so it shrinks with altitude as in section 5.8.
"""

from __future__ import annotations

import numpy as np

from massol.sensors.adjacent import adjacent_offsets
from massol.vision.camera import ground_pixels_to_metres, ground_to_image, intrinsics


class FlightCamera:
    """A downward camera over the flight image ``rgb`` ``(h, w, 3)`` uint8 covering ``bounds``
    (left, bottom, right, top, metres) of a ``rows x cols`` map with tiles of ``tile_m`` metres."""

    def __init__(self, rgb: np.ndarray, bounds, rows: int, cols: int, fov_deg: float = 60.0, frame_px: int = 320,
                 crop_px: int = 64, max_depth: int = 3):
        self.rgb = np.ascontiguousarray(rgb)
        self.bounds = tuple(map(float, bounds))
        left, bottom, right, top = self.bounds
        self.rows, self.cols = rows, cols
        self.tile_m = ((right - left) / cols + (top - bottom) / rows) / 2
        h, w = self.rgb.shape[:2]
        self.pixel_m = ((right - left) / w, (top - bottom) / h)
        self.frame_px, self.crop_px, self.max_depth = frame_px, crop_px, max_depth
        self.K = intrinsics(frame_px, frame_px, fov_deg)
        self._crop_to_metres = ground_pixels_to_metres(crop_px, self.tile_m / crop_px, 0.0)
        # own tile, then each depth level's three tiles: (8, 1 + 3 * max_depth, 2) grid offsets
        self.offsets = np.concatenate([np.zeros((8, 1, 2), np.int64), adjacent_offsets(max_depth)], axis=1)

    def tile_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tile (row, col) containing ground point ``(x, y)`` (may lie off the map)."""
        left, _, _, top = self.bounds
        return (np.floor((top - np.asarray(y)) / self.tile_m).astype(np.int64),
                np.floor((np.asarray(x) - left) / self.tile_m).astype(np.int64))

    def tile_centre(self, row: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground ``(x, y)`` metres of tile centres."""
        left, _, _, top = self.bounds
        return left + (np.asarray(col) + 0.5) * self.tile_m, top - (np.asarray(row) + 0.5) * self.tile_m

    def render(self, x: float, y: float, altitude: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
        """The ``frame_px`` square RGB frame at a pose (metres; attitude in degrees); ground outside
        the flight image is black."""
        import cv2

        left, _, _, top = self.bounds
        px, py = self.pixel_m
        image_to_ground = np.array([[px, 0.0, left + 0.5 * px - x], [0.0, -py, top - 0.5 * py - y], [0, 0, 1.0]])
        G = ground_to_image(self.K, altitude, *np.radians([roll, pitch, yaw])) @ image_to_ground
        return cv2.warpPerspective(self.rgb, G, (self.frame_px, self.frame_px), flags=cv2.INTER_AREA,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def body_offsets(self, heading_deg: float) -> tuple[np.ndarray, int]:
        """Body-frame centres ``(1 + 3 max_depth, 2)`` (right, forward metres) of the own tile and the
        tiles ahead for the true heading, and the heading state ``h`` they belong to."""
        h = int(np.round(heading_deg / 45.0)) % 8
        off = self.offsets[h]
        east, north = off[:, 1] * self.tile_m, -off[:, 0] * self.tile_m
        psi = np.radians(heading_deg)
        right = east * np.cos(psi) - north * np.sin(psi)
        forward = east * np.sin(psi) + north * np.cos(psi)
        return np.stack([right, forward], axis=1), h

    def depth(self, centres: np.ndarray, altitude: float, roll: float, pitch: float) -> int:
        """Largest adjacent depth whose crops lie wholly inside the frame (0..max_depth)."""
        G = ground_to_image(self.K, altitude, *np.radians([roll, pitch, 0.0]))
        half = self.tile_m / 2 * np.sqrt(2.0)  # a crop's corners lie within this of its centre
        ring = half * np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
        pts = (centres[:, None, :] + ring[None]).reshape(-1, 2)
        img = G @ np.column_stack([pts, np.ones(len(pts))]).T
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = img[0] / img[2], img[1] / img[2]
        inside = ((img[2] > 0) & (u >= 0) & (u <= self.frame_px) & (v >= 0) & (v <= self.frame_px))
        inside = inside.reshape(len(centres), -1).all(axis=1)
        if not inside[0]:
            return 0
        depth = 0
        for d in range(1, self.max_depth + 1):
            if not inside[1 + 3 * (d - 1):1 + 3 * d].all():
                break
            depth = d
        return depth

    def crops(self, frame: np.ndarray, centres: np.ndarray, altitude: float, roll: float, pitch: float) -> list:
        """Heading-up ``crop_px`` square ground crops of ``frame`` centred at body-frame ``centres`` ``(n, 2)``."""
        import cv2

        G = ground_to_image(self.K, altitude, *np.radians([roll, pitch, 0.0]))
        out = []
        for right, forward in centres:
            T = np.array([[1.0, 0, right], [0, 1.0, forward], [0, 0, 1.0]])
            out.append(cv2.warpPerspective(frame, G @ T @ self._crop_to_metres, (self.crop_px, self.crop_px),
                                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                           borderMode=cv2.BORDER_CONSTANT, borderValue=0))
        return out

"""The pinhole camera and the camera frame.

**Camera frame** (OpenCV): x right, y down, z forward. A pose is camera-to-world,
``[[R, t], [0, 0, 0, 1]]``, ``t`` the camera centre in the world frame (metres, z up). The camera
is a pinhole with 7-Scenes' field of view: ``fx = fy = 585 / 640 · width`` (about 57°
horizontally), ``cx = (width - 1) / 2``, ``cy = (height - 1) / 2``; pixel ``(u, v)`` (column,
row) sees the ray ``R · K⁻¹ [u, v, 1]`` from ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: 7-Scenes' Kinect colour camera: fx = fy = 585 px at 640 px width.
FOCAL_PER_WIDTH = 585.0 / 640.0


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics; :meth:`rays` gives each pixel's direction with unit z (so a ray's
    parameter at a hit *is* the hit's z-depth)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def like_7scenes(width: int, height: int) -> Camera:
        focal = FOCAL_PER_WIDTH * width
        return Camera(int(width), int(height), focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self) -> np.ndarray:
        """(H·W)×3 camera-frame directions ``K⁻¹ [u, v, 1]``, row-major over the image."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1).reshape(-1, 3)

    def as_json(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}


def look_rotation(yaw, pitch, roll) -> np.ndarray:
    """Camera-to-world rotations (…×3×3) of a camera looking along heading ``yaw`` (from +x
    towards +y), tilted up by ``pitch`` and rolled by ``roll`` (radians), in the z-up world.
    Columns: camera x (right), y (down), z (forward) in world coordinates."""
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (yaw, pitch, roll)))
    forward = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)], -1)
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], -1)
    down = np.cross(forward, right)
    c, s = np.cos(roll)[..., None], np.sin(roll)[..., None]
    right, down = c * right + s * down, c * down - s * right
    return np.stack([right, down, forward], -1)

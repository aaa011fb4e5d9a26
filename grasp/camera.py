"""Pinhole camera intrinsics and camera-to-robot transforms.

Frames (docs/CONTRACTS.md): image u right, v down, pixels, origin at the
top-left pixel's centre; camera frame X right, Y down, Z forward along the
optical axis, metres. A camera-to-robot transform is a 4x4 homogeneous matrix
T with p_robot = T @ [p_camera, 1].
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics. depth_scale: metres per unit of a uint16 depth image (0.001 = millimetres)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = 0.001

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"camera {name} must be a positive number, got {v!r}")
        if not (np.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ValueError(f"camera depth_scale must be positive, got {self.depth_scale!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "CameraIntrinsics":
        """From the synthetic camera.json layout {"fx","fy","cx","cy","width","height","depth_scale"}."""
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in d]
        if missing:
            raise ValueError(f"camera dict lacks field(s): {', '.join(missing)}")
        return cls(
            fx=float(d["fx"]),
            fy=float(d["fy"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            width=int(d["width"]),
            height=int(d["height"]),
            depth_scale=float(d.get("depth_scale", 0.001)),
        )

    @classmethod
    def from_json(cls, path_or_text: "str | Path") -> "CameraIntrinsics":
        """From a camera.json file path, or from the JSON text itself."""
        p = Path(path_or_text) if not str(path_or_text).lstrip().startswith("{") else None
        text = p.read_text() if p is not None else str(path_or_text)
        return cls.from_dict(json.loads(text))

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    def deproject(self, u: float, v: float, z: float) -> tuple[float, float, float]:
        """Pixel (u, v) at depth z (metres along the optical axis) -> camera-frame (X, Y, Z) metres."""
        return ((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, float(z))

    def project(self, x: float, y: float, z: float) -> tuple[float, float]:
        """Camera-frame point -> pixel (u, v)."""
        return (self.fx * x / z + self.cx, self.fy * y / z + self.cy)

    def metres_to_px(self, length_m: float, z: float) -> float:
        """A length parallel to the image plane at depth z, in pixels (mean of fx and fy)."""
        return length_m * 0.5 * (self.fx + self.fy) / z


def rotation_x(deg: float) -> np.ndarray:
    """3x3 rotation about the x axis by `deg` degrees (right-handed)."""
    t = np.radians(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float64)


def rotation_z(deg: float) -> np.ndarray:
    """3x3 rotation about the z axis by `deg` degrees (right-handed)."""
    t = np.radians(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float64)


def transform_from_xz_rotations(rx_deg: float, rz_deg: float, t: Sequence[float]) -> np.ndarray:
    """Camera-to-robot 4x4 transform T = [Rz(rz) @ Rx(rx) | t].

    Order: a camera-frame vector is rotated first about the x axis by rx_deg,
    then about the (robot's) z axis by rz_deg, then translated by t (the
    camera's origin in robot coordinates, metres). All rotations are
    right-handed about fixed axes. Example: a camera 0.6 m above the robot
    base looking straight down with image +u along robot +x is
    `transform_from_xz_rotations(180, 0, (0, 0, 0.6))` (camera Y maps to
    robot -y, camera Z (forward) to robot -z).
    """
    T = np.eye(4)
    T[:3, :3] = rotation_z(rz_deg) @ rotation_x(rx_deg)
    T[:3, 3] = np.asarray(t, np.float64).reshape(3)
    return T


def as_transform(cam_to_robot: "np.ndarray | Sequence[Sequence[float]]") -> np.ndarray:
    """Validate a 4x4 camera-to-robot matrix (a 3x4 [R | t] is accepted too)."""
    T = np.asarray(cam_to_robot, np.float64)
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1]])
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"cam_to_robot must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def camera_to_robot(p_cam: Sequence[float], cam_to_robot: np.ndarray) -> tuple[float, float, float]:
    """Apply a 4x4 camera-to-robot transform to one camera-frame point."""
    T = as_transform(cam_to_robot)
    p = T[:3, :3] @ np.asarray(p_cam, np.float64).reshape(3) + T[:3, 3]
    return (float(p[0]), float(p[1]), float(p[2]))

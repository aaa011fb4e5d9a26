"""Pinhole camera looking straight down at the table.

Image coordinates follow docs/CONTRACTS.md: u right, v down, origin at the
top-left pixel's centre, so the principal point of a W x H image is
((W - 1) / 2, (H - 1) / 2). Camera frame: X right, Y down, Z along the
optical axis (metres). The table is the plane Z = table_z.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_HFOV_DEG = 60.0


@dataclass(frozen=True)
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = 0.001  # metres per depth-image unit (uint16 millimetres)

    @classmethod
    def from_fov(cls, width: int, height: int | None = None, hfov_deg: float = DEFAULT_HFOV_DEG) -> "Camera":
        height = width if height is None else height
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(**{k: d[k] for k in ("fx", "fy", "cx", "cy", "width", "height")},
                   depth_scale=d.get("depth_scale", 0.001))

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """[..., 3] camera-frame points -> [..., 2] pixels."""
        xyz = np.asarray(xyz, dtype=np.float64)
        z = xyz[..., 2]
        return np.stack([self.cx + self.fx * xyz[..., 0] / z, self.cy + self.fy * xyz[..., 1] / z], axis=-1)

    def backproject(self, uv: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """[..., 2] pixels and depth(s) Z -> [..., 3] camera-frame points."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.broadcast_to(np.asarray(z, dtype=np.float64), uv.shape[:-1])
        return np.stack([(uv[..., 0] - self.cx) * z / self.fx, (uv[..., 1] - self.cy) * z / self.fy, z], axis=-1)

    def plane_to_image(self, xy: np.ndarray, z: float) -> np.ndarray:
        """Points (X, Y) [..., 2] on the plane Z = z -> pixels. Exact: a similarity map."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([self.cx + self.fx * xy[..., 0] / z, self.cy + self.fy * xy[..., 1] / z], axis=-1)

"""The result types shared by the runtime, the grasp module, the CLI and the daemon.

`Detections` follows supervision's design: parallel arrays, one row per
object. `Grasp` is one grasp per detection. Both serialise to the same JSON
everywhere (CLI `--json`, daemon responses, saved results).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Sequence

import numpy as np


class ShapeType(str, Enum):
    """The paper's five grasp shape types; each class of a model has one."""

    CIRCLE = "circle"
    SQUARE = "square"
    POLYGON = "polygon"
    ELLIPSE = "ellipse"
    IRREGULAR = "irregular"

    @classmethod
    def parse(cls, value: "str | ShapeType") -> "ShapeType":
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(s.value for s in cls)
            raise ValueError(f"unknown shape type {value!r}; expected one of {names}") from None


@dataclass
class Detections:
    """Detections of one image in original-image pixels.

    xyxy: float32 [N, 4]; confidence: float32 [N]; class_id: int64 [N];
    names: the model's class names (indexed by class_id).
    """

    xyxy: np.ndarray
    confidence: np.ndarray
    class_id: np.ndarray
    names: Sequence[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.xyxy = np.asarray(self.xyxy, dtype=np.float32).reshape(-1, 4)
        self.confidence = np.asarray(self.confidence, dtype=np.float32).reshape(-1)
        self.class_id = np.asarray(self.class_id, dtype=np.int64).reshape(-1)
        n = len(self.xyxy)
        if len(self.confidence) != n or len(self.class_id) != n:
            raise ValueError(
                f"Detections arrays disagree in length: xyxy {n}, confidence "
                f"{len(self.confidence)}, class_id {len(self.class_id)}"
            )

    @classmethod
    def empty(cls, names: Sequence[str] = ()) -> "Detections":
        return cls(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64), list(names))

    def __len__(self) -> int:
        return len(self.xyxy)

    def __getitem__(self, index: Any) -> "Detections":
        """Select rows with an int, a slice, an index array or a boolean mask."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        return Detections(self.xyxy[index], self.confidence[index], self.class_id[index], self.names)

    def class_name(self, i: int) -> str:
        cid = int(self.class_id[i])
        return self.names[cid] if 0 <= cid < len(self.names) else str(cid)

    def to_list(self) -> list[dict]:
        return [
            {
                "box": [round(float(v), 2) for v in self.xyxy[i]],
                "confidence": round(float(self.confidence[i]), 4),
                "class_id": int(self.class_id[i]),
                "class_name": self.class_name(i),
            }
            for i in range(len(self))
        ]


@dataclass
class Grasp:
    """One grasp for one detection.

    u, v: grasp pixel in the original image. depth_m: the camera's depth
    (distance along the optical axis) at the grasp point in metres, None
    without depth. camera_xyz / robot_xyz: metres, None where not computable.
    yaw_deg: gripper yaw about the camera's optical axis in image
    coordinates (0 = jaws close along the image x axis, positive towards +y
    (clockwise on screen), folded into [-90, 90)). ok/reason: whether a
    grasp was found and, if not, why. quality: how well the fitted outline
    fits the image, 0..1 (the share of its length on image edges that run
    along it, less the box misfit; see `GraspParams.min_quality`), None when
    no outline was fitted.
    """

    shape: ShapeType
    ok: bool
    u: float = float("nan")
    v: float = float("nan")
    yaw_deg: float = float("nan")
    depth_m: float | None = None
    camera_xyz: tuple[float, float, float] | None = None
    robot_xyz: tuple[float, float, float] | None = None
    reason: str | None = None
    quality: float | None = None

    @classmethod
    def failed(cls, shape: "ShapeType | str", reason: str) -> "Grasp":
        return cls(shape=ShapeType.parse(shape), ok=False, reason=reason)

    def to_dict(self) -> dict:
        def num(x: float | None, nd: int = 2) -> float | None:
            return None if x is None or not np.isfinite(x) else round(float(x), nd)

        def vec(x: Sequence[float] | None) -> list[float] | None:
            return None if x is None else [round(float(c), 4) for c in x]

        return {
            "shape": self.shape.value,
            "ok": self.ok,
            "reason": self.reason,
            "pixel": None if not self.ok else [num(self.u), num(self.v)],
            "yaw_deg": num(self.yaw_deg),
            "depth_m": num(self.depth_m, 4),
            "camera_xyz": vec(self.camera_xyz),
            "robot_xyz": vec(self.robot_xyz),
            "quality": num(self.quality, 3),
        }


def results_to_json(detections: Detections, grasps: Sequence[Grasp] | None = None, **extra: Any) -> dict:
    """The one JSON form of a frame's results, used by the CLI and the daemon."""
    objects = detections.to_list()
    if grasps is not None:
        if len(grasps) != len(objects):
            raise ValueError(f"{len(grasps)} grasps for {len(objects)} detections")
        for obj, g in zip(objects, grasps):
            obj["grasp"] = g.to_dict()
    return {"objects": objects, **extra}

"""Annotated images: boxes, labels with scores, grasp points with yaw ticks, pick-order numbers."""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from edgegrasp.results import Detections, Grasp
from edgegrasp.runtime.preprocess import to_rgb


def class_color(class_id: int) -> tuple[int, int, int]:
    """A stable, well-separated BGR colour per class (golden-angle hues)."""
    hue = int((class_id * 137.508) % 180)
    hsv = np.uint8([[[hue, 200, 255]]])
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def _text(img: np.ndarray, text: str, org: tuple[int, int], color, scale: float, thick: int) -> None:
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x, y = org
    h, w = img.shape[:2]
    x = int(min(max(x, 0), max(w - tw - 2, 0)))
    y = int(max(y, th + 2))
    cv2.rectangle(img, (x, y - th - 3), (x + tw + 2, y + base - 1), color, -1)
    lum = 0.114 * color[0] + 0.587 * color[1] + 0.299 * color[2]
    cv2.putText(img, text, (x + 1, y - 1), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0) if lum > 140 else (255, 255, 255), thick, cv2.LINE_AA)


def annotate(
    image: np.ndarray,
    detections: Detections,
    grasps: Sequence[Grasp] | None = None,
    pick_order: Sequence[int] | None = None,
    color: str = "bgr",
) -> np.ndarray:
    """Return a BGR uint8 copy of `image` with the results drawn on it.

    pick_order: detection indices in picking order (first = 1); detections
    not in it get no number. Grasp points are a filled dot with a tick along
    the gripper's closing axis (yaw_deg); failed grasps are marked with an x
    at the box centre.
    """
    rgb = to_rgb(image, color)
    out = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    h, w = out.shape[:2]
    s = max(h, w)
    thick = max(1, round(s / 400))
    font = max(0.35, s / 1400)
    rank = {int(i): k + 1 for k, i in enumerate(pick_order or [])}
    for i in range(len(detections)):
        x1, y1, x2, y2 = (int(round(float(v))) for v in detections.xyxy[i])
        col = class_color(int(detections.class_id[i]))
        cv2.rectangle(out, (x1, y1), (x2, y2), col, thick, cv2.LINE_AA)
        _text(out, f"{detections.class_name(i)} {float(detections.confidence[i]):.2f}", (x1, y1 - 1), col, font, max(1, thick - 1))
        g = grasps[i] if grasps is not None and i < len(grasps) else None
        if g is not None and g.ok and math.isfinite(g.u) and math.isfinite(g.v):
            u, v = float(g.u), float(g.v)
            r = max(3, thick * 3)
            if math.isfinite(g.yaw_deg):
                L = max(8.0, 0.15 * min(x2 - x1, y2 - y1))
                dx, dy = math.cos(math.radians(g.yaw_deg)) * L, math.sin(math.radians(g.yaw_deg)) * L
                p1 = (int(round(u - dx)), int(round(v - dy)))
                p2 = (int(round(u + dx)), int(round(v + dy)))
                cv2.line(out, p1, p2, (0, 0, 0), thick + 2, cv2.LINE_AA)
                cv2.line(out, p1, p2, (255, 255, 255), thick, cv2.LINE_AA)
            cv2.circle(out, (int(round(u)), int(round(v))), r, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(out, (int(round(u)), int(round(v))), max(1, r - thick), (0, 0, 255), -1, cv2.LINE_AA)
        elif g is not None:
            cx, cy, d = (x1 + x2) // 2, (y1 + y2) // 2, max(4, thick * 4)
            cv2.line(out, (cx - d, cy - d), (cx + d, cy + d), (0, 0, 255), thick, cv2.LINE_AA)
            cv2.line(out, (cx - d, cy + d), (cx + d, cy - d), (0, 0, 255), thick, cv2.LINE_AA)
        if i in rank:
            label = str(rank[i])
            (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, font * 1.2, thick)
            rad = int(max(tw, th) * 0.8) + 3
            cx = min(max(x2 - rad, rad), w - rad)
            cy = min(max(y1 + rad, rad), h - rad)
            cv2.circle(out, (cx, cy), rad, (255, 255, 255), -1, cv2.LINE_AA)
            cv2.circle(out, (cx, cy), rad, col, thick, cv2.LINE_AA)
            cv2.putText(out, label, (cx - tw // 2, cy + th // 2), cv2.FONT_HERSHEY_SIMPLEX, font * 1.2, (0, 0, 0), thick, cv2.LINE_AA)
    return out


def encode_image(image_bgr: np.ndarray, ext: str = ".jpg", quality: int = 92) -> bytes:
    ext = ext if ext.startswith(".") else "." + ext
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext.lower() in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, image_bgr, params)
    if not ok:
        raise ValueError(f"cannot encode image as {ext}")
    return buf.tobytes()


def save_annotated(path, image_bgr: np.ndarray) -> None:
    """Write atomically (encode in memory, temp file + rename): a killed run leaves no half image."""
    from pathlib import Path

    from edgegrasp.fileio import atomic_write_bytes

    p = Path(path)
    atomic_write_bytes(p, encode_image(image_bgr, p.suffix or ".png"))

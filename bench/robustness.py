"""Robustness sweeps on synthetic scenes: lighting, clutter / occlusion, rotation.

`edgegrasp.synth.render_scene` has a knob for clutter (``n_objects``: more
dishes, more overlap) but none for the lighting level or the camera's roll,
so those are applied to rendered scenes here, with the truth moved along:

- lighting: a global gain (``out = clip(img * g)``, dimmer / brighter light)
  or a gamma curve (``255 * (img / 255) ** gamma``), on the 8-bit RGB scene;
- rotation by 90 / 180 / 270 degrees: exact pixel permutations (np.rot90);
  other angles: ``cv2.warpAffine`` about the image centre, same canvas size,
  corners filled with the scene's mean colour. Boxes are never rotated as
  boxes (that inflates them): each dish's visible pixels (the scene's
  instance map, rotated with nearest-neighbour) give its new tight box, so
  what the corners cut away is cut from the truth too; a dish with no pixel
  left is dropped. Grasp candidates and outlines are rotated as points.
  The circle's grasp rule is not rotation-invariant (the rim point straight
  above the centre, CONTRACTS.md), so it is re-derived from the rotated centre
  and the radius; the other shapes' candidates (edge midpoints, axis ends,
  centres, hull centroids) rotate with the dish.

Per condition and model: mAP@0.5 (`edgegrasp.runtime.evaluate.predict` at
the mAP settings of `edgegrasp eval`: conf 0.001, NMS IoU 0.6, multi-label;
`edgegrasp.evaluation.evaluate`) and grasp success: at the paper's
operating point (conf 0.5, NMS IoU 0.3) detections are matched to the truth
by IoU >= 0.5 (greedy by confidence, one detection per dish), grasps are
extracted with `edgegrasp.grasp.extract_grasps` on the matched boxes, and a
dish counts as a success when its grasp is ok and lies within 6 px of the
nearest truth candidate. Only graspable dishes count (fully inside the image
and occluded by at most 5 %); success is over all of them, so a missed
detection is a failed grasp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from edgegrasp.datasets.dataset import box_iou
from edgegrasp.runtime.detector import PAPER_THRESHOLDS
from edgegrasp.runtime.evaluate import MAP_CONF, MAP_IOU, MAP_NMS, OPERATING_CONF, OPERATING_IOU, predict

GRASP_TOL_PX = 6.0
MATCH_IOU = 0.5
MAX_OCCLUDED = 0.05
OP_CONF, OP_IOU = PAPER_THRESHOLDS.conf, PAPER_THRESHOLDS.iou


@dataclass(frozen=True)
class Condition:
    name: str
    group: str  # baseline | lighting | clutter | rotation
    gain: float = 1.0
    gamma: float = 1.0
    n_objects: int | None = None
    angle: float = 0.0

    def to_dict(self) -> dict:
        return {"name": self.name, "group": self.group, "gain": self.gain, "gamma": self.gamma,
                "n_objects": self.n_objects, "angle_deg": self.angle}


DEFAULT_CONDITIONS: tuple[Condition, ...] = (
    Condition("baseline", "baseline"),
    Condition("light x0.4", "lighting", gain=0.4),
    Condition("light x0.7", "lighting", gain=0.7),
    Condition("light x1.5", "lighting", gain=1.5),
    Condition("gamma 0.5", "lighting", gamma=0.5),
    Condition("gamma 2.0", "lighting", gamma=2.0),
    Condition("2 dishes", "clutter", n_objects=2),
    Condition("5 dishes", "clutter", n_objects=5),
    Condition("8 dishes", "clutter", n_objects=8),
    Condition("rotate 90", "rotation", angle=90),
    Condition("rotate 180", "rotation", angle=180),
    Condition("rotate 270", "rotation", angle=270),
    Condition("rotate 15", "rotation", angle=15),
    Condition("rotate 30", "rotation", angle=30),
    Condition("rotate 45", "rotation", angle=45),
)


@dataclass
class TruthObject:
    class_id: int
    name: str
    shape: str
    bbox: np.ndarray  # x1 y1 x2 y2, pixel edges of the visible pixels
    candidates: np.ndarray  # [K, 2] grasp candidates (pixel-centre coordinates)
    center: np.ndarray  # [2]
    grasp_uv: np.ndarray  # [2]
    outline: np.ndarray  # [M, 2]
    fully_visible: bool
    occluded_fraction: float
    index: int  # id of the object in the instance map

    @property
    def graspable(self) -> bool:
        return self.fully_visible and self.occluded_fraction <= MAX_OCCLUDED


@dataclass
class SweepScene:
    rgb: np.ndarray
    instances: np.ndarray  # H x W int16, -1 = table
    objects: list[TruthObject] = field(default_factory=list)

    @property
    def bgr(self) -> np.ndarray:
        return np.ascontiguousarray(self.rgb[..., ::-1])

    def gt(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.objects:
            return np.zeros((0, 4), np.float64), np.zeros(0, np.int64)
        return (np.stack([o.bbox for o in self.objects]).astype(np.float64),
                np.array([o.class_id for o in self.objects], np.int64))


def from_scene(scene: Any) -> SweepScene:
    """A rendered `edgegrasp.synth.Scene` -> SweepScene (truth as arrays)."""
    objs = []
    for k, o in enumerate(scene.objects):
        objs.append(TruthObject(
            class_id=int(o.class_id), name=o.name, shape=str(o.shape), bbox=np.asarray(o.bbox, np.float64),
            candidates=np.asarray(o.grasp_candidates_uv, np.float64).reshape(-1, 2),
            center=np.asarray(o.center_uv, np.float64), grasp_uv=np.asarray(o.grasp_uv, np.float64),
            outline=np.asarray(o.outline, np.float64).reshape(-1, 2), fully_visible=bool(o.fully_visible),
            occluded_fraction=float(o.occluded_fraction), index=k,
        ))
    inst = scene.instance_map if scene.instance_map is not None else np.full(scene.image.shape[:2], -1, np.int16)
    return SweepScene(np.ascontiguousarray(scene.image), inst.astype(np.int16), objs)


# ------------------------------------------------------------------------------ transforms


def adjust_lighting(rgb: np.ndarray, gain: float = 1.0, gamma: float = 1.0) -> np.ndarray:
    """Global gain then gamma on an 8-bit image (a lookup table: exact and fast)."""
    x = np.arange(256, dtype=np.float64)
    lut = np.clip(x * gain, 0, 255)
    if gamma != 1.0:
        lut = 255.0 * (lut / 255.0) ** gamma
    return cv2.LUT(np.ascontiguousarray(rgb), np.clip(np.rint(lut), 0, 255).astype(np.uint8))


def rotation_points(angle: float, shape: tuple[int, int]) -> tuple[Callable[[np.ndarray], np.ndarray], tuple[int, int]]:
    """(map of [N, 2] pixel-centre points, output (H, W)) for a counter-clockwise rotation by angle degrees."""
    h, w = shape
    a = angle % 360
    if a % 90 == 0:
        k = int(a // 90)

        def f(p: np.ndarray) -> np.ndarray:
            p = np.asarray(p, np.float64).reshape(-1, 2).copy()
            cw = w  # width of the image before each quarter turn
            ch = h
            for _ in range(k):  # np.rot90: (u, v) -> (v, W - 1 - u), then W and H swap
                p = np.stack([p[:, 1], cw - 1 - p[:, 0]], 1)
                cw, ch = ch, cw
            return p

        return f, ((h, w) if k % 2 == 0 else (w, h))
    M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), float(angle), 1.0)

    def g(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, np.float64).reshape(-1, 2)
        return p @ M[:, :2].T + M[:, 2]

    return g, (h, w)


def rotate_scene(ts: SweepScene, angle: float) -> SweepScene:
    """Rotate image, instance map and truth counter-clockwise by `angle` degrees (see the module docstring)."""
    h, w = ts.rgb.shape[:2]
    f, (H, W) = rotation_points(angle, (h, w))
    a = angle % 360
    if a % 90 == 0:
        k = int(a // 90)
        rgb = np.ascontiguousarray(np.rot90(ts.rgb, k))
        inst = np.ascontiguousarray(np.rot90(ts.instances, k))
    else:
        M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), float(angle), 1.0)
        fill = tuple(float(c) for c in ts.rgb.reshape(-1, 3).mean(0))
        rgb = cv2.warpAffine(ts.rgb, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        inst = cv2.warpAffine(ts.instances, M, (W, H), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=-1)
    objs = []
    for o in ts.objects:
        ys, xs = np.nonzero(inst == o.index)
        if len(xs) == 0:
            continue
        bbox = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float64)
        center = f(o.center)[0]
        if o.shape == "circle":
            r = float(np.hypot(*(o.grasp_uv - o.center)))
            cands = np.array([[center[0], center[1] - r]])
        else:
            cands = f(o.candidates)
        outline = f(o.outline)
        inside = bool(len(outline) == 0 or (outline[:, 0].min() >= -0.5 and outline[:, 1].min() >= -0.5
                                            and outline[:, 0].max() <= W - 0.5 and outline[:, 1].max() <= H - 0.5))
        objs.append(TruthObject(o.class_id, o.name, o.shape, bbox, cands, center, cands[0], outline,
                                o.fully_visible and inside, o.occluded_fraction, o.index))
    return SweepScene(rgb, inst.astype(np.int16), objs)


def apply_condition(ts: SweepScene, c: Condition) -> SweepScene:
    out = ts
    if c.angle % 360:
        out = rotate_scene(out, c.angle)
    if c.gain != 1.0 or c.gamma != 1.0:
        out = SweepScene(adjust_lighting(out.rgb, c.gain, c.gamma), out.instances, out.objects)
    return out


# ------------------------------------------------------------------------------ scoring


def match_detections(det_boxes: np.ndarray, det_scores: np.ndarray, gt_boxes: np.ndarray,
                     min_iou: float = MATCH_IOU) -> dict[int, int]:
    """Greedy by confidence: {truth index: detection index} for pairs with IoU >= min_iou (class-agnostic)."""
    ious = box_iou(det_boxes, gt_boxes)
    taken: dict[int, int] = {}
    for d in np.argsort(-np.asarray(det_scores), kind="stable"):
        if ious.shape[1] == 0:
            break
        row = ious[d].copy()
        row[list(taken)] = -1
        g = int(np.argmax(row))
        if row[g] >= min_iou:
            taken[g] = int(d)
    return taken


def grasp_outcomes(ts: SweepScene, dets: Any, shapes: Sequence[Any], tol: float = GRASP_TOL_PX) -> dict:
    """Successes among the scene's graspable dishes for one set of operating-point detections."""
    from edgegrasp.grasp import extract_grasps
    from edgegrasp.results import Detections

    gt_boxes, _ = ts.gt()
    matched = match_detections(dets.xyxy, dets.confidence, gt_boxes)
    wanted = [i for i, o in enumerate(ts.objects) if o.graspable]
    pairs = [(i, matched[i]) for i in wanted if i in matched]
    errors: list[float] = []
    success = 0
    if pairs:
        idx = np.array([d for _, d in pairs])
        sub = Detections(dets.xyxy[idx], dets.confidence[idx], dets.class_id[idx], list(dets.names))
        grasps = extract_grasps(ts.bgr, sub, list(shapes))
        for (i, _), g in zip(pairs, grasps):
            if not g.ok or not (math.isfinite(g.u) and math.isfinite(g.v)):
                continue
            d = float(np.min(np.hypot(ts.objects[i].candidates[:, 0] - g.u, ts.objects[i].candidates[:, 1] - g.v)))
            errors.append(d)
            success += d <= tol
    return {"graspable": len(wanted), "matched": len(pairs), "ok": len(errors), "success": int(success),
            "errors_px": errors}


def make_scenes(n: int, imgsz: int = 416, seed: int = 0, n_objects: int | None = None) -> list[SweepScene]:
    from edgegrasp.synth import render_scene

    base = 7_000_003 * (seed + 1) + 1000 * (n_objects or 0)
    return [from_scene(render_scene(base + i, imgsz=imgsz, n_objects=n_objects)) for i in range(n)]


def run_robustness(
    detectors: dict[str, Any],
    n: int,
    imgsz: int = 416,
    seed: int = 0,
    conditions: Sequence[Condition] = DEFAULT_CONDITIONS,
    log: Callable[[str], None] | None = None,
) -> dict:
    """{"conditions": [...], "results": {label: {condition: metrics}}, "settings": {...}} for each detector.

    detectors: label -> runtime Detector (or peer adapter) whose classes are the synthetic catalogue's.
    """
    from edgegrasp.evaluation import evaluate

    if n < 1:
        raise ValueError(f"robustness needs at least one scene per condition, got {n}")
    names_of = {k: list(d.info.names) for k, d in detectors.items()}
    base: list[SweepScene] | None = None
    cache: dict[int | None, list[SweepScene]] = {}
    out: dict[str, dict[str, dict]] = {k: {} for k in detectors}
    info: list[dict] = []
    for c in conditions:
        if c.n_objects is not None:
            if c.n_objects not in cache:
                if log:
                    log(f"robustness: rendering {n} scenes with {c.n_objects} dishes ...")
                cache[c.n_objects] = make_scenes(n, imgsz, seed, c.n_objects)
            scenes = cache[c.n_objects]
        else:
            if base is None:
                if log:
                    log(f"robustness: rendering {n} base scenes ...")
                base = make_scenes(n, imgsz, seed)
            scenes = base
        scenes = [apply_condition(s, c) for s in scenes]
        objs = [o for s in scenes for o in s.objects]
        info.append({**c.to_dict(), "scenes": len(scenes), "objects": len(objs),
                     "graspable": sum(o.graspable for o in objs),
                     "mean_occluded": round(float(np.mean([o.occluded_fraction for o in objs])), 4) if objs else 0.0})
        gts = [s.gt() for s in scenes]
        for label, det in detectors.items():
            if log:
                log(f"robustness: {label} on '{c.name}' ...")
            preds = predict(det, [s.bgr for s in scenes], **MAP_NMS)
            ev = evaluate(gts, preds, names_of[label], conf=OPERATING_CONF, iou=OPERATING_IOU)
            tot = {"graspable": 0, "matched": 0, "ok": 0, "success": 0}
            errs: list[float] = []
            for s in scenes:
                op = det.detect(s.bgr, conf=OP_CONF, iou=OP_IOU)
                g = grasp_outcomes(s, op, det.info.shapes)
                for k in tot:
                    tot[k] += g[k]
                errs += g["errors_px"]
            out[label][c.name] = {
                "map50": _num(ev.map50), "map50_95": _num(ev.map50_95),
                "grasp_success": tot["success"] / tot["graspable"] if tot["graspable"] else None,
                "grasp_success_matched": tot["success"] / tot["matched"] if tot["matched"] else None,
                "grasp_err_px_median": float(np.median(errs)) if errs else None,
                **tot,
            }
    return {
        "conditions": info,
        "results": out,
        "settings": {"scenes_per_condition": n, "imgsz": imgsz, "seed": seed, "grasp_tol_px": GRASP_TOL_PX,
                     "match_iou": MATCH_IOU, "max_occluded": MAX_OCCLUDED, "map_conf": MAP_CONF, "map_iou": MAP_IOU,
                     "op_conf": OP_CONF, "op_iou": OP_IOU},
    }


def _num(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


__all__ = ["Condition", "DEFAULT_CONDITIONS", "SweepScene", "TruthObject", "adjust_lighting", "apply_condition",
           "from_scene", "grasp_outcomes", "make_scenes", "match_detections", "rotate_scene", "rotation_points",
           "run_robustness"]

"""The demo behind `edgegrasp demo`: the whole robot path on synthetic scenes rendered on the fly.

Per scene: a scene as `edgegrasp.synth.render_scene` returns it (RGB image,
uint16 depth in mm, camera, exact per-object truth) -> `GraspPipeline`
(detection, a grasp point per dish with depth and camera XYZ, robot XYZ,
pick order) -> comparison with the truth. No download and no dataset on disk
are needed. torch-free; runtime/ does not import synth/ (docs/CONTRACTS.md),
so the caller renders the scenes (`edgegrasp.cli.demo.demo_scenes`) and
passes them in.

Robot frame (an example, `demo_cam_to_robot()`): the camera hangs
`DEMO_CAMERA_HEIGHT_M` = 0.6 m above the robot base, which stands on the
table right under the camera's optical centre, and looks straight down, image
+u along robot +x. Built with the grasp module's helper:
`transform_from_xz_rotations(180, 0, (0, 0, 0.6))`, so camera (X, Y, Z) ->
robot (X, -Y, 0.6 - Z) and robot z is the height above the table. The demo
scenes are rendered with the camera at that height (table plane Z = 0.6 m).

The CLI renders scene i of a run as `render_scene(seed + i, imgsz,
camera_height=0.6)` (integer seeds; the training sets of `edgegrasp synth`
use SeedSequence seeds, so demo scenes are not training images).

Comparison with the truth (`compare_to_truth`):
- detections are matched to truth objects greedily by confidence, same class,
  IoU >= 0.5 (truth boxes are the visible boxes); a detection that overlaps
  an unmatched truth object of another class at IoU >= 0.5 counts as
  `wrong_class`, the others as false positives;
- grasp-point error: for matched objects that lie wholly inside the image and
  are at most `MAX_OCCLUDED` (10 %) hidden by other dishes, the pixel
  distance from the predicted grasp point to the nearest of the truth's
  equally valid candidates (docs/CONTRACTS.md), the 3-D error of camera XYZ
  against that candidate at the truth's depth, and (square and polygon only,
  where the yaw is a property of the outline) the yaw error modulo the
  shape's symmetry.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from edgegrasp.datasets.dataset import box_iou
from edgegrasp.grasp.camera import CameraIntrinsics, transform_from_xz_rotations
from edgegrasp.runtime.detector import Detector
from edgegrasp.runtime.pipeline import FrameResult, GraspPipeline

DEMO_CAMERA_HEIGHT_M = 0.6
MATCH_IOU = 0.5
MAX_OCCLUDED = 0.10
YAW_SHAPES = ("square", "polygon")
CAM_TO_ROBOT_NOTE = (
    "example transform: camera 0.6 m above the robot base (on the table, under the optical centre), "
    "looking straight down, image +u = robot +x; robot (x, y, z) = (X, -Y, 0.6 - Z), z = height above the table"
)
RESULTS_FILE = "results.json"


def demo_cam_to_robot(height_m: float = DEMO_CAMERA_HEIGHT_M) -> np.ndarray:
    """The demo's 4x4 camera-to-robot transform (camera `height_m` above the base, looking straight down)."""
    return transform_from_xz_rotations(180.0, 0.0, (0.0, 0.0, float(height_m)))


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else round(float(x), nd)


def _yaw_error(a: float, b: float, sym: float) -> float:
    return abs((a - b + sym / 2.0) % sym - sym / 2.0)


def truth_summary(obj: Any, cam_to_robot: np.ndarray | None = None) -> dict:
    """The parts of a synth ObjectTruth the demo compares against (no outline)."""
    d = {
        "class_id": int(obj.class_id),
        "class_name": obj.name,
        "shape": obj.shape,
        "box": [round(float(v), 2) for v in obj.bbox],
        "fully_visible": bool(obj.fully_visible),
        "occluded_fraction": float(obj.occluded_fraction),
        "grasp_uv": [float(v) for v in obj.grasp_uv],
        "grasp_candidates_uv": [[float(a), float(b)] for a, b in obj.grasp_candidates_uv],
        "grasp_xyz": [float(v) for v in obj.grasp_xyz],
        "yaw_deg": float(obj.yaw_deg),
        "yaw_symmetry_deg": float(obj.yaw_symmetry_deg),
    }
    if cam_to_robot is not None:
        p = cam_to_robot[:3, :3] @ np.asarray(obj.grasp_xyz, np.float64) + cam_to_robot[:3, 3]
        d["grasp_robot_xyz"] = [round(float(v), 5) for v in p]
    return d


def compare_to_truth(result: FrameResult, scene: Any, iou: float = MATCH_IOU, max_occluded: float = MAX_OCCLUDED,
                     class_aware: bool = True) -> dict:
    """Match detections to the scene's truth objects and measure the grasp points (see the module doc).

    class_aware=False matches on boxes alone (a model whose classes are not the synthetic catalogue's).
    """
    dets, grasps, objs = result.detections, result.grasps, scene.objects
    tboxes = np.array([o.bbox for o in objs], np.float64).reshape(-1, 4)
    tcls = np.array([o.class_id for o in objs], np.int64)
    ious = box_iou(dets.xyxy, tboxes) if len(dets) and len(objs) else np.zeros((len(dets), len(objs)))
    order = np.argsort(-dets.confidence, kind="stable")
    truth_of: dict[int, int] = {}
    taken: set[int] = set()
    for i in order:
        cand = [(ious[i, j], j) for j in range(len(objs))
                if j not in taken and ious[i, j] >= iou and (not class_aware or tcls[j] == dets.class_id[i])]
        if cand:
            _, j = max(cand)
            truth_of[int(i)] = j
            taken.add(j)
    wrong_class: list[int] = []
    for i in order:
        if int(i) in truth_of:
            continue
        if any(ious[i, j] >= iou for j in range(len(objs)) if j not in taken):
            wrong_class.append(int(i))
    matches = []
    for i in sorted(truth_of):
        j = truth_of[i]
        o = objs[j]
        m: dict[str, Any] = {"detection": i, "truth": j, "iou": _r(ious[i, j], 4), "class_name": o.name,
                             "evaluated": bool(o.fully_visible and o.occluded_fraction <= max_occluded)}
        g = grasps[i] if grasps is not None else None
        m["grasp_ok"] = None if g is None else bool(g.ok)
        if m["evaluated"] and g is not None and g.ok:
            cands = np.asarray(o.grasp_candidates_uv, np.float64).reshape(-1, 2)
            dist = np.hypot(cands[:, 0] - g.u, cands[:, 1] - g.v)
            k = int(np.argmin(dist))
            m["grasp_error_px"] = _r(dist[k], 3)
            m["nearest_candidate_uv"] = [float(v) for v in cands[k]]
            if g.camera_xyz is not None:
                truth_xyz = scene.camera.backproject(cands[k], float(o.grasp_xyz[2]))
                m["xyz_error_mm"] = _r(1e3 * float(np.linalg.norm(np.subtract(g.camera_xyz, truth_xyz))), 2)
            if o.shape in YAW_SHAPES and o.yaw_symmetry_deg > 0 and math.isfinite(g.yaw_deg):
                m["yaw_error_deg"] = _r(_yaw_error(g.yaw_deg, o.yaw_deg, o.yaw_symmetry_deg), 2)
        matches.append(m)
    matched_truth = {m["truth"] for m in matches}
    return {
        "iou": iou,
        "class_aware": class_aware,
        "n_detections": len(dets),
        "n_truth": len(objs),
        "matched": len(matches),
        "matches": matches,
        "missed": [j for j in range(len(objs)) if j not in matched_truth],
        "wrong_class": sorted(wrong_class),
        "false_positives": [i for i in range(len(dets)) if i not in truth_of and i not in wrong_class],
    }


@dataclass
class DemoScene:
    """One demo scene: what was rendered, what the pipeline found, and how it compares."""

    index: int
    seed: int
    name: str
    scene: Any  # edgegrasp.synth.Scene
    result: FrameResult
    comparison: dict
    render_ms: float
    cam_to_robot: np.ndarray
    saved: Path | None = None

    def to_json(self) -> dict:
        """`predict --json`'s frame JSON plus the scene, its truth and the comparison."""
        out = self.result.to_json()
        out["scene"] = {"index": self.index, "seed": self.seed, "table_z_m": round(float(self.scene.table_z), 5),
                        "camera": self.scene.camera.to_dict(), "render_ms": round(self.render_ms, 3)}
        out["truth"] = [truth_summary(o, self.cam_to_robot) for o in self.scene.objects]
        out["comparison"] = self.comparison
        if self.saved is not None:
            out["saved"] = str(self.saved)
        return out


def _stats(values: list[float], nd: int = 3) -> dict:
    if not values:
        return {"n": 0, "mean": None, "median": None, "max": None}
    a = np.asarray(values, np.float64)
    return {"n": len(a), "mean": _r(a.mean(), nd), "median": _r(np.median(a), nd), "max": _r(a.max(), nd)}


def summarize(scenes: list[DemoScene]) -> dict:
    """Totals over scenes: detection vs truth, grasp errors, picks, mean ms per stage and FPS."""
    n_det = sum(s.comparison["n_detections"] for s in scenes)
    n_truth = sum(s.comparison["n_truth"] for s in scenes)
    matched = sum(s.comparison["matched"] for s in scenes)
    wrong = sum(len(s.comparison["wrong_class"]) for s in scenes)
    ev = [m for s in scenes for m in s.comparison["matches"] if m["evaluated"]]
    timings: dict[str, float] = {}
    for s in scenes:
        for k, v in s.result.timings.items():
            timings[k] = timings.get(k, 0.0) + float(v)
    n = max(len(scenes), 1)
    mean_ms = {k.removesuffix("_ms"): round(v / n, 3) for k, v in timings.items()}
    total = mean_ms.get("total")
    return {
        "scenes": len(scenes),
        "detections": n_det,
        "truth_objects": n_truth,
        "matched": matched,
        "missed": n_truth - matched,
        "wrong_class": wrong,
        "false_positives": n_det - matched - wrong,
        "precision": _r(matched / n_det, 4) if n_det else None,
        "recall": _r(matched / n_truth, 4) if n_truth else None,
        "match_rule": ("same class, " if all(s.comparison["class_aware"] for s in scenes) else "boxes only, ")
        + f"IoU >= {MATCH_IOU}",
        "grasp": {
            "criteria": f"matched, wholly inside the image, occluded <= {MAX_OCCLUDED:.0%}",
            "evaluated": len(ev),
            "ok": sum(1 for m in ev if m["grasp_ok"]),
            "failed": sum(1 for m in ev if m["grasp_ok"] is False),
            "error_px": _stats([m["grasp_error_px"] for m in ev if m.get("grasp_error_px") is not None]),
            "xyz_error_mm": _stats([m["xyz_error_mm"] for m in ev if m.get("xyz_error_mm") is not None], 2),
            "yaw_error_deg": _stats([m["yaw_error_deg"] for m in ev if m.get("yaw_error_deg") is not None], 2),
        },
        "picks": sum(len(s.result.pick_order) for s in scenes),
        "mean_ms": mean_ms,
        "fps": _r(1e3 / total, 2) if total else None,
        "render_ms": round(sum(s.render_ms for s in scenes) / n, 3),
    }


@dataclass
class DemoReport:
    model: dict
    seed: int
    thresholds: dict
    cam_to_robot: np.ndarray
    scenes: list[DemoScene] = field(default_factory=list)
    out_dir: Path | None = None
    scene_size: list[int] = field(default_factory=list)  # [W, H] of the rendered scenes

    def summary(self) -> dict:
        return summarize(self.scenes)

    def to_json(self) -> dict:
        from edgegrasp import __version__

        return {
            "edgegrasp_version": __version__,
            "model": self.model,
            "seed": self.seed,
            "scene_size": list(self.scene_size),
            "thresholds": self.thresholds,
            "cam_to_robot": [[round(float(v), 6) for v in row] for row in self.cam_to_robot],
            "cam_to_robot_note": CAM_TO_ROBOT_NOTE,
            "out": None if self.out_dir is None else str(self.out_dir),
            "scenes": [s.to_json() for s in self.scenes],
            "summary": self.summary(),
        }


def scene_size(detector: Detector) -> int:
    """The default size of the rendered scenes: the model's input size (its larger side)."""
    return int(max(detector.info.imgsz))


def run_demo(
    model: str | os.PathLike | Detector,
    scenes: Iterable[tuple[int, Any]],
    out: str | os.PathLike | None = None,
    *,
    seed: int = 0,
    threads: int | None = None,
    conf: float = 0.25,
    iou: float = 0.45,
    class_aware: bool = True,
    on_scene: Callable[[DemoScene], None] | None = None,
) -> DemoReport:
    """Run the robot path on each (seed, scene) of `scenes` and compare with the truth.

    scenes: pairs (the scene's seed, a Scene from `edgegrasp.synth.render_scene`),
    rendered with the camera DEMO_CAMERA_HEIGHT_M above the table; they are
    consumed lazily, so rendering time is measured per scene. out: folder for
    annotated images (scene_NNN.png) and results.json (None: write nothing).
    seed: the base seed, recorded in the report. class_aware: match
    detections to the truth by class id too (False for a model whose classes
    are not the synthetic catalogue's). on_scene(scene) is called after each
    scene.
    """
    from edgegrasp.fileio import atomic_write_text
    from edgegrasp.runtime.draw import annotate, save_annotated

    det = model if isinstance(model, Detector) else Detector(model, threads=threads, conf=conf, iou=iou)
    T = demo_cam_to_robot()
    pipeline = GraspPipeline(det, cam_to_robot=T)
    pipeline.warmup()  # the first frame should not pay for lazy initialisation (onnxruntime, grasp kernels)
    out_dir = Path(out) if out is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    report = DemoReport(
        model={**det.info.to_dict(), "providers": det.active_providers},
        seed=int(seed), thresholds={"conf": det.conf, "iou": det.iou, "vote_iou": det.vote_iou, "tta": det.tta},
        cam_to_robot=T, out_dir=out_dir,
    )
    it = iter(scenes)
    i = 0
    while True:
        t0 = time.perf_counter()
        try:
            scene_seed, sc = next(it)
        except StopIteration:
            break
        render_ms = (time.perf_counter() - t0) * 1e3
        if i == 0:
            report.scene_size = [int(sc.image.shape[1]), int(sc.image.shape[0])]
        pipeline.camera = CameraIntrinsics.from_dict(sc.camera.to_dict())
        name = f"scene_{i:03d}.png"
        res = pipeline.run(sc.image, sc.depth_mm, color_order="rgb", name=name)
        ds = DemoScene(i, int(scene_seed), name, sc, res, compare_to_truth(res, sc, class_aware=class_aware), render_ms, T)
        if out_dir is not None:
            ds.saved = out_dir / name
            save_annotated(ds.saved, annotate(sc.image, res.detections, res.grasps, res.pick_order, color="rgb"))
        report.scenes.append(ds)
        if on_scene is not None:
            on_scene(ds)
        i += 1
    if not report.scenes:
        raise ValueError("no scenes to run the demo on")
    if out_dir is not None:
        import json

        atomic_write_text(out_dir / RESULTS_FILE, json.dumps(report.to_json(), indent=2))
    return report


__all__ = [
    "CAM_TO_ROBOT_NOTE",
    "DEMO_CAMERA_HEIGHT_M",
    "DemoReport",
    "DemoScene",
    "compare_to_truth",
    "demo_cam_to_robot",
    "scene_size",
    "run_demo",
    "summarize",
    "truth_summary",
]

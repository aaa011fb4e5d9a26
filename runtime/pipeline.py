"""Detector + grasp extraction + pick planning for one frame: what the robot loop calls."""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from edgegrasp.results import Detections, Grasp, results_to_json
from edgegrasp.runtime.detector import Detector, Timing
from edgegrasp.runtime.model_info import ModelInfo
from edgegrasp.runtime.sources import check_depth


@dataclass
class FrameResult:
    """One frame's results. pick_order: detection indices in picking order; picks: the planner's own plan;
    grasp_ms_each: each detection's grasp extraction time (ms), in order (its share of timings'
    grasp_ms, which also holds the pick plan)."""

    detections: Detections
    grasps: list[Grasp] | None
    pick_order: list[int] = field(default_factory=list)
    picks: Any = None
    timings: dict[str, float] = field(default_factory=dict)
    image_size: tuple[int, int] = (0, 0)  # (W, H)
    name: str | None = None
    notes: list[str] = field(default_factory=list)
    grasp_ms_each: list[float] = field(default_factory=list)

    def pick_rank(self, i: int) -> int | None:
        """1-based pick number of detection i, None when it is not to be picked."""
        try:
            return self.pick_order.index(i) + 1
        except ValueError:
            return None

    def to_json(self, **extra: Any) -> dict:
        """The CLI's and the daemon's JSON: results_to_json plus pick order, image size and timings."""
        d = results_to_json(self.detections, self.grasps)
        for i, obj in enumerate(d["objects"]):
            obj["pick"] = self.pick_rank(i)
        head: dict[str, Any] = {}
        if self.name is not None:
            head["source"] = self.name
        head["image_size"] = list(self.image_size)
        out = {**head, **d, "pick_order": list(self.pick_order)}
        if self.picks is not None:
            out["picks"] = self.picks.to_dict()
        if self.notes:
            out["notes"] = list(self.notes)
        out["timings"] = {k: round(float(v), 3) for k, v in self.timings.items()}
        out.update(extra)
        return out


def load_camera(camera: Any) -> Any:
    """A CameraIntrinsics, or a camera.json path / JSON text / dict -> CameraIntrinsics (None stays None)."""
    if camera is None:
        return None
    from edgegrasp.grasp.camera import CameraIntrinsics

    if isinstance(camera, CameraIntrinsics):
        return camera
    if isinstance(camera, dict):
        return CameraIntrinsics.from_dict(camera)
    if isinstance(camera, (str, os.PathLike)):
        p = Path(camera)
        if not str(camera).lstrip().startswith("{") and not p.is_file():
            raise FileNotFoundError(f"camera file not found: {p}")
        try:
            return CameraIntrinsics.from_json(camera)
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"bad camera file {p}: {e}") from None
    raise TypeError(f"camera must be CameraIntrinsics, a dict or a camera.json path, got {type(camera).__name__}")


def load_transform(cam_to_robot: Any) -> np.ndarray | None:
    """A 4x4 (or 3x4) matrix, or a .json / .npy / .txt file holding one -> 4x4 float64."""
    if cam_to_robot is None:
        return None
    from edgegrasp.grasp.camera import as_transform

    if isinstance(cam_to_robot, (str, os.PathLike)):
        p = Path(cam_to_robot)
        if not p.is_file():
            raise FileNotFoundError(f"camera-to-robot transform file not found: {p}")
        try:
            if p.suffix.lower() == ".npy":
                m = np.load(p, allow_pickle=False)
            elif p.suffix.lower() == ".json":
                import json

                obj = json.loads(p.read_text())
                m = obj.get("cam_to_robot", obj.get("matrix", obj)) if isinstance(obj, dict) else obj
            else:
                m = np.loadtxt(p)
            return as_transform(m)
        except (ValueError, OSError) as e:
            raise ValueError(f"bad camera-to-robot transform {p}: {e}") from None
    return as_transform(cam_to_robot)


_DETECTION_STAGES = ("preprocess_ms", "inference_ms", "nms_ms")  # FrameResult.timings' keys, Timing's fields


def _frame_depth(depth: np.ndarray | None, color: np.ndarray, name: str | None) -> np.ndarray | None:
    """The frame's depth checked against its colour image (`check_depth`), or None."""
    return None if depth is None else check_depth(depth, color.shape, what=f"depth of {name}" if name else "depth")


def _stage_ms(timing: Timing) -> dict[str, float]:
    return {k: getattr(timing, k) for k in _DETECTION_STAGES}


class GraspPipeline:
    """detector -> extract_grasps -> plan_picks, with per-stage timings.

    camera: CameraIntrinsics or a camera.json path (needed for camera XYZ);
    cam_to_robot: 4x4 matrix or file (robot XYZ); grasp_params: GraspParams;
    gripper: GripperSpec for plan_picks (its default when None); plan_options: more
    plan_picks keywords (drop_point_uv, drop_point_xyz, contained_frac).
    grasps=False skips grasp extraction and planning (detection only).
    detector: a Detector, a model path, or the model's ModelInfo for a pipeline of the grasp stage
    alone, given detections made elsewhere through `finish` (StagedPipeline's detection process).
    opencv_threads: OpenCV's thread count, set for the whole process (cv2.setNumThreads) when the
    pipeline is built; None leaves it as it is. The default, 1: grasp extraction works on crops of
    at most about 100 px, where OpenCV's worker threads cost more than they split (the grasp
    benchmark, scripts/bench_grasp.py, times it so too). On 150 scenes of seed 5000 with 2
    onnxruntime threads, frame by frame against OpenCV's default of 2 here: grasp stage 0.956x,
    whole frame 0.979x.
    """

    def __init__(
        self,
        detector: Detector | str | os.PathLike,
        camera: Any = None,
        cam_to_robot: Any = None,
        grasp_params: Any = None,
        gripper: Any = None,
        grasps: bool = True,
        plan_options: dict[str, Any] | None = None,
        opencv_threads: int | None = 1,
    ) -> None:
        if opencv_threads is not None:
            if isinstance(opencv_threads, bool) or not isinstance(opencv_threads, int) or opencv_threads < 0:
                raise ValueError(f"opencv_threads must be a whole number >= 0 or None, got {opencv_threads!r}")
            import cv2

            cv2.setNumThreads(opencv_threads)
        if isinstance(detector, ModelInfo):
            self.detector: Detector | None = None
            self._info = detector
        else:
            self.detector = detector if isinstance(detector, Detector) else Detector(detector)
            self._info = self.detector.info
        self.camera = load_camera(camera)
        self.cam_to_robot = load_transform(cam_to_robot)
        self.grasp_params = grasp_params
        self.gripper = gripper
        self.grasps_enabled = grasps
        self.plan_options = dict(plan_options or {})
        self.shapes = list(self._info.shapes)
        self._warned_camera = False

    @property
    def info(self) -> ModelInfo:
        return self._info

    def _detector(self) -> Detector:
        if self.detector is None:
            raise RuntimeError("this GraspPipeline was built from a ModelInfo and has no detector: "
                               "give it detections with finish()")
        return self.detector

    def warmup(self) -> None:
        """Run the detector on a blank frame and grasp extraction on a drawn dish, so the first real
        frame pays neither onnxruntime's lazy initialisation nor the loading of the compiled grasp
        kernels (seconds when numba compiles them for the first time on a machine)."""
        if self.detector is not None:
            self.detector.warmup()
        if self.grasps_enabled:
            from edgegrasp.grasp import warm_up

            warm_up(self.grasp_params)

    def _check_camera(self, image: np.ndarray) -> list[str]:
        cam = self.camera
        if cam is not None and (cam.width, cam.height) != (image.shape[1], image.shape[0]):
            msg = (
                f"camera intrinsics are for {cam.width}x{cam.height} but the frame is "
                f"{image.shape[1]}x{image.shape[0]}: XYZ will be wrong"
            )
            if not self._warned_camera:
                warnings.warn(msg, stacklevel=4)
                self._warned_camera = True
            return [msg]
        return []

    def run(
        self,
        color: np.ndarray,
        depth: np.ndarray | None = None,
        *,
        color_order: str = "bgr",
        conf: float | None = None,
        iou: float | None = None,
        tta: bool | None = None,
        name: str | None = None,
    ) -> FrameResult:
        """One frame: `color` is the camera image (BGR by default), `depth` an aligned HxW depth frame.
        conf / iou / tta: this frame's detector settings (None: the detector's own)."""
        depth = _frame_depth(depth, color, name)
        dets, timing = self._detector().detect_with_timing(color, color_order, conf=conf, iou=iou, tta=tta)
        return self._finish(color, depth, dets, _stage_ms(timing), name)

    def finish(
        self,
        color: np.ndarray,
        depth: np.ndarray | None,
        detections: Detections,
        timings: dict[str, float] | None = None,
        name: str | None = None,
    ) -> FrameResult:
        """The grasp stage (extraction, 3-D, pick plan) of a frame whose `detections` were made
        elsewhere by this pipeline's model; `timings`: the detection stage's (preprocess_ms,
        inference_ms, nms_ms), kept in the result."""
        depth = _frame_depth(depth, color, name)
        stages = {k: float((timings or {}).get(k, 0.0)) for k in _DETECTION_STAGES}
        return self._finish(color, depth, detections, stages, name)

    def run_batch(
        self,
        frames: Sequence[np.ndarray],
        depths: Sequence[np.ndarray | None] | None = None,
        *,
        color_order: str = "bgr",
        names: Sequence[str | None] | None = None,
    ) -> list[FrameResult]:
        depths = list(depths) if depths is not None else [None] * len(frames)
        names = list(names) if names is not None else [None] * len(frames)
        for i, d in enumerate(depths):
            if d is not None:
                depths[i] = check_depth(d, frames[i].shape, what=f"depth of {names[i] or i}")
        dets, timing = self._detector().detect_batch_with_timing(frames, color_order)
        per = _stage_ms(timing.per_frame())
        return [self._finish(f, d, r, per, n) for f, d, r, n in zip(frames, depths, dets, names)]

    def _finish(self, image, depth, dets: Detections, stages: dict[str, float], name) -> FrameResult:
        timings = dict(stages)
        grasps: list[Grasp] | None = None
        plan: Any = None
        order: list[int] = []
        notes: list[str] = []
        each: list[float] = []
        t0 = time.perf_counter()
        if self.grasps_enabled:
            notes += self._check_camera(image)
            grasps, plan, order, plan_notes = self._grasps(image, depth, dets, each)
            notes += plan_notes
        timings["grasp_ms"] = (time.perf_counter() - t0) * 1e3
        timings["total_ms"] = sum(timings.values())
        size = (int(image.shape[1]), int(image.shape[0]))
        return FrameResult(dets, grasps, order, plan, timings, size, name, notes, each)

    def _grasps(self, image, depth, dets: Detections, times_ms: list[float]) -> tuple[list[Grasp], Any, list[int], list[str]]:
        from edgegrasp.grasp import GripperSpec, extract_grasps_geometry, plan_picks

        grasps, geoms = extract_grasps_geometry(
            image, dets, self.shapes, depth=depth, camera=self.camera, cam_to_robot=self.cam_to_robot,
            params=self.grasp_params, times_ms=times_ms,
        )
        try:
            plan = plan_picks(
                dets,
                grasps,
                gripper=self.gripper if self.gripper is not None else GripperSpec(),
                geometries=geoms,
                camera=self.camera,
                **self.plan_options,
            )
        except ValueError as e:  # e.g. a gripper in metres on a frame without depth
            return grasps, None, [], [f"pick plan: {e}"]
        return grasps, plan, list(plan.order), []

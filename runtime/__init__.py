"""edgegrasp.runtime: what runs on the robot computer (onnxruntime, numpy, OpenCV; never torch).

Public API
----------
Detector(model_path, threads=None, providers=None, conf=0.25, iou=0.45, max_det=300, multi_label=False,
         vote_iou=BOX_VOTE_IOU, tta=False)
    .info (ModelInfo), .detect(image, color="bgr") / __call__ -> Detections (conf= / iou= /
    max_det= / multi_label= override the detector's NMS settings for one call),
    .detect_batch(images), .detect_with_timing(image) -> (Detections, Timing),
    .last_timing, Detector.from_preset(path, "paper") (conf 0.5, IoU 0.3).
GraspPipeline(detector, camera=None, cam_to_robot=None, grasp_params=None, gripper=None)
    .run(color, depth=None) -> FrameResult (.detections, .grasps, .pick_order,
    .picks, .timings, .to_json()); .finish(color, depth, detections) for detections made
    elsewhere (a GraspPipeline built from a ModelInfo has only this grasp stage).
StreamPipeline(model_path, streams=2, threads_per_stream=None, workers="processes", **pipeline_options)
    .map(frames) -> FrameResults in input order, N single-thread pipelines side by side in
    worker processes (or threads) (throughput on small CPUs; edgegrasp.runtime.streams).
StagedPipeline(model_path, detector_threads=1, **pipeline_options)
    .map(frames) -> FrameResults in input order, one stream in two stages on two cores: detection
    in a worker process, grasps here on each frame while the worker detects the next.
read_model_info(path) -> ModelInfo; ModelLoadError / ModelMetadataError.
letterbox(image, imgsz, pad_value=114) -> (chw float32, LetterboxTransform); to_rgb(image, color).
batched_nms / postprocess / vote_boxes (numpy, class-aware NMS, then box voting: each kept box
    becomes the score-weighted mean of the candidates it overlaps by IoU >= BOX_VOTE_IOU 0.65;
    edgegrasp.runtime.nms); fuse_passes (weighted boxes fusion of several passes' detections, what
    Detector(tta=True) does with its mirrored pass).
open_source(source, depth=None, missing_depth="error") -> iterable of Frame.
annotate(image, detections, grasps, pick_order) -> BGR image (edgegrasp.runtime.draw).
create_app(pipeline_or_model_path, ...) -> FastAPI app (edgegrasp.runtime.daemon; imports fastapi).
"""

from edgegrasp.runtime.detector import PAPER_THRESHOLDS, PRESETS, Detector, Thresholds, Timing, select_providers
from edgegrasp.runtime.model_info import (
    ModelError,
    ModelInfo,
    ModelLoadError,
    ModelMetadataError,
    ModelNotFoundError,
    Preprocess,
    read_model_info,
)
from edgegrasp.runtime.nms import BOX_VOTE_IOU, batched_nms, fuse_passes, postprocess, vote_boxes
from edgegrasp.runtime.pipeline import FrameResult, GraspPipeline, load_camera, load_transform
from edgegrasp.runtime.preprocess import LetterboxTransform, letterbox, letterbox_transform, preprocess, to_rgb
from edgegrasp.runtime.sources import (
    DepthMissingError,
    Frame,
    ImageReadError,
    SourceError,
    open_source,
    read_depth,
    read_image,
)
from edgegrasp.runtime.streams import FrameError, StagedPipeline, StreamPipeline

__all__ = [
    "BOX_VOTE_IOU",
    "PAPER_THRESHOLDS",
    "PRESETS",
    "DepthMissingError",
    "Detector",
    "Frame",
    "FrameError",
    "FrameResult",
    "GraspPipeline",
    "ImageReadError",
    "LetterboxTransform",
    "ModelError",
    "ModelInfo",
    "ModelLoadError",
    "ModelMetadataError",
    "ModelNotFoundError",
    "Preprocess",
    "SourceError",
    "StagedPipeline",
    "StreamPipeline",
    "Thresholds",
    "Timing",
    "batched_nms",
    "fuse_passes",
    "letterbox",
    "letterbox_transform",
    "load_camera",
    "load_transform",
    "open_source",
    "postprocess",
    "vote_boxes",
    "preprocess",
    "read_depth",
    "read_image",
    "read_model_info",
    "select_providers",
    "to_rgb",
]

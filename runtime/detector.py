"""The onnxruntime detector: image(s) in, `Detections` in original-image pixels out."""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from edgegrasp.results import Detections
from edgegrasp.runtime.model_info import ModelInfo, ModelMetadataError, create_session
from edgegrasp.runtime.nms import BOX_VOTE_IOU, FUSE_IOU, fuse_passes, postprocess
from edgegrasp.runtime.preprocess import LetterboxTransform, letterbox, to_rgb

#: With tta, each pass keeps boxes down to this fraction of conf before the two are fused (see Detector._post).
TTA_PASS_CONF = 0.5

#: Providers in order of preference; the first ones available are used.
PREFERRED_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


@dataclass(frozen=True)
class Thresholds:
    conf: float
    iou: float


#: Named threshold presets. "paper" is the YOLO-GS paper's evaluation setting.
PRESETS: dict[str, Thresholds] = {
    "default": Thresholds(conf=0.25, iou=0.45),
    "paper": Thresholds(conf=0.5, iou=0.3),
}
PAPER_THRESHOLDS = PRESETS["paper"]


@dataclass
class Timing:
    """Wall-clock milliseconds of one detect call (frames > 1 for a batch)."""

    preprocess_ms: float = 0.0
    inference_ms: float = 0.0
    nms_ms: float = 0.0
    frames: int = 1

    @property
    def total_ms(self) -> float:
        return self.preprocess_ms + self.inference_ms + self.nms_ms

    def per_frame(self) -> "Timing":
        n = max(self.frames, 1)
        return Timing(self.preprocess_ms / n, self.inference_ms / n, self.nms_ms / n, 1)

    def to_dict(self) -> dict:
        d = {k: round(v, 3) for k, v in asdict(self).items() if k != "frames"}
        d["total_ms"] = round(self.total_ms, 3)
        if self.frames != 1:
            d["frames"] = self.frames
        return d


def select_providers(requested: Sequence[Any] | None = None) -> list[Any]:
    """The providers to use: `requested` (checked) or TensorRT > CUDA > CPU, whichever are available."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    if requested:
        names = [p[0] if isinstance(p, (tuple, list)) else p for p in requested]
        unknown = [n for n in names if n not in available]
        if unknown:
            raise ValueError(f"execution provider(s) {unknown} not available; available: {available}")
        return list(requested)
    chosen = [p for p in PREFERRED_PROVIDERS if p in available]
    return chosen or list(available)


def session_options(threads: int | None = None, simulate_qdq: bool = False) -> Any:
    """The project's onnxruntime session options. simulate_qdq: graph optimizations off (see Detector)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = (
        ort.GraphOptimizationLevel.ORT_DISABLE_ALL if simulate_qdq else ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    )
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.intra_op_num_threads = int(threads) if threads else 0  # 0 = onnxruntime's default (physical cores)
    opts.inter_op_num_threads = 1
    # Without this the intra-op workers keep spinning after each run and
    # fight grasp extraction (OpenCV) for the cores: see DESIGN.md.
    opts.add_session_config_entry("session.force_spinning_stop", "1")
    opts.log_severity_level = 3
    return opts


class Detector:
    """One onnxruntime session for one exported model.

    Thread safety: onnxruntime sessions may be run concurrently, but
    `last_timing` is shared; callers that need per-call timings from several
    threads use `detect_with_timing`.

    simulate_qdq: run the graph as written, with onnxruntime's graph
    optimizations off. A QDQ model's QuantizeLinear / DequantizeLinear pairs
    then run as float arithmetic around float operators (quantization
    simulated, as TensorRT's explicit quantization defines it) instead of
    being fused into int8 kernels, whose u8 x s8 products saturate on x86
    CPUs without VNNI. Slower; it is how a TensorRT QDQ file is scored on a
    CPU (yolo-gs-relu-synth_int8_trt: 0.525 mAP@0.5:0.95 through the int8
    kernels on an AVX2 EPYC, 0.754 simulated; its FP32 file 0.7545).

    vote_iou: box voting after NMS (`edgegrasp.runtime.nms.BOX_VOTE_IOU`; 0 = the
    boxes as plain NMS keeps them).

    tta: test-time augmentation. Each image also runs mirrored left to right
    (in one batch of two when the model's batch is dynamic); each pass is
    NMS-ed and voted on its own down to half the confidence threshold, the
    mirrored boxes are mirrored back, and the two passes are fused
    (`nms.fuse_passes`: matched boxes averaged by score, the score the mean
    over both passes, so a box only one pass found keeps half its score),
    then thresholded. The two passes' box errors are partly independent, so
    the fused boxes are tighter: yolo-gs-relu-synth INT8 on the synthetic
    validation split, mAP@0.5:0.95 0.7904 -> 0.8167; it costs a second
    inference per frame (README, "Test-time augmentation").
    """

    tta = False  # subclasses that open their own sessions (the bench's peer adapters) run one pass

    def __init__(
        self,
        model_path: str | os.PathLike,
        threads: int | None = None,
        providers: Sequence[Any] | None = None,
        conf: float = 0.25,
        iou: float = 0.45,
        max_det: int = 300,
        multi_label: bool = False,
        simulate_qdq: bool = False,
        vote_iou: float = BOX_VOTE_IOU,
        tta: bool = False,
    ) -> None:
        self._open_session(model_path, threads, providers, conf, iou, max_det, multi_label, simulate_qdq, vote_iou)
        self.tta = bool(tta)
        self.info: ModelInfo = ModelInfo.from_session(self.session, self.model_path)
        self._input_dtype = np.float16 if self.info.input_dtype == "float16" else np.float32

    def _open_session(self, model_path: str | os.PathLike, threads: int | None, providers: Sequence[Any] | None,
                      conf: float, iou: float, max_det: int, multi_label: bool, simulate_qdq: bool = False,
                      vote_iou: float = BOX_VOTE_IOU) -> None:
        """Check and keep the NMS settings; open the onnxruntime session with the project's options.

        Shared with subclasses that read their own metadata (the bench's peer adapters).
        """
        _check_thresholds(conf, iou, max_det)
        if not 0.0 <= float(vote_iou) <= 1.0:
            raise ValueError(f"vote_iou must be in [0, 1], got {vote_iou}")
        self.vote_iou = float(vote_iou)
        self.model_path = os.fspath(model_path)
        self.conf, self.iou, self.max_det, self.multi_label = conf, iou, max_det, multi_label
        self.threads = threads
        self.providers = select_providers(providers)
        self.session = create_session(self.model_path, session_options(threads, simulate_qdq), self.providers)
        self.last_timing: Timing | None = None

    @classmethod
    def from_preset(cls, model_path: str | os.PathLike, preset: str = "paper", **kwargs: Any) -> "Detector":
        """Detector with a named threshold preset ("default", or "paper": conf 0.5, IoU 0.3)."""
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
        t = PRESETS[preset]
        return cls(model_path, conf=t.conf, iou=t.iou, **kwargs)

    @property
    def names(self) -> tuple[str, ...]:
        return self.info.names

    @property
    def active_providers(self) -> list[str]:
        return list(self.session.get_providers())

    def __repr__(self) -> str:
        return (
            f"Detector({self.info.path.name!r}, model={self.info.model!r}, imgsz={self.info.imgsz}, "
            f"precision={self.info.precision}, providers={self.active_providers}, conf={self.conf}, iou={self.iou}"
            + (", tta=True)" if self.tta else ")")
        )

    # -- core ---------------------------------------------------------------------------------

    def _prepare(self, image: np.ndarray, color: str) -> tuple[np.ndarray, LetterboxTransform]:
        pp = self.info.preprocess
        chw, t = letterbox(to_rgb(image, color), self.info.imgsz, pp.letterbox_pad, pp.scale)
        if pp.channel_order == "BGR":
            chw = np.ascontiguousarray(chw[::-1])
        return chw, t

    def _run(self, batch: np.ndarray) -> np.ndarray:
        out = self.session.run([self.info.output_name], {self.info.input_name: batch.astype(self._input_dtype, copy=False)})[0]
        out = np.asarray(out)
        k = 5 + self.info.num_classes
        if out.ndim != 3 or out.shape[0] != len(batch) or out.shape[2] != k:
            raise ModelMetadataError(
                f"{self.info.path}: output {self.info.output_name!r} has shape {list(out.shape)}, "
                f"expected [{len(batch)}, A, {k}]"
            )
        return out

    def _post(self, pred: np.ndarray, t: LetterboxTransform, conf: float, iou: float, max_det: int,
              multi_label: bool, mirrored: np.ndarray | None = None) -> Detections:
        """NMS (and voting) of one image's predictions; with `mirrored` (the tta pass, already mirrored
        back into the input's coordinates) each pass on its own, then the two fused."""
        if mirrored is None:
            xyxy, scores, cls = postprocess(pred, conf, iou, max_det, multi_label, vote_iou=self.vote_iou)
        else:
            # Each pass at half the threshold: a fused score (the mean of the two) reaches conf only when
            # one pass scored at least conf, and a partner under conf / 2 would add less than conf / 4.
            passes = [postprocess(p, conf * TTA_PASS_CONF, iou, max_det, multi_label, vote_iou=self.vote_iou)
                      for p in (pred, mirrored)]
            xyxy, scores, cls = fuse_passes(passes, FUSE_IOU, conf, max_det)
        boxes = t.to_original(xyxy, clip=True)
        # A box lying wholly in the letterbox padding clips to nothing: drop it.
        ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        return Detections(boxes[ok], scores[ok], cls[ok], list(self.info.names))

    def detect_batch_with_timing(
        self,
        images: Sequence[np.ndarray],
        color: str = "bgr",
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        multi_label: bool | None = None,
        tta: bool | None = None,
    ) -> tuple[list[Detections], Timing]:
        """Detect in several images: one N-batch run if the model has a dynamic batch, else a loop.

        conf / iou / max_det / multi_label / tta: this call's settings (None: the detector's own).
        """
        tta = self.tta if tta is None else bool(tta)
        conf = self.conf if conf is None else conf
        iou = self.iou if iou is None else iou
        max_det = self.max_det if max_det is None else max_det
        multi_label = self.multi_label if multi_label is None else multi_label
        _check_thresholds(conf, iou, max_det)
        images = list(images)
        timing = Timing(frames=len(images))
        if not images:
            return [], timing
        t0 = time.perf_counter()
        prepared = [self._prepare(img, color) for img in images]
        t1 = time.perf_counter()
        timing.preprocess_ms = (t1 - t0) * 1e3
        inputs = [chw for chw, _ in prepared]
        if tta:
            inputs += [np.ascontiguousarray(chw[:, :, ::-1]) for chw in inputs]
        if self.info.dynamic_batch and len(inputs) > 1:
            preds = self._run(np.stack(inputs))
        else:
            preds = [self._run(chw[None])[0] for chw in inputs]
        t2 = time.perf_counter()
        timing.inference_ms = (t2 - t1) * 1e3
        n = len(prepared)
        results = [self._post(preds[i], t, conf, iou, max_det, multi_label,
                              _unmirror(preds[n + i], inputs[i].shape[-1]) if tta else None)
                   for i, (_, t) in enumerate(prepared)]
        timing.nms_ms = (time.perf_counter() - t2) * 1e3
        return results, timing

    def detect_with_timing(self, image: np.ndarray, color: str = "bgr", **kwargs: Any) -> tuple[Detections, Timing]:
        dets, timing = self.detect_batch_with_timing([image], color, **kwargs)
        return dets[0], timing

    # -- public conveniences ------------------------------------------------------------------

    def detect(
        self,
        image: np.ndarray,
        color: str = "bgr",
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        multi_label: bool | None = None,
        tta: bool | None = None,
    ) -> Detections:
        """Detections in original-image pixels (boxes clipped to the image); timings in `last_timing`.

        `image`: a cv2 frame (BGR, the default) or RGB with color="rgb"; gray,
        4-channel, uint16 and float images are accepted too (see `to_rgb`).
        """
        dets, self.last_timing = self.detect_with_timing(image, color, conf=conf, iou=iou, max_det=max_det,
                                                         multi_label=multi_label, tta=tta)
        return dets

    __call__ = detect

    def detect_batch(
        self,
        images: Sequence[np.ndarray],
        color: str = "bgr",
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        multi_label: bool | None = None,
        tta: bool | None = None,
    ) -> list[Detections]:
        dets, self.last_timing = self.detect_batch_with_timing(images, color, conf=conf, iou=iou, max_det=max_det,
                                                               multi_label=multi_label, tta=tta)
        return dets

    def warmup(self, runs: int = 1) -> None:
        """Run a blank frame so the first real frame does not pay for lazy initialisation."""
        h, w = self.info.imgsz
        blank = np.full((h, w, 3), self.info.preprocess.letterbox_pad, np.uint8)
        for _ in range(runs):
            self.detect_with_timing(blank)


def _unmirror(pred: np.ndarray, width: int) -> np.ndarray:
    """Predictions [A, 5 + C] (centre x, centre y, w, h, ...) of a left-right mirrored input, in the input's
    own coordinates: pixel column x of the mirror is column width - x."""
    out = np.array(pred, dtype=np.float32, copy=True)
    out[:, 0] = width - out[:, 0]
    return out


def _check_thresholds(conf: float, iou: float, max_det: int) -> None:
    if not 0.0 <= float(conf) <= 1.0:
        raise ValueError(f"conf must be in [0, 1], got {conf}")
    if not 0.0 <= float(iou) <= 1.0:
        raise ValueError(f"iou must be in [0, 1], got {iou}")
    if int(max_det) < 1:
        raise ValueError(f"max_det must be >= 1, got {max_det}")

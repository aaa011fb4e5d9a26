"""Adapters that let other detectors' ONNX files run as rows of a benchmark or a report.

Each adapter is a `edgegrasp.runtime.Detector` whose preprocessing and output
decoding follow the peer's own conventions; everything after decoding (NMS,
mapping boxes back through the letterbox, the grasp pipeline) is the
runtime's, so a peer is timed and scored exactly like an edgegrasp model.

Layouts:

- ``yolov8`` (Ultralytics YOLOv5u/v8/v11 detect export): output [N, 4 + C, A]
  (or already transposed [N, A, 4 + C]), cx cy w h in input pixels, class
  probabilities after sigmoid, no objectness. Input: letterbox centred, pad
  114, RGB, pixel / 255.
- ``yolox`` (Megvii YOLOX `tools/export_onnx.py`, its default
  ``decode_in_inference=False``): output [N, A, 5 + C] of raw grid offsets
  for strides 8, 16, 32 (anchors in that order, row-major per level):
  cx = (tx + gx) * s, w = exp(tw) * s; objectness and class scores already
  after sigmoid. Input: resized keeping aspect, placed top-left, pad 114,
  BGR, 0..255 (YOLOX's legacy preprocessing, no normalisation).
- ``yolox-decoded``: the same with ``--decode_in_inference`` (boxes already
  in input pixels).

Class names come from the caller (a report passes its dataset's), else from
the file's metadata (Ultralytics writes ``names`` as a Python dict literal),
else ``class0`` ... Input size comes from a static input shape, else the
metadata's ``imgsz``, else the caller's.
"""

from __future__ import annotations

import ast
import json
import os
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from edgegrasp.results import ShapeType
from edgegrasp.runtime.detector import Detector
from edgegrasp.runtime.model_info import ModelInfo, ModelMetadataError, Preprocess
from edgegrasp.runtime.preprocess import LetterboxTransform, letterbox, to_rgb


class PeerError(ValueError):
    """A peer model whose file, layout or options do not fit its adapter."""


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _literal(raw: str) -> Any:
    for parse in (json.loads, ast.literal_eval):
        try:
            return parse(raw)
        except (ValueError, SyntaxError, TypeError):
            continue
    return None


def _names_from_metadata(meta: dict[str, str]) -> list[str] | None:
    if "names" not in meta:
        return None
    v = _literal(meta["names"])
    if isinstance(v, dict):
        try:
            return [str(v[k]) for k in sorted(v, key=lambda k: int(k))]
        except (ValueError, TypeError):
            return None
    if isinstance(v, (list, tuple)) and v:
        return [str(n) for n in v]
    return None


def _imgsz_from_metadata(meta: dict[str, str]) -> tuple[int, int] | None:
    for key in ("imgsz", "input_size", "img_size"):
        if key in meta:
            v = _literal(meta[key])
            if isinstance(v, int):
                return v, v
            if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, int) for x in v):
                return int(v[0]), int(v[1])
    return None


def _infer_shape(name: str) -> ShapeType:
    try:
        from edgegrasp.datasets.shapes import infer_shape

        return ShapeType.parse(infer_shape(name))
    except Exception:
        return ShapeType.IRREGULAR


def letterbox_topleft(rgb: np.ndarray, imgsz: tuple[int, int], pad_value: int = 114
                      ) -> tuple[np.ndarray, LetterboxTransform]:
    """YOLOX's legacy letterbox: resize by min(H/h, W/w), image at the top-left, pad right/bottom."""
    h, w = rgb.shape[:2]
    H, W = imgsz
    r = min(H / h, W / w)
    new_w, new_h = min(W, max(1, int(w * r))), min(H, max(1, int(h * r)))  # YOLOX truncates
    out = np.full((H, W, 3), pad_value, np.uint8)
    resized = rgb if (new_h, new_w) == (h, w) else cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    out[:new_h, :new_w] = resized
    return out, LetterboxTransform(scale=(new_w / w, new_h / h), pad=(0, 0), orig_shape=(h, w), input_shape=(H, W))


class PeerDetector(Detector):
    """Base adapter: session, metadata, preprocessing; subclasses implement `decode`.

    `decode(raw)` turns the model's raw output [N, ...] into the contract
    layout [N, A, 5 + C] (cx, cy, w, h in input pixels, objectness, class
    probabilities) that the runtime's NMS takes.
    """

    adapter = "peer"
    #: preprocessing defaults of the family (letterbox pad, channel order, scale, centred)
    default_preprocess = Preprocess()

    def __init__(
        self,
        model_path: str | os.PathLike,
        threads: int | None = None,
        providers: Sequence[Any] | None = None,
        conf: float = 0.25,
        iou: float = 0.45,
        max_det: int = 300,
        multi_label: bool = False,
        names: Sequence[str] | None = None,
        imgsz: int | Sequence[int] | None = None,
        preprocess: Preprocess | None = None,
        strides: Sequence[int] = (8, 16, 32),
    ) -> None:
        self._open_session(model_path, threads, providers, conf, iou, int(max_det), multi_label)
        path = Path(self.model_path)
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1:
            raise PeerError(f"{path}: a peer model must have one image input, found {[i.name for i in inputs]}")
        inp, out = inputs[0], outputs[0]
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        size = self._imgsz(path, inp.shape, meta, imgsz)
        self._out_shape = list(out.shape)
        nc = self._num_classes(self._out_shape, len(names) if names is not None else None)
        if names is None:
            names = _names_from_metadata(meta)
            if names is not None and nc is not None and len(names) != nc:
                names = None
            if names is None:
                nc = nc if nc is not None else self._probe_classes(inp, size)
                names = [f"class{i}" for i in range(nc)]
        names = [str(n) for n in names]
        if nc is not None and len(names) != nc:
            raise PeerError(f"{path}: {len(names)} class names given but the {self.adapter} output {self._out_shape} "
                            f"has {nc} classes")
        dtype = "float16" if inp.type == "tensor(float16)" else "float32"
        self._input_dtype = np.float16 if dtype == "float16" else np.float32
        self.strides = tuple(int(s) for s in strides)
        self.info = ModelInfo(
            path=path, names=tuple(names), imgsz=size, strides=self.strides,
            preprocess=preprocess or self.default_preprocess,
            shapes=tuple(_infer_shape(n) for n in names),
            precision="fp16" if dtype == "float16" else "fp32",
            model=f"{path.stem} ({self.adapter})", input_name=inp.name, output_name=out.name, input_dtype=dtype,
            dynamic_batch=not isinstance(inp.shape[0], int), extra={"adapter": self.adapter},
        )

    # -- metadata -------------------------------------------------------------------------------

    @staticmethod
    def _imgsz(path: Path, shape: Sequence[Any], meta: dict[str, str], given: Any) -> tuple[int, int]:
        if len(shape) != 4:
            raise PeerError(f"{path}: image input must be [N, 3, H, W], got {list(shape)}")
        h, w = shape[2], shape[3]
        if isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0:
            return int(h), int(w)
        if given is not None:
            return (int(given), int(given)) if isinstance(given, (int, np.integer)) else (int(given[0]), int(given[1]))
        from_meta = _imgsz_from_metadata(meta)
        if from_meta:
            return from_meta
        raise PeerError(f"{path}: the input size is dynamic and the file records none: give imgsz")

    def _num_classes(self, out_shape: Sequence[Any], expected: int | None = None) -> int | None:
        """Classes the output layout holds (None where its dims are symbolic); `expected`: the names given."""
        raise NotImplementedError

    def _probe_classes(self, inp: Any, size: tuple[int, int]) -> int:
        x = np.zeros((1, 3, *size), np.float16 if inp.type == "tensor(float16)" else np.float32)
        raw = np.asarray(self.session.run(None, {inp.name: x})[0])
        self._out_shape = list(raw.shape)
        nc = self._num_classes(self._out_shape)
        if nc is None or nc < 1:
            raise PeerError(f"{self.model_path}: output shape {list(raw.shape)} does not fit the {self.adapter} layout")
        return nc

    # -- the pipeline stages --------------------------------------------------------------------

    def prepare(self, image: np.ndarray, color: str = "bgr") -> tuple[np.ndarray, LetterboxTransform]:
        """One image -> (CHW input in the peer's convention, the transform back to image pixels)."""
        pp = self.info.preprocess
        rgb = to_rgb(image, color)
        if pp.center:
            chw, t = letterbox(rgb, self.info.imgsz, pp.letterbox_pad, pp.scale)
        else:
            padded, t = letterbox_topleft(rgb, self.info.imgsz, pp.letterbox_pad)
            chw = np.empty((3, *t.input_shape), np.float32)
            np.multiply(padded.transpose(2, 0, 1), np.float32(pp.scale), out=chw, casting="unsafe")
        if pp.channel_order == "BGR":
            chw = np.ascontiguousarray(chw[::-1])
        return chw, t

    # the runtime Detector's hook, so `warmup` and any caller of _prepare see the peer's preprocessing
    _prepare = prepare

    def decode(self, raw: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def infer(self, batch: np.ndarray) -> np.ndarray:
        out = self.session.run([self.info.output_name], {self.info.input_name: batch.astype(self._input_dtype, copy=False)})[0]
        return self.decode(np.asarray(out, np.float32))

    def _run(self, batch: np.ndarray) -> np.ndarray:
        # the runtime Detector's inference hook: its detect loop (NMS, mapping back, timings) serves peers too
        return self.infer(batch)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.info.path.name!r}, imgsz={self.info.imgsz}, classes={self.info.num_classes})"


class YOLOv8Detector(PeerDetector):
    """Ultralytics YOLOv8-style output [N, 4 + C, A]: boxes cx cy w h (input px), class probs, no objectness."""

    adapter = "yolov8"
    default_preprocess = Preprocess(letterbox_pad=114, channel_order="RGB", scale=1.0 / 255.0, center=True)

    def _num_classes(self, s: Sequence[Any], expected: int | None = None) -> int | None:
        if len(s) != 3:
            raise PeerError(f"{self.model_path}: a yolov8 output is [N, 4 + C, A], got {list(s)}")
        c, a = s[1], s[2]
        if expected is not None and expected + 4 in (c, a):
            return expected
        if isinstance(c, int) and isinstance(a, int):
            # the channel axis is the short one; exports transposed to [N, A, 4 + C] are accepted
            return (c - 4) if c < a else (a - 4)
        if isinstance(c, int):
            return c - 4
        return None

    def decode(self, raw: np.ndarray) -> np.ndarray:
        if raw.ndim != 3:
            raise PeerError(f"{self.model_path}: yolov8 output must be [N, 4 + C, A], got {list(raw.shape)}")
        k = 4 + self.info.num_classes
        if raw.shape[1] == k and raw.shape[2] != k:
            raw = raw.transpose(0, 2, 1)
        elif raw.shape[2] != k:
            raise PeerError(f"{self.model_path}: yolov8 output {list(raw.shape)} has no axis of 4 + {self.info.num_classes}")
        n, a, _ = raw.shape
        out = np.empty((n, a, 5 + self.info.num_classes), np.float32)
        out[..., :4] = raw[..., :4]
        out[..., 4] = 1.0  # no objectness: score = class probability
        out[..., 5:] = raw[..., 4:]
        return out


class YOLOXDetector(PeerDetector):
    """YOLOX output [N, A, 5 + C]: raw grid offsets (decoded=False, YOLOX's export default) or input-px boxes.

    logits=True applies the sigmoid to objectness and class scores (for
    exports that leave them raw; YOLOX's own export applies it).
    """

    adapter = "yolox"
    default_preprocess = Preprocess(letterbox_pad=114, channel_order="BGR", scale=1.0, center=False)

    def __init__(self, model_path: str | os.PathLike, *args: Any, decoded: bool = False, logits: bool = False,
                 **kwargs: Any) -> None:
        self.decoded, self.logits = decoded, logits
        if decoded:
            self.adapter = "yolox-decoded"
        self._grid: tuple[np.ndarray, np.ndarray] | None = None
        super().__init__(model_path, *args, **kwargs)

    def _num_classes(self, s: Sequence[Any], expected: int | None = None) -> int | None:
        if len(s) != 3:
            raise PeerError(f"{self.model_path}: a yolox output is [N, A, 5 + C], got {list(s)}")
        return s[2] - 5 if isinstance(s[2], int) else None

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(grid xy [A, 2], stride [A, 1]) in YOLOX's anchor order: strides ascending, row-major."""
        if self._grid is None:
            H, W = self.info.imgsz
            grids, strides = [], []
            for s in self.strides:
                h, w = H // s, W // s
                yv, xv = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
                grids.append(np.stack([xv, yv], -1).reshape(-1, 2))
                strides.append(np.full((h * w, 1), s))
            self._grid = (np.concatenate(grids).astype(np.float32), np.concatenate(strides).astype(np.float32))
        return self._grid

    def decode(self, raw: np.ndarray) -> np.ndarray:
        k = 5 + self.info.num_classes
        if raw.ndim != 3 or raw.shape[2] != k:
            raise PeerError(f"{self.model_path}: yolox output must be [N, A, {k}], got {list(raw.shape)}")
        out = raw.astype(np.float32, copy=True)
        if not self.decoded:
            grid, stride = self.grid()
            if raw.shape[1] != len(grid):
                raise PeerError(
                    f"{self.model_path}: {raw.shape[1]} anchors but strides {list(self.strides)} at "
                    f"{self.info.imgsz[0]}x{self.info.imgsz[1]} give {len(grid)}: is the output already decoded "
                    f"(use the yolox-decoded adapter)?"
                )
            out[..., :2] = (raw[..., :2] + grid) * stride
            out[..., 2:4] = np.exp(np.clip(raw[..., 2:4], -20, 20)) * stride
        if self.logits:
            out[..., 4:] = _sigmoid(raw[..., 4:])
        return out


ADAPTERS: dict[str, Any] = {
    "yolov8": YOLOv8Detector,
    "yolox": YOLOXDetector,
    "yolox-decoded": lambda *a, **k: YOLOXDetector(*a, decoded=True, **k),
}


def parse_peer(spec: str) -> tuple[Path, str]:
    """"model.onnx:yolov8" -> (Path("model.onnx"), "yolov8"); PeerError for an unknown adapter."""
    path, sep, kind = str(spec).rpartition(":")
    if not sep or not path:
        raise PeerError(f"peer {spec!r}: expected PATH.onnx:ADAPTER with ADAPTER one of {', '.join(ADAPTERS)}")
    kind = kind.strip().lower()
    if kind not in ADAPTERS:
        raise PeerError(f"peer {spec!r}: unknown adapter {kind!r}; choose from {', '.join(ADAPTERS)}")
    return Path(path), kind


def is_peer_spec(spec: str) -> bool:
    path, sep, kind = str(spec).rpartition(":")
    return bool(sep and path) and kind.strip().lower() in ADAPTERS


def open_peer(path: str | os.PathLike, adapter: str, **kwargs: Any) -> PeerDetector:
    if adapter not in ADAPTERS:
        raise PeerError(f"unknown peer adapter {adapter!r}; choose from {', '.join(ADAPTERS)}")
    try:
        return ADAPTERS[adapter](path, **kwargs)
    except ModelMetadataError as e:
        raise PeerError(str(e)) from None


__all__ = [
    "ADAPTERS",
    "PeerDetector",
    "PeerError",
    "YOLOXDetector",
    "YOLOv8Detector",
    "is_peer_spec",
    "letterbox_topleft",
    "open_peer",
    "parse_peer",
]

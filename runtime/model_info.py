"""Typed view of an exported model's `metadata_props` (see docs/CONTRACTS.md).

Only onnxruntime is needed (the robot computer has no `onnx` package):
`read_model_info(path)` opens the model with graph optimisation off, which
is quick, and `ModelInfo.from_session` reuses a session the detector has
already built.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from edgegrasp.results import ShapeType

#: Keys without which the runtime cannot run the model at all.
REQUIRED_KEYS = ("names", "imgsz")
#: Every key the export contract writes (the rest have documented defaults).
CONTRACT_KEYS = (
    "names",
    "imgsz",
    "strides",
    "preprocess",
    "shapes",
    "precision",
    "model",
    "source_sha256",
    "edgegrasp_version",
    "dynamic_batch",
)
PRECISIONS = ("fp32", "fp16", "int8")


class ModelError(Exception):
    """Base class of every error about an exported model."""


class ModelLoadError(ModelError):
    """The file cannot be opened as an ONNX model (missing, truncated, corrupt)."""


class ModelNotFoundError(ModelLoadError, FileNotFoundError):
    """The model path does not exist."""


class ModelMetadataError(ModelError, ValueError):
    """The model loads but its metadata or its input/output signature break the contract."""


@dataclass(frozen=True)
class Preprocess:
    """How images are turned into the model's input (contract defaults)."""

    letterbox_pad: int = 114
    channel_order: str = "RGB"
    scale: float = 1.0 / 255.0
    center: bool = True

    def to_dict(self) -> dict:
        return {
            "letterbox_pad": self.letterbox_pad,
            "channel_order": self.channel_order,
            "scale": self.scale,
            "center": self.center,
        }


@dataclass(frozen=True)
class ModelInfo:
    """What the runtime knows about one exported model.

    imgsz is (H, W). input_dtype is the numpy dtype name the input tensor
    must have ("float32", or "float16" for an FP16 model exported with
    half-precision inputs). `missing` lists contract keys that were absent
    and took their default.
    """

    path: Path
    names: tuple[str, ...]
    imgsz: tuple[int, int]
    strides: tuple[int, ...] = (8, 16, 32)
    preprocess: Preprocess = Preprocess()
    shapes: tuple[ShapeType, ...] = ()
    precision: str = "fp32"
    model: str = "unknown"
    source_sha256: str = ""
    edgegrasp_version: str = ""
    dynamic_batch: bool = False
    input_name: str = "images"
    output_name: str = "predictions"
    input_dtype: str = "float32"
    num_anchors: int | None = None
    missing: tuple[str, ...] = ()
    extra: Mapping[str, str] = field(default_factory=dict)

    @property
    def num_classes(self) -> int:
        return len(self.names)

    @classmethod
    def from_metadata(
        cls,
        meta: Mapping[str, str],
        path: str | os.PathLike = "<model>",
        *,
        input_name: str = "images",
        output_name: str = "predictions",
        input_shape: Sequence[Any] | None = None,
        input_type: str = "tensor(float)",
        output_shape: Sequence[Any] | None = None,
    ) -> "ModelInfo":
        """Parse metadata_props (all values strings) and check them against the graph's signature."""
        path = Path(path)
        missing_required = [k for k in REQUIRED_KEYS if k not in meta]
        if missing_required:
            raise ModelMetadataError(
                f"{path}: model metadata lacks required key(s) {', '.join(missing_required)} "
                f"(present: {', '.join(sorted(meta)) or 'none'}); was it exported by `edgegrasp export`?"
            )

        def load(key: str) -> Any:
            raw = meta[key]
            try:
                return json.loads(raw)
            except (json.JSONDecodeError, TypeError):
                raise ModelMetadataError(f"{path}: metadata {key!r} is not valid JSON: {raw!r}") from None

        names = load("names")
        if isinstance(names, dict):  # {"0": "plate", ...} is tolerated
            try:
                names = [names[k] for k in sorted(names, key=lambda k: int(k))]
            except ValueError:
                raise ModelMetadataError(f"{path}: metadata 'names' dict keys must be class ids") from None
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise ModelMetadataError(f"{path}: metadata 'names' must be a non-empty JSON list of strings")

        imgsz = load("imgsz")
        if isinstance(imgsz, int):
            imgsz = [imgsz, imgsz]
        if not (isinstance(imgsz, list) and len(imgsz) == 2 and all(isinstance(v, int) and v > 0 for v in imgsz)):
            raise ModelMetadataError(f"{path}: metadata 'imgsz' must be JSON [H, W] of positive ints, got {meta['imgsz']!r}")

        missing = [k for k in CONTRACT_KEYS if k not in meta]

        strides = load("strides") if "strides" in meta else [8, 16, 32]
        if not (isinstance(strides, list) and all(isinstance(s, int) and s > 0 for s in strides)):
            raise ModelMetadataError(f"{path}: metadata 'strides' must be a JSON list of positive ints")

        pp = load("preprocess") if "preprocess" in meta else {}
        if not isinstance(pp, dict):
            raise ModelMetadataError(f"{path}: metadata 'preprocess' must be a JSON object")
        try:
            preprocess = Preprocess(
                letterbox_pad=int(pp.get("letterbox_pad", 114)),
                channel_order=str(pp.get("channel_order", "RGB")).upper(),
                scale=float(pp.get("scale", 1.0 / 255.0)),
                center=bool(pp.get("center", True)),
            )
        except (TypeError, ValueError) as e:
            raise ModelMetadataError(f"{path}: metadata 'preprocess' has a bad value: {e}") from None
        if preprocess.channel_order not in ("RGB", "BGR"):
            raise ModelMetadataError(f"{path}: preprocess channel_order must be RGB or BGR, got {preprocess.channel_order!r}")

        if "shapes" in meta:
            raw_shapes = load("shapes")
            if isinstance(raw_shapes, dict):
                raw_shapes = [raw_shapes.get(str(i), raw_shapes.get(i, "irregular")) for i in range(len(names))]
            if not isinstance(raw_shapes, list) or len(raw_shapes) != len(names):
                raise ModelMetadataError(
                    f"{path}: metadata 'shapes' must list one shape type per class ({len(names)}), got {meta['shapes']!r}"
                )
            try:
                shapes = tuple(ShapeType.parse(s) for s in raw_shapes)
            except ValueError as e:
                raise ModelMetadataError(f"{path}: metadata 'shapes': {e}") from None
        else:
            shapes = tuple(_infer_shape(n) for n in names)

        precision = meta.get("precision", "fp16" if input_type == "tensor(float16)" else "fp32").lower()
        if precision not in PRECISIONS:
            raise ModelMetadataError(f"{path}: metadata 'precision' must be one of {PRECISIONS}, got {precision!r}")

        dyn_meta = meta.get("dynamic_batch")
        if dyn_meta is not None and dyn_meta.strip().lower() not in ("true", "false"):
            raise ModelMetadataError(f"{path}: metadata 'dynamic_batch' must be \"true\" or \"false\", got {dyn_meta!r}")
        dynamic_batch = dyn_meta is not None and dyn_meta.strip().lower() == "true"

        if input_shape is not None:
            if len(input_shape) != 4:
                raise ModelMetadataError(f"{path}: input {input_name!r} must be [N, 3, H, W], got {list(input_shape)}")
            n, c, h, w = input_shape
            if isinstance(c, int) and c != 3:
                raise ModelMetadataError(f"{path}: input {input_name!r} has {c} channels, expected 3")
            if isinstance(h, int) and isinstance(w, int) and [h, w] != imgsz:
                raise ModelMetadataError(f"{path}: input {input_name!r} is {h}x{w} but metadata imgsz says {imgsz}")
            # The graph is the truth: a fixed batch dim cannot take a batch whatever the metadata says.
            if isinstance(n, int):
                dynamic_batch = False
            elif dyn_meta is None:
                dynamic_batch = True
        num_anchors = None
        if output_shape is not None:
            if len(output_shape) != 3:
                raise ModelMetadataError(
                    f"{path}: output {output_name!r} must be [N, A, 5 + C], got {list(output_shape)}"
                )
            a, k = output_shape[1], output_shape[2]
            if isinstance(k, int) and k != 5 + len(names):
                raise ModelMetadataError(
                    f"{path}: output {output_name!r} has last dim {k}, expected 5 + {len(names)} classes = {5 + len(names)}"
                )
            num_anchors = a if isinstance(a, int) else None

        extra = {k: v for k, v in meta.items() if k not in CONTRACT_KEYS}
        return cls(
            path=path,
            names=tuple(names),
            imgsz=(imgsz[0], imgsz[1]),
            strides=tuple(strides),
            preprocess=preprocess,
            shapes=shapes,
            precision=precision,
            model=meta.get("model", "unknown"),
            source_sha256=meta.get("source_sha256", ""),
            edgegrasp_version=meta.get("edgegrasp_version", ""),
            dynamic_batch=dynamic_batch,
            input_name=input_name,
            output_name=output_name,
            input_dtype="float16" if input_type == "tensor(float16)" else "float32",
            num_anchors=num_anchors,
            missing=tuple(missing),
            extra=extra,
        )

    @classmethod
    def from_session(cls, session: Any, path: str | os.PathLike = "<model>") -> "ModelInfo":
        """Build from an onnxruntime InferenceSession (no second load)."""
        inputs = session.get_inputs()
        outputs = session.get_outputs()
        if len(inputs) != 1:
            raise ModelMetadataError(f"{path}: expected one input, found {[i.name for i in inputs]}")
        out = next((o for o in outputs if o.name == "predictions"), outputs[0])
        inp = inputs[0]
        if inp.type not in ("tensor(float)", "tensor(float16)"):
            raise ModelMetadataError(f"{path}: input {inp.name!r} has type {inp.type}, expected float32 (or float16)")
        meta = dict(session.get_modelmeta().custom_metadata_map)
        return cls.from_metadata(
            meta,
            path,
            input_name=inp.name,
            output_name=out.name,
            input_shape=_dims(inp.shape),
            input_type=inp.type,
            output_shape=_dims(out.shape),
        )

    def to_dict(self) -> dict:
        """JSON-friendly form (the daemon's GET /v1/model)."""
        return {
            "path": str(self.path),
            "file": self.path.name,
            "model": self.model,
            "names": list(self.names),
            "num_classes": self.num_classes,
            "shapes": [s.value for s in self.shapes],
            "imgsz": list(self.imgsz),
            "strides": list(self.strides),
            "preprocess": self.preprocess.to_dict(),
            "precision": self.precision,
            "source_sha256": self.source_sha256,
            "edgegrasp_version": self.edgegrasp_version,
            "dynamic_batch": self.dynamic_batch,
            "input": {"name": self.input_name, "dtype": self.input_dtype},
            "output": {"name": self.output_name, "num_anchors": self.num_anchors},
            "missing_metadata": list(self.missing),
            "extra": dict(self.extra),
        }


def _dims(shape: Sequence[Any]) -> list[Any]:
    """onnxruntime reports symbolic dims as str or None; keep ints, map others to None."""
    return [d if isinstance(d, int) and d > 0 else None for d in shape]


def _infer_shape(name: str) -> ShapeType:
    try:  # the datasets engineer's rule, when it is there
        from edgegrasp.datasets.shapes import infer_shape  # type: ignore

        return ShapeType.parse(infer_shape(name))
    except Exception:
        return ShapeType.IRREGULAR


def check_model_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.exists():
        raise ModelNotFoundError(f"model file not found: {p}")
    if p.is_dir():
        raise ModelLoadError(f"model path is a directory, not an .onnx file: {p}")
    if p.stat().st_size == 0:
        raise ModelLoadError(f"model file is empty: {p}")
    return p


def create_session(path: str | os.PathLike, options: Any = None, providers: Sequence[Any] | None = None) -> Any:
    """Open an InferenceSession, wrapping onnxruntime's errors in ModelLoadError naming the file."""
    import onnxruntime as ort

    p = check_model_path(path)
    try:
        return ort.InferenceSession(str(p), sess_options=options, providers=list(providers or ["CPUExecutionProvider"]))
    except Exception as e:  # onnxruntime raises its own Fail/InvalidProtobuf/... types
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ModelLoadError(f"cannot load ONNX model {p}: {msg} (truncated or corrupt file?)") from e


def read_model_info(path: str | os.PathLike) -> ModelInfo:
    """Read an exported model's metadata without building an optimised session."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    session = create_session(path, opts)
    return ModelInfo.from_session(session, path)

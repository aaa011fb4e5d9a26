"""What a benchmark or report runs: model arguments -> ONNX files -> runtime detectors.

An argument is an exported ``.onnx`` file, an edgegrasp checkpoint ``.pt``
(exported on the fly through `edgegrasp.export`, which needs the training
extra), or a peer ``PATH.onnx:ADAPTER`` (see `edgegrasp.bench.peers`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from edgegrasp.bench.peers import PeerError, is_peer_spec, open_peer, parse_peer

PRECISIONS = ("fp32", "fp16", "int8")
_PRECISION_SUFFIX = re.compile(r"^(?P<stem>.+?)[-_](?P<precision>fp32|fp16|int8)$")


class BenchError(ValueError):
    """Bad input to a benchmark or report (a missing file, an unusable model): the CLI exits 2 with it."""


@dataclass
class ModelSpec:
    """One model to run: the ONNX file, how to open it and how to label it."""

    arg: str
    path: Path
    label: str
    kind: str = "edgegrasp"  # "edgegrasp" | "peer"
    adapter: str | None = None
    checkpoint: Path | None = None  # the checkpoint it was exported from, if any
    precision: str = "fp32"
    model: str = "unknown"  # the variant name from the metadata (or the peer's file stem)
    names: list[str] | None = None  # class names override (peers)
    imgsz: tuple[int, int] | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    tta: bool = False  # the runtime Detector's test-time augmentation (a mirrored second pass)

    def with_tta(self) -> "ModelSpec":
        """The same model run with the Detector's test-time augmentation, labelled "<label> +tta"."""
        return replace(self, label=f"{self.label} +tta", tta=True)

    @property
    def file_mb(self) -> float:
        return self.path.stat().st_size / 1e6

    def open(self, threads: int | None = None, conf: float = 0.25, iou: float = 0.45, max_det: int = 300,
             providers: Sequence[Any] | None = None):
        """A runtime `Detector` (or peer adapter) for this model."""
        return open_detector(self, threads=threads, conf=conf, iou=iou, max_det=max_det, providers=providers)

    def to_dict(self) -> dict:
        return {
            "label": self.label, "arg": self.arg, "path": str(self.path), "kind": self.kind, "adapter": self.adapter,
            "checkpoint": str(self.checkpoint) if self.checkpoint else None, "precision": self.precision,
            "model": self.model, "imgsz": list(self.imgsz) if self.imgsz else None, "tta": self.tta,
            "num_classes": len(self.names) if self.names else None, "file_mb": round(self.file_mb, 4),
        }


def open_detector(spec: ModelSpec, threads: int | None = None, conf: float = 0.25, iou: float = 0.45,
                  max_det: int = 300, providers: Sequence[Any] | None = None):
    from edgegrasp.runtime import Detector, ModelError

    try:
        if spec.kind == "peer":
            return open_peer(spec.path, spec.adapter or "yolov8", threads=threads, conf=conf, iou=iou, max_det=max_det,
                             providers=providers, names=spec.names, imgsz=spec.imgsz)
        return Detector(spec.path, threads=threads, conf=conf, iou=iou, max_det=max_det, providers=providers,
                        tta=spec.tta)
    except (ModelError, PeerError) as e:
        raise BenchError(str(e)) from None


def split_precision(path: Path) -> tuple[str, str | None]:
    """'yolo-gs-synth-int8' -> ('yolo-gs-synth', 'int8'); 'best_fp16' -> ('best', 'fp16'); else (stem, None)."""
    m = _PRECISION_SUFFIX.match(path.stem)
    return (m.group("stem"), m.group("precision")) if m else (path.stem, None)


def sibling_onnx(path: Path, precision: str) -> Path | None:
    """An exported file of another precision beside `path` (shipped -fp16 / export_all's _fp16 naming)."""
    stem, _ = split_precision(path)
    for sep in ("-", "_"):
        p = path.with_name(f"{stem}{sep}{precision}.onnx")
        if p.is_file():
            return p
    return None


def export_checkpoint(checkpoint: Path, out: Path, precision: str = "fp32", imgsz: Any = None,
                      calib: str | None = None, calib_images: int = 100, log: Callable[[str], None] | None = None) -> Path:
    """Checkpoint -> ONNX of one precision through edgegrasp.export (a clear BenchError where it is missing)."""
    try:
        from edgegrasp.export import ExportError, export_onnx
    except ImportError as e:
        raise BenchError(
            f"{checkpoint}: a checkpoint must be exported to ONNX first and edgegrasp.export is not usable here "
            f"({e}); install the training extra (pip install 'edgegrasp[train]') or pass an exported .onnx"
        ) from None
    if log:
        log(f"exporting {checkpoint} -> {out.name} ({precision}) ...")
    kwargs: dict[str, Any] = {"imgsz": imgsz}
    if precision == "int8":
        kwargs.update(calib=calib, calib_images=calib_images)
    try:
        return Path(export_onnx(checkpoint, out, precision, **kwargs))
    except ExportError as e:
        raise BenchError(f"{checkpoint}: export to {precision} failed: {e}") from None


def describe(path: Path, label: str | None = None, arg: str | None = None, checkpoint: Path | None = None) -> ModelSpec:
    """ModelSpec of an edgegrasp-contract ONNX file (reads its metadata)."""
    from edgegrasp.runtime import ModelError, read_model_info

    if not path.is_file():
        raise BenchError(f"{path}: no such model file")
    try:
        info = read_model_info(path)
    except ModelError as e:
        raise BenchError(str(e)) from None
    meta = {k: str(v) for k, v in info.extra.items()}
    return ModelSpec(
        arg=arg or str(path), path=path, label=label or path.stem, checkpoint=checkpoint, precision=info.precision,
        model=info.model, names=list(info.names), imgsz=tuple(info.imgsz), metadata=meta,
    )


def describe_peer(spec: str, names: Sequence[str] | None = None, imgsz: Any = None) -> ModelSpec:
    try:
        path, adapter = parse_peer(spec)
    except PeerError as e:
        raise BenchError(str(e)) from None
    if not path.is_file():
        raise BenchError(f"peer {spec!r}: no such model file {path}")
    size = None
    if imgsz is not None:
        size = (int(imgsz), int(imgsz)) if isinstance(imgsz, int) else (int(imgsz[0]), int(imgsz[1]))
    ms = ModelSpec(arg=spec, path=path, label=f"{path.stem} ({adapter})", kind="peer", adapter=adapter,
                   model=path.stem, names=list(names) if names else None, imgsz=size)
    det = open_detector(ms, threads=1)  # checks the layout now, with a clear error
    ms.names, ms.imgsz = list(det.info.names), tuple(det.info.imgsz)
    from edgegrasp.bench.complexity import onnx_stats

    st = onnx_stats(path) or {}
    ms.precision = st.get("precision_guess") or det.info.precision
    return ms


def resolve_models(args: Sequence[str], workdir: Path, imgsz: Any = None, log: Callable[[str], None] | None = None,
                   peer_names: Sequence[str] | None = None, tta: bool = False) -> list[ModelSpec]:
    """The models of `edgegrasp bench`: one ModelSpec per argument (checkpoints exported to FP32 in workdir).

    tta: each edgegrasp model (not the peers) also with the Detector's test-time augmentation, right after
    it, labelled "<label> +tta", so that its cost is measured in the same interleaved rounds."""
    specs: list[ModelSpec] = []
    for a in args:
        if is_peer_spec(a):
            specs.append(describe_peer(a, peer_names, imgsz))
            continue
        p = Path(a)
        if not p.exists():
            raise BenchError(f"{a}: no such model file")
        if p.suffix.lower() in (".pt", ".pth", ".ckpt"):
            out = workdir / f"{p.stem}_fp32.onnx"
            out = _unique(out)
            export_checkpoint(p, out, "fp32", imgsz=imgsz, log=log)
            specs.append(describe(out, label=p.stem, arg=a, checkpoint=p))
        elif p.suffix.lower() == ".onnx":
            specs.append(describe(p, arg=a))
        else:
            raise BenchError(f"{a}: expected an .onnx model, a .pt checkpoint or PATH.onnx:ADAPTER "
                             f"(adapters: yolov8, yolox, yolox-decoded)")
        if tta:
            specs.append(specs[-1].with_tta())
    return unique_labels(specs)


def _unique(p: Path) -> Path:
    i = 1
    out = p
    while out.exists():
        out = p.with_name(f"{p.stem}-{i}{p.suffix}")
        i += 1
    return out


def unique_labels(specs: list[ModelSpec]) -> list[ModelSpec]:
    seen: dict[str, int] = {}
    for s in specs:
        n = seen.get(s.label, 0)
        seen[s.label] = n + 1
        if n:
            s.label = f"{s.label} #{n + 1}"
    return specs


__all__ = [
    "BenchError",
    "ModelSpec",
    "PRECISIONS",
    "describe",
    "describe_peer",
    "export_checkpoint",
    "open_detector",
    "resolve_models",
    "sibling_onnx",
    "split_precision",
]

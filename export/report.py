"""The export report: files written, checks, verification and the benchmark table.

Table columns follow Ultralytics' benchmark: precision, file size (MB),
mAP@0.5:0.95, mAP@0.5, ms/image, FPS.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class ModelFile:
    key: str  # fp32 | fp16 | int8 | int8_trt
    precision: str
    path: str
    size_mb: float
    export_s: float = 0.0
    tensorrt: str = "ok"
    tensorrt_issues: list[dict] = field(default_factory=list)


@dataclass
class Row:
    key: str
    size_mb: float
    map50_95: float | None = None
    map50: float | None = None
    ms: float | None = None
    fps: float | None = None
    note: str = ""


@dataclass
class ExportReport:
    weights: str
    model: str
    imgsz: tuple[int, int]
    dynamic_batch: bool
    opset: int
    exporter: str
    out_dir: str
    files: list[ModelFile] = field(default_factory=list)
    calibration: dict[str, Any] | None = None
    quantization: dict[str, Any] | None = None
    verify: dict[str, Any] | None = None
    rows: list[Row] = field(default_factory=list)
    benchmark: dict[str, Any] | None = None
    #: {key: {"map50_95", "map50"}} on --val
    accuracy: dict[str, Any] | None = None
    #: INT8 vs FP32 mAP drop check (max_map_drop): {"limit_points", "int8": {...}, "ok"}
    accuracy_check: dict[str, Any] | None = None
    trtexec: str | None = None
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def file(self, key: str) -> ModelFile | None:
        return next((f for f in self.files if f.key == key), None)

    @property
    def paths(self) -> dict[str, str]:
        return {f.key: f.path for f in self.files}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["imgsz"] = list(self.imgsz)
        for f in d["files"]:
            f["size_mb"] = round(f["size_mb"], 3)
            f["export_s"] = round(f["export_s"], 2)
        for r in d["rows"]:
            for k in ("size_mb", "map50_95", "map50", "ms", "fps"):
                if r[k] is not None:
                    r[k] = round(r[k], 4 if k.startswith("map") else 2)
        return d

    def table_rows(self) -> list[list[str]]:
        def f(v, fmt):
            return "-" if v is None else format(v, fmt)

        return [
            [r.key, f(r.size_mb, ".2f"), f(r.map50_95, ".4f"), f(r.map50, ".4f"), f(r.ms, ".2f"), f(r.fps, ".1f"), r.note]
            for r in self.rows
        ]

    HEADERS = ("precision", "size (MB)", "mAP@0.5:0.95", "mAP@0.5", "ms/image", "FPS", "note")

    def format_table(self) -> str:
        rows = [list(self.HEADERS)] + self.table_rows()
        widths = [max(len(r[i]) for r in rows) for i in range(len(self.HEADERS))]
        lines = ["  ".join(c.ljust(w) if i in (0, 6) else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
                 for r in rows]
        lines.insert(1, "-" * len(lines[0]))
        return "\n".join(lines)

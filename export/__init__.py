"""Checkpoint -> ONNX FP32 / FP16 / INT8 for the edgegrasp runtime, with checks.

    from edgegrasp.export import export_onnx, export_all
    export_onnx("best.pt", "out/best_fp32.onnx")                       # one precision
    report = export_all("best.pt", "out", precisions=("fp32", "fp16", "int8"), calib="data.yaml:train")
    print(report.format_table())

The CLI is `edgegrasp export` (edgegrasp/cli/export.py).
"""

from edgegrasp.export.calibration import CalibrationSet, calibration_set, list_images
from edgegrasp.export.errors import ExportError, VerificationError
from edgegrasp.export.exporter import (
    DEFAULT_OPSET,
    EXPORTERS,
    check_output_dir,
    export_all,
    export_fp16,
    export_fp32,
    export_int8,
    export_onnx,
    load_source,
    parse_imgsz,
    save_model,
)
from edgegrasp.export.graph import HeadTail, check_single_file, find_head_tail
from edgegrasp.export.metadata import read_metadata
from edgegrasp.export.quantize import CALIB_METHODS, CalibrationOptions
from edgegrasp.export.report import ExportReport
from edgegrasp.export.tensorrt import check_tensorrt, trtexec_commands

__all__ = [
    "CALIB_METHODS",
    "DEFAULT_OPSET",
    "EXPORTERS",
    "CalibrationOptions",
    "CalibrationSet",
    "ExportError",
    "ExportReport",
    "HeadTail",
    "VerificationError",
    "calibration_set",
    "check_output_dir",
    "check_single_file",
    "check_tensorrt",
    "export_all",
    "export_fp16",
    "export_fp32",
    "export_int8",
    "export_onnx",
    "find_head_tail",
    "list_images",
    "load_source",
    "parse_imgsz",
    "read_metadata",
    "save_model",
    "trtexec_commands",
]

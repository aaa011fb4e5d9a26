#!/usr/bin/env python
"""Export timing variants of one checkpoint, to see what sets the INT8 / FP32 latency ratio on this CPU.

    python scripts/int8_variants.py weights/yolo-gs-synth.pt --out runs/int8-variants
    edgegrasp bench runs/int8-variants/*.onnx --threads 2 --runs 60 --no-memory --no-grasps

writes, each as <variant>_fp32.onnx and <variant>_int8.onnx:

  shipped         what `edgegrasp export` writes: channel shuffles folded, the detection head in float
  shuffles-kept   the GSConv channel shuffles left in the graph (`export_fp32(fold_shuffles=False)`)
  head-int8       the head's stems and branches quantized too (only the prediction convs and decode
                  in float: `CalibrationOptions(float_head=False)`); costs ~4 points of mAP@0.5:0.95
                  on yolo-gs-synth, so this is a bound on speed, not a deployable model
  relu            the same weights built as yolo-gs-relu (`YoloGSConfig.act`), whose ReLUs quantization
                  fuses into the QLinearConv before them: wrong outputs, the cost of a ReLU network
  relu-head-int8  both: the most INT8 could gain here without a different architecture

`edgegrasp bench` then times all of them interleaved in one run; compare each variant's INT8 with its
own FP32. Calibration: `--calib` (default: the shipped sample photos), `--calib-images` of them.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import onnx

from edgegrasp.export.calibration import calibration_set
from edgegrasp.export.exporter import export_fp32, export_int8
from edgegrasp.export.quantize import CalibrationOptions
from edgegrasp.fileio import atomic_path
from edgegrasp.model_zoo.checkpoint import load_checkpoint

SAMPLES = Path(__file__).resolve().parents[1] / "samples" / "tableware" / "images"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--out", required=True)
    ap.add_argument("--imgsz", default=None)
    ap.add_argument("--calib", default=str(SAMPLES))
    ap.add_argument("--calib-images", type=int, default=32)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    calib = calibration_set(args.calib, n=args.calib_images)
    ckpt = load_checkpoint(args.checkpoint)
    as_relu = dataclasses.replace(ckpt, config=dataclasses.replace(ckpt.config, act="relu"))
    variants = {  # name: (fold shuffles, SiLU -> ReLU, INT8 options)
        "shipped": (True, False, CalibrationOptions()),
        "shuffles-kept": (False, False, CalibrationOptions()),
        "head-int8": (True, False, CalibrationOptions(float_head=False)),
        "relu": (True, True, CalibrationOptions()),
        "relu-head-int8": (True, True, CalibrationOptions(float_head=False)),
    }
    for name, (fold, relu, options) in variants.items():
        fp32 = export_fp32(as_relu if relu else ckpt, args.imgsz, fold_shuffles=fold)
        int8 = export_int8(fp32, calib, options=options)["cpu"][0]
        for precision, model in (("fp32", fp32), ("int8", int8)):
            path = out / f"{name}_{precision}.onnx"
            with atomic_path(path) as tmp:
                onnx.save(model, str(tmp))
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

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
  relu            every SiLU (Sigmoid + Mul) of the FP32 graph replaced by a Relu, which quantization
                  fuses into the QLinearConv before it: wrong outputs, the cost of a ReLU network
  relu-head-int8  both: the most INT8 could gain here without a different architecture

`edgegrasp bench` then times all of them interleaved in one run; compare each variant's INT8 with its
own FP32. Calibration: `--calib` (default: the shipped sample photos), `--calib-images` of them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import onnx

from edgegrasp.export.calibration import calibration_set
from edgegrasp.export.exporter import export_fp32, export_int8
from edgegrasp.export.quantize import CalibrationOptions
from edgegrasp.fileio import atomic_path

def silu_to_relu(model: onnx.ModelProto) -> onnx.ModelProto:
    """Replace each x * Sigmoid(x) by Relu(x), in place (timing only: the weights were trained with SiLU)."""
    g = model.graph
    producer = {o: n for n in g.node for o in n.output}
    users: dict[str, int] = {}
    for n in g.node:
        for i in n.input:
            users[i] = users.get(i, 0) + 1
    drop = set()
    for n in g.node:
        if n.op_type != "Mul":
            continue
        for x, s in (n.input, n.input[::-1]):
            sig = producer.get(s)
            if sig is not None and sig.op_type == "Sigmoid" and sig.input[0] == x and users[s] == 1:
                n.op_type, n.input[:] = "Relu", [x]
                drop.add(id(sig))
                break
    keep = [n for n in g.node if id(n) not in drop]
    del g.node[:]
    g.node.extend(keep)
    return model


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
    variants = {  # name: (fold shuffles, SiLU -> ReLU, INT8 options)
        "shipped": (True, False, CalibrationOptions()),
        "shuffles-kept": (False, False, CalibrationOptions()),
        "head-int8": (True, False, CalibrationOptions(float_head=False)),
        "relu": (True, True, CalibrationOptions()),
        "relu-head-int8": (True, True, CalibrationOptions(float_head=False)),
    }
    for name, (fold, relu, options) in variants.items():
        fp32 = export_fp32(args.checkpoint, args.imgsz, fold_shuffles=fold)
        if relu:
            fp32 = silu_to_relu(fp32)
        int8 = export_int8(fp32, calib, options=options)["cpu"][0]
        for precision, model in (("fp32", fp32), ("int8", int8)):
            path = out / f"{name}_{precision}.onnx"
            with atomic_path(path) as tmp:
                onnx.save(model, str(tmp))
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

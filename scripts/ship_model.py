"""Turn a training run's best.pt into the shipped files under weights/ (the recipe MODEL_CARD.md cites).

    python scripts/ship_model.py runs/synth/best.pt --name yolo-gs-synth --data data/synth/data.yaml

writes weights/<name>.pt (training state stripped), weights/<name>_{fp32,fp16,int8,int8_trt}.onnx,
weights/<name>_trtexec.txt and weights/<name>_export.json (the export's verification and accuracy
table: every precision evaluated on the val split with the same evaluator as `edgegrasp eval`).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from edgegrasp.export import export_all
from edgegrasp.fileio import atomic_path
from edgegrasp.model_zoo.checkpoint import load_checkpoint, save_checkpoint, strip_training_state
from edgegrasp.weights import WEIGHTS_DIR


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--name", required=True)
    ap.add_argument("--data", required=True, help="data.yaml: calibration from train, accuracy on val")
    ap.add_argument("--calib-images", type=int, default=300)
    ap.add_argument("--calib-method", default="minmax")
    ap.add_argument("--cpu-weight-bits", type=int, default=7, choices=(7, 8),
                    help="the CPU INT8 file's weight range (edgegrasp export --cpu-weight-bits)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    shipped = WEIGHTS_DIR / f"{args.name}.pt"
    if Path(args.checkpoint).resolve() != shipped.resolve():  # re-exporting the shipped file keeps its bytes
        save_checkpoint(shipped, strip_training_state(load_checkpoint(args.checkpoint)))
    with tempfile.TemporaryDirectory() as tmp:
        report = export_all(
            shipped, tmp, precisions=("fp32", "fp16", "int8"), calib=f"{args.data}:train",
            calib_images=args.calib_images, calib_method=args.calib_method, cpu_weight_bits=args.cpu_weight_bits,
            val=f"{args.data}:val",
            threads=args.threads, log=print,
        )
        for f in Path(tmp).iterdir():
            target = WEIGHTS_DIR / (f.name if f.suffix == ".onnx" else f"{args.name}_{f.name}")
            with atomic_path(target) as t:
                shutil.copyfile(f, t)
            print("wrote", target)
    print(report.format_table())
    print(json.dumps(report.to_dict(), indent=2, default=str)[:4000])


if __name__ == "__main__":
    main()

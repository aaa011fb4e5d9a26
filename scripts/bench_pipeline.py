"""Time the whole robot path on synthetic scenes: the two time targets of the runtime issue.

Each pass sends the same rendered scenes (colour and depth, 416x416 by default) through

- one GraspPipeline (letterbox, INT8 inference on --threads threads, NMS, grasps, pick plan),
  frame after frame: the lowest latency, and
- a StagedPipeline (detection on one thread in a worker process, grasps here): one stream in two
  stages on two cores (--no-staged leaves it out),

- the same frames' grasp stage alone ("grasps only": `GraspPipeline.finish` on the detections one
  pipeline made of each frame, so no inference runs between frames; --no-grasps-only leaves it
  out): what extraction costs with the caches its own, as where the detector runs on a GPU. The
  pipelines' excess over it is what their context costs the grasp code (the inference evicting the
  caches of one pipeline; the staged caller sleeping while it waits for the worker),

the kinds taking turns which goes first. It prints, per pass and kind, frames per second
(frames / wall time) and the median detection's grasp extraction time inside the pipeline
(`FrameResult.grasp_ms_each`: the detector's boxes, each frame new, after inference has had the
caches; refused boxes count, as in the issue's "per detection"), and per shape type the median
and quartiles over all passes, against the targets: a median of at most 1 ms per detection and 62
frames/s or more (for grasps only, frames/s of the grasp stage, not a pipeline's). All kinds give the
same grasps (checked on every frame; a difference is an error).

The machine this runs on is shared: the same code measures up to 1.6x apart within half an hour
(`docs/grasp-notes.md`), so compare figures of one run only and read the passes' spread. With grasps
only in the run, each pipeline's median detection is also given as a ratio to the grasp stage
alone's in the same pass: what the pipeline's context costs the grasp code, less dependent on the
spell than either median.

    .venv/bin/python scripts/bench_pipeline.py --scenes 300 --seed 5000 --cache DIR
    .venv/bin/python scripts/bench_pipeline.py --scenes 50 --passes 1 --no-staged --no-grasps-only --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_grasp import _render  # noqa: E402

TARGET_MEDIAN_MS = 1.0
TARGET_FPS = 62.0


def _quartiles(v: list[float]) -> dict:
    a = np.asarray(v, np.float64)
    return {"n": int(a.size), "p25": round(float(np.percentile(a, 25)), 3), "median": round(float(np.median(a)), 3),
            "p75": round(float(np.percentile(a, 75)), 3)} if a.size else {"n": 0}


def run(args: argparse.Namespace) -> dict:
    from edgegrasp.grasp import CameraIntrinsics
    from edgegrasp.grasp.extract import _shape_for  # the shape type of a class id, as extraction takes it
    from edgegrasp.runtime import Detector, GraspPipeline, StagedPipeline
    from edgegrasp.weights import shipped_model

    model = args.model or str(shipped_model("yolo-gs-relu-synth", "int8"))
    scenes = [_render(s, args.imgsz, args.cache) for s in range(args.seed, args.seed + args.scenes)]
    frames = [(sc.image, sc.depth_mm) for sc in scenes]
    camera = CameraIntrinsics.from_dict(scenes[0].camera.to_dict())
    nms = {"conf": args.conf, "iou": args.iou}
    seq = GraspPipeline(Detector(model, threads=args.threads, **nms), camera=camera)
    seq.warmup()
    staged = StagedPipeline(model, detector_options=nms, camera=camera) if args.staged else None
    kinds = ["sequential"] + (["staged"] if staged else []) + (["grasps_only"] if args.grasps_only else [])
    made: list = []  # one pipeline's detections and detection-stage timings of each frame (grasps only)
    shapes = list(seq.info.shapes)
    passes: list[dict] = []
    by_shape: dict[str, dict[str, list[float]]] = {k: defaultdict(list) for k in kinds}
    try:
        def one(kind: str) -> tuple[float, list, list[str]]:
            t0 = time.perf_counter()
            if kind == "sequential":
                results = [seq.run(c, d, color_order="rgb") for c, d in frames]
                made[:] = [(r.detections, r.timings) for r in results]
            elif kind == "grasps_only":
                results = [seq.finish(c, d, dets, t) for (c, d), (dets, t) in zip(frames, made)]
            else:
                results = list(staged.map(frames, color_order="rgb"))
            return len(frames) / (time.perf_counter() - t0), results, [repr(r.grasps) for r in results]

        for k in kinds:  # warm-up: sessions, kernels, the worker's first frames
            one(k)
        for p in range(args.passes):
            order = kinds if p % 2 == 0 else kinds[::-1]
            got: dict[str, list[str]] = {}
            row: dict = {"pass": p + 1}
            for kind in order:
                fps, results, got[kind] = one(kind)
                each = [t for r in results for t in r.grasp_ms_each]
                for r in results:
                    for c, t in zip(r.detections.class_id, r.grasp_ms_each):
                        by_shape[kind][_shape_for(shapes, int(c)).value].append(t)
                row[kind] = {"fps": round(fps, 1), "median_ms": round(float(np.median(each)), 3) if each else None,
                             "detections": len(each)}
            for kind in kinds[1:]:
                if got[kind] != got["sequential"]:
                    raise RuntimeError(f"pass {p + 1}: the grasps of {kind} differ from those of one pipeline (sequential)")
            alone = row.get("grasps_only", {}).get("median_ms")
            for kind in kinds:
                if kind != "grasps_only" and alone and row[kind]["median_ms"] is not None:
                    row[kind]["median_vs_grasps_only"] = round(row[kind]["median_ms"] / alone, 3)
            passes.append(row)
    finally:
        if staged is not None:
            staged.close()
    shape_rows = {k: {s: _quartiles(v) for s, v in sorted(by_shape[k].items())} for k in kinds}
    for k in kinds:
        shape_rows[k]["all"] = _quartiles([t for v in by_shape[k].values() for t in v])
    return {
        "config": {"model": model, "scenes": args.scenes, "seed": args.seed, "imgsz": args.imgsz, "conf": args.conf,
                   "iou": args.iou, "threads": args.threads, "passes": args.passes, "kinds": kinds},
        "targets": {"median_ms": TARGET_MEDIAN_MS, "fps": TARGET_FPS},
        "passes": passes,
        "shapes": shape_rows,
    }


def print_table(res: dict) -> None:
    kinds = res["config"]["kinds"]
    print("pass  " + "  ".join(f"{k:>10} FPS  median ms" for k in kinds))
    for row in res["passes"]:
        print(f"{row['pass']:>4}  " + "  ".join(f"{row[k]['fps']:>14.1f}  {row[k]['median_ms'] or 0:>9.3f}" for k in kinds))
    for k in kinds:
        where = "with the detections made beforehand" if k == "grasps_only" else "inside the pipeline"
        print(f"{k}: grasp extraction per detection {where}, ms (p25 / median / p75)")
        for s, q in res["shapes"][k].items():
            if q["n"]:
                print(f"  {s:<10} n {q['n']:>5}  {q['p25']:.3f} / {q['median']:.3f} / {q['p75']:.3f}")
    t = res["targets"]
    for k in kinds:
        fps = [row[k]["fps"] for row in res["passes"]]
        med = [row[k]["median_ms"] for row in res["passes"] if row[k]["median_ms"] is not None]
        rate = (f"{sum(f >= t['fps'] for f in fps)} of {len(fps)} passes at {t['fps']:g} frames/s or more "
                f"({min(fps):.1f}-{max(fps):.1f})") if k != "grasps_only" else \
            f"the grasp stage alone at {min(fps):.1f}-{max(fps):.1f} frames/s (not a pipeline's rate)"
        print(f"{k}: {rate}; {sum(m <= t['median_ms'] for m in med)} of {len(med)} with the "
              f"median detection at {t['median_ms']:g} ms or less ({min(med, default=0):.3f}-{max(med, default=0):.3f})")
        ratios = [row[k]["median_vs_grasps_only"] for row in res["passes"] if "median_vs_grasps_only" in row[k]]
        if ratios:
            print(f"  {k}'s median detection over the grasp stage alone's, pass by pass: "
                  + ", ".join(f"{r:.2f}x" for r in ratios))
    c = res["config"]
    print(f"scenes {c['scenes']} from seed {c['seed']} at {c['imgsz']}; {Path(c['model']).name}, conf {c['conf']}, "
          f"IoU {c['iou']}, one pipeline on {c['threads']} threads")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="exported ONNX detector (default: the shipped yolo-gs-relu-synth INT8)")
    ap.add_argument("--scenes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--iou", type=float, default=0.3, help="NMS IoU (0.3: the paper's, and the sessions' figures)")
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime threads of the one pipeline")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--no-staged", dest="staged", action="store_false", help="leave the staged pipeline out")
    ap.add_argument("--no-grasps-only", dest="grasps_only", action="store_false",
                    help="leave out the grasp stage alone on the detections made beforehand")
    ap.add_argument("--cache", default=None, help="cache rendered scenes in this folder")
    ap.add_argument("--json", default=None, help="write the results here ('-' for stdout)")
    args = ap.parse_args(argv)
    if args.scenes < 1 or args.passes < 1 or args.threads < 1:
        ap.error("--scenes, --passes and --threads must be at least 1")
    res = run(args)
    if args.json == "-":
        print(json.dumps(res, indent=1))
    else:
        print_table(res)
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

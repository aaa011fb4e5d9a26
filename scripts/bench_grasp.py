#!/usr/bin/env python
"""Benchmark grasp extraction on synthetic scenes with exact ground truth.

For every dish that is fully visible (inside the image and not occluded by
more than --max-occluded), per shape type:

  px_med / px_p95  grasp-point error: distance to the nearest of grasp_candidates_uv (px)
  mm_med / mm_p95  3-D error of camera_xyz (from the scene's noisy depth) against grasp_xyz (mm)
  yaw_med          yaw error modulo yaw_symmetry_deg (deg; square and polygon only, where the
                   yaw is a property of the outline, not of the chosen point)
  ok               share of dishes with an ok grasp (and with depth: share with 3-D)
  ms_med           extraction time per detection (median wall-clock ms; includes depth; with
                   --repeat N each detection's fastest of N runs)
  ms_first_med     with --repeat N: the median of each detection's first run alone, which finds
                   the caches and branch predictors as the previous detection (another shape,
                   another crop) left them, as in a pipeline; the repeats run warm (with
                   --compare, only the detections where A runs before B)
  cpu_ms_med       the same in process CPU time (less sensitive to other load on the machine)

Also reported: how many dishes cut by the image border are rejected ("cut off"); 95 % intervals
of px_med and px_p95 from a bootstrap over whole scenes (--ci N resamples; a p95 over a few hundred
dishes rests on a dozen of them: held-out square p95 6.32 px came with 4.74 to 7.61), and with
--compare the interval of B's p95 minus A's on the same resampled scenes; and with --quality-levels,
per shape, the ok share and px error if grasps under each quality level were refused
(GraspParams.min_quality).

Timings on a shared machine drift by tens of per cent within minutes, so
compare settings inside one run: --compare JSON times every detection with
--params (A) and with these overrides (B) back to back, which of them first
alternating from one detection to the next (the second finds the crop warm:
before session 16 A always went first, and identical settings measured 0.92x for
B with one run each, 0.97x with --repeat 3), and adds B's accuracy and
the ratio of B's median time to A's; --compare-numpy does the same with B
running the numpy forms of the grasp kernels instead of the numba-compiled
loops (edgegrasp.grasp.kernels).

GraspParams were tuned on seeds 1000-1299 and 5000-5299 (the centroid
network's two settings on 1000, 5000 and 7000; the network itself was trained
on seeds 100000 and up); 3000, 9000 and 11000 (--seed 3000,9000,11000) were
never used to choose a value.

Boxes come from the scene's ground-truth visible boxes, optionally jittered by
up to --jitter px per coordinate to mimic a detector, or from a detector with
--model MODEL.onnx (detections matched to the truth by IoU >= 0.5; unmatched
truth counts as a miss of the detector, not of grasp extraction, and is left out). Each box goes
with its class name (`extract_grasp(..., class_name=)`, for a box refiner with a class input): the
truth's with truth boxes, the detector's with --model.

    .venv/bin/python scripts/bench_grasp.py --scenes 300 --jitter 2
    .venv/bin/python scripts/bench_grasp.py --scenes 300 --json results.json
    .venv/bin/python scripts/bench_grasp.py --scenes 300 --repeat 3 --compare '{"work_px": 0}'
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections import defaultdict

import cv2
import numpy as np

from edgegrasp.grasp import CUT_OFF_REASON, CameraIntrinsics, GraspParams, extract_grasp
from edgegrasp.datasets.dataset import box_iou
from edgegrasp.grasp import kernels
from edgegrasp.grasp.extract import touches_border
from edgegrasp.results import ShapeType

TARGETS = {"px_med": 2.0, "px_p95": 6.0, "mm_med": 4.0, "yaw_med": 3.0, "ms_med": 1.0}


def _render(seed: int, imgsz: int, cache: str | None = None):
    """render_scene(seed), optionally cached as a pickle in `cache` (rendering dominates tuning runs)."""
    path = None
    if cache:
        import os
        import pickle

        os.makedirs(cache, exist_ok=True)
        path = os.path.join(cache, f"scene_{imgsz}_{seed}.pkl")
        if os.path.exists(path):
            with open(path, "rb") as fh:
                return pickle.load(fh)
    try:
        from edgegrasp.synth import render_scene
    except ImportError as e:  # pragma: no cover - the synth package is written in parallel
        sys.exit(f"edgegrasp.synth.render_scene is not available yet: {e}")
    sc = render_scene(seed, imgsz=imgsz)
    if path:
        import pickle

        from edgegrasp.fileio import atomic_write_bytes

        atomic_write_bytes(path, pickle.dumps(sc))  # two runs may share a cache: no half-written pickles
    return sc


class ModelBoxes:
    """Hook for detector boxes: --model MODEL.onnx runs edgegrasp.runtime's Detector (imported lazily)."""

    def __init__(self, path: str, vote_iou: float | None = None, tta: bool = False) -> None:
        try:
            from edgegrasp.runtime.detector import Detector
        except ImportError as e:
            sys.exit(f"--model needs edgegrasp.runtime.detector: {e}")
        self.det = Detector(path, tta=tta, **({} if vote_iou is None else {"vote_iou": vote_iou}))

    def boxes_for(self, image_rgb: np.ndarray, truth_boxes: list[np.ndarray]) -> tuple[list, list]:
        """One detector box per truth box (greedy IoU >= 0.5 matching), None where missed; and the
        detector's class name of each."""
        dets = self.det.detect(image_rgb, color="rgb")
        used: set[int] = set()
        out: list[np.ndarray | None] = []
        names: list[str | None] = []
        for tb in truth_boxes:
            best, bi = 0.5, None
            for k in range(len(dets)):
                if k in used:
                    continue
                v = float(box_iou(tb, dets.xyxy[k])[0, 0])
                if v >= best:
                    best, bi = v, k
            if bi is None:
                out.append(None)
                names.append(None)
            else:
                used.add(bi)
                out.append(dets.xyxy[bi].astype(np.float64))
                names.append(dets.class_name(bi))
        return out, names


def _seed_starts(spec: "str | int") -> list[int]:
    """--seed: one start or several comma-separated starts."""
    try:
        out = [int(x) for x in str(spec).split(",") if x.strip()]
    except ValueError:
        sys.exit(f"--seed {spec!r}: expected an integer or comma-separated integers")
    if not out:
        sys.exit("--seed: no seed given")
    return out


def _touches_border(box, shape, params: GraspParams) -> bool:
    return touches_border(box, shape[:2], params.border_margin_px)


def _px_error(obj, g) -> float:
    """Distance (px) from grasp g to the nearest of the object's valid grasp points."""
    c = np.asarray(obj.grasp_candidates_uv, np.float64).reshape(-1, 2)
    return float(np.min(np.hypot(c[:, 0] - g.u, c[:, 1] - g.v)))


def _yaw_err(a: float, b: float, sym: float) -> float:
    d = (a - b + sym / 2.0) % sym - sym / 2.0
    return abs(d)


class _NumpyKernels:
    """Within the block, the grasp kernels are their numpy forms."""

    def __enter__(self):
        self.saved = {n: getattr(kernels, n) for n in kernels.NAMES}
        for n in kernels.NAMES:
            setattr(kernels, n, getattr(kernels, f"{n}_np"))

    def __exit__(self, *exc):
        for n, f in self.saved.items():
            setattr(kernels, n, f)


def _variant_b(args: argparse.Namespace, params: GraspParams):
    """(params, context manager factory) of the compared setting B, or None."""
    if args.compare and args.compare_numpy:
        sys.exit("--compare and --compare-numpy: choose one")
    if args.compare:
        return params.replace(**json.loads(args.compare)), contextlib.nullcontext
    if args.compare_numpy:
        return params, _NumpyKernels
    return None


def _run_b(variant, sc, box, shape, cam, cname):
    """Setting B's grasp for one detection and its time (ms)."""
    with variant[1]():
        t0 = time.perf_counter()
        g = extract_grasp(sc.image, box, shape, depth=sc.depth_mm, camera=cam, params=variant[0], class_name=cname)
        return g, (time.perf_counter() - t0) * 1000.0


def run(args: argparse.Namespace) -> dict:
    if args.cv_threads is not None and args.cv_threads >= 0:
        cv2.setNumThreads(args.cv_threads)
    params = GraspParams.from_dict(json.loads(args.params)) if args.params else GraspParams()
    variant = _variant_b(args, params)
    seeds = _seed_starts(args.seed)
    ordered = sorted(seeds)
    if any(b - a < args.scenes for a, b in zip(ordered, ordered[1:])):
        sys.exit(f"--seed {args.seed}: ranges of {args.scenes} scenes overlap (a scene would count twice)")
    rng = np.random.default_rng(seeds[0] + 12345)
    if args.tta and not args.model:
        sys.exit("--tta needs --model (it is the detector's test-time augmentation)")
    model = ModelBoxes(args.model, args.vote_iou, args.tta) if args.model else None
    stats: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    cut = {"n": 0, "rejected": 0, "touching": 0, "touching_rejected": 0}
    failures: list[dict] = []
    scene_ids = [start + i for start in seeds for i in range(args.scenes)]
    timed = 0  # detections timed so far (with --compare, odd ones run B first)
    for s in scene_ids:
        sc = _render(s, args.imgsz, args.cache)
        cam = CameraIntrinsics.from_dict(sc.camera.to_dict())
        objs = sc.objects
        tboxes = [np.asarray(o.bbox, np.float64) for o in objs]
        boxes, names = model.boxes_for(sc.image, tboxes) if model else ([b.copy() for b in tboxes], [o.name for o in objs])
        for oi, (o, box, cname) in enumerate(zip(objs, boxes, names)):
            if box is None:
                continue
            if model is None and args.jitter > 0:
                box = box + rng.uniform(-args.jitter, args.jitter, 4)
            if args.shapes and o.shape not in args.shapes.split(","):
                continue
            if not o.fully_visible:
                cut["n"] += 1
                g = extract_grasp(sc.image, box, o.shape, depth=sc.depth_mm, camera=cam, params=params, class_name=cname)
                cut["rejected"] += int((not g.ok) and g.reason == CUT_OFF_REASON)
                continue
            if o.occluded_fraction > args.max_occluded:
                continue
            if _touches_border(box, sc.image.shape, params):
                # inside the image but touching its border: refused by design (GraspParams.reject_cut_off)
                g = extract_grasp(sc.image, box, o.shape, params=params, class_name=cname)
                cut["touching"] += 1
                cut["touching_rejected"] += int((not g.ok) and g.reason == CUT_OFF_REASON)
                continue
            dt = dc = db = float("inf")
            first = None
            gb = None
            # With B, A and B run back to back so both see the same machine, and which goes first alternates
            # from one detection to the next: the second run finds the crop, the image rows and the code
            # warm (identical settings measured 0.92x for the second with one run each, 0.97x with 3).
            b_first = variant is not None and timed % 2 == 1
            timed += 1
            for _ in range(max(1, args.repeat)):  # the fastest of --repeat runs: less sensitive to other load
                if b_first:
                    gb, ms_b = _run_b(variant, sc, box, o.shape, cam, cname)
                    db = min(db, ms_b)
                t0, c0 = time.perf_counter(), time.process_time()
                g = extract_grasp(sc.image, box, o.shape, depth=sc.depth_mm, camera=cam, params=params, class_name=cname)
                ms = (time.perf_counter() - t0) * 1000.0
                dc = min(dc, (time.process_time() - c0) * 1000.0)
                dt = min(dt, ms)
                if first is None and not b_first:  # with B first, A's first run would find everything warm
                    first = ms
                if variant is not None and not b_first:
                    gb, ms_b = _run_b(variant, sc, box, o.shape, cam, cname)
                    db = min(db, ms_b)
            st = stats[o.shape]
            st["ms"].append(dt)
            if first is not None:
                st["ms_first"].append(first)
            st["cpu_ms"].append(dc)
            st["ok"].append(g.ok)
            if gb is not None:
                st["ms_b"].append(db)
                if gb.ok:
                    st["px_b"].append(_px_error(o, gb))
                    st["px_b_scene"].append(s)
            if not g.ok:
                failures.append({"scene": s, "obj": oi, "name": o.name, "reason": g.reason})
                continue
            e = _px_error(o, g)
            st["px"].append(e)
            st["px_scene"].append(s)
            st["quality"].append(-1.0 if g.quality is None else g.quality)
            if e > args.show_over:
                failures.append({"scene": s, "obj": oi, "name": o.name, "px": round(e, 2), "note": g.reason})
            st["has3d"].append(g.camera_xyz is not None)
            if g.camera_xyz is not None:
                st["mm"].append(1000.0 * float(np.linalg.norm(np.subtract(g.camera_xyz, o.grasp_xyz))))
            if o.shape in ("square", "polygon"):
                st["yaw"].append(_yaw_err(g.yaw_deg, o.yaw_deg, o.yaw_symmetry_deg))

    def q(v: list, p: float) -> float | None:
        return round(float(np.percentile(v, p)), 3) if len(v) else None

    rows = {}
    allst: dict[str, list] = defaultdict(list)
    for shape in [t.value for t in ShapeType]:
        st = stats.get(shape)
        if not st:
            continue
        for k, v in st.items():
            allst[k].extend(v)
        rows[shape] = _row(st, q)
    rows["all"] = _row(allst, q)
    if args.ci > 0:
        shape_stats = {shape: (allst if shape == "all" else stats[shape]) for shape in rows}
        for shape, ci in _bootstrap_intervals(shape_stats, scene_ids, args.ci, seeds[0]).items():
            rows[shape].update(ci)
    levels = {}
    for level in _levels(args.quality_levels):
        # What GraspParams(min_quality=level) would give: the same fits, those below it refused.
        levels[f"{level:g}"] = {}
        for shape, st in list((s_, stats[s_]) for s_ in rows if s_ != "all") + [("all", allst)]:
            keep = [e for e, qv in zip(st["px"], st["quality"]) if qv >= level]
            levels[f"{level:g}"][shape] = {
                "n": len(st["ok"]), "ok": round(len(keep) / len(st["ok"]), 4) if st["ok"] else None,
                "px_med": q(keep, 50), "px_p95": q(keep, 95),
            }
    return {
        "config": {
            "scenes": args.scenes, "seed": seeds[0] if len(seeds) == 1 else seeds, "imgsz": args.imgsz, "jitter": args.jitter,
            "model": args.model, "vote_iou": args.vote_iou, "tta": args.tta, "max_occluded": args.max_occluded, "cv_threads": cv2.getNumThreads(),
            "repeat": args.repeat, "ci_resamples": args.ci, "kernels": "numba" if kernels.COMPILED else "numpy",
            "params": args.params, "compare": args.compare or ("numpy kernels" if args.compare_numpy else None),
        },
        "targets": TARGETS,
        "rows": rows,
        "cut_off": dict(cut),
        "failures": failures[: args.max_failures],
        **({"quality_levels": levels} if levels else {}),
    }


def _bootstrap_intervals(shape_stats: dict, scene_ids: list[int], resamples: int, seed: int) -> dict:
    """95 % intervals of the px median and p95 per shape, resampling whole scenes with replacement (the
    dishes of one scene share its table, light and clutter, so they are not independent draws). With
    --compare also the interval of B's p95 minus A's on the same resampled scenes: whether B is really
    better. Percentiles of the resamples are nearest-rank (the first value whose cumulative weight
    reaches the share), close to np.percentile's interpolation at these sample sizes."""
    index = {s: i for i, s in enumerate(scene_ids)}
    rng = np.random.default_rng(seed + 54321)
    weights = np.stack([np.bincount(rng.integers(0, len(scene_ids), len(scene_ids)), minlength=len(scene_ids))
                        for _ in range(resamples)])  # [R, scenes]: how often each scene is drawn

    def resampled(values: list, scenes: list, p: float) -> np.ndarray | None:
        if not values:
            return None
        order = np.argsort(values)
        v = np.asarray(values, np.float64)[order]
        w = weights[:, np.asarray([index[s] for s in scenes])[order]]  # [R, dishes]
        c = np.cumsum(w, axis=1)
        k = np.minimum((c < (p / 100.0) * c[:, -1:]).sum(axis=1), len(v) - 1)
        out = v[k]
        out[c[:, -1] == 0] = np.nan  # a resample without any of these dishes
        return out

    def interval(x: np.ndarray | None) -> list | None:
        if x is None or np.all(np.isnan(x)):
            return None
        lo, hi = np.nanpercentile(x, [2.5, 97.5])
        return [round(float(lo), 3), round(float(hi), 3)]

    out = {}
    for shape, st in shape_stats.items():
        p95 = resampled(st["px"], st["px_scene"], 95)
        ci = {"px_med_ci": interval(resampled(st["px"], st["px_scene"], 50)), "px_p95_ci": interval(p95)}
        if st.get("ms_b"):
            p95_b = resampled(st["px_b"], st["px_b_scene"], 95)
            ci["px_p95_b_minus_a_ci"] = interval(None if p95 is None or p95_b is None else p95_b - p95)
        out[shape] = ci
    return out


def _levels(spec: str | None) -> list[float]:
    if not spec:
        return []
    try:
        out = [float(v) for v in spec.split(",")]
    except ValueError:
        sys.exit(f"--quality-levels {spec}: expected comma-separated numbers in 0..1")
    if not all(0.0 <= v <= 1.0 for v in out):
        sys.exit(f"--quality-levels {spec}: expected comma-separated numbers in 0..1")
    return out


def _row(st: dict, q) -> dict:
    n = len(st["ok"])
    return {
        "n": n,
        "ok": round(float(np.mean(st["ok"])), 4) if n else None,
        "ok_3d": round(float(np.mean(st["has3d"])), 4) if st["has3d"] else None,
        "px_med": q(st["px"], 50),
        "px_p95": q(st["px"], 95),
        "mm_med": q(st["mm"], 50),
        "mm_p95": q(st["mm"], 95),
        "yaw_med": q(st["yaw"], 50),
        "yaw_p95": q(st["yaw"], 95),
        "ms_med": q(st["ms"], 50),
        "ms_first_med": q(st["ms_first"], 50),
        "cpu_ms_med": q(st["cpu_ms"], 50),
        **({
            "px_med_b": q(st["px_b"], 50), "px_p95_b": q(st["px_b"], 95), "ms_med_b": q(st["ms_b"], 50),
            "ms_ratio": round(float(np.median(st["ms_b"]) / np.median(st["ms"])), 3),
        } if st.get("ms_b") else {}),
    }


def print_table(res: dict) -> None:
    cols = ["n", "ok", "ok_3d", "px_med", "px_p95", "mm_med", "mm_p95", "yaw_med", "yaw_p95", "ms_med", "cpu_ms_med"]
    if res["config"].get("repeat", 1) > 1:
        cols.insert(cols.index("ms_med") + 1, "ms_first_med")
    if "ms_ratio" in res["rows"].get("all", {}):
        cols += ["px_med_b", "px_p95_b", "ms_med_b", "ms_ratio"]
    width = {c: max(9, len(c) + 2) for c in cols}
    print(f"{'shape':<10}" + "".join(f"{c:>{width[c]}}" for c in cols))
    for shape, r in res["rows"].items():
        cells = []
        for c in cols:
            v = r[c]
            w = width[c]
            cells.append(f"{'-':>{w}}" if v is None else (f"{v:>{w}d}" if isinstance(v, int) else f"{v:>{w}.3g}"))
        print(f"{shape:<10}" + "".join(cells))
    t = res["targets"]
    print("targets: " + ", ".join(f"{k} <= {v}" for k, v in t.items()))
    c = res["cut_off"]
    print(f"cut by the border: {c['rejected']}/{c['n']} rejected as '{CUT_OFF_REASON}'; "
          f"inside but touching it: {c['touching_rejected']}/{c['touching']} rejected (by design, not counted above)")
    cfg = res["config"]
    vote = f" (box voting IoU {cfg['vote_iou']:g})" if cfg["model"] and cfg.get("vote_iou") is not None else ""
    vote += " (test-time augmentation)" if cfg.get("tta") else ""
    print(f"boxes: {'model ' + cfg['model'] + vote if cfg['model'] else 'truth, jitter +-%g px' % cfg['jitter']}; "
          + (f"scenes {cfg['scenes']} from seed {cfg['seed']}" if isinstance(cfg["seed"], int)
             else f"scenes {cfg['scenes']} from each of seeds {', '.join(map(str, cfg['seed']))}")
          + f"; OpenCV threads {cfg['cv_threads']}"
          + (f"; times: fastest of {cfg['repeat']} runs" if cfg.get("repeat", 1) > 1 else "")
          + f"; grasp kernels: {cfg['kernels']}"
          + (f"; B = {cfg['compare']} (ms_ratio = B / A, interleaved)" if cfg.get("compare") else ""))
    if cfg.get("ci_resamples"):
        print(f"95 % intervals over scenes (bootstrap, {cfg['ci_resamples']} resamples of whole scenes): px_med, px_p95"
              + (", B's px_p95 - A's on the same scenes" if "ms_ratio" in res["rows"].get("all", {}) else ""))
        for shape, r in res["rows"].items():
            line = f"  {shape:<10} {_span(r.get('px_med_ci'))}, {_span(r.get('px_p95_ci'))}"
            if "px_p95_b_minus_a_ci" in r:
                d = r["px_p95_b_minus_a_ci"]
                line += ", " + ("-" if d is None else f"{d[0]:+.2f} to {d[1]:+.2f}")
            print(line)
    for level, rows in res.get("quality_levels", {}).items():
        print(f"refusing grasps of quality under {level} (GraspParams.min_quality): "
              + "; ".join(f"{shape} ok {r['ok']:.3f} px {_g(r['px_med'])} / {_g(r['px_p95'])}" for shape, r in rows.items()))


def _g(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def _span(ci: list | None) -> str:
    return "-" if ci is None else f"{ci[0]:.3g} to {ci[1]:.3g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--seed", default="1000",
                    help="first scene seed, or several comma-separated (each starts a range of --scenes scenes, "
                    "pooled: e.g. the held-out ranges 3000,9000,11000)")
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--jitter", type=float, default=0.0, help="uniform box jitter per coordinate, px")
    ap.add_argument("--model", default=None, help="ONNX detector for the boxes instead of the truth")
    ap.add_argument("--vote-iou", type=float, default=None,
                    help="with --model: the detector's box voting IoU (default the runtime's; 0 = plain NMS boxes)")
    ap.add_argument("--tta", action="store_true",
                    help="with --model: the detector's test-time augmentation (Detector(tta=True): a mirrored second pass, boxes fused)")
    ap.add_argument("--max-occluded", type=float, default=0.0, help="largest occluded_fraction counted as visible")
    ap.add_argument("--params", default=None, help="GraspParams overrides as JSON")
    ap.add_argument("--cv-threads", type=int, default=1,
                    help="cv2.setNumThreads for the run (1: small crops gain nothing from threads, and the "
                    "robot shares its cores with the detector); -1 leaves OpenCV's default")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time each extraction this many times and keep the fastest (1: a single run, as the "
                    "runtime does; more: timings less disturbed by other load)")
    ap.add_argument("--compare", default=None, metavar="JSON",
                    help="also time GraspParams overrides B, interleaved with A, and report B's accuracy and time ratio")
    ap.add_argument("--compare-numpy", action="store_true",
                    help="B = the numpy forms of the grasp kernels instead of the numba-compiled loops")
    ap.add_argument("--cache", default=None, help="cache rendered scenes in this folder (for repeated tuning runs)")
    ap.add_argument("--shapes", default=None, help="comma-separated shape types to evaluate (default all)")
    ap.add_argument("--json", default=None, help="write the results here ('-' for stdout)")
    ap.add_argument("--show-over", type=float, default=6.0, help="list grasps with a larger px error")
    ap.add_argument("--max-failures", type=int, default=40)
    ap.add_argument("--failures", action="store_true", help="print the failures list")
    ap.add_argument("--ci", type=int, default=1000, metavar="N",
                    help="bootstrap resamples of whole scenes for 95 %% intervals of px_med and px_p95 (and of B - A "
                    "with --compare); 0 = none. A p95 over a few hundred dishes rests on a dozen of them")
    ap.add_argument("--quality-levels", default=None, metavar="Q1,Q2",
                    help="also report, per shape, the ok share and px error if grasps of quality (Grasp.quality) "
                    "under each level were refused (GraspParams.min_quality), from the same fits")
    args = ap.parse_args(argv)
    res = run(args)
    if args.json == "-":
        print(json.dumps(res, indent=2))
        return 0
    print_table(res)
    if args.failures:
        for f in res["failures"]:
            print("  ", f)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Latency, load time, size and peak memory of several models, compared fairly.

How the numbers are taken (`run_benchmark`):

- every model is opened once per thread count with the runtime's session
  options (intra-op threads as asked, ``session.force_spinning_stop=1`` so
  idle workers do not spin and steal the cores from whatever runs next);
- frames are real scenes (`edgegrasp.bench.frames`), preprocessed once per
  model for the inference-only timing;
- ``warmup`` rounds, then ``runs`` timed rounds. Each round visits every
  (model, threads) unit twice: first every unit's bare ``session.run`` on a
  prepared input ("inference"), then every unit's whole `GraspPipeline.run`
  on the same frame ("pipeline": preprocess, inference, NMS, grasp
  extraction and pick planning). Units are interleaved round-robin and the
  starting unit rotates each round, so drift of the machine (another
  process, thermal state) hits every unit alike, none always runs first, and
  every run follows another unit's run (idle workers asleep, as on a robot
  between frames);
- per unit: p50 / p95 / mean / min / std in ms, FPS = 1000 / p50, and a 95 %
  confidence interval of the median (order statistics), so a reader can see
  whether a difference is real; ratios are against the first model at the same
  thread count;
- load time and peak memory come from `edgegrasp.bench.probe`: each unit in
  a fresh subprocess, before the timed runs (see that module for how peak RSS
  is read).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from edgegrasp.bench.env import environment
from edgegrasp.bench.frames import BenchFrame, bench_frames, save_frames
from edgegrasp.bench.models import BenchError, ModelSpec, open_detector

Log = Callable[[str], None]

#: The pipeline's operating point in the benchmark: the paper's conf 0.5 / NMS IoU 0.3 (what the robot runs).
PIPELINE_CONF, PIPELINE_IOU = 0.5, 0.3
STAGES = ("preprocess_ms", "inference_ms", "nms_ms", "grasp_ms")


def _nolog(msg: str) -> None:
    pass


def parse_threads(value: str | Sequence[int] | int | None, default: Sequence[int] = (2,)) -> list[int]:
    """"1,2" -> [1, 2] (positive ints, order kept, duplicates dropped)."""
    if value is None or value == "":
        return list(default)
    if isinstance(value, int):
        items = [value]
    elif isinstance(value, str):
        try:
            items = [int(v) for v in value.replace(" ", "").split(",") if v]
        except ValueError:
            raise BenchError(f"--threads {value!r}: expected a comma list of positive integers, e.g. 1,2") from None
    else:
        items = [int(v) for v in value]
    if not items or any(t < 1 for t in items):
        raise BenchError(f"--threads {value!r}: expected a comma list of positive integers, e.g. 1,2")
    return list(dict.fromkeys(items))


def summarize(ms: Sequence[float]) -> dict:
    """p50 / p95 / mean / min / max / std (ms), FPS from the median, and a 95 % CI of the median."""
    a = np.sort(np.asarray(ms, np.float64))
    n = len(a)
    if n == 0:
        return {"runs": 0, "p50_ms": None, "p95_ms": None, "mean_ms": None, "min_ms": None, "max_ms": None,
                "std_ms": None, "fps": None, "p50_ci95_ms": [None, None]}
    p50 = float(np.percentile(a, 50))
    # distribution-free CI of the median: order statistics n/2 -+ 1.96 sqrt(n)/2
    half = 1.96 * math.sqrt(n) / 2
    lo = a[max(0, int(math.floor(n / 2 - half)))]
    hi = a[min(n - 1, int(math.ceil(n / 2 + half)))]
    return {
        "runs": n,
        "p50_ms": round(p50, 4),
        "p95_ms": round(float(np.percentile(a, 95)), 4),
        "mean_ms": round(float(a.mean()), 4),
        "min_ms": round(float(a[0]), 4),
        "max_ms": round(float(a[-1]), 4),
        "std_ms": round(float(a.std()), 4),
        "fps": round(1000.0 / p50, 3) if p50 > 0 else None,
        "p50_ci95_ms": [round(float(lo), 4), round(float(hi), 4)],
    }


def input_tensor(det: Any, bgr: np.ndarray) -> np.ndarray:
    """The model's input batch [1, 3, H, W] for one BGR frame, preprocessed as its detector does."""
    from edgegrasp.bench.peers import PeerDetector
    from edgegrasp.runtime.preprocess import preprocess

    info = det.info
    if isinstance(det, PeerDetector):
        x = det.prepare(bgr, "bgr")[0][None]
    else:
        pp = info.preprocess
        x, _ = preprocess(bgr, info.imgsz, "bgr", pp.letterbox_pad, pp.scale, pp.channel_order)
    return np.ascontiguousarray(x.astype(np.float16 if info.input_dtype == "float16" else np.float32, copy=False))


@dataclass
class Unit:
    """One model at one thread count, with its sessions and measurements."""

    spec: ModelSpec
    threads: int
    det: Any = None
    pipeline: Any = None
    inputs: list[np.ndarray] = field(default_factory=list)
    load_ms: float = 0.0
    inference: list[float] = field(default_factory=list)
    total: list[float] = field(default_factory=list)
    stages: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in STAGES})
    detections: list[int] = field(default_factory=list)
    grasps_ok: list[int] = field(default_factory=list)
    grasp_each: list[float] = field(default_factory=list)  # every timed detection's extraction ms
    memory: dict | None = None
    mirrored: list = field(default_factory=list)  # the inputs mirrored left to right (tta)

    @property
    def key(self) -> str:
        return f"{self.spec.label} @ {self.threads}t"

    def run_inference(self, i: int) -> float:
        """One frame's session.run; with the detector's tta, its mirrored input's too (the two runs it makes)."""
        info = self.det.info
        j = i % len(self.inputs)
        xs = [self.inputs[j]] + ([self.mirrored[j]] if self.mirrored else [])
        t = time.perf_counter()
        for x in xs:
            self.det.session.run([info.output_name], {info.input_name: x})
        return (time.perf_counter() - t) * 1e3

    def run_pipeline(self, frame: BenchFrame) -> tuple[float, Any]:
        t = time.perf_counter()
        res = self.pipeline.run(frame.bgr, frame.depth)
        return (time.perf_counter() - t) * 1e3, res


@dataclass
class BenchResult:
    environment: dict
    settings: dict
    models: list[dict]
    results: list[dict]
    schedule: list[str] = field(default_factory=list)  # unit keys in the order the timed runs executed

    def to_dict(self, schedule: bool = False) -> dict:
        d = {"environment": self.environment, "settings": self.settings, "models": self.models,
             "results": self.results}
        if schedule:
            d["schedule"] = list(self.schedule)
        return d

    def result(self, label: str, threads: int) -> dict:
        for r in self.results:
            if r["model"] == label and r["threads"] == threads:
                return r
        raise KeyError(f"no result for {label!r} at {threads} threads")

    def table_rows(self) -> list[list[str]]:
        rows = []
        for r in self.results:
            inf, pipe, mem = r["inference"], r["pipeline"], r.get("memory") or {}
            ratio = r.get("ratios") or {}
            rows.append([
                r["model"], r["precision"], str(r["threads"]), f"{r['file_mb']:.2f}", _fmt(r.get("load_ms"), 1),
                _fmt(mem.get("peak_delta_mb"), 1), _fmt(inf["p50_ms"], 2), _fmt(inf["p95_ms"], 2), _fmt(inf["fps"], 1),
                _fmt(pipe["p50_ms"], 2), _fmt(pipe["p95_ms"], 2), _fmt(pipe["fps"], 1),
                _fmt(pipe.get("grasp_ms_per_detection"), 3), _fmt(pipe.get("grasp_ms_p50_per_detection"), 3),
                _fmt(ratio.get("inference_p50"), 2, "x"), _fmt(ratio.get("pipeline_p50"), 2, "x"),
            ])
        return rows

    HEADERS = ["model", "precision", "threads", "MB", "load ms", "peak MB", "inf p50", "inf p95", "inf FPS",
               "pipe p50", "pipe p95", "pipe FPS", "grasp / det", "grasp p50", "inf / first", "pipe / first"]


def _per_detection(stage_ms: list[float], detections: list[int]) -> float | None:
    """The stage's time over all timed frames divided by their detections: the mean cost of a
    detection inside the pipeline, after inference has had the caches (refused ones, e.g. cut off by
    the border, count too: they are part of the stage's work)."""
    n = sum(detections)
    return round(float(sum(stage_ms)) / n, 4) if n else None


def _fmt(v: Any, nd: int = 2, suffix: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}{suffix}"


def round_robin(n_units: int, rounds: int, rotate: bool = True) -> list[list[int]]:
    """The unit order of each round: 0..n-1, starting one later each round when rotate."""
    return [[(r + i) % n_units if rotate else i for i in range(n_units)] for r in range(rounds)]


def probe_memory(spec: ModelSpec, threads: int, frames_npz: Path, runs: int = 5, timeout: float = 300.0,
                 conf: float = PIPELINE_CONF, iou: float = PIPELINE_IOU) -> dict:
    """Run `edgegrasp.bench.probe` for one unit in a fresh interpreter; its JSON (or {"error": ...})."""
    cfg = {"path": str(spec.path), "label": spec.label, "kind": spec.kind, "adapter": spec.adapter,
           "names": spec.names if spec.kind == "peer" else None,
           "imgsz": list(spec.imgsz) if spec.kind == "peer" and spec.imgsz else None,
           "threads": threads, "frames": str(frames_npz), "runs": runs, "conf": conf, "iou": iou, "tta": spec.tta}
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
        json.dump(cfg, fh)
        cfg_path = fh.name
    try:
        env = dict(os.environ)
        env.setdefault("OMP_NUM_THREADS", str(threads))
        proc = subprocess.run([sys.executable, "-m", "edgegrasp.bench.probe", cfg_path], capture_output=True,
                              text=True, timeout=timeout, env=env)
        lines = [ln for ln in proc.stdout.strip().splitlines() if ln.startswith("{")]
        if not lines:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            return {"error": f"probe exited {proc.returncode}: {tail[0][:300]}"}
        return json.loads(lines[-1])
    except subprocess.TimeoutExpired:
        return {"error": f"probe timed out after {timeout:.0f} s"}
    finally:
        os.unlink(cfg_path)


def run_benchmark(
    specs: Sequence[ModelSpec],
    threads: Sequence[int] = (2,),
    runs: int = 100,
    warmup: int = 10,
    frames: Sequence[BenchFrame] | None = None,
    frames_desc: str | None = None,
    n_frames: int = 8,
    frame_size: int | None = None,
    memory: bool = True,
    memory_runs: int = 5,
    pipeline: bool = True,
    rotate: bool = True,
    conf: float = PIPELINE_CONF,
    iou: float = PIPELINE_IOU,
    providers: Sequence[Any] | None = None,
    log: Log = _nolog,
) -> BenchResult:
    """Benchmark every (model, threads) unit on the same frames; see the module docstring for the method."""
    from edgegrasp.runtime import GraspPipeline

    if not specs:
        raise BenchError("no models to benchmark")
    if runs < 1 or warmup < 0:
        raise BenchError(f"runs must be >= 1 and warmup >= 0, got runs={runs}, warmup={warmup}")
    threads = parse_threads(list(threads))
    if frames is None:
        size = frame_size or max((s.imgsz[1] if s.imgsz else 416) for s in specs)
        frames, frames_desc = bench_frames(n_frames, size)
    frames = list(frames)
    if not frames:
        raise BenchError("no frames to benchmark on")
    frames_desc = frames_desc or f"{len(frames)} frames"
    env = environment(threads, [p if isinstance(p, str) else p[0] for p in providers] if providers else None)

    units: list[Unit] = []
    for spec in specs:
        for t in threads:
            u = Unit(spec, t)
            t0 = time.perf_counter()
            u.det = open_detector(spec, threads=t, conf=conf, iou=iou, providers=providers)
            u.load_ms = (time.perf_counter() - t0) * 1e3
            u.pipeline = GraspPipeline(u.det, camera=frames[0].camera, grasps=pipeline)
            u.inputs = [input_tensor(u.det, f.bgr) for f in frames]
            u.mirrored = [np.ascontiguousarray(x[..., ::-1]) for x in u.inputs] if u.det.tta else []
            units.append(u)

    if memory:
        with tempfile.TemporaryDirectory(prefix="edgegrasp-bench-") as tmp:
            npz = save_frames(frames, Path(tmp) / "frames.npz")
            for u in units:
                log(f"memory / load probe: {u.key} (fresh process) ...")
                u.memory = probe_memory(u.spec, u.threads, npz, runs=memory_runs, conf=conf, iou=iou)

    log(f"timing {len(units)} unit(s): {warmup} warm-up + {runs} timed rounds, round-robin ...")
    n = len(units)
    schedule: list[str] = []
    orders = round_robin(n, warmup + runs, rotate)
    for r, order in enumerate(orders):
        timed = r >= warmup
        frame_i = r % len(frames)
        for j in order:  # inference alone, every unit in turn ...
            u = units[j]
            inf = u.run_inference(frame_i)
            if timed:
                schedule.append(u.key)
                u.inference.append(inf)
        for j in order:  # ... then the whole pipeline, every unit in turn
            u = units[j]
            ms, res = u.run_pipeline(frames[frame_i])
            if timed:
                u.total.append(ms)
                for k in STAGES:
                    u.stages[k].append(float(res.timings.get(k, 0.0)))
                u.detections.append(len(res.detections))
                u.grasp_each.extend(res.grasp_ms_each)
                u.grasps_ok.append(sum(1 for g in (res.grasps or []) if g.ok))

    results = []
    first: dict[int, dict] = {}
    for u in units:
        r = {
            "model": u.spec.label,
            "path": str(u.spec.path),
            "kind": u.spec.kind,
            "precision": u.spec.precision,
            "threads": u.threads,
            "platform": f"CPU {u.threads} thread{'s' if u.threads > 1 else ''}",
            "providers": list(u.det.active_providers),
            "imgsz": list(u.det.info.imgsz),
            "file_mb": round(u.spec.file_mb, 4),
            "load_ms": round(u.load_ms, 3),
            "memory": u.memory,
            "inference": summarize(u.inference),
            "pipeline": {**summarize(u.total),
                         "stages_p50_ms": {k: round(float(np.median(v)), 4) if v else None for k, v in u.stages.items()},
                         "detections_mean": round(float(np.mean(u.detections)), 3) if u.detections else 0.0,
                         "grasp_ms_per_detection":
                             _per_detection(u.stages["grasp_ms"], u.detections) if pipeline else None,
                         "grasp_ms_p50_per_detection":
                             round(float(np.median(u.grasp_each)), 4) if pipeline and u.grasp_each else None,
                         "grasps_ok_mean": round(float(np.mean(u.grasps_ok)), 3) if u.grasps_ok else 0.0,
                         "grasps": pipeline},
        }
        base = first.setdefault(u.threads, r)
        r["ratios"] = _ratios(r, base)
        results.append(r)
    settings = {
        "runs": runs, "warmup": warmup, "threads": threads, "frames": frames_desc, "n_frames": len(frames),
        "frame_size": list(frames[0].bgr.shape[:2]),
        "order": "round-robin over (model, threads) units, starting unit rotating each round" if rotate
        else "round-robin over (model, threads) units",
        "pipeline_conf": conf, "pipeline_iou": iou,
        "inference": "session.run on a preprocessed frame (input ready, outputs fetched)",
        "pipeline": "GraspPipeline.run: preprocess + inference + NMS + grasp extraction + pick plan" if pipeline
        else "Detector: preprocess + inference + NMS",
        "session": "runtime session options: intra-op threads as listed, inter-op 1, sequential, "
                   "session.force_spinning_stop=1",
        "memory": "per unit in a fresh process (edgegrasp.bench.probe): peak RSS (VmHWM after resetting it via "
                  "/proc/self/clear_refs) minus RSS before the session was created, after onnxruntime's one-time "
                  "process set-up (reported as runtime_init_mb)" if memory else "not measured",
        "ratios": "against the first model at the same thread count (p50 ratio < 1: faster than the first)",
    }
    return BenchResult(env, settings, [s.to_dict() for s in specs], results, schedule)


def _ratios(r: dict, base: dict) -> dict:
    def div(a, b):
        return round(a / b, 4) if a is not None and b not in (None, 0) else None

    mem, bmem = r.get("memory") or {}, base.get("memory") or {}
    return {
        "relative_to": base["model"],
        "inference_p50": div(r["inference"]["p50_ms"], base["inference"]["p50_ms"]),
        "pipeline_p50": div(r["pipeline"]["p50_ms"], base["pipeline"]["p50_ms"]),
        "inference_fps": div(r["inference"]["fps"], base["inference"]["fps"]),
        "pipeline_fps": div(r["pipeline"]["fps"], base["pipeline"]["fps"]),
        "file_mb": div(r["file_mb"], base["file_mb"]),
        "peak_delta_mb": div(mem.get("peak_delta_mb"), bmem.get("peak_delta_mb")),
    }


__all__ = ["BenchResult", "PIPELINE_CONF", "PIPELINE_IOU", "Unit", "input_tensor", "parse_threads", "probe_memory",
           "round_robin", "run_benchmark", "summarize"]

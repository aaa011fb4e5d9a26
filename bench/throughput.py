"""Pipeline throughput: one pipeline with every thread, one stream in two stages, and N single-thread
pipelines side by side.

`run_benchmark` times one frame at a time: the latency a robot waiting on each
frame sees. When frames queue up (a camera at 60 FPS, a video, a batch), the
number that matters is frames per second through the whole pipeline, and on
a small CPU that is higher with several pipelines in parallel
(`edgegrasp.runtime.StreamPipeline`) than with one pipeline using every
thread. This measures both on the same frames:

- "sequential": GraspPipeline with `threads` onnxruntime threads, frames
  one after the other;
- "staged": StagedPipeline, the same stream in two stages on two cores
  (detection with one thread in a worker process, grasps in this one);
- "streams": StreamPipeline with `streams` pipelines of threads // streams
  threads each (worker processes by default), fed the same frames.

Each model runs `blocks` blocks of each kind, in turns (rotating which goes
first), each block `frames_per_block` frames after a warm-up block; FPS is
frames / wall time per block, reported as the median block. frame_ms_p50:
each frame's own pipeline time (its stages' sum); latency_ms_p50 (staged and
streams): from the moment the frame is handed over to its result, what the
frames in flight ahead of it add (the price of the higher FPS).
"""

from __future__ import annotations

import functools
import time
from typing import Any, Sequence

import numpy as np

from edgegrasp.bench.benchmark import Log, _nolog
from edgegrasp.bench.frames import BenchFrame, bench_frames
from edgegrasp.bench.models import BenchError, ModelSpec, open_detector


def run_throughput(
    specs: Sequence[ModelSpec],
    streams: int = 2,
    threads: int = 2,
    frames: Sequence[BenchFrame] | None = None,
    frames_per_block: int = 40,
    blocks: int = 3,
    conf: float = 0.5,
    iou: float = 0.3,
    providers: Sequence[Any] | None = None,
    workers: str = "processes",
    log: Log = _nolog,
) -> dict:
    """{"settings": ..., "results": [per model: sequential / staged / streams FPS, ratios, latency]}."""
    from edgegrasp.runtime import GraspPipeline, StagedPipeline, StreamPipeline

    if not specs:
        raise BenchError("no models to benchmark")
    if streams < 2:
        raise BenchError(f"--streams must be at least 2 to compare with one pipeline, got {streams}")
    if threads < 1 or frames_per_block < 1 or blocks < 1:
        raise BenchError(f"threads, frames per block and blocks must be >= 1, got {threads}, "
                         f"{frames_per_block}, {blocks}")
    per_stream = max(1, threads // streams)
    if frames is None:
        size = max((s.imgsz[1] if s.imgsz else 416) for s in specs)
        frames, _ = bench_frames(8, size)
    frames = list(frames)
    if not frames:
        raise BenchError("no frames to benchmark on")
    feed = [(frames[i % len(frames)].bgr, frames[i % len(frames)].depth) for i in range(frames_per_block)]
    camera = frames[0].camera

    results = []
    units = []
    for spec in specs:
        seq = GraspPipeline(open_detector(spec, threads=threads, conf=conf, iou=iou, providers=providers),
                            camera=camera)
        # a partial, not a lambda: process workers receive the factory pickled
        factory = functools.partial(open_detector, spec, conf=conf, iou=iou, providers=providers)
        staged = StagedPipeline(factory, camera=camera)
        par = StreamPipeline(factory, streams=streams, threads_per_stream=per_stream, workers=workers, camera=camera)
        units.append((spec, {"sequential": seq, "staged": staged, "streams": par}))

    def block(kind: str, pipe) -> tuple[float, list[float], list[float]]:
        """FPS of one block, each frame's pipeline ms, and each frame's ms from hand-over to result."""
        frame_ms, latency = [], []
        t0 = time.perf_counter()
        if kind == "sequential":
            for c, d in feed:
                t = time.perf_counter()
                frame_ms.append(pipe.run(c, d).timings["total_ms"])
                latency.append((time.perf_counter() - t) * 1e3)
        else:
            handed: list[float] = []

            def frames_in():
                for f in feed:
                    handed.append(time.perf_counter())
                    yield f

            for i, r in enumerate(pipe.map(frames_in())):
                latency.append((time.perf_counter() - handed[i]) * 1e3)
                frame_ms.append(r.timings["total_ms"])
        return len(feed) / (time.perf_counter() - t0), frame_ms, latency

    kinds = ("sequential", "staged", "streams")
    try:
        log(f"throughput: {len(units)} model(s), 1 pipeline x {threads} threads, staged (detection on 1 thread in a "
            f"worker, grasps here), {streams} x {per_stream} ({workers}), {blocks} blocks of {frames_per_block} frames ...")
        for _, pipes in units:  # warm-up: sessions, OpenCV, allocators
            for kind in kinds:
                block(kind, pipes[kind])
        fps = [{k: [] for k in kinds} for _ in units]  # per unit, per kind: one FPS per block
        frame_ms = [{k: [] for k in kinds} for _ in units]  # per unit, per kind: every frame's ms
        latency = [{k: [] for k in kinds} for _ in units]
        for b in range(blocks):
            for k in range(len(units)):
                j = (k + b) % len(units)
                _, pipes = units[j]
                r = (b + k) % len(kinds)
                for kind in kinds[r:] + kinds[:r]:
                    f, ms, lat = block(kind, pipes[kind])
                    fps[j][kind].append(f)
                    frame_ms[j][kind].extend(ms)
                    latency[j][kind].extend(lat)
        for j, (spec, _) in enumerate(units):
            med = {k: float(np.median(fps[j][k])) for k in kinds}

            def part(kind: str, **extra: Any) -> dict:
                out = {**extra, "fps": round(med[kind], 2), "frame_ms_p50": round(float(np.median(frame_ms[j][kind])), 3),
                       "blocks_fps": [round(x, 2) for x in fps[j][kind]]}
                if kind != "sequential":
                    out["latency_ms_p50"] = round(float(np.median(latency[j][kind])), 3)
                return out

            s_fps = med["sequential"]
            results.append({
                "model": spec.label, "precision": spec.precision,
                "sequential": part("sequential", threads=threads),
                "staged": part("staged", detector_threads=1),
                "streams": part("streams", streams=streams, threads_per_stream=per_stream),
                "staged_speedup": round(med["staged"] / s_fps, 3) if s_fps > 0 else None,
                "speedup": round(med["streams"] / s_fps, 3) if s_fps > 0 else None,
            })
    finally:
        for _, pipes in units:
            pipes["staged"].close()
            pipes["streams"].close()
    settings = {"streams": streams, "threads": threads, "threads_per_stream": per_stream, "workers": workers,
                "frames_per_block": frames_per_block, "blocks": blocks, "frame_size": list(frames[0].bgr.shape[:2]),
                "conf": conf, "iou": iou,
                "method": "median over blocks of frames / wall time; sequential, staged and streams blocks take "
                          "turns, models rotate; frame_ms_p50: per-frame pipeline time inside each block; "
                          "latency_ms_p50: hand-over to result"}
    return {"settings": settings, "results": results}


THROUGHPUT_COLUMNS = ("1 pipeline FPS", "frame ms", "staged FPS", "latency ms", "{streams} streams FPS", "latency ms",
                      "staged / streams speed-up")


def _ratio(v: float | None) -> str:
    return f"{v:.2f}x" if v else "-"


def throughput_table(res: dict) -> list[list[str]]:
    """Rows under THROUGHPUT_COLUMNS (after the model): one pipeline's FPS and frame ms, the staged
    pipeline's and the streams' FPS and latency, and their speed-ups over one pipeline."""
    rows = []
    for r in res["results"]:
        s, g, p = r["sequential"], r["staged"], r["streams"]
        rows.append([r["model"], f"{s['fps']:.1f}", f"{s['frame_ms_p50']:.2f}", f"{g['fps']:.1f}",
                     f"{g['latency_ms_p50']:.2f}", f"{p['fps']:.1f}", f"{p['latency_ms_p50']:.2f}",
                     f"{_ratio(r['staged_speedup'])} / {_ratio(r['speedup'])}"])
    return rows


__all__ = ["THROUGHPUT_COLUMNS", "run_throughput", "throughput_table"]

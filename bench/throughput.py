"""Pipeline throughput: one pipeline with every thread against N single-thread pipelines side by side.

`run_benchmark` times one frame at a time: the latency a robot waiting on each
frame sees. When frames queue up (a camera at 60 FPS, a video, a batch), the
number that matters is frames per second through the whole pipeline, and on
a small CPU that is higher with several pipelines in parallel
(`edgegrasp.runtime.StreamPipeline`) than with one pipeline using every
thread. This measures both on the same frames:

- "sequential": GraspPipeline with `threads` onnxruntime threads, frames
  one after the other;
- "streams": StreamPipeline with `streams` pipelines of threads // streams
  threads each (worker processes by default), fed the same frames.

Each model runs `blocks` blocks of both, alternating (and rotating which goes
first), each block `frames_per_block` frames after a warm-up block; FPS is
frames / wall time per block, reported as the median block, with the
per-frame latency p50 of the streams (its cost: each frame takes about a
one-thread pipeline's time).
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
    """{"settings": ..., "results": [per model: sequential / streams FPS, ratio, latency]}."""
    from edgegrasp.runtime import GraspPipeline, StreamPipeline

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
        par = StreamPipeline(functools.partial(open_detector, spec, conf=conf, iou=iou, providers=providers),
                             streams=streams, threads_per_stream=per_stream, workers=workers, camera=camera)
        units.append((spec, seq, par))

    def seq_block(seq) -> tuple[float, list[float]]:
        t0 = time.perf_counter()
        lat = [seq.run(c, d).timings["total_ms"] for c, d in feed]
        return len(feed) / (time.perf_counter() - t0), lat

    def par_block(par) -> tuple[float, list[float]]:
        t0 = time.perf_counter()
        lat = [r.timings["total_ms"] for r in par.map(feed)]
        return len(feed) / (time.perf_counter() - t0), lat

    try:
        log(f"throughput: {len(units)} model(s), 1 pipeline x {threads} threads against {streams} x {per_stream} "
            f"({workers}), "
            f"{blocks} blocks of {frames_per_block} frames ...")
        for _, seq, par in units:  # warm-up: sessions, OpenCV, allocators
            seq_block(seq)
            par_block(par)
        fps = [{"sequential": [], "streams": []} for _ in units]  # per unit, per kind: one FPS per block
        lat = [{"sequential": [], "streams": []} for _ in units]  # per unit, per kind: every frame's ms
        for b in range(blocks):
            for k in range(len(units)):
                j = (k + b) % len(units)
                _, seq, par = units[j]
                order = [("sequential", seq_block, seq), ("streams", par_block, par)]
                for name, fn, obj in (order if (b + k) % 2 == 0 else order[::-1]):
                    f, ls = fn(obj)
                    fps[j][name].append(f)
                    lat[j][name].extend(ls)
        for j, (spec, _, _) in enumerate(units):
            s_fps = float(np.median(fps[j]["sequential"]))
            p_fps = float(np.median(fps[j]["streams"]))
            results.append({
                "model": spec.label, "precision": spec.precision,
                "sequential": {"threads": threads, "fps": round(s_fps, 2),
                               "frame_ms_p50": round(float(np.median(lat[j]["sequential"])), 3),
                               "blocks_fps": [round(x, 2) for x in fps[j]["sequential"]]},
                "streams": {"streams": streams, "threads_per_stream": per_stream, "fps": round(p_fps, 2),
                            "frame_ms_p50": round(float(np.median(lat[j]["streams"])), 3),
                            "blocks_fps": [round(x, 2) for x in fps[j]["streams"]]},
                "speedup": round(p_fps / s_fps, 3) if s_fps > 0 else None,
            })
    finally:
        for _, _, par in units:
            par.close()
    settings = {"streams": streams, "threads": threads, "threads_per_stream": per_stream, "workers": workers,
                "frames_per_block": frames_per_block, "blocks": blocks, "frame_size": list(frames[0].bgr.shape[:2]),
                "conf": conf, "iou": iou,
                "method": "median over blocks of frames / wall time; sequential and streams blocks alternate, "
                          "models rotate; frame_ms_p50: per-frame pipeline time inside each block"}
    return {"settings": settings, "results": results}


def throughput_table(res: dict) -> list[list[str]]:
    rows = []
    for r in res["results"]:
        s, p = r["sequential"], r["streams"]
        rows.append([r["model"], f"{s['fps']:.1f}", f"{s['frame_ms_p50']:.2f}", f"{p['fps']:.1f}",
                     f"{p['frame_ms_p50']:.2f}", f"{r['speedup']:.2f}x" if r["speedup"] else "-"])
    return rows


__all__ = ["run_throughput", "throughput_table"]

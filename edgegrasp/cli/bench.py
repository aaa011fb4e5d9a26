"""`edgegrasp bench MODEL...`: latency, load time, size and peak memory of models, compared on one machine."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import List, Optional

import typer

from edgegrasp.cli.app import app, fail


@app.command()
def bench(
    models: List[str] = typer.Argument(
        ..., help="Exported .onnx files, checkpoints (.pt, exported to FP32 on the fly) or peers PATH.onnx:ADAPTER "
                  "(yolov8, yolox, yolox-decoded). The first is the baseline of the ratios."
    ),
    threads: str = typer.Option("1,2", "--threads", "-t", help="Comma list of onnxruntime intra-op thread counts."),
    imgsz: Optional[str] = typer.Option(
        None, "--imgsz", help="Input size N or HxW for checkpoints exported on the fly; also the synthetic frame "
                              "size (default: the largest model input)."
    ),
    runs: int = typer.Option(100, "--runs", "-n", min=1, help="Timed rounds (each runs every model once)."),
    warmup: int = typer.Option(10, "--warmup", min=0, help="Untimed warm-up rounds."),
    frames: int = typer.Option(8, "--frames", min=1, help="Number of distinct frames to cycle through."),
    source: str = typer.Option("auto", "--source", help="Frames: auto (synthetic scenes, else sample photos), "
                                                       "synthetic or samples."),
    memory: bool = typer.Option(True, "--memory/--no-memory", help="Measure load time and peak RSS of each model "
                                                                  "in a fresh subprocess."),
    grasps: bool = typer.Option(True, "--grasps/--no-grasps", help="Include grasp extraction in the pipeline timing."),
    streams: int = typer.Option(0, "--streams", min=0, help="Also measure pipeline throughput: one pipeline with the "
                                                            "largest --threads, the staged pipeline (StagedPipeline) "
                                                            "and N single-thread pipelines side by side "
                                                            "(StreamPipeline) (0: off)."),
    stream_frames: int = typer.Option(40, "--stream-frames", min=1, help="Frames per throughput block (3 blocks)."),
    tta: bool = typer.Option(False, "--tta", help="Also run each edgegrasp model with the detector's test-time "
                                                  "augmentation (a mirrored second pass, boxes fused), labelled +tta."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object (progress goes to stderr)."),
) -> None:
    """Benchmark models on real frames: inference alone and the whole pipeline, interleaved round-robin."""
    from edgegrasp.bench.benchmark import parse_threads, run_benchmark
    from edgegrasp.bench.frames import bench_frames
    from edgegrasp.bench.models import BenchError, resolve_models

    def log(msg: str) -> None:
        typer.echo(msg, err=True)

    try:
        thread_list = parse_threads(threads)
        size = _parse_imgsz(imgsz)
        with tempfile.TemporaryDirectory(prefix="edgegrasp-bench-") as tmp:
            specs = resolve_models(models, Path(tmp), imgsz=size, log=log, tta=tta)
            frame_size = size[1] if size else max((s.imgsz[1] if s.imgsz else 416) for s in specs)
            frame_list, desc = bench_frames(frames, frame_size, source)
            result = run_benchmark(specs, thread_list, runs=runs, warmup=warmup, frames=frame_list, frames_desc=desc,
                                   memory=memory, pipeline=grasps, log=log)
            throughput = None
            if streams:
                from edgegrasp.bench.throughput import run_throughput

                throughput = run_throughput(specs, streams=streams, threads=max(thread_list), frames=frame_list,
                                            frames_per_block=stream_frames, log=log)
    except BenchError as e:
        raise fail(str(e))
    except (FileNotFoundError, ValueError) as e:
        raise fail(str(e))

    if as_json:
        typer.echo(json.dumps({**result.to_dict(), **({"throughput": throughput} if throughput else {})}, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    from edgegrasp.bench.env import environment_lines

    console = Console(file=sys.stdout, width=max(160, Console().width))
    table = Table(title=f"onnxruntime CPU, {runs} runs after {warmup} warm-up, {result.settings['frames']}")
    for col in result.HEADERS:
        table.add_column(col, justify="left" if col in ("model", "precision") else "right",
                         no_wrap=col in ("model", "precision"))
    from rich.markup import escape as _esc

    for row in result.table_rows():
        table.add_row(*[_esc(c) for c in row])
    console.print(table)
    console.print("ms: median (p50) and 95th percentile per frame; FPS = 1000 / p50; inf = session.run alone; "
                  "pipe = preprocess + inference + NMS" + (" + grasps" if grasps else "") + "; "
                  + ("grasp / det = the grasp stage's ms (extraction and pick plan) over all frames / their "
                     "detections; grasp p50 = the median detection's extraction ms inside the pipeline "
                     "(refused ones count); " if grasps else "") +
                  "ratios against the first model at the same thread count.", highlight=False)
    if memory:
        console.print("peak MB: peak RSS added by the model, measured alone in a fresh process.", highlight=False)
    from rich.markup import escape

    if throughput:
        from edgegrasp.bench.throughput import THROUGHPUT_COLUMNS, throughput_table

        st = throughput["settings"]
        t2 = Table(title=f"pipeline throughput: 1 pipeline x {st['threads']} threads, staged, {st['streams']} "
                         f"pipelines x {st['threads_per_stream']} (median of {st['blocks']} blocks of "
                         f"{st['frames_per_block']} frames)")
        for col in ("model",) + THROUGHPUT_COLUMNS:
            col = col.format(streams=st["streams"])
            t2.add_column(col, justify="left" if col == "model" else "right", no_wrap=col == "model")
        for row in throughput_table(throughput):
            t2.add_row(*[_esc(c) for c in row])
        console.print(t2)
        console.print("staged: one stream in two stages on two cores (detection on one thread in a worker "
                      "process, grasps here; `predict --staged`); streams: whole frames in flight on every core "
                      "(`predict --streams`). Latency: from handing a frame over to its result, with the frames "
                      "in flight ahead of it; results stay in order.", highlight=False)
    for label, value in environment_lines(result.environment):
        console.print(f"[bold]{escape(label)}:[/] {escape(str(value))}", highlight=False)


def _parse_imgsz(value: Optional[str]):
    if not value:
        return None
    try:
        parts = [int(p) for p in value.lower().replace(",", "x").split("x")]
    except ValueError:
        raise fail(f"--imgsz {value!r}: expected N or HxW") from None
    if len(parts) == 1:
        parts *= 2
    if len(parts) != 2 or min(parts) <= 0:
        raise fail(f"--imgsz {value!r}: expected N or HxW")
    return parts[0], parts[1]

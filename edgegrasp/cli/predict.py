"""`edgegrasp predict MODEL SOURCE`: detections, grasp points and pick order for images, videos or a camera."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from edgegrasp.cli.app import GRASP_PARAMS_HELP, app, fail, grasp_params


def _fmt(v, nd=1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def frame_table(result_json: dict):
    """A Rich table of one frame's JSON (class, score, box, grasp u v, yaw, depth, XYZ, pick)."""
    from rich.table import Table

    t = result_json.get("timings", {})
    w, h = result_json.get("image_size", [0, 0])
    title = (
        f"{result_json.get('source', '')}  {w}x{h}  {len(result_json['objects'])} objects  "
        f"pre {t.get('preprocess_ms', 0):.1f} / inf {t.get('inference_ms', 0):.1f} / "
        f"nms {t.get('nms_ms', 0):.1f} / grasp {t.get('grasp_ms', 0):.1f} ms"
    )
    table = Table(title=title, title_justify="left")
    for col, just in (
        ("#", "right"), ("class", "left"), ("score", "right"), ("box x1,y1,x2,y2", "right"),
        ("grasp u,v", "right"), ("yaw°", "right"), ("quality", "right"), ("depth m", "right"), ("XYZ m", "right"), ("pick", "right"),
        ("note", "left"),
    ):
        table.add_column(col, justify=just)
    for i, obj in enumerate(result_json["objects"]):
        g = obj.get("grasp") or {}
        px = g.get("pixel")
        xyz = g.get("robot_xyz") or g.get("camera_xyz")
        frame = "robot" if g.get("robot_xyz") else "cam"
        table.add_row(
            str(i),
            obj["class_name"],
            f"{obj['confidence']:.3f}",
            ",".join(f"{v:.0f}" for v in obj["box"]),
            "-" if not px else f"{px[0]:.1f},{px[1]:.1f}",
            _fmt(g.get("yaw_deg")),
            _fmt(g.get("quality"), 2),
            _fmt(g.get("depth_m"), 3),
            "-" if not xyz else f"{frame} " + ",".join(f"{v:.3f}" for v in xyz),
            "-" if obj.get("pick") is None else str(obj["pick"]),
            "" if not g else (g.get("reason") or ("" if g.get("ok") else "no grasp")),
        )
    return table


@app.command()
def predict(
    model: Path = typer.Argument(..., help="Exported .onnx model."),
    source: str = typer.Argument(..., help="Image file, folder of images, video file, camera index or stream URL."),
    depth: Optional[Path] = typer.Option(None, "--depth", help="Depth PNG (16-bit) or folder of them matched by file stem."),
    camera: Optional[Path] = typer.Option(None, "--camera", help="camera.json with fx, fy, cx, cy, width, height, depth_scale."),
    cam_to_robot: Optional[Path] = typer.Option(None, "--cam-to-robot", help="4x4 camera-to-robot transform (.json, .npy or text)."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write annotated images to this folder."),
    conf: Optional[float] = typer.Option(None, "--conf", min=0.0, max=1.0, help="Confidence threshold (default 0.25, or the preset's)."),
    iou: Optional[float] = typer.Option(None, "--iou", min=0.0, max=1.0, help="NMS IoU threshold (default 0.45, or the preset's)."),
    vote_iou: Optional[float] = typer.Option(None, "--vote-iou", min=0.0, max=1.0, help="Box voting after NMS: a kept box becomes the score-weighted mean of the candidates it overlaps by this IoU (default 0.65, the runtime's; 0 = plain NMS boxes)."),
    tta: bool = typer.Option(False, "--tta", help="Test-time augmentation: each frame also mirrored left to right and the two passes' boxes fused (tighter boxes, better grasp points; twice the inference time)."),
    preset: str = typer.Option("default", "--preset", help="Threshold preset: default (0.25 / 0.45) or paper (0.5 / 0.3)."),
    max_det: int = typer.Option(300, "--max-det", min=1, help="Maximum detections per image."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="onnxruntime intra-op threads (default: all cores; with --streams: per stream, default cores / N)."),
    streams: int = typer.Option(1, "--streams", min=1, help="Run N pipelines side by side on successive frames (folders, videos): more frames per second, each frame about a one-thread pipeline's latency; output stays in order."),
    staged: bool = typer.Option(False, "--staged", help="One stream in two stages on two cores: detection in a worker process (--threads, default 1), grasps here on each frame while the worker detects the next; more frames per second than one pipeline, more latency; output stays in order."),
    no_grasp: bool = typer.Option(False, "--no-grasp", help="Detection only, skip grasp extraction."),
    min_grasp_quality: float = typer.Option(0.0, "--min-grasp-quality", min=0.0, max=1.0, help="Refuse grasps whose fitted outline's quality (0..1) is below this: reason 'doubtful fit', left out of the pick order (default 0: off)."),
    grasp_params_spec: Optional[str] = typer.Option(None, "--grasp-params", help=GRASP_PARAMS_HELP),
    missing_depth: str = typer.Option("error", "--missing-depth", help="A frame without depth: error, or warn and go on without."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Warn about and skip unreadable images instead of stopping."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="Stop after this many frames (videos, cameras)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per frame (JSON lines)."),
) -> None:
    """Detect dishes, extract a grasp point per dish and plan the pick order."""
    from edgegrasp.runtime.detector import PRESETS, Detector
    from edgegrasp.runtime.model_info import ModelError
    from edgegrasp.runtime.pipeline import GraspPipeline

    if preset not in PRESETS:
        raise fail(f"--preset must be one of {', '.join(sorted(PRESETS))}, got {preset!r}")
    if missing_depth not in ("error", "warn"):
        raise fail(f"--missing-depth must be error or warn, got {missing_depth!r}")
    th = PRESETS[preset]
    nms = {"conf": th.conf if conf is None else conf, "iou": th.iou if iou is None else iou, "max_det": max_det,
           **({} if vote_iou is None else {"vote_iou": vote_iou}), **({"tta": True} if tta else {})}
    options = {"camera": camera, "cam_to_robot": cam_to_robot, "grasps": not no_grasp}
    gp = grasp_params(grasp_params_spec, min_grasp_quality)
    if gp is not None:
        options["grasp_params"] = gp
    if staged and streams > 1:
        raise fail("--staged and --streams are two ways to run frames in parallel: choose one")
    if staged and no_grasp:
        raise fail("--staged splits detection from grasps: without grasps use --streams")
    try:
        if staged:
            from edgegrasp.runtime.streams import StagedPipeline

            options.pop("grasps")
            pipeline = StagedPipeline(model, detector_threads=threads or 1, detector_options=nms, **options)
        elif streams > 1:
            from edgegrasp.runtime.streams import StreamPipeline

            pipeline = StreamPipeline(model, streams=streams, threads_per_stream=threads, detector_options=nms, **options)
        else:
            pipeline = GraspPipeline(Detector(model, threads=threads, **nms), **options)
    except ModelError as e:
        raise fail(str(e))
    except (OSError, ValueError, TypeError) as e:
        raise fail(str(e))

    import warnings

    old_format = warnings.formatwarning
    warnings.formatwarning = lambda message, *args, **kwargs: f"warning: {message}\n"  # one line on stderr
    try:
        _run(pipeline, source, depth, missing_depth, skip_bad, max_frames, save, as_json)
    finally:
        warnings.formatwarning = old_format
        if hasattr(pipeline, "close"):
            pipeline.close()


def _results(pipeline, src):
    """(frame, FrameResult) in source order, from one pipeline, StreamPipeline's workers or a StagedPipeline."""
    from collections import deque

    from edgegrasp.runtime.streams import FrameError, StagedPipeline, StreamPipeline

    if not isinstance(pipeline, (StreamPipeline, StagedPipeline)):
        for frame in src:
            try:
                yield frame, pipeline.run(frame.image, frame.depth, color_order=frame.color, name=frame.name)
            except ValueError as e:
                raise fail(f"{frame.path or frame.name}: {e}")
        return
    taken: deque = deque()  # frames handed to the workers, oldest first: results come back in this order

    def feed():
        for frame in src:
            taken.append(frame)
            yield frame

    try:
        for res in pipeline.map(feed()):
            yield taken.popleft(), res
    except FrameError as e:
        frame = taken[0]
        if isinstance(e.error, ValueError):
            raise fail(f"{frame.path or frame.name}: {e.error}")
        raise e.error


def _run(pipeline, source, depth, missing_depth, skip_bad, max_frames, save, as_json) -> None:
    from edgegrasp.runtime.draw import annotate, save_annotated
    from edgegrasp.runtime.sources import SourceError, open_source

    console = None
    if not as_json:
        from rich.console import Console

        console = Console()
    totals: dict[str, float] = {}
    n = 0
    try:
        src = open_source(source, depth, missing_depth=missing_depth, skip_unreadable=skip_bad, max_frames=max_frames)
        with src:
            for frame, res in _results(pipeline, src):
                out = res.to_json()
                n += 1
                for k, v in res.timings.items():
                    totals[k] = totals.get(k, 0.0) + v
                if save is not None:
                    img = annotate(frame.image, res.detections, res.grasps, res.pick_order, frame.color)
                    suffix = frame.path.suffix.lower() if frame.path is not None else ".jpg"
                    if suffix not in (".png", ".jpg", ".jpeg", ".bmp", ".webp"):
                        suffix = ".png"
                    dest = save / (Path(frame.name).stem + suffix)
                    save_annotated(dest, img)
                    out["saved"] = str(dest)
                if as_json:
                    typer.echo(json.dumps(out))
                else:
                    console.print(frame_table(out))
    except (SourceError, FileNotFoundError) as e:
        raise fail(str(e))
    if n == 0:
        raise fail(f"no frames read from {source}")
    if console is not None:
        mean = " / ".join(f"{k.removesuffix('_ms')} {v / n:.2f}" for k, v in totals.items())
        console.print(f"{n} frame(s), mean ms: {mean}" + (f"; annotated images in {save}" if save else ""))

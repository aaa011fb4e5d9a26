"""`edgegrasp demo`: the whole robot path on synthetic scenes rendered on the fly, checked against their truth.

With no arguments it runs the shipped model (`weights/yolo-gs-relu-synth_int8.onnx`)
on 4 scenes from `edgegrasp.synth.render_scene`: detection, a grasp point per
dish from the scene's depth and camera, camera and robot XYZ (the example
transform of `edgegrasp.runtime.demo`: camera 0.6 m above the robot base,
looking straight down), the pick order, and a comparison with the exact
truth. Writes annotated images and results.json into --out.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator, Optional

import typer

from edgegrasp.cli.app import app, fail
from edgegrasp.weights import DEFAULT_MODEL, DEFAULT_VARIANT

DEFAULT_OUT = "edgegrasp-demo"


def demo_scenes(n: int, seed: int, imgsz: int) -> Iterator[tuple[int, object]]:
    """(seed, scene) for scene i = render_scene(seed + i, imgsz, camera_height=0.6), rendered lazily."""
    from edgegrasp.runtime.demo import DEMO_CAMERA_HEIGHT_M
    from edgegrasp.synth import render_scene

    for i in range(n):
        yield seed + i, render_scene(seed + i, imgsz=imgsz, camera_height=DEMO_CAMERA_HEIGHT_M)


def missing_model_message(path: Path, precision: str) -> str:
    """What to say when the shipped model file is absent: which file, and how to make it."""
    from edgegrasp.weights import WEIGHTS_DIR  # looked up per call: tests point it at an empty folder

    ckpt = WEIGHTS_DIR / f"{DEFAULT_MODEL}.pt"
    run = f"runs/{DEFAULT_MODEL}"
    if ckpt.is_file():
        how = (f"export it from the shipped checkpoint: `edgegrasp export {ckpt} --out {run}`, then copy "
               f"{run}/{DEFAULT_MODEL}_{precision}.onnx to {path}")
    else:
        how = (f"train and export it (needs the training extra, pip install 'edgegrasp[train]'): "
               f"`edgegrasp synth runs/synth`, `edgegrasp train runs/synth/data.yaml --model {DEFAULT_VARIANT} --out {run}`, "
               f"`edgegrasp export {run}/best.pt --out {run}`, then copy {run}/best_{precision}.onnx to {path}")
    card = WEIGHTS_DIR / "MODEL_CARD.md"
    if card.is_file():
        how += f" (the exact recipe is in {card})"
    return f"shipped model file not found: {path}; {how}; or run the demo on any exported model with --model MODEL.onnx"


def _f(v, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _vec(v) -> str:
    return "-" if not v else ",".join(f"{x:.3f}" for x in v)


def scene_table(frame: dict):
    """Rich table of one demo scene's JSON: a row per detection (# = its index), in pick order, then the rest."""
    from rich.markup import escape
    from rich.table import Table

    comp = frame["comparison"]
    err = {m["detection"]: m for m in comp["matches"]}
    t = frame["timings"]
    title = (
        f"{frame['source']} (seed {frame['scene']['seed']}): {comp['n_detections']} detections, "
        f"{comp['n_truth']} truth objects, {comp['matched']} matched; "
        f"pre {t.get('preprocess_ms', 0):.1f} / inf {t.get('inference_ms', 0):.1f} / nms {t.get('nms_ms', 0):.1f} / "
        f"grasp {t.get('grasp_ms', 0):.1f} ms"
    )
    table = Table(title=title, title_justify="left")
    for col, just in (
        ("#", "right"), ("pick", "right"), ("class", "left"), ("score", "right"), ("shape", "left"), ("grasp u,v", "right"),
        ("depth m", "right"), ("camera XYZ m", "right"), ("robot XYZ m", "right"), ("yaw°", "right"),
    ):
        table.add_column(col, justify=just, no_wrap=True)
    table.add_column("status / reason", ratio=2)
    table.add_column("vs truth", ratio=1)
    steps = {s["index"]: s for s in (frame.get("picks") or {}).get("objects", [])}
    objs = list(enumerate(frame["objects"]))
    objs.sort(key=lambda io: (io[1].get("pick") is None, io[1].get("pick") or 0, io[0]))
    for i, obj in objs:
        g = obj.get("grasp") or {}
        px = g.get("pixel")
        step = steps.get(i, {})
        status = step.get("status") or ("ok" if g.get("ok") else "no grasp")
        reason = g.get("reason") or step.get("reason")
        if step.get("status") == "blocked" and step.get("blocked_by"):
            reason = "by " + ",".join(f"#{b}" for b in step["blocked_by"]) + (f"; {reason}" if reason else "")
        m = err.get(i)
        if m is None:
            truth = "wrong class" if i in comp["wrong_class"] else "false positive"
        elif m.get("grasp_error_px") is not None:
            truth = f"match, err {m['grasp_error_px']:.1f} px"
        else:
            truth = "match" + ("" if m["evaluated"] else " (cut/occluded)")
        table.add_row(
            str(i),
            "-" if obj.get("pick") is None else str(obj["pick"]),
            escape(obj["class_name"]),
            f"{obj['confidence']:.3f}",
            g.get("shape", "-"),
            "-" if not px else f"{px[0]:.1f},{px[1]:.1f}",
            _f(g.get("depth_m")),
            _vec(g.get("camera_xyz")),
            _vec(g.get("robot_xyz")),
            _f(g.get("yaw_deg"), 1),
            escape(status + (f": {reason}" if reason else "")),
            truth,
        )
    return table


def summary_lines(summary: dict) -> list[str]:
    g = summary["grasp"]
    e, x, y = g["error_px"], g["xyz_error_mm"], g["yaw_error_deg"]
    ms = summary["mean_ms"]
    lines = [
        f"{summary['scenes']} scene(s): {summary['detections']} detections, {summary['truth_objects']} truth objects, "
        f"{summary['matched']} matched ({summary['match_rule']}), {summary['missed']} missed, "
        f"{summary['wrong_class']} wrong class, {summary['false_positives']} false positive(s); "
        f"precision {_f(summary['precision'])}, recall {_f(summary['recall'])}",
        f"grasp points ({g['criteria']}): {g['evaluated']} evaluated, {g['ok']} ok, {g['failed']} failed; "
        f"error px mean {_f(e['mean'], 2)} / median {_f(e['median'], 2)} / max {_f(e['max'], 2)}; "
        f"XYZ error mm median {_f(x['median'], 1)}; yaw error (square, polygon) median {_f(y['median'], 1)}°",
        "mean ms per frame: " + " / ".join(f"{k} {v:.2f}" for k, v in ms.items())
        + f"; {_f(summary['fps'], 1)} FPS (robot path, scene rendering excluded: {summary['render_ms']:.0f} ms)",
        f"{summary['picks']} pick(s) planned",
    ]
    return lines


@app.command()
def demo(
    model: Optional[Path] = typer.Option(None, "--model", "-m", help=f"Exported .onnx model (default: the shipped {DEFAULT_MODEL})."),
    scenes: int = typer.Option(4, "--scenes", "-n", min=1, max=1000, help="Synthetic scenes to render and run."),
    seed: int = typer.Option(0, "--seed", help="Scene i is render_scene(seed + i)."),
    out: Path = typer.Option(Path(DEFAULT_OUT), "--out", "-o", help="Folder for annotated images and results.json."),
    precision: str = typer.Option("int8", "--precision", help="Shipped model precision: fp32, fp16 or int8 (ignored with --model)."),
    imgsz: Optional[int] = typer.Option(None, "--imgsz", min=64, max=4096, help="Scene size in pixels (default: the model's input size)."),
    conf: float = typer.Option(0.25, "--conf", min=0.0, max=1.0, help="Confidence threshold."),
    iou: float = typer.Option(0.45, "--iou", min=0.0, max=1.0, help="NMS IoU threshold."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="onnxruntime intra-op threads (default: all cores)."),
    tta: bool = typer.Option(False, "--tta", help="Test-time augmentation: each scene also mirrored, the two passes' boxes fused (twice the inference)."),
    as_json: bool = typer.Option(False, "--json", help="Print results.json on stdout instead of the tables."),
) -> None:
    """Run detection, grasp points, robot XYZ and pick order on synthetic scenes and compare with their truth."""
    from edgegrasp.runtime.demo import RESULTS_FILE, run_demo, scene_size
    from edgegrasp.runtime.detector import Detector
    from edgegrasp.runtime.model_info import ModelError

    if model is None:
        from edgegrasp.weights import PRECISIONS, model_path, shipped_model

        if precision not in PRECISIONS:
            raise fail(f"--precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        try:
            model = shipped_model(DEFAULT_MODEL, precision)
        except FileNotFoundError:
            raise fail(missing_model_message(model_path(DEFAULT_MODEL, precision), precision))
    elif not model.is_file():
        raise fail(f"model file not found: {model}")
    if out.exists() and not out.is_dir():
        raise fail(f"--out {out} exists and is not a folder")
    try:
        det = Detector(model, threads=threads, conf=conf, iou=iou, tta=tta)
    except (ModelError, ValueError) as e:
        raise fail(str(e))

    from edgegrasp.synth import NAMES

    class_aware = list(det.names) == list(NAMES)
    if not class_aware:
        typer.echo(
            f"warning: {model} has classes {list(det.names)}, not the synthetic catalogue's {len(NAMES)}: "
            "detections are matched to the truth by box only",
            err=True,
        )
    console = None
    if not as_json:
        from rich.console import Console

        console = Console()
        console.print(f"model {model} ({det.info.model}, {det.info.precision}, {det.info.imgsz[0]}x{det.info.imgsz[1]}, "
                      f"{det.info.num_classes} classes{', tta' if tta else ''}); {scenes} scene(s) from seed {seed}", markup=False, highlight=False)

    def show(scene) -> None:
        if console is not None:
            console.print(scene_table(scene.to_json()))

    size = imgsz or scene_size(det)
    try:
        report = run_demo(det, demo_scenes(scenes, seed, size), out, seed=seed, class_aware=class_aware, on_scene=show)
    except OSError as e:
        raise fail(f"cannot write into {out}: {e}")
    if as_json:
        typer.echo(json.dumps(report.to_json(), indent=2))
        return
    for line in summary_lines(report.summary()):
        console.print(line, markup=False, highlight=False)
    console.print(f"annotated images and {RESULTS_FILE} in {out}", markup=False, highlight=False)

"""`edgegrasp serve MODEL`: the HTTP detection daemon (FastAPI + uvicorn, one worker)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from edgegrasp.cli.app import GRASP_PARAMS_HELP, app, fail, grasp_params


@app.command()
def serve(
    model: Path = typer.Argument(..., help="Exported .onnx model."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on (0.0.0.0 for the robot's network)."),
    port: int = typer.Option(8000, "--port", min=1, max=65535, help="TCP port."),
    camera: Optional[Path] = typer.Option(None, "--camera", help="camera.json for camera-frame XYZ."),
    cam_to_robot: Optional[Path] = typer.Option(None, "--cam-to-robot", help="4x4 camera-to-robot transform file."),
    conf: Optional[float] = typer.Option(None, "--conf", min=0.0, max=1.0, help="Default confidence threshold."),
    iou: Optional[float] = typer.Option(None, "--iou", min=0.0, max=1.0, help="Default NMS IoU threshold."),
    vote_iou: Optional[float] = typer.Option(None, "--vote-iou", min=0.0, max=1.0, help="Box voting's IoU after NMS (default 0.65; 0 = plain NMS boxes)."),
    tta: bool = typer.Option(False, "--tta", help="Test-time augmentation: each frame also mirrored, the two passes' boxes fused (twice the inference)."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="onnxruntime intra-op threads."),
    min_grasp_quality: float = typer.Option(0.0, "--min-grasp-quality", min=0.0, max=1.0, help="Refuse grasps whose fitted outline's quality (0..1) is below this (default 0: off)."),
    grasp_params_spec: Optional[str] = typer.Option(None, "--grasp-params", help=GRASP_PARAMS_HELP),
    max_upload_mb: float = typer.Option(32.0, "--max-upload-mb", min=0.01, help="Largest accepted request body (MiB)."),
    log_level: str = typer.Option("info", "--log-level", help="uvicorn log level."),
) -> None:
    """Serve POST /v1/detect, GET /v1/health and GET /v1/model."""
    from edgegrasp.runtime.daemon import create_app
    from edgegrasp.runtime.daemon import serve as run_server
    from edgegrasp.runtime.model_info import ModelError

    try:
        application = create_app(
            model,
            camera=camera,
            cam_to_robot=cam_to_robot,
            threads=threads,
            conf=conf,
            iou=iou,
            vote_iou=vote_iou,
            tta=tta,
            grasp_params=grasp_params(grasp_params_spec, min_grasp_quality),
            max_upload_bytes=int(max_upload_mb * 1024 * 1024),
        )
    except (ModelError, OSError, ValueError, TypeError) as e:
        raise fail(str(e))
    typer.echo(f"edgegrasp serve: {model} on http://{host}:{port} (POST /v1/detect)", err=True)
    run_server(application, host=host, port=port, log_level=log_level)

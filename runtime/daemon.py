"""HTTP daemon (FastAPI): the robot's other processes POST frames and get detections + grasps back.

Endpoints
- POST /v1/detect: multipart form with an image file (field `image`, or the
  first file field) and an optional 16-bit depth PNG (field `depth`); or raw
  image bytes with Content-Type image/* (or application/octet-stream).
  Query: conf, iou (0..1), grasp (bool), tta (bool: this frame with or without the detector's
  test-time augmentation; default the server's). Returns the CLI's JSON plus timings.
- GET /v1/health, GET /v1/model (the model's metadata).

Bad input never gives a 500: empty or undecodable body -> 400, body over the
size limit -> 413, unsupported content type -> 415, a decodable depth of the
wrong size or dtype / bad query values -> 422, more requests waiting than
`max_pending` -> 503. Inference (and decoding) run on one worker thread
behind a lock (one onnxruntime session), so the event loop keeps answering
health checks while a frame is being processed.

The multipart parser is a small one of our own (bodies are read whole under
the size limit anyway) so the robot install needs no python-multipart.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.responses import JSONResponse

from edgegrasp import __version__
from edgegrasp.runtime.pipeline import GraspPipeline
from edgegrasp.runtime.sources import ImageReadError, check_depth, decode_depth, decode_image

log = logging.getLogger("edgegrasp.daemon")

DEFAULT_MAX_UPLOAD = 32 * 1024 * 1024


@dataclass
class Part:
    name: str
    filename: str | None
    content_type: str | None
    data: bytes


class MultipartError(ValueError):
    pass


_PARAM = re.compile(r';\s*([A-Za-z0-9_*-]+)\s*=\s*("(?:[^"\\]|\\.)*"|[^;]*)')


def _header_params(value: str) -> tuple[str, dict[str, str]]:
    main = value.split(";", 1)[0].strip().lower()
    params = {}
    for k, v in _PARAM.findall(value):
        v = v.strip()
        if v.startswith('"') and v.endswith('"'):
            v = v[1:-1].replace('\\"', '"')
        params[k.lower()] = v
    return main, params


def parse_multipart(body: bytes, content_type: str) -> list[Part]:
    """Parse a multipart/form-data body (RFC 7578); MultipartError on anything malformed."""
    _, params = _header_params(content_type)
    boundary = params.get("boundary")
    if not boundary:
        raise MultipartError("multipart/form-data without a boundary parameter")
    # A delimiter is CRLF "--" boundary followed by "--" (the end) or optional blanks and CRLF.
    delim = re.compile(re.escape(b"\r\n--" + boundary.encode("latin-1")) + rb"(--|[ \t]*\r\n)")
    data = b"\r\n" + body
    marks = list(delim.finditer(data))
    parts: list[Part] = []
    closed = False
    for k, m in enumerate(marks):  # data before the first delimiter is the preamble
        if m.group(1) == b"--":
            closed = True
            break
        if k + 1 == len(marks):
            break
        sec = data[m.end() : marks[k + 1].start()]
        head, sep, content = sec.partition(b"\r\n\r\n")
        if not sep:
            raise MultipartError("malformed multipart part (no blank line after its headers)")
        headers: dict[str, str] = {}
        for line in head.split(b"\r\n"):
            line = line.strip()
            if not line:
                continue
            key, colon, value = line.decode("utf-8", "replace").partition(":")
            if not colon:
                raise MultipartError(f"malformed multipart header line {line[:60]!r}")
            headers[key.strip().lower()] = value.strip()
        disp, dparams = _header_params(headers.get("content-disposition", ""))
        if disp != "form-data" or "name" not in dparams:
            raise MultipartError("multipart part without Content-Disposition: form-data; name=...")
        parts.append(Part(dparams["name"], dparams.get("filename"), headers.get("content-type"), content))
    if not closed:
        raise MultipartError("multipart body is truncated (no closing boundary)")
    return parts


class _Service:
    """The pipeline, its lock and worker thread, and counters."""

    def __init__(self, pipeline: GraspPipeline, max_pending: int) -> None:
        self.pipeline = pipeline
        self.lock = threading.Lock()
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="edgegrasp-infer")
        self.max_pending = max_pending
        self.pending = 0
        self.served = 0
        self.rejected = 0
        self.started = time.time()

    def process(self, image_bytes: bytes, depth_bytes: bytes | None, conf, iou, grasp: bool, name: str | None,
                tta: bool | None = None) -> dict:
        t0 = time.perf_counter()
        image = decode_image(image_bytes, what="image")
        depth = None
        if depth_bytes is not None:
            depth = decode_depth(depth_bytes, what="depth", validate=False)
            try:
                depth = check_depth(depth, image.shape, what="depth")
            except ImageReadError as e:
                raise DepthMismatch(str(e)) from None
        decode_ms = (time.perf_counter() - t0) * 1e3
        with self.lock:
            old = self.pipeline.grasps_enabled
            self.pipeline.grasps_enabled = grasp and old
            try:
                res = self.pipeline.run(image, depth, conf=conf, iou=iou, tta=tta, name=name)
            finally:
                self.pipeline.grasps_enabled = old
        out = res.to_json()
        out["timings"]["decode_ms"] = round(decode_ms, 3)
        out["model"] = self.pipeline.info.model
        return out


class DepthMismatch(ValueError):
    pass


def create_app(
    pipeline_or_model_path: GraspPipeline | str | os.PathLike,
    *,
    camera: Any = None,
    cam_to_robot: Any = None,
    grasp_params: Any = None,
    threads: int | None = None,
    conf: float | None = None,
    iou: float | None = None,
    vote_iou: float | None = None,
    tta: bool = False,
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD,
    max_pending: int = 8,
):
    """The FastAPI app for a pipeline (or a model path, from which one is built with the given options)."""

    if isinstance(pipeline_or_model_path, GraspPipeline):
        pipeline = pipeline_or_model_path
    else:
        from edgegrasp.runtime.detector import Detector

        kw = {k: v for k, v in (("conf", conf), ("iou", iou), ("vote_iou", vote_iou)) if v is not None}
        pipeline = GraspPipeline(
            Detector(pipeline_or_model_path, threads=threads, tta=tta, **kw),
            camera=camera,
            cam_to_robot=cam_to_robot,
            grasp_params=grasp_params,
        )
    service = _Service(pipeline, max_pending)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        # Warm up off the event loop so the first real frame is not slow.
        await asyncio.get_running_loop().run_in_executor(service.executor, pipeline.warmup)
        yield
        service.executor.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(title="edgegrasp", version=__version__, lifespan=lifespan)
    app.state.service = service

    async def read_body(request: Request) -> bytes:
        clen = request.headers.get("content-length")
        if clen is not None:
            try:
                n = int(clen)
            except ValueError:
                raise HTTPException(400, "bad Content-Length header") from None
            if n > max_upload_bytes:
                raise HTTPException(413, f"upload of {n} bytes exceeds the limit of {max_upload_bytes} bytes")
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > max_upload_bytes:
                raise HTTPException(413, f"upload exceeds the limit of {max_upload_bytes} bytes")
            chunks.append(chunk)
        return b"".join(chunks)

    @app.get("/v1/health")
    async def health() -> dict:
        return {
            "status": "ok",
            "model": pipeline.info.model,
            "file": pipeline.info.path.name,
            "version": __version__,
            "uptime_s": round(time.time() - service.started, 1),
            "served": service.served,
            "rejected": service.rejected,
            "pending": service.pending,
        }

    @app.get("/v1/model")
    async def model() -> dict:
        d = pipeline.info.to_dict()
        det = pipeline.detector
        d["runtime"] = {
            "providers": det.active_providers,
            "conf": det.conf,
            "iou": det.iou,
            "vote_iou": det.vote_iou,
            "tta": det.tta,
            "max_det": det.max_det,
            "min_grasp_quality": getattr(pipeline.grasp_params, "min_quality", 0.0),
            "camera": None if pipeline.camera is None else pipeline.camera.to_dict(),
            "robot_frame": pipeline.cam_to_robot is not None,
            "max_upload_bytes": max_upload_bytes,
        }
        return d

    @app.post("/v1/detect")
    async def detect(
        request: Request,
        conf: float | None = Query(None, ge=0.0, le=1.0, description="confidence threshold"),
        iou: float | None = Query(None, ge=0.0, le=1.0, description="NMS IoU threshold"),
        grasp: bool = Query(True, description="extract grasp points"),
        tta: bool | None = Query(None, description="test-time augmentation for this frame (default: the server's)"),
    ):
        ctype = request.headers.get("content-type", "")
        main, _ = _header_params(ctype)
        body = await read_body(request)
        if not body:
            raise HTTPException(400, "empty request body: send an image (multipart field 'image' or raw image/* bytes)")
        depth_bytes = None
        name = None
        if main == "multipart/form-data":
            try:
                parts = parse_multipart(body, ctype)
            except MultipartError as e:
                raise HTTPException(400, f"bad multipart body: {e}") from None
            by_name = {p.name: p for p in parts}
            img = by_name.get("image") or by_name.get("file") or next(
                (p for p in parts if p.filename is not None and p.name != "depth"), None
            )
            if img is None:
                raise HTTPException(400, f"multipart body has no image file field (got fields: {sorted(by_name)})")
            if not img.data:
                raise HTTPException(400, f"image field {img.name!r} is empty")
            image_bytes, name = img.data, img.filename
            if "depth" in by_name:
                depth_bytes = by_name["depth"].data
                if not depth_bytes:
                    raise HTTPException(400, "depth field is empty")
        elif main.startswith("image/") or main in ("application/octet-stream", ""):
            image_bytes = body
        else:
            raise HTTPException(415, f"unsupported Content-Type {main!r}: use multipart/form-data or image/*")

        if service.pending >= service.max_pending:
            service.rejected += 1
            raise HTTPException(503, f"busy: {service.pending} frames waiting; retry later")
        service.pending += 1
        try:
            out = await asyncio.get_running_loop().run_in_executor(
                service.executor, service.process, image_bytes, depth_bytes, conf, iou, grasp, name, tta
            )
        except DepthMismatch as e:
            raise HTTPException(422, str(e)) from None
        except ImageReadError as e:
            raise HTTPException(400, str(e)) from None
        except ValueError as e:
            raise HTTPException(422, str(e)) from None
        except Exception as e:  # a bug, not bad input: say so and keep serving
            log.exception("detect failed")
            return JSONResponse({"detail": f"internal error: {type(e).__name__}: {e}"}, status_code=500)
        finally:
            service.pending -= 1
        service.served += 1
        return out

    return app


def serve(app, host: str = "127.0.0.1", port: int = 8000, log_level: str = "info") -> None:
    import uvicorn

    uvicorn.run(app, host=host, port=port, log_level=log_level, workers=1)


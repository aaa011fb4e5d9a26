"""A real uvicorn server on 127.0.0.1 (free port) in a background thread; every request has a timeout."""

import io
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import httpx
import numpy as np
import pytest
from typer.testing import CliRunner

from edgegrasp.runtime.daemon import MultipartError, create_app, parse_multipart

LIMIT = 256 * 1024


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def server(module_model):
    import uvicorn

    app = create_app(module_model, threads=1, max_upload_bytes=LIMIT)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    deadline = time.monotonic() + 15
    while not srv.started:
        assert th.is_alive() and time.monotonic() < deadline, "server did not start"
        time.sleep(0.05)
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as client:
        client.service = app.state.service  # for tests that need to slow the pipeline down
        yield client
    srv.should_exit = True
    th.join(10)


@pytest.fixture
def image():
    img = np.full((64, 96, 3), 40, np.uint8)
    cv2.circle(img, (48, 32), 12, (200, 200, 200), -1)
    return img


def test_health_and_model(server):
    r = server.get("/v1/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"
    m = server.get("/v1/model").json()
    assert m["names"] == ["plate", "bowl", "cup"] and m["imgsz"] == [64, 64] and m["runtime"]["conf"] == 0.25
    assert m["runtime"]["vote_iou"] == 0.65  # box voting on by default (create_app(vote_iou=...), serve --vote-iou)
    assert m["runtime"]["min_grasp_quality"] == 0.0  # no grasp refused for its quality unless asked (serve --min-grasp-quality)


def test_detect_multipart_and_raw(server, image):
    r = server.post("/v1/detect", files={"image": ("frame.png", png(image), "image/png")})
    assert r.status_code == 200, r.text
    body = r.json()
    assert len(body["objects"]) == 2 and body["source"] == "frame.png" and body["image_size"] == [96, 64]
    assert "grasp" in body["objects"][0] and "pick_order" in body
    assert {"preprocess_ms", "inference_ms", "nms_ms", "grasp_ms", "decode_ms"} <= set(body["timings"])
    raw = server.post("/v1/detect?conf=0.85&grasp=false", content=png(image), headers={"content-type": "image/png"})
    assert raw.status_code == 200 and len(raw.json()["objects"]) == 1 and "grasp" not in raw.json()["objects"][0]


def test_detect_tta_per_request(server, image):
    """?tta=true runs this frame with the mirrored second pass: the toy's centred plate is found by both
    passes (0.9), its off-centre bowl once by each (two boxes at half its 0.72); the server's default stays off."""
    assert server.get("/v1/model").json()["runtime"]["tta"] is False
    scores = {}
    for q in ("", "&tta=false", "&tta=true"):
        r = server.post(f"/v1/detect?grasp=false{q}", content=png(image), headers={"content-type": "image/png"})
        assert r.status_code == 200, r.text
        scores[q] = sorted(round(o["confidence"], 3) for o in r.json()["objects"])
    assert scores[""] == scores["&tta=false"] == [0.72, 0.9]
    assert scores["&tta=true"] == [0.36, 0.36, 0.9]
    bad = server.post("/v1/detect?tta=maybe", content=png(image), headers={"content-type": "image/png"})
    assert bad.status_code == 422


def test_detect_with_depth(server, image):
    depth = np.full(image.shape[:2], 700, np.uint16)
    r = server.post("/v1/detect", files={"image": ("f.png", png(image), "image/png"), "depth": ("d.png", png(depth), "image/png")})
    assert r.status_code == 200, r.text
    wrong_size = server.post("/v1/detect", files={"image": ("f.png", png(image)), "depth": ("d.png", png(depth[:10]))})
    assert wrong_size.status_code == 422 and "depth" in wrong_size.json()["detail"]
    wrong_dtype = server.post("/v1/detect", files={"image": ("f.png", png(image)), "depth": ("d.png", png(image[:, :, 0]))})
    assert wrong_dtype.status_code == 422 and "8-bit" in wrong_dtype.json()["detail"]
    garbage = server.post("/v1/detect", files={"image": ("f.png", png(image)), "depth": ("d.png", b"nope")})
    assert garbage.status_code == 400


@pytest.mark.parametrize(
    "kwargs, status",
    [
        ({"content": b"definitely not an image", "headers": {"content-type": "image/png"}}, 400),
        ({"content": b"", "headers": {"content-type": "image/jpeg"}}, 400),
        ({"content": b"\x89PNG\r\n\x1a\n" + b"\0" * 50, "headers": {"content-type": "image/png"}}, 400),
        ({"content": b"hello", "headers": {"content-type": "text/plain"}}, 415),
        ({"content": b"--x\r\nbroken", "headers": {"content-type": "multipart/form-data; boundary=x"}}, 400),
        ({"files": {"other": ("a.txt", b"hi", "text/plain")}, "data": {"note": "x"}}, 400),
        ({"content": b"\0" * (LIMIT + 10), "headers": {"content-type": "image/png"}}, 413),
    ],
)
def test_garbage_gets_4xx_and_server_keeps_serving(server, image, kwargs, status):
    r = server.post("/v1/detect", **kwargs)
    assert r.status_code == status, r.text
    assert r.json()["detail"]
    assert server.post("/v1/detect", content=png(image), headers={"content-type": "image/png"}).status_code == 200


def test_bad_query_and_chunked_oversize(server, image):
    assert server.post("/v1/detect?conf=2", content=png(image), headers={"content-type": "image/png"}).status_code == 422

    def chunks():  # no Content-Length: the limit is enforced while streaming
        for _ in range(LIMIT // 4096 + 4):
            yield b"\0" * 4096

    r = server.post("/v1/detect", content=chunks(), headers={"content-type": "image/png"})
    assert r.status_code == 413
    assert server.get("/v1/health").status_code == 200


def test_concurrent_requests(server, image):
    data = png(image)
    with ThreadPoolExecutor(4) as ex:
        codes = list(ex.map(lambda _: server.post("/v1/detect", content=data, headers={"content-type": "image/png"}).status_code, range(6)))
    assert codes == [200] * 6


def test_multipart_parser():
    body = (
        b"preamble\r\n--b0\r\nContent-Disposition: form-data; name=\"image\"; filename=\"a b.png\"\r\n"
        b"Content-Type: image/png\r\n\r\n\r\n--b0-not-a-boundary\r\x00\xff\r\n--b0\r\n"
        b"Content-Disposition: form-data; name=depth\r\n\r\nDD\r\n--b0--\r\n"
    )
    parts = parse_multipart(body, 'multipart/form-data; boundary="b0"')
    assert [(p.name, p.filename) for p in parts] == [("image", "a b.png"), ("depth", None)]
    assert parts[0].data == b"\r\n--b0-not-a-boundary\r\x00\xff" and parts[1].data == b"DD"
    for bad, ct in ((body, "multipart/form-data"), (body[:-10], "multipart/form-data; boundary=b0")):
        with pytest.raises(MultipartError):
            parse_multipart(bad, ct)


def test_event_loop_stays_responsive_during_inference(server, image, monkeypatch):
    pipeline = server.service.pipeline
    real_run = pipeline.run

    def slow_run(*args, **kwargs):
        time.sleep(0.8)
        return real_run(*args, **kwargs)

    monkeypatch.setattr(pipeline, "run", slow_run)
    data = png(image)
    with ThreadPoolExecutor(1) as ex:
        fut = ex.submit(server.post, "/v1/detect", content=data, headers={"content-type": "image/png"})
        time.sleep(0.15)
        t0 = time.perf_counter()
        health = server.get("/v1/health")
        latency = time.perf_counter() - t0
        assert health.status_code == 200 and health.json()["pending"] == 1
        assert latency < 0.4, f"health took {latency:.2f} s while a frame was processed"
        assert fut.result(timeout=10).status_code == 200


def test_create_app_passes_vote_iou_to_its_detector(module_model):
    app = create_app(module_model, threads=1, vote_iou=0.0)
    assert app.state.service.pipeline.detector.vote_iou == 0.0


def test_serve_passes_min_grasp_quality_to_the_pipeline(module_model, monkeypatch):
    import edgegrasp.runtime.daemon as daemon
    from edgegrasp.cli import app as cli

    seen = {}
    monkeypatch.setattr(daemon, "serve", lambda application, **kw: seen.update(app=application, **kw))
    r = CliRunner().invoke(cli, ["serve", str(module_model), "--threads", "1", "--port", "8123", "--min-grasp-quality", "0.4"])
    assert r.exit_code == 0, r.output
    assert seen["app"].state.service.pipeline.grasp_params.min_quality == 0.4 and seen["port"] == 8123
    r = CliRunner().invoke(cli, ["serve", str(module_model), "--threads", "1", "--grasp-params",
                                 '{"square_box_refiner_model": "", "min_quality": 0.2}'])
    assert r.exit_code == 0, r.output
    gp = seen["app"].state.service.pipeline.grasp_params
    assert gp.square_box_refiner_model == "" and gp.min_quality == 0.2
    r = CliRunner().invoke(cli, ["serve", str(module_model), "--grasp-params", '{"min_quality": "high"}'])
    assert r.exit_code == 2 and "GraspParams.min_quality: expected float" in r.output


def test_create_app_passes_tta_to_its_detector(module_model):
    app = create_app(module_model, threads=1, tta=True)
    assert app.state.service.pipeline.detector.tta is True
    assert create_app(module_model, threads=1).state.service.pipeline.detector.tta is False

"""Load time and peak memory of one model, measured alone in a fresh process.

    python -m edgegrasp.bench.probe CONFIG.json   ->  one JSON object on stdout

Each model (and thread count) runs in its own interpreter so peaks of
different models never mix. How the peak is read (Linux):

1. import everything the runtime needs, load the frames, and create, run
   and drop one trivial session (a 72-byte Relu model) so onnxruntime's
   one-time process set-up (environment, allocators, kernel registries) is
   not charged to the model (it is reported apart as ``runtime_init_mb``),
   then ``gc.collect()``;
2. reset the kernel's peak-RSS counter by writing ``5`` to
   ``/proc/self/clear_refs`` (Linux >= 4.0), so VmHWM restarts from the
   current RSS;
3. baseline = VmRSS from ``/proc/self/status``;
4. create the onnxruntime session (load time), run the whole pipeline
   (preprocess, inference, NMS, grasps) on the frames ``runs`` times;
5. peak = VmHWM; ``peak_delta_mb`` = peak - baseline is the most resident
   memory the model added at any moment (weights, session arena, activations,
   grasp extraction buffers), ``loaded_delta_mb`` = RSS after the session
   was created - baseline.

Where the counter cannot be reset (not Linux, or clear_refs not writable),
``hwm_reset`` is false and the peak is a conservative upper bound that may
include the imports' own peak.
"""

from __future__ import annotations

import json
import sys


def status_kb() -> dict[str, int]:
    out: dict[str, int] = {}
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    key, val = line.split(":", 1)
                    out[key] = int(val.split()[0])
    except OSError:
        pass
    if "VmRSS" not in out:  # not Linux: resource's max RSS (kB on Linux, bytes on macOS) stands in for both
        import resource

        ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        kb = ru // 1024 if sys.platform == "darwin" else ru
        out = {"VmRSS": int(kb), "VmHWM": int(kb)}
    return out


def reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


#: A valid 72-byte ONNX model (y = Relu(x), x: float [1, 4]) to initialise onnxruntime before the baseline.
_WARM_MODEL = "CAg6PgoMCgF4EgF5IgRSZWx1EgR3YXJtWhMKAXgSDgoMCAESCAoCCAEKAggEYhMKAXkSDgoMCAESCAoCCAEKAggEQgQKABAN"


def _warm_runtime(threads: int | None) -> None:
    import base64

    import numpy as np
    import onnxruntime as ort

    from edgegrasp.runtime.detector import session_options

    sess = ort.InferenceSession(base64.b64decode(_WARM_MODEL), sess_options=session_options(threads),
                                providers=["CPUExecutionProvider"])
    sess.run(None, {"x": np.zeros((1, 4), np.float32)})
    del sess


def probe(cfg: dict) -> dict:
    import gc
    import time

    import cv2  # noqa: F401  (imported before the baseline: it is not the model's memory)
    import numpy as np  # noqa: F401
    import onnxruntime  # noqa: F401

    from edgegrasp.bench.frames import load_frames
    from edgegrasp.bench.models import ModelSpec, open_detector
    from edgegrasp.grasp import extract_grasps  # noqa: F401
    from edgegrasp.runtime import GraspPipeline

    frames = load_frames(cfg["frames"])
    spec = ModelSpec(arg=cfg["path"], path=__import__("pathlib").Path(cfg["path"]), label=cfg.get("label", ""),
                     kind=cfg.get("kind", "edgegrasp"), adapter=cfg.get("adapter"), names=cfg.get("names"),
                     imgsz=tuple(cfg["imgsz"]) if cfg.get("imgsz") else None, tta=bool(cfg.get("tta", False)))
    before_init = status_kb()["VmRSS"]
    _warm_runtime(cfg.get("threads"))
    gc.collect()
    was_reset = reset_peak()
    base = status_kb()["VmRSS"]
    t0 = time.perf_counter()
    det = open_detector(spec, threads=cfg.get("threads"), conf=cfg.get("conf", 0.5), iou=cfg.get("iou", 0.3))
    load_ms = (time.perf_counter() - t0) * 1e3
    loaded = status_kb()["VmRSS"]
    cam = frames[0].camera if frames and frames[0].camera else None
    pipe = GraspPipeline(det, camera=cam)
    t1 = time.perf_counter()
    first_ms = None
    for i in range(max(1, int(cfg.get("runs", 5)))):
        f = frames[i % len(frames)]
        pipe.run(f.bgr, f.depth)
        if first_ms is None:
            first_ms = (time.perf_counter() - t1) * 1e3
    st = status_kb()
    mb = 1.0 / 1024.0
    return {
        "baseline_rss_mb": round(base * mb, 2),
        "loaded_rss_mb": round(loaded * mb, 2),
        "peak_rss_mb": round(st["VmHWM"] * mb, 2),
        "runtime_init_mb": round((base - before_init) * mb, 2),
        "loaded_delta_mb": round((loaded - base) * mb, 2),
        "peak_delta_mb": round(max(0, st["VmHWM"] - base) * mb, 2),
        "load_ms": round(load_ms, 3),
        "first_frame_ms": round(first_ms or 0.0, 3),
        "runs": max(1, int(cfg.get("runs", 5))),
        "hwm_reset": was_reset,
        "method": "fresh process, onnxruntime initialised first; /proc/self/clear_refs=5, then VmHWM - VmRSS "
                  "baseline" if was_reset
        else "fresh process; peak RSS not resettable here: upper bound including imports",
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m edgegrasp.bench.probe CONFIG.json", file=sys.stderr)
        return 2
    with open(argv[0], encoding="utf-8") as fh:
        cfg = json.load(fh)
    try:
        result = probe(cfg)
    except Exception as e:  # reported to the parent as data, not a traceback
        print(json.dumps({"error": f"{type(e).__name__}: {e}"}))
        return 1
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""edgegrasp.bench: latency / memory benchmarks and accuracy-vs-latency comparison reports.

    from edgegrasp.bench import resolve_models, run_benchmark, build_report
    specs = resolve_models(["a.onnx", "b.onnx"], workdir)
    result = run_benchmark(specs, threads=[1, 2], runs=100)        # BenchResult, .to_dict()
    build_report(["weights/yolo-gs-synth-fp32.onnx"], "data.yaml", "out/")   # report.md/.html, results.*

Peers (other detectors' ONNX files) run through small adapters in
`edgegrasp.bench.peers` (YOLOv8 and YOLOX output layouts).

Imports runtime and evaluation; matplotlib only when a report draws its
plots; model_zoo / export only inside the functions that need them. The
submodules load lazily, so `import edgegrasp.bench` is cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "BenchError": "edgegrasp.bench.models",
    "ModelSpec": "edgegrasp.bench.models",
    "resolve_models": "edgegrasp.bench.models",
    "BenchResult": "edgegrasp.bench.benchmark",
    "run_benchmark": "edgegrasp.bench.benchmark",
    "summarize": "edgegrasp.bench.benchmark",
    "environment": "edgegrasp.bench.env",
    "bench_frames": "edgegrasp.bench.frames",
    "ADAPTERS": "edgegrasp.bench.peers",
    "PeerDetector": "edgegrasp.bench.peers",
    "YOLOv8Detector": "edgegrasp.bench.peers",
    "YOLOXDetector": "edgegrasp.bench.peers",
    "model_complexity": "edgegrasp.bench.complexity",
    "build_report": "edgegrasp.bench.report",
    "run_robustness": "edgegrasp.bench.robustness",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'edgegrasp.bench' has no attribute {name!r}")

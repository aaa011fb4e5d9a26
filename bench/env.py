"""The machine a benchmark or report ran on: CPU model, cores, threads, library versions, date.

Library versions are read from the installed distributions' metadata, so
asking for torch's version does not import torch (the robot install has none).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import socket
from importlib import metadata
from typing import Sequence

#: Distributions whose versions every report records (None where not installed).
LIBRARIES = {
    "edgegrasp": "edgegrasp",
    "onnxruntime": "onnxruntime",
    "numpy": "numpy",
    "opencv": "opencv-python-headless",
    "torch": "torch",
    "onnx": "onnx",
    "matplotlib": "matplotlib",
    "faster_coco_eval": "faster-coco-eval",
}
_OPENCV_DISTS = ("opencv-python-headless", "opencv-python", "opencv-contrib-python-headless", "opencv-contrib-python")


def _version(dist: str) -> str | None:
    dists = _OPENCV_DISTS if dist in _OPENCV_DISTS else (dist,)
    for d in dists:
        try:
            return metadata.version(d)
        except metadata.PackageNotFoundError:
            continue
    return None


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "Hardware", "cpu model") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def cpu_flags() -> list[str]:
    """The SIMD extensions that matter for onnxruntime CPU speed (AVX2, AVX-512 VNNI, AMX ...)."""
    wanted = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8", "amx_bf16", "neon", "asimd")
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    have = set(value.split())
                    return [f for f in wanted if f in have]
    except OSError:
        pass
    return []


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def environment(threads: Sequence[int] | None = None, providers: Sequence[str] | None = None) -> dict:
    """One JSON-friendly dict describing the machine and software (written into every report)."""
    try:
        import onnxruntime as ort

        available = list(ort.get_available_providers())
    except Exception:  # pragma: no cover - onnxruntime is a base dependency
        available = []
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        load = None
    return {
        "date": _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds"),
        "machine": socket.gethostname(),
        "platform": platform.platform(),
        "arch": platform.machine(),
        "cpu": cpu_model(),
        "cpu_flags": cpu_flags(),
        "cores": os.cpu_count(),
        "usable_cores": usable_cores(),
        "threads": list(threads) if threads is not None else None,
        "load_average": load,
        "python": platform.python_version(),
        "libraries": {name: _version(dist) for name, dist in LIBRARIES.items()},
        "onnxruntime_providers": available,
        "providers_used": list(providers) if providers is not None else ["CPUExecutionProvider"],
    }


def environment_lines(env: dict) -> list[tuple[str, str]]:
    """(label, value) pairs for the report's environment block."""
    libs = ", ".join(f"{k} {v}" for k, v in env.get("libraries", {}).items() if v)
    missing = [k for k, v in env.get("libraries", {}).items() if not v]
    rows = [
        ("Date", env.get("date", "")),
        ("Machine", f"{env.get('machine', '')} ({env.get('platform', '')})"),
        ("CPU", f"{env.get('cpu', '')} [{', '.join(env.get('cpu_flags') or []) or 'no flags read'}]"),
        ("Cores", f"{env.get('cores')} logical, {env.get('usable_cores')} usable by this process"),
        ("Threads benchmarked", ", ".join(str(t) for t in env.get("threads") or []) or "-"),
        ("Load average at start", ", ".join(str(x) for x in env.get("load_average") or []) or "-"),
        ("Python", env.get("python", "")),
        ("Libraries", libs + (f" (not installed: {', '.join(missing)})" if missing else "")),
        ("onnxruntime providers", ", ".join(env.get("onnxruntime_providers") or []) + "; used: "
         + ", ".join(env.get("providers_used") or [])),
    ]
    return rows

"""Real frames to time on: synthetic dish scenes (with depth and camera), else the bundled sample photos.

Timing on a blank or random tensor hides what NMS and grasp extraction cost
on a frame full of dishes, so the benchmark always runs real scenes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class BenchFrame:
    bgr: np.ndarray  # H x W x 3 uint8, what a camera driver hands over
    depth: np.ndarray | None = None  # H x W uint16 millimetres (synthetic scenes)
    camera: dict | None = None  # intrinsics (CameraIntrinsics.from_dict form)
    name: str = ""


def synthetic_frames(n: int, size: int = 416, seed: int = 0) -> list[BenchFrame]:
    """n scenes from edgegrasp.synth.render_scene (deterministic for seed)."""
    from edgegrasp.synth import render_scene

    frames = []
    for i in range(n):
        sc = render_scene(seed * 100_003 + i, imgsz=int(size))
        frames.append(BenchFrame(np.ascontiguousarray(sc.image[..., ::-1]), sc.depth_mm, sc.camera.to_dict(),
                                 f"synth-{seed}-{i}"))
    return frames


def sample_frames(n: int) -> list[BenchFrame]:
    """Up to n of the bundled tableware photos (edgegrasp.samples), cycled when n is larger."""
    import cv2

    from edgegrasp.samples import tableware_yaml

    folder = tableware_yaml().parent / "images"
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if not files:
        raise FileNotFoundError(f"no sample photos in {folder}")
    imgs = [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in files]
    return [BenchFrame(imgs[i % len(imgs)], None, None, files[i % len(files)].name) for i in range(n)]


def bench_frames(n: int = 8, size: int = 416, source: str = "auto", seed: int = 0) -> tuple[list[BenchFrame], str]:
    """(frames, a description for the report). source: auto | synthetic | samples."""
    if source not in ("auto", "synthetic", "samples"):
        raise ValueError(f"frame source must be auto, synthetic or samples, got {source!r}")
    if source in ("auto", "synthetic"):
        try:
            frames = synthetic_frames(n, size, seed)
            return frames, f"{n} synthetic dish scenes ({size}x{size}, edgegrasp.synth.render_scene, seed {seed}, with depth)"
        except ImportError:
            if source == "synthetic":
                raise
    frames = sample_frames(n)
    h, w = frames[0].bgr.shape[:2]
    return frames, f"{n} bundled tableware photos (edgegrasp.samples, e.g. {w}x{h}, no depth)"


def save_frames(frames: list[BenchFrame], path: Path) -> Path:
    """Frames -> one .npz (for the memory probe subprocesses)."""
    import json

    arrays = {}
    for i, f in enumerate(frames):
        arrays[f"bgr{i}"] = f.bgr
        if f.depth is not None:
            arrays[f"depth{i}"] = f.depth
    cams = [f.camera for f in frames]
    arrays["meta"] = np.frombuffer(json.dumps({"n": len(frames), "cameras": cams,
                                               "names": [f.name for f in frames]}).encode(), np.uint8)
    np.savez(path, **arrays)
    return path


def load_frames(path: Path) -> list[BenchFrame]:
    import json

    with np.load(path) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        return [BenchFrame(z[f"bgr{i}"], z[f"depth{i}"] if f"depth{i}" in z else None, meta["cameras"][i],
                           meta["names"][i]) for i in range(meta["n"])]


__all__ = ["BenchFrame", "bench_frames", "load_frames", "sample_frames", "save_frames", "synthetic_frames"]

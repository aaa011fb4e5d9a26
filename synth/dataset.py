"""Write a synthetic dataset to disk in the layout of docs/CONTRACTS.md.

Scene i of split s is rendered from SeedSequence(seed, spawn_key=(s_index, i))
(the same child that SeedSequence(seed).spawn() would hand out), so the
output depends only on (seed, split, i): the worker count does not change a
byte. Every file is written to a temporary name and renamed into place;
data.yaml is written last (and removed first), so a dataset without data.yaml
is incomplete.

COCO annotations.json: image ids = scene index, category ids = class ids
(0-based, the same as the YOLO rows), annotation ids from 1; bbox is the
visible pixel-edge box [x, y, w, h]; area = visible pixel count. Extra keys per
annotation: fully_visible, occluded_fraction, grasp_uv.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from edgegrasp.fileio import atomic_write_text
from edgegrasp.synth.camera import Camera
from edgegrasp.synth.catalogue import NAMES, SHAPES
from edgegrasp.synth.render import render_scene

SPLITS = ("train", "val", "test")
SUBDIRS = ("images", "labels", "depth", "truth")


def scene_seed(seed: int, split: str, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(seed), spawn_key=(SPLITS.index(split), int(index)))


def _write(path: Path, data: bytes) -> None:
    """Write-then-rename without fsync (thousands of small files; data.yaml marks completion)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def yolo_rows(objects: list, width: int, height: int) -> str:
    rows = []
    for o in objects:
        x1, y1, x2, y2 = o.bbox
        rows.append(f"{o.class_id} {(x1 + x2) / 2 / width:.6f} {(y1 + y2) / 2 / height:.6f} "
                    f"{(x2 - x1) / width:.6f} {(y2 - y1) / height:.6f}")
    return "\n".join(rows) + ("\n" if rows else "")


def _init_worker() -> None:
    cv2.setNumThreads(1)  # one process per core: OpenCV's own threads only fight each other


def _job(args: tuple) -> dict:
    out, split, i, seed, imgsz = args
    scene = render_scene(scene_seed(seed, split, i), imgsz)
    name = f"{i:06d}"
    root = Path(out) / split
    ok, png = cv2.imencode(".png", np.ascontiguousarray(scene.image[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    _write(root / "images" / f"{name}.png", png.tobytes())
    ok, dpng = cv2.imencode(".png", scene.depth_mm, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    _write(root / "depth" / f"{name}.png", dpng.tobytes())
    _write(root / "labels" / f"{name}.txt", yolo_rows(scene.objects, imgsz, imgsz).encode())
    truth = scene.truth_dict(f"{split}/images/{name}.png")
    _write(root / "truth" / f"{name}.json", json.dumps(truth, separators=(",", ":")).encode())
    return {"index": i, "file_name": f"{name}.png",
            "objects": [(o.class_id, o.bbox, o.fully_visible, o.occluded_fraction, o.visible_px, o.grasp_uv)
                        for o in scene.objects]}


def _coco(records: list[dict], imgsz: int) -> dict:
    """COCO instances with the project's one id convention (docs/CONTRACTS.md): ids start at 1."""
    images, anns = [], []
    for r in records:
        images.append({"id": r["index"] + 1, "file_name": r["file_name"], "width": imgsz, "height": imgsz})
        for cid, (x1, y1, x2, y2), fully, occ, vis, guv in r["objects"]:
            anns.append({"id": len(anns) + 1, "image_id": r["index"] + 1, "category_id": cid + 1,
                         "bbox": [x1, y1, x2 - x1, y2 - y1], "area": float(vis), "iscrowd": 0,
                         "fully_visible": fully, "occluded_fraction": occ, "grasp_uv": guv})
    cats = [{"id": i + 1, "name": n, "supercategory": s.value} for i, (n, s) in enumerate(zip(NAMES, SHAPES))]
    return {"info": {"description": "edgegrasp synthetic dish scenes"}, "images": images, "annotations": anns,
            "categories": cats}


def _clean_split(root: Path) -> None:
    for sub in SUBDIRS:
        d = root / sub
        d.mkdir(parents=True, exist_ok=True)
        for p in d.iterdir():
            if p.is_file() and (p.stem.isdigit() or p.name.endswith(".tmp")):
                p.unlink()
    (root / "annotations.json").unlink(missing_ok=True)


def data_yaml_text(splits: dict[str, int]) -> str:
    lines = ["# edgegrasp synthetic dish scenes (edgegrasp synth)", "path: ."]
    for s in splits:
        lines.append(f"{s}: {s}/images")
    lines.append(f"nc: {len(NAMES)}")
    lines.append("names:")
    lines += [f"  {i}: {n}" for i, n in enumerate(NAMES)]
    lines.append("shapes:")
    lines += [f"  {i}: {s.value}" for i, s in enumerate(SHAPES)]
    return "\n".join(lines) + "\n"


def generate_dataset(out: str | os.PathLike, n_train: int, n_val: int, seed: int = 0, imgsz: int = 416,
                     workers: int = 2, n_test: int = 0, progress: Callable[[str, int, int], Any] | None = None,
                     summary: dict | None = None) -> Path:
    """Render and write a dataset; returns the path of its data.yaml (written last).

    progress: optional callback (split, done, total), called once with done = 0 per split and after
    every scene (the CLI draws a rich progress bar with it).
    summary: if a dict is given it is filled with counts and timings.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "data.yaml").unlink(missing_ok=True)
    splits = {s: n for s, n in (("train", n_train), ("val", n_val), ("test", n_test)) if n > 0 or s != "test"}
    cam = Camera.from_fov(imgsz)
    t0 = time.perf_counter()
    cls_count: Counter = Counter()
    n_obj = n_full = 0
    pool = get_context("spawn").Pool(workers, initializer=_init_worker) if workers > 1 else None
    cv_threads = cv2.getNumThreads()
    if pool is None:
        cv2.setNumThreads(1)
    try:
        for split, n in splits.items():
            root = out / split
            _clean_split(root)
            if progress:
                progress(split, 0, n)
            jobs = [(str(out), split, i, seed, imgsz) for i in range(n)]
            it = pool.imap(_job, jobs, chunksize=4) if pool else map(_job, jobs)
            records = []
            for r in it:
                records.append(r)
                for o in r["objects"]:
                    cls_count[o[0]] += 1
                    n_obj += 1
                    n_full += bool(o[2])
                if progress:
                    progress(split, len(records), n)
            _write(root / "annotations.json", json.dumps(_coco(records, imgsz)).encode())
    finally:
        cv2.setNumThreads(cv_threads)
        if pool:
            pool.close()
            pool.join()
    atomic_write_text(out / "camera.json", json.dumps(cam.to_dict(), indent=2) + "\n")
    atomic_write_text(out / "data.yaml", data_yaml_text(splits))
    secs = time.perf_counter() - t0
    if summary is not None:
        n_img = sum(splits.values())
        summary.update({
            "out": str(out), "data_yaml": str(out / "data.yaml"), "images": dict(splits), "seed": seed,
            "imgsz": imgsz, "workers": workers, "objects": n_obj,
            "per_class": {NAMES[c]: cls_count.get(c, 0) for c in range(len(NAMES))},
            "per_shape": {s.value: sum(cls_count.get(c, 0) for c in range(len(NAMES)) if SHAPES[c] is s)
                          for s in dict.fromkeys(SHAPES)},
            "fully_visible_fraction": round(n_full / max(n_obj, 1), 4),
            "seconds": round(secs, 2), "scenes_per_s": round(n_img / max(secs, 1e-9), 2),
        })
    return out / "data.yaml"


def load_truth(path: str | os.PathLike) -> dict:
    """Read one truth/NNNNNN.json (or a dataset root + image path) into a dict with numpy arrays.

    Each object gets `bbox`, `grasp_uv`, `grasp_xyz`, `center_uv` as float arrays,
    `grasp_candidates_uv` and `outline` as [K, 2] arrays.
    """
    p = Path(path)
    if p.suffix == ".png":  # an image path: find its truth file
        p = p.parent.parent / "truth" / (p.stem + ".json")
    d = json.loads(p.read_text())
    for o in d["objects"]:
        for k in ("bbox", "grasp_uv", "grasp_xyz", "center_uv"):
            o[k] = np.asarray(o[k], dtype=np.float64)
        for k in ("grasp_candidates_uv", "outline"):
            o[k] = np.asarray(o[k], dtype=np.float64).reshape(-1, 2)
    return d

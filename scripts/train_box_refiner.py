#!/usr/bin/env python
"""Train a box refiner (edgegrasp.grasp.box_refiner) on the shipped detector's boxes of synthetic scenes.

Scenes come from `render_scene(seed)` for seeds that neither the detector nor the
grasp benchmark uses (default 300000 onwards; validation 400000 onwards). Odd
seeds are drawn with 2 to 4 irregular or square dishes among 0 to 3 others
(stacked by layer, as the generator does), even seeds as the generator's own
scenes. The detector (`--detector`, the shipped INT8 file by default) runs on
every scene; each whole, unoccluded dish of `--shapes` that it finds (IoU
>= 0.35) gives four samples: the detector's box, two copies of it with every
side moved by a normal 4 % of its length, and the truth box moved by up to
1.5 px (so that a right box stays right). Validation uses the detector's boxes
only. Inputs are made by the package's own `box_refiner.network_input`.

The network (`HeatNet`): a small conv stack at 1/2 and 1/8 of the input, whose
features are reduced along y for the x coordinates and along x for the y
coordinates; a 1-D conv head per axis gives a distribution over positions for
the box's two sides and the centroid (an irregular dish's grasp point, a square's centre), whose expectation is the answer (a
localisation head, not a regression from pooled features: the first version,
a conv stack with a dense layer, fitted its training boxes no better than its
validation boxes, max-side p95 22 px against the detector's 21). The network
also takes the detector's class of the box (one-hot over the classes of
--shapes; `--no-class`: without), which scales and shifts its feature channels
and joins the heads' input; a `--class-dropout` share of each batch sees zeros,
so that it also answers without a class. Why: a crop of chopsticks across a
fish dish is one crop for two detections (without the class, session 21's
network fitted its own training boxes no better than unseen ones). Loss: Huber on each side's
and the centroid's error in per cent of the truth box diagonal; training
mirrors and rotates the crops (the 8 symmetries of the square). The ONNX file is
written atomically, with the class names in its metadata, and a JSON record beside it (seeds,
counts, validation errors per dish name of the detector's boxes and of the refined ones, with the
class and with it hidden). `--cache DIR` keeps the collected sample sets (about 2 GB for the
irregular training set) and reads them back on the next run with the same settings.

    .venv/bin/python scripts/train_box_refiner.py --epochs 40       # weights/grasp-box-refiner.onnx (irregular), ~60 min on 2 cores
    .venv/bin/python scripts/train_box_refiner.py --shapes square   # weights/grasp-box-refiner-square.onnx (20 epochs), ~34 min
    .venv/bin/python scripts/train_box_refiner.py --scenes 40 --val-scenes 10 --epochs 1 --out /tmp/r.onnx
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_grasp_centroid import d4, d4_point, export, fit  # noqa: E402

from edgegrasp.datasets.dataset import box_iou  # noqa: E402
from edgegrasp.fileio import atomic_path, atomic_write_text  # noqa: E402
from edgegrasp.grasp import box_refiner as br  # noqa: E402

S = br.INPUT_PX
_DETECTOR = None


def scene(seed: int, shapes: tuple, imgsz: int):
    """Odd seeds: a scene crowded with dishes of `shapes`; even seeds: the generator's own."""
    from edgegrasp.synth import render_scene
    from edgegrasp.synth.render import BY_NAME, NAMES

    if seed % 2 == 0:
        return render_scene(seed, imgsz=imgsz)
    rng = np.random.default_rng(seed)
    mine = [n for n in NAMES if BY_NAME[n].shape.value in shapes]
    names = [str(rng.choice(mine)) for _ in range(int(rng.integers(2, 5)))]
    names += [str(rng.choice(NAMES)) for _ in range(int(rng.integers(0, 4)))]
    names.sort(key=lambda n: BY_NAME[n].layer)  # lower layers first: sticks lie across bowls
    return render_scene(seed, imgsz=imgsz, objects=names)


def _sample(image: np.ndarray, box: np.ndarray, truth: np.ndarray, centroid: np.ndarray):
    """(maps, target grid x0 y0 x1 y1 cx cy, px per grid unit x / y), or None for a tiny box."""
    if box[2] - box[0] < 6 or box[3] - box[1] < 6:
        return None
    reg = br.input_region(box, image.shape[:2])
    maps = br.network_input(np.ascontiguousarray(image[reg[1]:reg[3], reg[0]:reg[2]]), reg)
    x0, y0, x1, y1 = reg
    sx, sy = (x1 - x0) / 2.0, (y1 - y0) / 2.0
    pts = np.array([truth[0], truth[1], truth[2], truth[3], centroid[0] + 0.5, centroid[1] + 0.5])
    y = (pts - np.array([x0, y0] * 3)) / np.array([sx, sy] * 3) - 1.0
    return maps, y.astype(np.float32), np.array([sx, sy], np.float32)


def centroid_target(o) -> np.ndarray:
    """The centroid output's truth (pixel centres) for a scene object: an irregular dish's grasp point
    (its hull centroid); for other shapes the dish's centre (a square's grasp candidates are its edge
    midpoints, which a crop cannot tell apart)."""
    return np.asarray(o.grasp_candidates_uv if o.shape == "irregular" else o.center_uv, np.float64).reshape(-1, 2)[0]


def matched_dishes(sc, dets, want) -> list[tuple]:
    """(object, truth box, the detector's box or None, its class name or None) of each whole,
    unoccluded object of the scene for which `want(object)` holds and whose truth box keeps 3 px off
    the border; each detection goes to the first object it overlaps by IoU 0.35 or more, the best."""
    H, W = sc.image.shape[:2]
    used: set[int] = set()
    out = []
    for o in sc.objects:
        if not want(o) or not o.fully_visible or o.occluded_fraction > 0:
            continue
        tb = np.asarray(o.bbox, np.float64)
        if tb[0] <= 2 or tb[1] <= 2 or tb[2] >= W - 3 or tb[3] >= H - 3:
            continue
        best, bi = 0.35, None
        for k in range(len(dets)):
            v = float(box_iou(tb, dets.xyxy[k])[0, 0]) if k not in used else 0.0
            if v >= best:
                best, bi = v, k
        if bi is None:
            out.append((o, tb, None, None))
            continue
        used.add(bi)
        out.append((o, tb, dets.xyxy[bi].astype(np.float64), dets.class_name(bi)))
    return out


def scene_samples(args: tuple) -> list[tuple]:
    """The samples of one scene: (maps, target, scale, truth diagonal, dish name, kind, the detector
    box's largest side error px, the detector's class name); kind 0 is the detector's box, 1 a moved
    copy of it, 2 the truth box moved by up to 1.5 px."""
    global _DETECTOR
    seed, detector, shapes, imgsz, train = args
    if _DETECTOR is None:
        from edgegrasp.runtime.detector import Detector

        _DETECTOR = Detector(detector, threads=1)
    sc = scene(seed, shapes, imgsz)
    dets = _DETECTOR.detect(sc.image, color="rgb")
    rng = np.random.default_rng(seed + 1)
    out = []
    for o, tb, db, det_class in matched_dishes(sc, dets, lambda o: o.shape in shapes):
        if db is None:
            continue
        cen = centroid_target(o)
        boxes = [(0, db)]
        if train:
            side = np.array([db[2] - db[0], db[3] - db[1]] * 2)
            boxes += [(1, db + rng.normal(0, 0.04, 4) * side) for _ in range(2)] + [(2, tb + rng.uniform(-1.5, 1.5, 4))]
        for kind, b in boxes:
            s = _sample(sc.image, b, tb, cen)
            if s is not None:
                out.append((*s, float(math.hypot(tb[2] - tb[0], tb[3] - tb[1])), o.name, kind, float(np.abs(db - tb).max()), det_class))
    return out


def make_set(seed0: int, n: int, detector: str, shapes: tuple, imgsz: int, workers: int, train: bool) -> dict:
    """The samples of scenes seed0 .. seed0 + n - 1 as arrays; the maps as float16 (standardised
    values of a few units: half the memory of 80 k samples, 2 GB, at no cost to the fit)."""
    jobs = [(s, detector, shapes, imgsz, train) for s in range(seed0, seed0 + n)]
    if workers > 1:
        with Pool(workers) as pool:
            rows = [r for rs in pool.imap(scene_samples, jobs, chunksize=16) for r in rs]
    else:
        rows = [r for job in jobs for r in scene_samples(job)]
    if not rows:
        sys.exit(f"no {'/'.join(shapes)} dishes found in scenes {seed0}..{seed0 + n - 1}")
    return {
        "x": np.stack([r[0] for r in rows]).astype(np.float16), "y": np.stack([r[1] for r in rows]), "scale": np.stack([r[2] for r in rows]),
        "diag": np.array([r[3] for r in rows], np.float32), "name": np.array([r[4] for r in rows]),
        "kind": np.array([r[5] for r in rows]), "det_err": np.array([r[6] for r in rows], np.float32),
        "det_class": np.array([r[7] for r in rows]),
    }  # fmt: skip


def cached_set(cache: Path | None, seed0: int, n: int, detector: str, shapes: tuple, imgsz: int, workers: int,
               train: bool) -> dict:
    """`make_set`, kept in `cache` as npz and reused when the same set is asked for again."""
    if cache is None:
        return make_set(seed0, n, detector, shapes, imgsz, workers, train)
    path = cache / f"{'-'.join(shapes)}_{Path(detector).stem}_{imgsz}_{seed0}_{n}_{int(train)}.npz"
    if path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    d = make_set(seed0, n, detector, shapes, imgsz, workers, train)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **d)
    return d


def build_net(n_classes: int = 0):
    """HeatNet; with `n_classes`, also conditioned on the detector's class (a one-hot vector, zeros
    for a class it was not trained on): the class scales and shifts the 2-D features' channels (FiLM)
    and joins the 1-D heads' input."""
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    def cbr(i: int, o: int, s: int = 1):
        return nn.Sequential(nn.Conv2d(i, o, 3, stride=s, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU())

    class Head1D(nn.Module):
        """Logits over the L positions of one axis for (side 0, side 1, centroid); their expectation."""

        def __init__(self, cin: int, L: int) -> None:
            super().__init__()
            self.net = nn.Sequential(
                nn.Conv1d(cin, 64, 5, padding=2), nn.ReLU(), nn.Conv1d(64, 64, 5, padding=4, dilation=2), nn.ReLU(),
                nn.Conv1d(64, 3, 1),
            )  # fmt: skip
            self.register_buffer("pos", (torch.arange(L, dtype=torch.float32) * 2 + 1) / L - 1)

        def forward(self, f):
            return (F.softmax(self.net(f), -1) * self.pos).sum(-1)

    class HeatNet(nn.Module):
        def __init__(self, c=(16, 24, 32, 48), k: int = 0) -> None:
            super().__init__()
            self.k = k
            self.stem, self.a = cbr(3, c[0], 2), cbr(c[0], c[1])
            self.b, self.d = cbr(c[1], c[2]), cbr(c[2], c[3])
            cin = 2 * c[1] + c[3] + k
            self.hx, self.hy = Head1D(cin, br.GRID_CELLS), Head1D(cin, br.GRID_CELLS)
            if k:
                self.film_a, self.film_d = nn.Linear(k, 2 * c[1]), nn.Linear(k, 2 * c[3])

        @staticmethod
        def _film(f, film, cls):
            g, b = film(cls).chunk(2, 1)
            return f * (1 + g[:, :, None, None]) + b[:, :, None, None]

        def forward(self, x, cls=None):
            A = self.a(self.stem(x))  # 1/2 of the input: where the sides are found
            D = self.d(F.max_pool2d(self.b(F.max_pool2d(A, 2)), 2))  # 1/8: which dish, its context
            if self.k:
                A, D = self._film(A, self.film_a, cls), self._film(D, self.film_d, cls)
            fx = [A.amax(2), A.mean(2), F.interpolate(D.mean(2), scale_factor=4, mode="nearest")]
            fy = [A.amax(3), A.mean(3), F.interpolate(D.mean(3), scale_factor=4, mode="nearest")]
            if self.k:
                c = cls[:, :, None].expand(-1, -1, br.GRID_CELLS)
                fx, fy = fx + [c], fy + [c]
            px, py = self.hx(torch.cat(fx, 1)), self.hy(torch.cat(fy, 1))
            return torch.stack([px[:, 0], py[:, 0], px[:, 1], py[:, 1], px[:, 2], py[:, 2]], 1)

    return HeatNet(k=n_classes)


def one_hot(det_class: np.ndarray, classes: list[str]) -> np.ndarray:
    """(N, len(classes)) float32 one-hot rows of the detector's class names; zeros for other names."""
    out = np.zeros((len(det_class), len(classes)), np.float32)
    for j, name in enumerate(classes):
        out[det_class == name, j] = 1.0
    return out


def d4_target(y, g: int):
    """Element g of the square's symmetries on targets (N, 6): box corners re-sorted, the centroid moved."""
    import torch

    a, b = d4_point(y[:, :2], g), d4_point(y[:, 2:4], g)
    return torch.cat([torch.minimum(a, b), torch.maximum(a, b), d4_point(y[:, 4:], g)], 1)


def errors_px(out, y, scale):
    """Per-sample px errors: (N, 4) of the sides, (N,) of the centroid."""
    import torch

    side = ((out[:, :4] - y[:, :4]) * scale.repeat(1, 2)).abs()
    return side, torch.sqrt((((out[:, 4:] - y[:, 4:]) * scale) ** 2).sum(1) + 1e-9)


def train(tr: dict, epochs: int, lr: float, batch: int, log, classes: list[str] | None = None,
          class_dropout: float = 0.15) -> "object":
    """The trained net; with `classes`, conditioned on the detector's class, which is hidden (zeros)
    from a `class_dropout` share of each batch so that the net also answers without one."""
    import torch

    torch.manual_seed(0)
    net = build_net(len(classes or ()))
    x, y, sc, dg = (torch.from_numpy(tr[k]) for k in ("x", "y", "scale", "diag"))
    cls = torch.from_numpy(one_hot(tr["det_class"], classes)) if classes else None

    def batch_loss(idx, g: int):
        s = sc[idx][:, [1, 0]] if g & 4 else sc[idx]
        xb = d4(x[idx].float(), g)
        if cls is None:
            out = net(xb)
        else:
            keep = (torch.rand(len(idx)) >= class_dropout).float()[:, None]
            out = net(xb, cls[idx] * keep)
        side, cen = errors_px(out, d4_target(y[idx], g), s)
        pct = torch.cat([side, cen[:, None]], 1) * (100.0 / dg[idx][:, None])
        return torch.nn.functional.huber_loss(pct, torch.zeros_like(pct), delta=1.0)

    return fit(net, len(x), batch_loss, epochs, lr, batch, log)


def evaluate(net, va: dict, classes: list[str] | None = None, with_class: bool = True) -> dict:
    """Per dish name: the largest side error (px) of the detector's boxes and of the refined ones, and
    the refined centroid's px error (median, p95); a class-conditioned net is given the detector's
    class (`with_class`) or none."""
    import torch

    x = torch.from_numpy(va["x"]).float()
    with torch.no_grad():
        if classes:
            c = torch.from_numpy(one_hot(va["det_class"], classes))
            out = net(x, c if with_class else torch.zeros_like(c))
        else:
            out = net(x)
    side, cen = errors_px(out, torch.from_numpy(va["y"]), torch.from_numpy(va["scale"]))
    ref, cen = side.max(1).values.numpy(), cen.numpy()
    out_stats = {}
    for name in ["all"] + sorted(set(va["name"].tolist())):
        m = np.ones(len(ref), bool) if name == "all" else va["name"] == name
        out_stats[name] = {"n": int(m.sum()), "detector_side_px": _stats(va["det_err"][m]),
                           "refined_side_px": _stats(ref[m]), "centroid_px": _stats(cen[m])}  # fmt: skip
    return out_stats


def export_refiner(net, path: Path, classes: list[str] | None) -> None:
    """The refiner as ONNX, written atomically: input "maps" (N, 3, S, S), and with `classes` also
    "class" (N, len(classes)) one-hot with the class names in the metadata (`br.CLASSES_KEY`, JSON)."""
    if not classes:
        export(net, path, S, "box")
        return
    import torch

    export(net, path, S, "box", extra={"class": torch.zeros(1, len(classes))},
           metadata={br.CLASSES_KEY: json.dumps(list(classes))})


def _stats(px: np.ndarray) -> dict:
    return {"med": round(float(np.median(px)), 3), "p95": round(float(np.percentile(px, 95)), 3)}


def main(argv: list[str] | None = None) -> int:
    from edgegrasp.weights import WEIGHTS_DIR

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=14000)
    ap.add_argument("--seed", type=int, default=300000, help="first training scene seed")
    ap.add_argument("--val-scenes", type=int, default=2000)
    ap.add_argument("--val-seed", type=int, default=400000)
    ap.add_argument("--detector", default=str(WEIGHTS_DIR / "yolo-gs-relu-synth_int8.onnx"))
    ap.add_argument("--shapes", default="irregular", help="comma-separated shape types")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--out", type=Path, help="default: the shipped file of the one shape type in --shapes")
    ap.add_argument("--no-class", dest="class_input", action="store_false",
                    help="no class input (the detector's class, one-hot over the classes of --shapes)")
    ap.add_argument("--class-dropout", type=float, default=0.15, help="share of samples shown without their class")
    ap.add_argument("--cache", type=Path, help="folder to keep the collected sample sets in (reused when there)")
    a = ap.parse_args(argv)
    if not (a.seed + a.scenes <= a.val_seed or a.val_seed + a.val_scenes <= a.seed):
        sys.exit("--seed and --val-seed ranges overlap")
    shapes = tuple(s.strip() for s in a.shapes.split(",") if s.strip())
    if a.out is None:
        if len(shapes) != 1 or shapes[0] not in br.SHIPPED:
            sys.exit(f"--out is needed: no shipped refiner file for --shapes {a.shapes}")
        a.out = WEIGHTS_DIR / br.SHIPPED[shapes[0]]
    log = lambda s: print(s, flush=True)  # noqa: E731
    t0 = time.time()
    tr = cached_set(a.cache, a.seed, a.scenes, a.detector, shapes, a.imgsz, a.workers, True)
    va = cached_set(a.cache, a.val_seed, a.val_scenes, a.detector, shapes, a.imgsz, a.workers, False)
    log(f"{len(tr['x'])} training samples, {len(va['x'])} validation dishes ({time.time() - t0:.0f} s)")
    import torch

    from edgegrasp.synth.render import BY_NAME, NAMES

    classes = [n for n in NAMES if BY_NAME[n].shape.value in shapes] if a.class_input else None
    torch.set_num_threads(max(1, a.workers))
    net = train(tr, a.epochs, a.lr, a.batch, log, classes, a.class_dropout)
    val = evaluate(net, va, classes)
    log("validation: " + json.dumps(val["all"]))
    record_val = {"seeds": [a.val_seed, a.val_seed + a.val_scenes - 1], "detector_boxes": val}
    if classes:
        record_val["detector_boxes_no_class"] = evaluate(net, va, classes, with_class=False)
        log("validation without the class: " + json.dumps(record_val["detector_boxes_no_class"]["all"]))
    export_refiner(net, a.out, classes)
    record = {
        "model": a.out.name, "input_px": S, "margin": br.MARGIN, "detector": Path(a.detector).name, "shapes": list(shapes),
        "classes": classes, "class_dropout": a.class_dropout if classes else None,
        "train": {"seeds": [a.seed, a.seed + a.scenes - 1], "samples": int(len(tr["x"]))},
        "epochs": a.epochs, "lr": a.lr, "batch": a.batch, "val": record_val,
        "seconds": round(time.time() - t0),
    }  # fmt: skip
    atomic_write_text(a.out.with_suffix(".json"), json.dumps(record, indent=1) + "\n")
    log(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

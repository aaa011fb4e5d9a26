#!/usr/bin/env python
"""Train the stick-strip network (edgegrasp.grasp.stick_net) on the shipped pipeline's chopstick grasps.

Scenes come from `render_scene(seed)` for seeds that neither the detector, the
grasp benchmark nor the other crop networks use (default 600000 onwards;
validation 700000 onwards). Two seeds in three hold one or two chopstick pairs
among 0 to 4 other dishes (stacked by layer, as the generator does); the third
is the generator's own scene. A `--vary-length` share (half) of the training
pairs is 0.55 to 1.3 times the catalogue's length with the catalogue's stick
thickness, so the network also sees pairs thicker or thinner for their length
than the generator's own; the validation pairs are the catalogue's. The
detector (`--detector`, the shipped INT8 file) runs on every scene; each whole,
unoccluded pair that it finds (IoU >= 0.35) goes through `extract_grasp` with
the default GraspParams and no stick network: its grasp point, yaw and
(refined) box define the strip (`stick_net.strip_frame`, `stick_net.strip_maps`,
the package's own code), and the generator's hull centroid is the target. For
training, each pair also gives the same with its truth box moved by up to
1.5 px, and each of the two with the point moved along the axis (normal, 4 px)
and across it (1.5 px) and the yaw turned (1.5 deg), twice: 6 samples a pair.
Validation: the detector's boxes only, as the pipeline gives them.

The network: three blocks of two 3x3 conv + BN + ReLU with 2x2 max pooling
(16, 32, 48 channels), one more conv (64), a dense layer (128) and the two
outputs; loss Huber (1 px) on the pixel error along and across; each batch
mirrored along and across at random. The ONNX file is written atomically,
with a JSON record beside it (seeds, counts, validation errors against the
point the pipeline gave before).

    .venv/bin/python scripts/train_stick_net.py                  # weights/grasp-stick.onnx, ~35 min on 2 cores
    .venv/bin/python scripts/train_stick_net.py --scenes 60 --val-scenes 30 --epochs 1 --out /tmp/s.onnx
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
from train_box_refiner import matched_dishes  # noqa: E402
from train_grasp_centroid import export  # noqa: E402

from edgegrasp.fileio import atomic_write_text  # noqa: E402
from edgegrasp.grasp import stick_net as sn  # noqa: E402

_DETECTOR = None
STICKS = "chopsticks"


def scene(seed: int, imgsz: int, vary: float = 0.5):
    from edgegrasp.synth import render_scene
    from edgegrasp.synth.render import BY_NAME, NAMES

    if seed % 3 == 0:
        return render_scene(seed, imgsz=imgsz)
    rng = np.random.default_rng(seed)
    lo, hi = BY_NAME[STICKS].size_m
    # half the pairs shorter or longer than the catalogue's (its sticks' thickness stays): pairs of other
    # proportions than the generator's 0.06-0.09 width to length (drawn pairs outside it fooled a
    # network trained on the catalogue's alone)
    sticks = [{"name": STICKS, **({"size_m": float(rng.uniform(0.55 * lo, 1.3 * hi))} if vary and rng.random() < vary else {})}
              for _ in range(int(rng.integers(1, 3)))]
    others = [{"name": str(rng.choice(NAMES))} for _ in range(int(rng.integers(0, 5)))]
    objects = sorted(sticks + others, key=lambda o: BY_NAME[o["name"]].layer)  # lower layers first: sticks lie across bowls
    return render_scene(seed, imgsz=imgsz, objects=objects)


def scene_samples(args: tuple) -> list[tuple]:
    """(maps, target, px per strip unit along / across, the pipeline's point in strip units, kind)
    per sample of one scene; kind 0: the detector's box, 2: the truth box moved by up to 1.5 px."""
    global _DETECTOR
    seed, detector, imgsz, train, vary = args
    from edgegrasp.grasp import GraspParams, extract_grasp_geometry
    from edgegrasp.grasp import extract as ex

    if _DETECTOR is None:
        from edgegrasp.runtime.detector import Detector

        _DETECTOR = Detector(detector, threads=1)
    sc = scene(seed, imgsz, vary if train else 0.0)
    img = sc.image
    dets = _DETECTOR.detect(img, color="rgb")
    rng = np.random.default_rng(seed + 7)
    p = GraspParams(irregular_stick_model="")  # the point and box the stick network is given
    out = []
    for o, tb, db, det_class in matched_dishes(sc, dets, lambda o: o.name == STICKS):
        boxes = [] if db is None else [(0, db, det_class)]
        if train:
            boxes.append((2, tb + rng.uniform(-1.5, 1.5, 4), STICKS))
        target = np.asarray(o.grasp_uv, np.float64)
        for kind, b, cname in boxes:
            g, _ = extract_grasp_geometry(img, b, "irregular", params=p, class_name=cname)
            if not g.ok:
                continue
            rb = np.asarray(ex._refined_box(img, b, ex.box_refiner.setting(p, "irregular"), "irregular", p, cname)[0])
            p0 = np.array([g.u, g.v])
            variants = [(p0, g.yaw_deg)]
            if train:
                for _ in range(2):
                    a = math.radians(g.yaw_deg + 90.0)
                    d, n = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
                    variants.append((p0 + rng.normal(0, 4.0) * d + rng.normal(0, 1.5) * n, g.yaw_deg + rng.normal(0, 1.5)))
            for q, yaw in variants:
                fr = sn.strip_frame(q, yaw, rb)
                if fr[3] - fr[2] < 20:
                    continue
                out.append((sn.strip_maps(img, q, fr), sn.to_strip(target, q, fr).astype(np.float32),
                            np.float32((fr[3] - fr[2]) / 2), np.float32(fr[4]), sn.to_strip(p0, q, fr).astype(np.float32), kind))
    return out


def make_set(seed0: int, n: int, detector: str, imgsz: int, workers: int, train: bool, vary: float = 0.0) -> dict:
    jobs = [(s, detector, imgsz, train, vary) for s in range(seed0, seed0 + n)]
    if workers > 1:
        with Pool(workers) as pool:
            rows = [r for rs in pool.imap(scene_samples, jobs, chunksize=8) for r in rs]
    else:
        rows = [r for job in jobs for r in scene_samples(job)]
    if not rows:
        sys.exit(f"no chopstick pairs found in scenes {seed0}..{seed0 + n - 1}")
    return {"x": np.stack([r[0] for r in rows]).astype(np.float16), "y": np.stack([r[1] for r in rows]),
            "st": np.array([r[2] for r in rows]), "ss": np.array([r[3] for r in rows]),
            "y0": np.stack([r[4] for r in rows]), "kind": np.array([r[5] for r in rows])}  # fmt: skip


def build_net():
    import torch.nn as nn

    def cbr(i: int, o: int) -> list:
        return [nn.Conv2d(i, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True)]

    h, w = sn.STRIP_HW
    return nn.Sequential(
        *cbr(3, 16), *cbr(16, 16), nn.MaxPool2d(2), *cbr(16, 32), *cbr(32, 32), nn.MaxPool2d(2),
        *cbr(32, 48), *cbr(48, 48), nn.MaxPool2d(2), *cbr(48, 64),
        nn.Flatten(), nn.Linear(64 * (h // 8) * (w // 8), 128), nn.ReLU(inplace=True), nn.Linear(128, 2),
    )  # fmt: skip


def errors_px(out: np.ndarray, y: np.ndarray, st: np.ndarray, ss: np.ndarray) -> np.ndarray:
    return np.hypot((out[:, 0] - y[:, 0]) * st, (out[:, 1] - y[:, 1]) * ss)


def predict(net, x: np.ndarray) -> np.ndarray:
    import torch

    net.eval()
    with torch.no_grad():
        return np.concatenate([net(torch.from_numpy(x[i:i + 512].astype(np.float32))).numpy() for i in range(0, len(x), 512)])


def train(tr: dict, va: dict, epochs: int, lr: float, batch: int, log):
    import torch
    import torch.nn.functional as F

    net = build_net()
    X, Y = torch.from_numpy(tr["x"]), torch.from_numpy(tr["y"])
    ST, SS = torch.from_numpy(tr["st"]), torch.from_numpy(tr["ss"])
    opt = torch.optim.AdamW(net.parameters(), lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * ((len(X) + batch - 1) // batch), pct_start=0.2)
    for ep in range(epochs):
        net.train()
        perm, tot, t0 = torch.randperm(len(X)), 0.0, time.time()
        for i in range(0, len(X), batch):
            idx = perm[i:i + batch]
            x, y = X[idx].float(), Y[idx].clone()
            if torch.rand(()) < 0.5:  # mirrored along the sticks
                x, y[:, 0] = x.flip(3), -y[:, 0]
            if torch.rand(()) < 0.5:  # and across
                x, y[:, 1] = x.flip(2), -y[:, 1]
            o = net(x)
            d = torch.stack([(o[:, 0] - y[:, 0]) * ST[idx], (o[:, 1] - y[:, 1]) * SS[idx]], 1)
            loss = F.smooth_l1_loss(d, torch.zeros_like(d), beta=1.0)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot += loss.item() * len(idx)
        e = errors_px(predict(net, va["x"]), va["y"], va["st"], va["ss"])
        log(f"epoch {ep + 1}/{epochs}  loss {tot / len(X):.3f}  validation px median {np.median(e):.2f} p95 "
            f"{np.percentile(e, 95):.2f}  {time.time() - t0:.0f} s")
    return net.eval()


def _stats(px: np.ndarray) -> dict:
    return {"med": round(float(np.median(px)), 3), "p95": round(float(np.percentile(px, 95)), 3),
            "over_6px": int((px > 6).sum())}


def main(argv: list[str] | None = None) -> int:
    from edgegrasp.weights import WEIGHTS_DIR

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=600000, help="first training scene seed")
    ap.add_argument("--val-scenes", type=int, default=1500)
    ap.add_argument("--val-seed", type=int, default=700000)
    ap.add_argument("--detector", default=str(WEIGHTS_DIR / "yolo-gs-relu-synth_int8.onnx"))
    ap.add_argument("--vary-length", type=float, default=0.5,
                    help="share of the training pairs 0.55-1.3x the catalogue's length (0: the catalogue's only)")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--out", type=Path, default=WEIGHTS_DIR / sn.SHIPPED_NAME)
    a = ap.parse_args(argv)
    if not (a.seed + a.scenes <= a.val_seed or a.val_seed + a.val_scenes <= a.seed):
        sys.exit("--seed and --val-seed ranges overlap")
    log = lambda s: print(s, flush=True)  # noqa: E731
    t0 = time.time()
    tr = make_set(a.seed, a.scenes, a.detector, a.imgsz, a.workers, True, a.vary_length)
    va = make_set(a.val_seed, a.val_scenes, a.detector, a.imgsz, a.workers, False)
    log(f"{len(tr['x'])} training samples, {len(va['x'])} validation pairs ({time.time() - t0:.0f} s)")
    import torch

    torch.set_num_threads(max(1, a.workers))
    net = train(tr, va, a.epochs, a.lr, a.batch, log)
    out = predict(net, va["x"])
    val = {"seeds": [a.val_seed, a.val_seed + a.val_scenes - 1], "pairs": int(len(va["x"])),
           "network_px": _stats(errors_px(out, va["y"], va["st"], va["ss"])),
           "pipeline_before_px": _stats(errors_px(va["y0"], va["y"], va["st"], va["ss"]))}  # fmt: skip
    log("validation: " + json.dumps(val))
    export(net, a.out, sn.STRIP_HW, "ts")
    record = {
        "model": a.out.name, "strip_hw": list(sn.STRIP_HW), "t_margin": sn.T_MARGIN, "s_half": sn.S_HALF,
        "detector": Path(a.detector).name,
        "train": {"seeds": [a.seed, a.seed + a.scenes - 1], "samples": int(len(tr["x"])), "vary_length": a.vary_length},
        "epochs": a.epochs, "lr": a.lr, "batch": a.batch, "val": val, "seconds": round(time.time() - t0),
    }  # fmt: skip
    atomic_write_text(a.out.with_suffix(".json"), json.dumps(record, indent=1) + "\n")
    log(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

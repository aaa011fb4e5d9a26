#!/usr/bin/env python
"""Train the irregular-dish centroid network (edgegrasp.grasp.centroid_net) on synthetic scenes.

Scenes come from `render_scene(seed)` for seeds that the grasp benchmark never
uses (default 100000 onwards; `bench_grasp.py` tunes on 1000 / 5000 and holds
out 3000 / 9000 / 11000). Every irregular dish that is whole, unoccluded and
off the border gives `--copies` samples: its truth box, then boxes jittered by
up to `--jitter` px per coordinate (a detector's boxes are not exact). Each
sample goes through the same work crop as `extract_grasp` (margin, uint8,
`work_px` downscaling) and the same `network_input`; the target is the hull
centroid that the generator records (grasp_candidates_uv[0]).

Loss: Huber on the point error in per cent of the box diagonal. Training
mirrors and rotates the crops (the 8 symmetries of the square); the exported
graph averages over `--symmetries` of them (default 2: the crop and its half
turn, so that it has no bias toward either end of a dish). The ONNX file is
written atomically with a JSON record beside it (seeds, counts, epochs,
validation error per dish name on `--val-scenes` scenes from `--val-seed`).

    .venv/bin/python scripts/train_grasp_centroid.py            # ~25 min on 2 cores
    .venv/bin/python scripts/train_grasp_centroid.py --scenes 400 --val-scenes 100 --epochs 2 --out /tmp/c.onnx
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np

from edgegrasp.fileio import atomic_path, atomic_write_text
from edgegrasp.grasp import GraspParams
from edgegrasp.grasp import centroid_net as cn
from edgegrasp.grasp.extract import _work_crop

S = cn.INPUT_PX


def dish_samples(image, box, truth, name, copies, jitter, gray, rng, p: GraspParams) -> list[tuple]:
    """`copies` samples of one dish: (maps, grid target, px per grid unit x / y, box diagonal px, name)."""
    H, W = image.shape[:2]
    m = p.border_margin_px
    out = []
    for k in range(copies):
        b = np.asarray(box, np.float64) + (rng.uniform(-jitter, jitter, 4) if k else 0.0)
        if b[0] <= m or b[1] <= m or b[2] >= W - 1 - m or b[3] >= H - 1 - m or min(b[2] - b[0], b[3] - b[1]) < p.min_box_px:
            continue
        crop, (cx0, cy0), (sx, sy) = _work_crop(image, tuple(b), None, p)
        # gray frames give a flat chroma map: some jittered copies are shown gray too
        pix = crop.gray if k and rng.random() < gray else crop.color
        maps, reg = cn.network_input(pix, crop.box)
        t = np.array([(truth[0] - cx0 + 0.5) * sx - 0.5, (truth[1] - cy0 + 0.5) * sy - 0.5])
        scale = np.array([0.5 * (reg[2] - reg[0]) / sx, 0.5 * (reg[3] - reg[1]) / sy])
        out.append((maps, cn.to_grid(t, reg).astype(np.float32), scale.astype(np.float32), float(np.hypot(*(b[2:] - b[:2]))), name))
    return out


def scene_samples(args: tuple[int, int, float, float, int, int]) -> list[tuple]:
    """The samples of one scene: its whole, unoccluded irregular dishes, and `n_random` random
    dishes (`paste_random_dish`), each drawn on its own copy of the scene."""
    seed, copies, jitter, gray, n_random, imgsz = args
    from edgegrasp.synth import render_scene

    sc = render_scene(seed, imgsz=imgsz)
    p = GraspParams()
    rng = np.random.default_rng(seed)
    out = []
    for o in sc.objects:
        if o.shape == "irregular" and o.fully_visible and o.occluded_fraction == 0:
            truth = np.asarray(o.grasp_candidates_uv, np.float64).reshape(-1, 2)[0]
            out += dish_samples(sc.image, o.bbox, truth, o.name, copies, jitter, gray, rng, p)
    for _ in range(n_random):
        drawn = paste_random_dish(sc.image, rng)
        if drawn is not None:
            out += dish_samples(*drawn, "random shape", copies, jitter, gray, rng, p)
    return out


def _sticks(rng: np.random.Generator) -> list[np.ndarray]:
    """One or two straight sticks along x, 2 long: uniform or tapered, a pair nearly parallel."""
    w = rng.uniform(0.03, 0.09)
    taper = 1.0 if rng.random() < 0.4 else rng.uniform(0.4, 0.9)  # tip width / back width
    if rng.random() < 0.4:
        return [np.array([[-1, -w / 2], [1, -w * taper / 2], [1, w * taper / 2], [-1, w / 2]])]
    gap_back = rng.uniform(0.0, 1.5) * w
    gap_tip = gap_back * rng.uniform(0.2, 1.2)
    parts = []
    for sgn in (-1, 1):
        yb, yt = sgn * (gap_back + w) / 2, sgn * (gap_tip + w * taper) / 2
        parts.append(np.array([[-1, yb - w / 2], [1, yt - w * taper / 2], [1, yt + w * taper / 2], [-1, yb + w / 2]]))
    return parts


def random_outline(rng: np.random.Generator, size: float) -> list[np.ndarray]:
    """A random irregular dish about the origin, `size` px long, as its filled parts: a lobed blob,
    a leaf with uneven halves, a teardrop or fish-like body with a tail, a random polygon, or
    straight sticks (one or a pair, uniform or tapered). The synthetic catalogue has five irregular
    dishes (its chopsticks always taper); these keep the network from learning only their offsets."""
    t = np.linspace(0, 2 * np.pi, 160, endpoint=False)
    kind = rng.integers(5)
    if kind == 0:  # lobed blob
        r = np.ones_like(t)
        for k in range(2, 6):
            r += rng.uniform(0, 0.14) * np.cos(k * t + rng.uniform(0, 2 * np.pi))
        parts = [np.stack([r * np.cos(t), r * np.sin(t) * rng.uniform(0.35, 1.0)], 1)]
    elif kind == 1:  # leaf: pointed ends, one half fuller
        y = np.sin(t) * np.abs(np.sin(t)) ** rng.uniform(0.1, 0.8) * rng.uniform(0.25, 0.6)
        y *= 1 + rng.uniform(-0.4, 0.4) * np.cos(t) + rng.uniform(-0.15, 0.15) * np.sin(3 * t)
        parts = [np.stack([np.cos(t), y], 1)]
    elif kind == 2:  # teardrop / fish: a round body tapering to a point or a fanned tail
        x = np.cos(t)
        y = np.sin(t) * rng.uniform(0.3, 0.6) * (0.55 + 0.45 * np.cos(t)) ** rng.uniform(0.5, 1.5)
        body = np.stack([x, y], 1)
        if rng.random() < 0.5:
            w = rng.uniform(0.15, 0.45)
            tail = np.array([[-1.15, w], [-0.9, 0.0], [-1.15, -w]])
            body = cv2.convexHull(np.concatenate([body[x > -0.85], tail]).astype(np.float32)).reshape(-1, 2).astype(np.float64)
        parts = [body]
    elif kind == 3:  # random polygon
        a = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(5, 10)))
        r = rng.uniform(0.5, 1.0, len(a))
        parts = [np.stack([r * np.cos(a), r * np.sin(a) * rng.uniform(0.35, 1.0)], 1)]
    else:
        parts = _sticks(rng)
    allp = np.concatenate(parts)
    scale = size / np.ptp(allp, axis=0).max()  # the longer side: `size` px
    th = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]) * scale
    return [q @ rot.T for q in parts]


def paste_random_dish(img: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Draw a random irregular dish onto a copy of a scene: (image, pixel-edge box, hull centroid)."""
    H, W = img.shape[:2]
    parts = random_outline(rng, rng.uniform(0.1, 0.33) * min(H, W))
    allp = np.concatenate(parts)
    lo, hi = allp.min(0), allp.max(0)
    c = rng.uniform(-lo + 4, np.array([W, H]) - hi - 5)
    parts, allp = [q + c for q in parts], allp + c
    out = img.astype(np.float32)
    colour = rng.uniform(25, 250, 3)
    wells = len(parts) == 1 and rng.random() < 0.6  # a darker inner well, as dishes have
    for scale, shade in ((1.0, 1.0),) + (((rng.uniform(0.6, 0.9), rng.uniform(0.8, 1.1)),) if wells else ()):
        m = np.zeros((H, W), np.uint8)
        polys = [np.round((q.mean(0) + (q - q.mean(0)) * scale) * 16).astype(np.int32) for q in parts]
        cv2.fillPoly(m, polys, 255, cv2.LINE_AA, 4)
        a = m.astype(np.float32)[..., None] / 255.0
        out = out * (1 - a) + colour * shade * a
    out += rng.normal(0, rng.uniform(1, 6), out.shape)
    hull = cv2.convexHull(allp.astype(np.float32)).reshape(-1, 2)
    mom = cv2.moments(hull)
    if mom["m00"] < 30:
        return None
    box = np.array([lo[0] + c[0] + 0.5, lo[1] + c[1] + 0.5, hi[0] + c[0] + 0.5, hi[1] + c[1] + 0.5])
    return np.clip(out, 0, 255).astype(np.uint8), box, np.array([mom["m10"], mom["m01"]]) / mom["m00"]


def make_set(seed0: int, n: int, copies: int, jitter: float, gray: float, n_random: int, imgsz: int, workers: int) -> dict:
    jobs = [(s, copies, jitter, gray, n_random, imgsz) for s in range(seed0, seed0 + n)]
    if workers > 1:
        with Pool(workers) as pool:
            rows = [r for rs in pool.imap(scene_samples, jobs, chunksize=16) for r in rs]
    else:
        rows = [r for job in jobs for r in scene_samples(job)]
    if not rows:
        sys.exit(f"no irregular dishes in scenes {seed0}..{seed0 + n - 1}")
    return {
        "x": np.stack([r[0] for r in rows]), "y": np.stack([r[1] for r in rows]),
        "scale": np.stack([r[2] for r in rows]), "diag": np.array([r[3] for r in rows], np.float32),
        "name": np.array([r[4] for r in rows]),
    }  # fmt: skip


def channels(width: float) -> list[int]:
    """The four conv blocks' channels: 16, 24, 32, 48 times `width` (the convolutions are nearly all
    of the inference time, which goes with the square of the width)."""
    return [max(4, int(round(c * width))) for c in (16, 24, 32, 48)]


def build_net(width: float = 1.0):
    import torch.nn as nn

    def blk(i: int, o: int) -> list:
        return [nn.Conv2d(i, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU()]

    c1, c2, c3, c4 = channels(width)
    return nn.Sequential(
        *blk(3, c1), nn.MaxPool2d(2), *blk(c1, c2), nn.MaxPool2d(2), *blk(c2, c3), nn.MaxPool2d(2),
        *blk(c3, c4), nn.MaxPool2d(2), nn.Flatten(), nn.Linear(c4 * (S // 16) ** 2, 48), nn.ReLU(), nn.Linear(48, 2),
    )  # fmt: skip


def d4(x, g: int):
    """Element g (0..7) of the square's symmetry group on maps (N, C, S, S), last axis = x."""
    if g & 4:
        x = x.transpose(2, 3)
    if g & 1:
        x = x.flip(3)
    if g & 2:
        x = x.flip(2)
    return x


def d4_point(y, g: int):
    """The same element on grid points (N, 2)."""
    import torch

    if g & 4:
        y = y[:, [1, 0]]
    return y * torch.tensor([-1.0 if g & 1 else 1.0, -1.0 if g & 2 else 1.0])


def d4_point_inverse(y, g: int):
    import torch

    y = y * torch.tensor([-1.0 if g & 1 else 1.0, -1.0 if g & 2 else 1.0])
    return y[:, [1, 0]] if g & 4 else y


GROUPS = {1: (0,), 2: (0, 3), 8: tuple(range(8))}  # 3: both flips, the half turn


def symmetric(net, n_sym: int):
    """The trained net averaged over `n_sym` symmetries (GROUPS): f(x) = mean_g g^-1 net(g x).
    With the half turn a crop and its rotation by 180 deg give opposite offsets (no bias to a side)."""
    import torch

    group = GROUPS[n_sym]

    class _Sym(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, x):
            if len(group) == 1:
                return self.inner(x)
            n = x.shape[0]
            ys = self.inner(torch.cat([d4(x, g) for g in group], 0))
            return torch.stack([d4_point_inverse(ys[i * n:(i + 1) * n], g) for i, g in enumerate(group)], 0).mean(0)

    return _Sym(net).eval()


def point_error_px(pred, y, scale, diag):
    """Per-sample error in image px and in per cent of the box diagonal."""
    import torch

    px = torch.sqrt((((pred - y) * scale) ** 2).sum(1) + 1e-9)
    return px, 100.0 * px / diag


def fit(net, n: int, batch_loss, epochs: int, lr: float, batch: int, log) -> "object":
    """AdamW with a one-cycle lr over `epochs` of `n` samples in shuffled batches; `batch_loss(idx, g)`
    is the loss of samples `idx` under the square's symmetry g (0..7, drawn per batch)."""
    import torch

    opt = torch.optim.AdamW(net.parameters(), lr, weight_decay=1e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * ((n + batch - 1) // batch))
    for ep in range(epochs):
        net.train()
        perm, tot, t0 = torch.randperm(n), 0.0, time.time()
        for i in range(0, n, batch):
            idx = perm[i:i + batch]
            loss = batch_loss(idx, int(torch.randint(8, ())))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            tot += loss.item() * len(idx)
        log(f"epoch {ep + 1}/{epochs}  loss {tot / n:.3f}  {time.time() - t0:.0f} s")
    return net.eval()


def train(tr: dict, epochs: int, lr: float, batch: int, log, width: float = 1.0) -> "object":
    import torch

    torch.manual_seed(0)
    net = build_net(width)
    x, y, sc, dg = (torch.from_numpy(tr[k]) for k in ("x", "y", "scale", "diag"))

    def batch_loss(idx, g: int):
        s = sc[idx][:, [1, 0]] if g & 4 else sc[idx]
        _, pct = point_error_px(net(d4(x[idx], g)), d4_point(y[idx], g), s, dg[idx])
        return torch.nn.functional.huber_loss(pct, torch.zeros_like(pct), delta=2.0)

    return fit(net, len(x), batch_loss, epochs, lr, batch, log)


def evaluate(sym, va: dict) -> dict:
    import torch

    with torch.no_grad():
        pred = sym(torch.from_numpy(va["x"]))
        px, _ = point_error_px(pred, torch.from_numpy(va["y"]), torch.from_numpy(va["scale"]), torch.from_numpy(va["diag"]))
    px = px.numpy()
    out = {"all": _stats(px)}
    for name in sorted(set(va["name"].tolist())):
        out[name] = _stats(px[va["name"] == name])
    return out


def _stats(px: np.ndarray) -> dict:
    return {"n": int(len(px)), "px_med": round(float(np.median(px)), 3), "px_p95": round(float(np.percentile(px, 95)), 3)}


def export(net, path: Path, size: "int | tuple[int, int]" = S, output: str = "xy", extra: dict | None = None,
           metadata: dict[str, str] | None = None) -> None:
    """The network as ONNX (input "maps" (N, 3, size, size), or (N, 3, h, w) for a size (h, w), then the
    inputs of `extra`, name -> an example tensor of batch one; output `output`; `metadata` as the model's
    properties), written atomically."""
    import torch

    h, w = (size, size) if isinstance(size, int) else size
    inputs = {"maps": torch.zeros(1, 3, h, w), **(extra or {})}
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer notes on the constant sign vectors of the symmetries
        torch.onnx.export(
            net, tuple(inputs.values()), str(tmp), dynamo=False, opset_version=17, do_constant_folding=True,
            input_names=list(inputs), output_names=[output],
            dynamic_axes={**{k: {0: "n"} for k in inputs}, output: {0: "n"}},
        )  # fmt: skip
        if metadata:
            import onnx

            model = onnx.load(str(tmp))
            onnx.helper.set_model_props(model, metadata)
            onnx.save(model, str(tmp))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=100000, help="first training scene seed")
    ap.add_argument("--val-scenes", type=int, default=600)
    ap.add_argument("--val-seed", type=int, default=200000)
    ap.add_argument("--copies", type=int, default=3, help="samples per dish: the truth box, then jittered boxes")
    ap.add_argument("--jitter", type=float, default=2.0, help="box jitter, px per coordinate")
    ap.add_argument("--gray", type=float, default=0.2, help="share of the jittered copies shown as gray crops")
    ap.add_argument("--random-dishes", type=int, default=1, help="random irregular dishes drawn per scene")
    ap.add_argument("--width", type=float, default=1.0, help="channel multiplier of the conv blocks (channels())")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--symmetries", type=int, choices=sorted(GROUPS), default=2, help="averaged in the exported graph")
    ap.add_argument("--out", type=Path, default=cn.shipped_path())
    a = ap.parse_args(argv)
    if not (a.seed + a.scenes <= a.val_seed or a.val_seed + a.val_scenes <= a.seed):
        sys.exit("--seed and --val-seed ranges overlap")
    log = lambda s: print(s, flush=True)  # noqa: E731
    t0 = time.time()
    tr = make_set(a.seed, a.scenes, a.copies, a.jitter, a.gray, a.random_dishes, a.imgsz, a.workers)
    va = make_set(a.val_seed, a.val_scenes, 1, 0.0, 0.0, a.random_dishes, a.imgsz, a.workers)
    log(f"{len(tr['x'])} training samples, {len(va['x'])} validation dishes ({time.time() - t0:.0f} s)")
    net = train(tr, a.epochs, a.lr, a.batch, log, a.width)
    val = {str(k): evaluate(symmetric(net, k), va) for k in GROUPS}
    for k, v in val.items():
        log(f"validation, {k} symmetries: " + json.dumps(v["all"]))
    export(symmetric(net, a.symmetries), a.out)
    record = {
        "model": a.out.name, "input_px": S, "margin": cn.MARGIN,
        "train": {"seeds": [a.seed, a.seed + a.scenes - 1], "samples": int(len(tr["x"])), "copies": a.copies, "jitter_px": a.jitter, "gray": a.gray, "random_dishes": a.random_dishes},
        "channels": channels(a.width), "epochs": a.epochs, "lr": a.lr, "batch": a.batch, "symmetries": a.symmetries,
        "val": {"seeds": [a.val_seed, a.val_seed + a.val_scenes - 1], "truth_boxes": val[str(a.symmetries)],
                "by_symmetries": {k: v["all"] for k, v in val.items()}},
        "seconds": round(time.time() - t0),
    }  # fmt: skip
    atomic_write_text(a.out.with_suffix(".json"), json.dumps(record, indent=1) + "\n")
    log(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

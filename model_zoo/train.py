"""Training loop: mosaic + augmentation, SimOTA, BCE + CIoU, Adam(0.937, 0.999), warm-up then cosine, EMA.

Runs on one process or several through torch.distributed (torchrun; gloo on
CPU). Checkpoints (`last.pt` every epoch, `best.pt` on the best validation
fitness) are written atomically; `resume` continues a killed run from
`last.pt` exactly: the sampler order and every augmentation draw depend only
on (seed, epoch, index), and the optimiser, EMA and RNG state are restored.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Sampler

from edgegrasp.datasets import DetectionDataset, load_dataset
from edgegrasp.model_zoo.augment import AugmentConfig
from edgegrasp.model_zoo.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from edgegrasp.model_zoo.data import TrainDataset, collate
from edgegrasp.model_zoo.losses import DetectionLoss
from edgegrasp.model_zoo.variants import build_model


@dataclass
class TrainConfig:
    data: str
    model: str = "yolo-gs"
    epochs: int = 100
    batch: int = 16  # global batch, split over processes
    imgsz: int = 416
    val_imgsz: int | None = None  # validate at the deployment size when training smaller (default: imgsz)
    lr0: float = 1e-3
    lr_min: float = 1e-5
    warmup_epochs: float = 1.0
    weight_decay: float = 5e-4
    betas: tuple[float, float] = (0.937, 0.999)
    ema: bool = True
    ema_decay: float = 0.9998
    close_mosaic: int = 5  # final epochs trained without mosaic (and with milder augmentation)
    l1_epochs: int = 0  # final epochs with YOLOX's L1 box term added to the loss (losses.DetectionLoss)
    l1_weight: float = 1.0
    # {class name: factor} on that class's CIoU box term (losses.DetectionLoss); the rest stay at 1
    class_box_weights: dict[str, float] = field(default_factory=dict)
    workers: int = 1
    seed: int = 0
    out: str = "runs/train"
    init: str | None = None  # start from this checkpoint's weights (layers whose shapes match)
    cache: bool = True
    val_split: str = "val"
    threads: int | None = None
    max_steps: int | None = None  # stop after this many optimiser steps in total (tests, smoke runs)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["betas"] = list(self.betas)
        d["augment"] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.augment).items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        aug = d.pop("augment", {}) or {}
        aug = AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in aug.items()})
        known = {f.name for f in fields(cls)}
        d = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in known}
        return cls(**d, augment=aug)


class ModelEMA:
    """Exponential moving average of weights; decay ramps up over the first ~2000 updates (YOLOX)."""

    def __init__(self, model: torch.nn.Module, decay: float = 0.9998, updates: int = 0):
        import copy

        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay = decay
        self.updates = updates

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / 2000))
        msd = model.state_dict()
        for k, v in self.module.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


class EpochSampler(Sampler[int]):
    """A permutation that depends only on (seed, epoch), sharded by rank for DDP."""

    def __init__(self, n: int, seed: int, rank: int = 0, world: int = 1):
        self.n, self.seed, self.rank, self.world = n, seed, rank, world
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self) -> Iterator[int]:
        g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
        perm = torch.randperm(self.n, generator=g).tolist()
        total = len(self) * self.world
        perm = (perm * (total // max(1, self.n) + 1))[:total]  # repeat the start so every shard is equally long
        return iter(perm[self.rank :: self.world])

    def __len__(self) -> int:
        return math.ceil(self.n / self.world)


def lr_at(step: int, total_steps: int, warmup_steps: int, lr0: float, lr_min: float) -> float:
    """Linear warm-up from lr0/100 to lr0, then cosine decay to lr_min."""
    if step < warmup_steps:
        return lr0 * (0.01 + 0.99 * step / max(1, warmup_steps))
    t = (step - warmup_steps) / max(1, total_steps - warmup_steps)
    return lr_min + 0.5 * (lr0 - lr_min) * (1 + math.cos(math.pi * min(1.0, t)))


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on conv weights only, never on BatchNorm or biases."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (decay if p.ndim > 1 else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def fitness(metrics: dict) -> float:
    return 0.1 * float(metrics.get("map50") or 0.0) + 0.9 * float(metrics.get("map50_95") or 0.0)


def _targets(targets: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    return [(t[:, 1:5], t[:, 0].long()) for t in targets]


def _dist_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return rank, world


def _load_init(model: torch.nn.Module, path: str) -> int:
    """Copy every tensor of the checkpoint whose name and shape match (transfer learning)."""
    src = load_checkpoint(path).state_dict
    own = model.state_dict()
    matched = {k: v for k, v in src.items() if k in own and own[k].shape == v.shape}
    own.update(matched)
    model.load_state_dict(own)
    return len(matched)


class Logger:
    """Rich progress on a terminal, a plain line every `every` steps otherwise (background runs)."""

    def __init__(self, enabled: bool, every: int = 20):
        self.enabled = enabled
        self.every = every
        self.tty = sys.stdout.isatty()
        self._progress = None

    def start_epoch(self, epoch: int, epochs: int, steps: int):
        if not self.enabled:
            return
        if self.tty:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._progress = Progress(
                TextColumn(f"epoch {epoch + 1}/{epochs}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"), TimeRemainingColumn(),
            )
            self._progress.start()
            self._task = self._progress.add_task("train", total=steps, info="")
        self._epoch, self._epochs, self._steps = epoch, epochs, steps

    def step(self, i: int, info: str) -> None:
        if not self.enabled:
            return
        if self._progress is not None:
            self._progress.update(self._task, completed=i + 1, info=info)
        elif (i + 1) % self.every == 0 or i + 1 == self._steps:
            print(f"epoch {self._epoch + 1}/{self._epochs} step {i + 1}/{self._steps} {info}", flush=True)

    def end_epoch(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None

    def line(self, text: str) -> None:
        if self.enabled:
            print(text, flush=True)


def closing_augment(aug: AugmentConfig) -> AugmentConfig:
    """The milder augmentation of the final `close_mosaic` epochs: no mosaic, no rotation, little shift,
    and a zoom within 0.8-1.2 that also stays inside the run's own range (true size if the two do not overlap)."""
    lo, hi = max(aug.scale[0], 0.8), min(aug.scale[1], 1.2)
    return AugmentConfig(**{**asdict(aug), "mosaic": 0.0, "degrees": 0.0, "translate": 0.05,
                            "scale": (lo, hi) if lo <= hi else (1.0, 1.0)})


def class_box_weight_list(weights: dict[str, float], names: list[str]) -> list[float] | None:
    """{class name: factor} -> one factor per class id (1 where not named); None when empty.
    Raises ValueError naming a class the dataset does not have."""
    if not weights:
        return None
    unknown = sorted(set(weights) - set(names))
    if unknown:
        raise ValueError(f"class box weights name {', '.join(unknown)}, not classes of this dataset ({', '.join(names)})")
    return [float(weights.get(n, 1.0)) for n in names]


def train(cfg: TrainConfig | None, resume: str | None = None, verbose: bool = True,
          on_epoch: Callable[[int, dict], None] | None = None) -> dict:
    """Train; returns a summary dict (paths of best/last, final metrics, throughput).

    With `resume`, the run's saved configuration is used; from `cfg` only the
    run-time settings that do not change the result (workers, threads,
    max_steps) are taken.
    """
    rank, world = _dist_info()
    owns_group = world > 1 and not dist.is_initialized()
    if owns_group:
        dist.init_process_group("gloo")
    try:
        return _train(cfg, resume, verbose, on_epoch, rank, world)
    finally:
        # A process group left to interpreter shutdown can abort the process (gloo's threads outlive
        # the interpreter); one the caller made is the caller's to destroy.
        if owns_group and dist.is_initialized():
            dist.destroy_process_group()


def _train(cfg: TrainConfig | None, resume: str | None, verbose: bool,
           on_epoch: Callable[[int, dict], None] | None, rank: int, world: int) -> dict:
    is_main = rank == 0
    log = Logger(verbose and is_main)

    state = None
    if resume:
        ck = load_checkpoint(resume)
        if "train_args" not in ck.extra:
            raise ValueError(f"{resume}: checkpoint holds no training state to resume from")
        saved = TrainConfig.from_dict(ck.extra["train_args"])
        saved.max_steps = cfg.max_steps if cfg else None
        if cfg is not None:
            saved.workers, saved.threads = cfg.workers, cfg.threads
        cfg, state = saved, ck
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // world))
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    if is_main:
        out.mkdir(parents=True, exist_ok=True)

    train_data = load_dataset(cfg.data, split="train")
    val_data = _maybe_split(cfg.data, cfg.val_split)
    if len(train_data) == 0:
        raise ValueError(f"{cfg.data}: the train split has no usable images")
    names, shapes = train_data.names, [s.value for s in train_data.shapes]
    model = build_model(cfg.model, len(names))
    if cfg.init and state is None:
        n = _load_init(model, cfg.init)
        log.line(f"initialised {n} tensors from {cfg.init}")
    model.train()
    if state is not None:
        model.load_state_dict(state.extra["raw_state_dict"])
    ddp_model = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model

    optimizer = torch.optim.AdamW(param_groups(model, cfg.weight_decay), lr=cfg.lr0, betas=tuple(cfg.betas))
    ema = ModelEMA(model, cfg.ema_decay) if cfg.ema else None
    start_epoch, best_fit, history = 0, -1.0, []
    if state is not None:
        optimizer.load_state_dict(state.extra["optimizer"])
        if ema is not None:
            ema.module.load_state_dict(state.state_dict)
            ema.updates = int(state.extra.get("ema_updates", 0))
        start_epoch = int(state.extra["epoch"]) + 1
        best_fit = float(state.extra.get("best_fitness", -1.0))
        history = json.loads(state.extra.get("history", "[]"))
        torch.set_rng_state(state.extra["torch_rng"])

    loss_fn = DetectionLoss(len(names), model.strides, class_box_weights=class_box_weight_list(cfg.class_box_weights, names))
    local_batch = max(1, cfg.batch // world)
    dataset = TrainDataset(train_data, cfg.imgsz, cfg.augment, seed=cfg.seed, cache=cfg.cache)
    if cfg.cache:
        for i in range(len(dataset)):  # decode once in the parent: forked workers share the cache
            dataset._load(i)
    sampler = EpochSampler(len(dataset), cfg.seed, rank, world)
    steps_per_epoch = len(sampler) // local_batch
    if steps_per_epoch == 0:
        raise ValueError(f"batch {local_batch} per process is larger than the {len(sampler)} images each process sees")
    total_steps = steps_per_epoch * cfg.epochs
    warmup_steps = int(cfg.warmup_epochs * steps_per_epoch)
    step = start_epoch * steps_per_epoch
    closing = closing_augment(cfg.augment)

    summary: dict = {"out": str(out), "history": history}
    for epoch in range(start_epoch, cfg.epochs):
        dataset.augment = closing if epoch >= cfg.epochs - cfg.close_mosaic else cfg.augment
        loss_fn.l1_weight = cfg.l1_weight if epoch >= cfg.epochs - cfg.l1_epochs else 0.0
        dataset.set_epoch(epoch)
        sampler.set_epoch(epoch)
        loader = DataLoader(
            dataset, batch_size=local_batch, sampler=sampler, num_workers=cfg.workers, collate_fn=collate,
            drop_last=True, persistent_workers=False,
        )
        log.start_epoch(epoch, cfg.epochs, steps_per_epoch)
        t0, seen, sums = time.perf_counter(), 0, np.zeros(5)
        for i, (images, targets, _) in enumerate(loader):
            lr = lr_at(step, total_steps, warmup_steps, cfg.lr0, cfg.lr_min)
            for g in optimizer.param_groups:
                g["lr"] = lr
            items = loss_fn(ddp_model(images), _targets(targets))
            optimizer.zero_grad(set_to_none=True)
            items.total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            optimizer.step()
            if ema is not None:
                ema.update(model)
            step += 1
            seen += len(images) * world
            sums += (float(items.total.detach()), items.box, items.obj, items.cls, items.l1)
            ips = seen / (time.perf_counter() - t0)
            l1 = f" l1 {sums[4] / (i + 1):.3f}" if loss_fn.l1_weight else ""
            log.step(i, f"loss {sums[0] / (i + 1):.3f} (box {sums[1] / (i + 1):.3f} obj {sums[2] / (i + 1):.3f} cls {sums[3] / (i + 1):.3f}{l1}) lr {lr:.2e} {ips:.1f} img/s")
            if cfg.max_steps and step >= cfg.max_steps:
                break
        log.end_epoch()
        train_s = time.perf_counter() - t0
        row = {
            "epoch": epoch + 1, "lr": lr, "loss": sums[0] / max(1, i + 1), "box": sums[1] / max(1, i + 1),
            "obj": sums[2] / max(1, i + 1), "cls": sums[3] / max(1, i + 1), "l1": sums[4] / max(1, i + 1), "train_s": round(train_s, 1),
            "img_per_s": round(seen / max(train_s, 1e-9), 2),
        }
        deploy = ema.module if ema is not None else model
        if is_main and val_data is not None and len(val_data):
            from edgegrasp.model_zoo.validate import evaluate_model

            t1 = time.perf_counter()
            metrics = evaluate_model(deploy, val_data, cfg.val_imgsz or cfg.imgsz).to_dict()
            row.update({k: metrics[k] for k in ("map50_95", "map50", "map75")}, val_s=round(time.perf_counter() - t1, 1))
        if is_main:
            history.append(row)
            fit = fitness(row)
            ck = Checkpoint(
                model=cfg.model, config=model.config, names=names, shapes=shapes, imgsz=(cfg.val_imgsz or cfg.imgsz,) * 2,
                state_dict={k: v.detach().clone() for k, v in deploy.state_dict().items()},
                extra={
                    "epoch": epoch, "raw_state_dict": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "ema_updates": ema.updates if ema else 0, "best_fitness": max(best_fit, fit),
                    "history": json.dumps(history), "train_args": cfg.to_dict(), "torch_rng": torch.get_rng_state(),
                    "metrics": {k: row.get(k) for k in ("map50_95", "map50", "map75")},
                },
            )
            save_checkpoint(out / "last.pt", ck)
            if fit > best_fit:
                best_fit = fit
                save_checkpoint(out / "best.pt", ck)
            _append_csv(out / "results.csv", row)
            log.line(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
            if on_epoch:
                on_epoch(epoch, row)
        if world > 1:
            dist.barrier()
        if cfg.max_steps and step >= cfg.max_steps:
            break
    if dataset.failures and is_main:
        log.line(f"warning: {len(dataset.failures)} images failed to load during training; first: {dataset.failures[0]}")
    summary.update(best=str(out / "best.pt"), last=str(out / "last.pt"), best_fitness=best_fit, steps=step)
    return summary


def _maybe_split(data: str, split: str) -> DetectionDataset | None:
    from edgegrasp.datasets import available_splits

    if split not in available_splits(data):
        return None
    return load_dataset(data, split=split)


def _append_csv(path: Path, row: dict) -> None:
    new = not path.exists()
    keys = list(row)
    if not new:  # a resumed run keeps the header it began with (a column added since stays out)
        with open(path, newline="") as fh:
            keys = next(csv.reader(fh), keys)
    with open(path, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)

"""`edgegrasp report`: accuracy-vs-latency comparison of models and precisions, as the YOLO-GS paper reports it.

    build_report(models, data, out, precisions=("fp32", "fp16", "int8"), export=False, peers=(), robustness=0)

writes into `out`:

- report.md (plots linked from plots/) and report.html (self-contained:
  plots embedded as base64 PNG);
- results.json (every number, with settings and environment) and
  results.csv (the same numbers in long form: section, model, precision,
  item, metric, value);
- plots/*.png.

Accuracy is `edgegrasp.evaluation.evaluate` on the detections of
`edgegrasp.runtime.evaluate.predict`, the prediction loop of `edgegrasp eval`
and `edgegrasp export --val`: mAP from detections at their settings
(`MAP_NMS`: conf 0.001, NMS IoU 0.6, up to 300 per image, multi-label), so
a model's mAP here is `edgegrasp eval`'s; P / R / F1 at the paper's operating
point (detections at conf 0.5 after NMS at IoU 0.3, one class per box as the
robot runs it, matched at IoU 0.5). Latency, load time and memory come from
`edgegrasp.bench.benchmark.run_benchmark` on every row at once (interleaved).
With tta=True the main model's files also come as rows "<precision>+tta", run
with the runtime Detector's test-time augmentation.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from edgegrasp.bench.models import (
    PRECISIONS,
    BenchError,
    ModelSpec,
    describe,
    describe_peer,
    export_checkpoint,
    sibling_onnx,
    split_precision,
)
from edgegrasp.bench.peers import is_peer_spec
from edgegrasp.bench.render import Figure, Section, Table, Text, to_html, to_markdown
from edgegrasp.runtime.detector import PAPER_THRESHOLDS
from edgegrasp.runtime.evaluate import (
    BOX_VOTE_IOU,
    MAP_CONF,
    MAP_IOU,
    MAP_MAX_DET,
    MAP_MULTI_LABEL,
    MAP_NMS,
    OPERATING_CONF,
    OPERATING_IOU,
    predict,
)

if TYPE_CHECKING:
    from edgegrasp.bench.benchmark import BenchResult

#: The paper's operating point: the runtime's "paper" preset (conf 0.5, NMS IoU 0.3, one class per
#: box as on the robot), matched at IoU 0.5 by the evaluator.
OP_CONF, OP_NMS_IOU, MATCH_IOU = PAPER_THRESHOLDS.conf, PAPER_THRESHOLDS.iou, OPERATING_IOU
OP_NMS = MappingProxyType({"conf": OP_CONF, "iou": OP_NMS_IOU, "max_det": MAP_MAX_DET, "multi_label": False})
#: The paper's neck ablation (Table III): variant -> what its neck is made of.
ABLATION = {
    "yolo-gs": "GSConv2D (GS bottlenecks, channel shuffle)",
    "yolo-gs-ghost": "Ghost modules (no shuffle)",
    "yolo-gs-conv": "plain convolutions",
}
Log = Callable[[str], None]


def _nolog(msg: str) -> None:
    pass


@dataclass
class Row:
    """One model at one precision."""

    family: str
    precision: str
    spec: ModelSpec
    kind: str = "edgegrasp"
    model: str = "unknown"
    main: bool = False
    accuracy: dict = field(default_factory=dict)
    per_class: dict = field(default_factory=dict)
    curves: dict = field(default_factory=dict)
    complexity: dict = field(default_factory=dict)
    latency: dict = field(default_factory=dict)  # platform name -> benchmark result
    eval_counts: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.family} {self.precision}"

    def to_dict(self) -> dict:
        return {
            "family": self.family, "precision": self.precision, "label": self.label, "kind": self.kind,
            "model": self.model, "main": self.main, "file": str(self.spec.path),
            "file_mb": round(self.spec.file_mb, 4), "imgsz": list(self.spec.imgsz) if self.spec.imgsz else None,
            "adapter": self.spec.adapter, "checkpoint": str(self.spec.checkpoint) if self.spec.checkpoint else None,
            "complexity": self.complexity, "accuracy": self.accuracy, "per_class": self.per_class,
            "eval_counts": self.eval_counts, "latency": self.latency,
            **({"curves": self.curves} if self.main else {}),
        }


# ------------------------------------------------------------------------------ which rows


def _family_key(path: Path) -> tuple[str, str]:
    stem, _ = split_precision(path)
    return str(path.parent.resolve()), stem


def resolve_rows(
    models: Sequence[str],
    precisions: Sequence[str],
    out: Path,
    data: Path,
    export: bool = False,
    peers: Sequence[str] = (),
    dataset_names: Sequence[str] | None = None,
    calib_images: int = 100,
    split: str = "val",
    log: Log = _nolog,
) -> tuple[list[Row], list[str]]:
    """Rows in order: each model family at each precision (files given, siblings, or exported), then peers."""
    notes: list[str] = []
    bad = [p for p in precisions if p not in PRECISIONS]
    if bad or not precisions:
        raise BenchError(f"--precisions must be a comma list of {', '.join(PRECISIONS)}, got {','.join(precisions)}")
    families: dict[tuple[str, str], dict] = {}
    peer_specs = list(peers)
    for arg in models:
        if is_peer_spec(arg):
            peer_specs.append(arg)
            continue
        p = Path(arg)
        if not p.is_file():
            raise BenchError(f"{arg}: no such model file")
        suffix = p.suffix.lower()
        if suffix in (".pt", ".pth", ".ckpt"):
            fam = families.setdefault(_family_key(p), {"label": split_precision(p)[0], "files": {}, "checkpoint": None,
                                                       "anchor": p})
            fam["checkpoint"] = p
        elif suffix == ".onnx":
            spec = describe(p)
            fam = families.setdefault(_family_key(p), {"label": split_precision(p)[0], "files": {}, "checkpoint": None,
                                                       "anchor": p})
            if spec.precision in fam["files"]:
                notes.append(f"{p}: a second {spec.precision} file for {fam['label']}; using "
                             f"{fam['files'][spec.precision].path.name}")
            else:
                fam["files"][spec.precision] = spec
        else:
            raise BenchError(f"{arg}: expected .onnx, .pt or PATH.onnx:ADAPTER")
    peer_rows = []  # opened first: a peer that does not fit fails before any slow export
    for ps in peer_specs:
        spec = describe_peer(ps, names=dataset_names)
        fam_label = spec.label
        spec.label = f"{fam_label} {spec.precision}"
        peer_rows.append(Row(fam_label, spec.precision, spec, "peer", spec.model))
    labels_seen: dict[str, int] = {}
    rows: list[Row] = []
    for fam in families.values():
        n = labels_seen.get(fam["label"], 0)
        labels_seen[fam["label"]] = n + 1
        label = fam["label"] if n == 0 else f"{fam['label']} #{n + 1}"
        wanted = [p for p in PRECISIONS if p in precisions or p in fam["files"]]
        if fam["checkpoint"] is None:  # an exported file's checkpoint lying beside it (shipped weights do)
            beside = fam["anchor"].with_name(f"{fam['label']}.pt")
            fam["checkpoint"] = beside if beside.is_file() else None
        got: dict[str, ModelSpec] = {}
        for prec in wanted:
            if prec in fam["files"]:
                got[prec] = fam["files"][prec]
                continue
            sib = sibling_onnx(fam["anchor"].with_suffix(".onnx"), prec)
            if sib is not None:
                got[prec] = describe(sib, checkpoint=fam["checkpoint"])
                if got[prec].precision != prec:
                    notes.append(f"{sib}: metadata says {got[prec].precision}, file name says {prec}")
                continue
            if fam["checkpoint"] is not None and export:
                calib = _calib_spec(data, split)
                dst = out / "models" / f"{label.replace(' ', '_').replace('#', '')}_{prec}.onnx"
                dst.parent.mkdir(parents=True, exist_ok=True)
                path = export_checkpoint(fam["checkpoint"], dst, prec, calib=calib, calib_images=calib_images, log=log)
                got[prec] = describe(path, checkpoint=fam["checkpoint"])
                if prec == "int8" and calib.endswith(f":{split}"):
                    notes.append(f"{label} int8: calibrated on the evaluation split ({split}); the dataset has no "
                                 "train split")
                continue
            hint = " (pass --export to export it from the checkpoint)" if fam["checkpoint"] is not None else ""
            notes.append(f"{label}: no {prec} model found beside {fam['anchor'].name}{hint}; row left out")
        if not got:
            hint = "pass --export to export the checkpoint" if fam["checkpoint"] is not None else "give exported files"
            raise BenchError(f"{fam['anchor']}: no model file for precision(s) {', '.join(wanted)}; {hint}")
        for prec, spec in got.items():
            spec.label = f"{label} {prec}"
            rows.append(Row(label, prec, spec, "edgegrasp", spec.model))
    rows += peer_rows
    if not rows:
        raise BenchError("no models given: pass --models (and/or --peers)")
    main_family = rows[0].family
    main = next((r for r in rows if r.family == main_family and r.precision == "fp32"), rows[0])
    main.main = True
    return rows, notes


def with_tta_rows(rows: list[Row]) -> list[Row]:
    """After each row of the main model, the same file with the runtime Detector's test-time augmentation
    (a mirrored second pass, boxes fused), as precision "<precision>+tta": its accuracy and its cost."""
    main = next(r for r in rows if r.main)
    out: list[Row] = []
    for r in rows:
        out.append(r)
        if r.family == main.family and r.kind == "edgegrasp":
            out.append(Row(r.family, f"{r.precision}+tta", r.spec.with_tta(), r.kind, r.model))
    return out


def _calib_spec(data: Path, split: str) -> str:
    from edgegrasp.datasets import available_splits

    try:
        splits = available_splits(data)
    except Exception:
        splits = []
    return f"{data}:train" if "train" in splits else f"{data}:{split}"


# ------------------------------------------------------------------------------ accuracy


def evaluate_rows(rows: Sequence[Row], dataset: Any, threads: int | None = None, log: Log = _nolog) -> list[str]:
    """Fill each row's accuracy, per-class metrics and curves; returns notes.

    Detections come from `edgegrasp.runtime.evaluate.predict` (mAP: at `MAP_NMS`, as `edgegrasp eval`
    runs it; P / R / F1: at `OP_NMS`), scored by `edgegrasp.evaluation.evaluate` as `evaluate_onnx` does.
    """
    from edgegrasp.datasets import DatasetError, load_image
    from edgegrasp.evaluation import evaluate

    notes = []
    images: list[np.ndarray | None] = []
    for s in dataset.samples:
        try:
            images.append(load_image(s.image))
        except DatasetError as e:
            images.append(None)
            notes.append(f"{e}: scored as an image without detections")
    names = list(dataset.names)
    for row in rows:
        log(f"evaluating {row.label} on {len(images)} images ...")
        det = row.spec.open(threads=threads, conf=MAP_CONF, iou=MAP_IOU, max_det=MAP_MAX_DET)
        if len(det.names) != len(names):
            raise BenchError(f"{row.spec.path}: the model has {len(det.names)} classes ({', '.join(det.names[:5])}...) "
                             f"but the dataset has {len(names)} ({', '.join(names[:5])}...)")
        if list(det.names) != names:
            notes.append(f"{row.label}: class names differ from the dataset's; matched by class id")
        pm = predict(det, images, **MAP_NMS)
        po = predict(det, images, **OP_NMS)
        ev = evaluate(dataset, pm, names, conf=OPERATING_CONF, iou=OPERATING_IOU)
        op = evaluate(dataset, po, names, conf=OPERATING_CONF, iou=OPERATING_IOU)
        row.accuracy = {
            "map50_95": _num(ev.map50_95), "map50": _num(ev.map50), "map75": _num(ev.map75),
            "precision": _num(op.precision), "recall": _num(op.recall), "f1": _num(op.f1),
            "micro": op.to_dict()["micro"],
        }
        row.per_class = {}
        for n in names:
            a, o = ev.per_class[n], op.per_class[n]
            row.per_class[n] = {"ap50_95": _num(a.ap50_95), "ap50": _num(a.ap50), "ap75": _num(a.ap75),
                                "precision": _num(o.precision), "recall": _num(o.recall), "f1": _num(o.f1),
                                "n_gt": o.n_gt, "n_pred": o.n_pred, "tp": o.tp, "fp": o.fp, "fn": o.fn}
        row.curves = {n: c.to_dict() for n, c in ev.curves.items()}
        row.eval_counts = {"images": len(images), "detections_map": int(sum(len(scores) for _, scores, _ in pm)),
                           "detections_op": int(sum(len(scores) for _, scores, _ in po))}
    return notes


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float, np.floating)) and math.isfinite(float(v)) else None


# ------------------------------------------------------------------------------ the report


def build_report(
    models: Sequence[str],
    data: str | os.PathLike,
    out: str | os.PathLike,
    precisions: Sequence[str] = PRECISIONS,
    export: bool = False,
    peers: Sequence[str] = (),
    robustness: int = 0,
    robustness_all: bool = False,
    threads: Sequence[int] = (1, 2),
    runs: int = 50,
    warmup: int = 5,
    frames: int = 8,
    memory: bool = True,
    split: str = "val",
    max_images: int | None = None,
    calib_images: int = 100,
    title: str | None = None,
    ablation_families: Sequence[str] | None = None,
    streams: int = 0,
    tta: bool = False,
    log: Log = _nolog,
) -> dict:
    """Evaluate, time and compare; write report.md / report.html / results.json / results.csv / plots (see module doc)."""
    from edgegrasp.bench.benchmark import parse_threads, run_benchmark
    from edgegrasp.bench.env import environment
    from edgegrasp.bench.frames import bench_frames
    from edgegrasp.datasets import DatasetError, load_dataset

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = Path(data)
    threads = parse_threads(list(threads))
    try:
        ds = load_dataset(data, split)
    except DatasetError as e:
        raise BenchError(f"--data {data}: {e}") from None
    if not ds.samples:
        raise BenchError(f"--data {data}: split {split!r} has no images")
    if max_images and len(ds.samples) > max_images:
        ds.samples = ds.samples[:max_images]
    rows, notes = resolve_rows(models, list(precisions), out, data, export, peers, list(ds.names), calib_images,
                               split, log)
    if tta:
        rows = with_tta_rows(rows)
    picked, why = _ablation_families(rows, ablation_families)  # before the slow part: a bad --ablation fails at once
    if why:
        notes.append(why)
    notes += evaluate_rows(rows, ds, threads=max(threads), log=log)

    # complexity: one count per family (the architecture does not change with precision)
    for fam in dict.fromkeys(r.family for r in rows):
        frs = [r for r in rows if r.family == fam]
        ref = next((r for r in frs if r.precision == "fp32"), frs[0])
        from edgegrasp.bench.complexity import model_complexity

        cx = model_complexity(ref.spec.path, ref.model if ref.kind == "edgegrasp" else None,
                              len(ref.spec.names or []), ref.spec.metadata, use_zoo=ref.kind == "edgegrasp")
        for r in frs:
            r.complexity = dict(cx)

    # latency: every row, every thread count, interleaved
    main = next(r for r in rows if r.main)
    size = main.spec.imgsz[1] if main.spec.imgsz else 416
    frame_list, frames_desc = bench_frames(frames, size)
    log(f"benchmarking {len(rows)} model(s) x {len(threads)} thread count(s) ...")
    bres = run_benchmark([r.spec for r in rows], threads, runs=runs, warmup=warmup, frames=frame_list,
                         frames_desc=frames_desc, memory=memory, log=log)
    for r in rows:
        for t in threads:
            res = bres.result(r.spec.label, t)
            r.latency[res["platform"]] = res
    platforms = [bres.result(rows[0].spec.label, t)["platform"] for t in threads]
    ref_platform = platforms[-1] if len(platforms) else None
    throughput = None
    if streams:  # frames per second when frames queue up: the main model's precisions only (it is slow)
        from edgegrasp.bench.throughput import run_throughput

        throughput = run_throughput([r.spec for r in rows if r.family == main.family], streams=streams,
                                    threads=max(threads), frames=frame_list, log=log)
        drift = phase_drift_notes(bres, throughput)
        for n in drift:
            log(f"warning: {n}")
        notes += drift

    # robustness on synthetic scenes
    rob = None
    if robustness and robustness > 0:
        rob = _robustness(rows, robustness, robustness_all, max(threads), size, notes, log)

    ablation = _ablation(rows, picked)
    env = environment(threads)
    settings = {
        "data": str(data), "split": split, "images": len(ds.samples), "classes": list(ds.names),
        "precisions": list(precisions), "threads": threads, "platforms": platforms, "reference_platform": ref_platform,
        "map": {"conf": MAP_CONF, "nms_iou": MAP_IOU, "vote_iou": BOX_VOTE_IOU, "max_det": MAP_MAX_DET,
                "multi_label": MAP_MULTI_LABEL,
                "evaluator": "edgegrasp.evaluation.evaluate"},
        "operating_point": {"conf": OP_CONF, "nms_iou": OP_NMS_IOU, "match_iou": MATCH_IOU},
        "bench": bres.settings, "export": export, "tta": tta,
    }
    results = {
        "title": title or f"edgegrasp report: {main.family}",
        "environment": env, "settings": settings,
        "models": [r.to_dict() for r in rows],
        "ablation": ablation, "robustness": rob, "throughput": throughput, "notes": notes,
    }
    plots = _plots(rows, main, ref_platform, rob)
    sections = _sections(results, rows, main, platforms, ref_platform, ablation, rob, plots, notes)
    (out / "plots").mkdir(exist_ok=True)
    for name, png in plots.items():
        (out / "plots" / name).write_bytes(png)
    intro = (f"{len(rows)} model row(s) on {data} ({split}, {len(ds.samples)} images, {len(ds.names)} classes); "
             f"onnxruntime {env['libraries'].get('onnxruntime')} on {env['cpu']}, {env['date']}.")
    from edgegrasp.fileio import atomic_write_text

    atomic_write_text(out / "report.md", to_markdown(results["title"], sections, intro))
    atomic_write_text(out / "report.html", to_html(results["title"], sections, intro))
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, default=_json_default) + "\n")
    atomic_write_text(out / "results.csv", _csv(rows, rob, throughput))
    for f in ("report.md", "report.html", "results.json", "results.csv"):
        os.chmod(out / f, 0o644)  # atomic writes create 0600 files; a report is meant to be shared
    log(f"wrote {out / 'report.html'}, report.md, results.json, results.csv, plots/")
    return results


#: one pipeline's frame time in the throughput section against its p50 in the latency section, beyond
#: which the machine's speed changed between the two (on a steady machine 0.99; on a shared one that
#: was not, 3.0 and 0.44 in two reports of 2026-12-21)
PHASE_DRIFT_MAX = 1.3


def phase_drift_notes(bench: BenchResult, throughput: dict) -> list[str]:
    """Notes for the models whose one-pipeline frame time in the throughput section is more than
    PHASE_DRIFT_MAX times off its pipeline p50 in the latency section, at the same thread count.

    Both time the same pipeline on the same frames, so a gap that large means the machine's speed
    changed between the sections, and timings must be compared only within a section. bench: the
    latency section's run_benchmark result. Each throughput result also gets "latency_section_ratio"
    (None where the latency section has no such model at those threads)."""
    out = []
    for res in throughput.get("results", []):
        res["latency_section_ratio"] = None
        seq = res["sequential"]
        try:
            lat = bench.result(res["model"], seq["threads"])
        except KeyError:
            continue
        p50 = (lat.get("pipeline") or {}).get("p50_ms")
        if not p50 or not seq.get("frame_ms_p50"):
            continue
        ratio = seq["frame_ms_p50"] / p50
        res["latency_section_ratio"] = round(ratio, 3)
        if not 1 / PHASE_DRIFT_MAX <= ratio <= PHASE_DRIFT_MAX:
            out.append(f"machine speed changed between sections: {res['model']}'s one {seq['threads']}-thread "
                       f"pipeline took {seq['frame_ms_p50']:.2f} ms a frame in the throughput section against "
                       f"{p50:.2f} ms in the latency section ({ratio:.2f}x); compare timings only within a section")
    return out


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def _robustness(rows, n, all_rows, threads, size, notes, log) -> dict | None:
    from edgegrasp.bench.robustness import run_robustness

    try:
        from edgegrasp.synth import NAMES
    except ImportError as e:
        notes.append(f"robustness skipped: edgegrasp.synth is not available ({e})")
        return None
    main_family = next(r for r in rows if r.main).family
    chosen = [r for r in rows if all_rows or r.family == main_family]
    dets = {}
    for r in chosen:
        if list(r.spec.names or []) != list(NAMES):
            notes.append(f"robustness: {r.label} left out: its classes are not the synthetic catalogue's 20")
            continue
        dets[r.label] = r.spec.open(threads=threads, conf=MAP_CONF, iou=MAP_IOU, max_det=MAP_MAX_DET)
    if not dets:
        notes.append("robustness skipped: no model row has the synthetic catalogue's classes")
        return None
    return run_robustness(dets, n, imgsz=size, log=log)


def _ablation_families(rows: Sequence[Row], chosen: Sequence[str] | None) -> tuple[dict[str, str] | None, str | None]:
    """Variant -> the family that stands for it in Table III, or (None, why not).

    `chosen` names the three families (`--ablation`); without it each neck variant must come from exactly one
    family, since a longer-trained yolo-gs next to 10-epoch ghost / conv models would not be a fair comparison.
    """
    fams: dict[str, str] = {}  # family -> variant
    for r in rows:
        if r.kind == "edgegrasp" and r.model in ABLATION:
            fams.setdefault(r.family, r.model)
    if chosen:
        chosen = list(chosen)
        unknown = [f for f in chosen if f not in fams]
        if unknown:
            known = ", ".join(fams) or "none"
            raise BenchError(f"--ablation: {', '.join(unknown)} is not a yolo-gs / -ghost / -conv model family of "
                             f"this report (families: {known})")
        picked = {fams[f]: f for f in chosen}
        if len(chosen) != len(ABLATION) or set(picked) != set(ABLATION):
            raise BenchError("--ablation needs one family per neck variant, yolo-gs, yolo-gs-ghost and yolo-gs-conv; "
                             f"got {', '.join(f'{f} ({fams[f]})' for f in chosen)}")
        return picked, None
    by_variant: dict[str, list[str]] = {}
    for f, v in fams.items():
        by_variant.setdefault(v, []).append(f)
    if set(by_variant) != set(ABLATION):
        return None, None  # not an ablation report: no table, nothing to say
    several = {v: fs for v, fs in by_variant.items() if len(fs) > 1}
    if several:
        what = "; ".join(f"{v}: {', '.join(fs)}" for v, fs in several.items())
        return None, (f"neck ablation (Table III) left out: several families of one variant ({what}); "
                      "name the three trained the same way with --ablation")
    return {v: fs[0] for v, fs in by_variant.items()}, None


def _ablation(rows: Sequence[Row], picked: dict[str, str] | None) -> dict | None:
    """Table III rows for the picked families, at the first precision all three have."""
    if not picked:
        return None
    have = {v: {r.precision: r for r in rows if r.family == f} for v, f in picked.items()}
    common = [p for p in PRECISIONS if all(p in have[v] for v in ABLATION)]
    if not common:
        return None
    prec = common[0]
    return {"precision": prec, "rows": [{"variant": v, "neck": ABLATION[v], "label": have[v][prec].label,
                                         "family": picked[v]} for v in ABLATION]}


# ------------------------------------------------------------------------------ formatting


def _pct(v: Any, nd: int = 2) -> str:
    return "-" if v is None else f"{100 * v:.{nd}f}"


def _f(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def _params(r: Row) -> str:
    p = r.complexity.get("params")
    return "-" if p is None else f"{p / 1e6:.3f}"


def _lat(r: Row, platform: str | None, part: str = "inference", key: str = "p50_ms") -> float | None:
    if platform is None or platform not in r.latency:
        return None
    return r.latency[platform][part].get(key)


def _plots(rows, main, ref_platform, rob) -> dict[str, bytes]:
    from edgegrasp.bench import plots

    pts = []
    for r in rows:
        pts.append({"label": r.label, "family": r.family, "precision": r.precision, "kind": r.kind,
                    "params_m": (r.complexity.get("params") or 0) / 1e6 or None,
                    "gflops": r.complexity.get("gflops"), "fps": _lat(r, ref_platform, "inference", "fps"),
                    "map50": r.accuracy.get("map50"), "map50_95": r.accuracy.get("map50_95")})
    out = {
        "map_vs_params.png": plots.scatter(pts, "params_m", "map50", "parameters (M)", "mAP@0.5",
                                           "mAP@0.5 against parameters"),
        "map_vs_gflops.png": plots.scatter(pts, "gflops", "map50", "GFLOPs (at the model's input size)", "mAP@0.5",
                                           "mAP@0.5 against GFLOPs"),
        "map_vs_fps.png": plots.scatter(pts, "fps", "map50", f"FPS (inference, {ref_platform})", "mAP@0.5",
                                        "mAP@0.5 against FPS"),
    }
    aps = {n: v["ap50"] for n, v in main.per_class.items()}
    out["pr_curves.png"] = plots.pr_curves(main.curves, f"Precision-recall per class (IoU 0.5): {main.label}", aps)
    if rob:
        conds = [c["name"] for c in rob["conditions"]]
        out["robustness.png"] = plots.robustness_bars(
            conds, {lab: [res[c]["map50"] for c in conds] for lab, res in rob["results"].items()}, "mAP@0.5",
            "mAP@0.5 per condition (synthetic scenes)")
    return out


def _sections(results, rows, main, platforms, ref_platform, ablation, rob, plots, notes) -> list[Section]:
    st = results["settings"]
    secs: list[Section] = [Section("Summary", [Text(_summary(rows, main, ref_platform, rob))], id="summary")]
    # Table II
    t2 = Table(
        ["Model", "Precision", "Params (M)", "GFLOPs", "mAP@0.5:0.95 (%)", "mAP@0.5 (%)", "mAP@0.75 (%)",
         "P (%)", "R (%)", "F1 (%)", "ms", "FPS", "Pipeline ms", "Size (MB)"],
        [[r.family, r.precision, _params(r), _f(r.complexity.get("gflops"), 3),
          _pct(r.accuracy.get("map50_95")), _pct(r.accuracy.get("map50")), _pct(r.accuracy.get("map75")),
          _pct(r.accuracy.get("precision")), _pct(r.accuracy.get("recall")), _pct(r.accuracy.get("f1")),
          _f(_lat(r, ref_platform)), _f(_lat(r, ref_platform, "inference", "fps"), 1),
          _f(_lat(r, ref_platform, "pipeline")), _f(r.spec.file_mb, 2)] for r in rows],
        caption=(f"mAP: detections at conf {MAP_CONF}, NMS IoU {MAP_IOU}, box voting IoU {BOX_VOTE_IOU}; P/R/F1: "
                 f"conf {OP_CONF}, NMS IoU {OP_NMS_IOU}, matched at IoU {MATCH_IOU}. ms / FPS: median onnxruntime inference on "
                 f"{ref_platform}; pipeline: preprocess + inference + NMS + grasps."),
        id="table-accuracy", align=["l", "l"] + ["r"] * 12)
    secs.append(Section("Accuracy and speed (Table II)", [t2], id="accuracy"))
    # Table VI
    t6 = Table(["Model", "Precision", "mAP@0.5 (%)"] + [f"{p} ms (FPS)" for p in platforms]
               + [f"{p} pipeline ms" for p in platforms],
               [[r.family, r.precision, _pct(r.accuracy.get("map50"))]
                + [f"{_f(_lat(r, p))} ({_f(_lat(r, p, 'inference', 'fps'), 1)})" for p in platforms]
                + [_f(_lat(r, p, "pipeline")) for p in platforms] for r in rows],
               caption="Median inference latency per execution platform (onnxruntime CPUExecutionProvider at each "
                       "thread count)." + (" FP16 on the CPU provider computes in FP32 with Cast nodes, so it is no "
                                          "faster there: it is meant for GPU / Jetson targets."
                                          if any(r.precision == "fp16" for r in rows) else ""),
               id="table-platforms", align=["l", "l"] + ["r"] * (1 + 2 * len(platforms)))
    secs.append(Section("Precision by platform (Table VI)", [t6], id="platforms"))
    # Table V
    pcs = main.per_class
    shapes = {n: s.value for n, s in zip(main.spec.names or [], _shapes_of(main))}
    t5 = Table(["Class", "Shape", "GT boxes", "AP@0.5 (%)", "AP@0.5:0.95 (%)", "P (%)", "R (%)", "F1 (%)", "TP", "FP",
                "FN"],
               [[n, shapes.get(n, ""), str(m["n_gt"]), _pct(m["ap50"]), _pct(m["ap50_95"]), _pct(m["precision"]),
                 _pct(m["recall"]), _pct(m["f1"]), str(m["tp"]), str(m["fp"]), str(m["fn"])] for n, m in pcs.items()],
               caption=f"{main.label}; P/R/F1 at conf {OP_CONF}, NMS IoU {OP_NMS_IOU}. Classes without ground truth "
                       "show '-'.",
               id="table-per-class", align=["l", "l"] + ["r"] * 9)
    secs.append(Section("Per-class results (Table V)", [t5], id="per-class"))
    # Table III
    if ablation:
        by_label = {r.label: r for r in rows}
        t3 = Table(["Neck", "Model", "Params (M)", "GFLOPs", "mAP@0.5 (%)", "mAP@0.5:0.95 (%)", "F1 (%)", "ms", "FPS"],
                   [[a["neck"], a["variant"], _params(by_label[a["label"]]),
                     _f(by_label[a["label"]].complexity.get("gflops"), 3),
                     _pct(by_label[a["label"]].accuracy.get("map50")),
                     _pct(by_label[a["label"]].accuracy.get("map50_95")), _pct(by_label[a["label"]].accuracy.get("f1")),
                     _f(_lat(by_label[a["label"]], ref_platform)),
                     _f(_lat(by_label[a["label"]], ref_platform, "inference", "fps"), 1)] for a in ablation["rows"]],
                   caption=f"Same backbone and head, different neck; {ablation['precision']}, {ref_platform}.",
                   id="table-ablation", align=["l", "l"] + ["r"] * 7)
        secs.append(Section("Neck ablation (Table III)", [t3], id="ablation"))
    # deployment detail
    dep_rows = []
    for r in rows:
        for p in platforms:
            res = r.latency.get(p)
            if not res:
                continue
            mem = res.get("memory") or {}
            ci = res["inference"].get("p50_ci95_ms") or [None, None]
            dep_rows.append([r.family, r.precision, p, _f(res["inference"]["p50_ms"]), _f(res["inference"]["p95_ms"]),
                             f"{_f(ci[0])}-{_f(ci[1])}", _f(res["pipeline"]["p50_ms"]), _f(res["pipeline"]["p95_ms"]),
                             _f(res["pipeline"]["fps"], 1), _f(mem.get("load_ms") or res.get("load_ms"), 1),
                             _f(mem.get("peak_delta_mb"), 1), _f(res["file_mb"], 2),
                             _f(res["ratios"].get("inference_p50"), 2) + "x"])
    bs = st["bench"]
    dep = Table(["Model", "Precision", "Platform", "Inference p50 ms", "p95 ms", "p50 95% CI", "Pipeline p50 ms",
                 "p95 ms", "Pipeline FPS", "Load ms", "Peak MB", "Size MB", "p50 / first"], dep_rows,
                caption=(f"{bs['runs']} runs after {bs['warmup']} warm-up on {bs['frames']}; {bs['order']}. "
                         f"Load ms and peak MB (RSS added at the peak) from a fresh process per model. "
                         f"Ratios against {rows[0].label} on the same platform."),
                id="table-latency", align=["l", "l", "l"] + ["r"] * 10)
    secs.append(Section("Latency, memory and load time", [dep, Text(f"Session: {bs['session']}.")], id="latency"))
    thr = results.get("throughput")
    if thr:
        from edgegrasp.bench.throughput import throughput_table

        ts = thr["settings"]
        secs.append(Section("Pipeline throughput", [Table(
            ["Model", f"1 pipeline x {ts['threads']} threads FPS", "frame ms", "staged FPS", "latency ms",
             f"{ts['streams']} x {ts['threads_per_stream']}-thread pipelines FPS", "latency ms", "Speed-ups"],
            throughput_table(thr),
            caption=(f"Whole pipeline (preprocess, inference, NMS, grasps, pick plan) on frames that queue up: one "
                     f"pipeline using every thread; one stream in two stages (StagedPipeline, `predict --staged`: "
                     f"detection on one thread in a worker process, grasps in this one); {ts['streams']} pipelines "
                     f"side by side (StreamPipeline, {ts.get('workers', 'threads')}, `predict --streams`). Results "
                     f"in order. Median of {ts['blocks']} blocks of {ts['frames_per_block']} frames, the kinds "
                     "taking turns. Frame ms: one pipeline's time per frame, the latency a frame sees; latency ms: "
                     "from handing a frame over to its result, with the frames in flight ahead of it. Speed-ups: "
                     "staged / streams FPS over one pipeline's."),
            id="table-throughput", align=["l"] + ["r"] * 7)], id="throughput"))
    secs.append(Section("Accuracy against size and speed (Fig. 7)", [
        Figure("plots/map_vs_params.png", plots["map_vs_params.png"], "mAP@0.5 against parameters"),
        Figure("plots/map_vs_gflops.png", plots["map_vs_gflops.png"], "mAP@0.5 against GFLOPs"),
        Figure("plots/map_vs_fps.png", plots["map_vs_fps.png"], f"mAP@0.5 against FPS ({ref_platform})"),
    ], id="plots"))
    secs.append(Section("Precision-recall curves", [
        Figure("plots/pr_curves.png", plots["pr_curves.png"], f"{main.label}, per class, IoU 0.5 (COCO 101-point "
                                                                "interpolated precision)")], id="pr"))
    if rob:
        labels = list(rob["results"])
        hdr = ["Condition", "Group", "Dishes (visible)", "Graspable"]
        for lab in labels:
            hdr += [f"{lab} mAP@0.5 (%)", f"{lab} grasp success (%)"]
        body = []
        for c in rob["conditions"]:
            row = [c["name"], c["group"], str(c["objects"]), str(c["graspable"])]
            for lab in labels:
                m = rob["results"][lab][c["name"]]
                row += [_pct(m["map50"], 1), _pct(m["grasp_success"], 1)]
            body.append(row)
        rs = rob["settings"]
        secs.append(Section("Robustness (synthetic scenes)", [
            Table(hdr, body, caption=(
                f"{rs['scenes_per_condition']} scenes per condition at {rs['imgsz']}x{rs['imgsz']}. Grasp success: "
                f"share of graspable dishes (fully visible, occluded <= {int(rs['max_occluded'] * 100)} %) whose "
                f"detection (conf {rs['op_conf']}, NMS IoU {rs['op_iou']}, matched at IoU >= {rs['match_iou']}) "
                f"gives an ok grasp within {rs['grasp_tol_px']:g} px of the nearest truth candidate. Lighting is a "
                f"gain / gamma on the rendered image; rotations turn image, visible boxes and grasp truth together."),
                id="table-robustness", align=["l", "l"] + ["r"] * (2 + 2 * len(labels))),
            Figure("plots/robustness.png", plots["robustness.png"], "mAP@0.5 per condition"),
        ], id="robustness"))
    if notes:
        secs.append(Section("Notes", [Text("; ".join(notes))], id="notes"))
    from edgegrasp.bench.env import environment_lines

    env_rows = [[k, v] for k, v in environment_lines(results["environment"])]
    secs.append(Section("Environment", [Table(["Item", "Value"], env_rows, id="environment", align=["l", "l"])],
                        id="environment"))
    return secs


def _summary(rows: Sequence[Row], main: Row, platform: str | None, rob: dict | None) -> str:
    a = main.accuracy
    parts = [f"Main model {main.label}: mAP@0.5 {_pct(a.get('map50'))} %, mAP@0.5:0.95 {_pct(a.get('map50_95'))} %, "
             f"F1 {_pct(a.get('f1'))} % at conf {OP_CONF} / NMS IoU {OP_NMS_IOU}; "
             f"{_f(_lat(main, platform))} ms inference ({_f(_lat(main, platform, 'inference', 'fps'), 1)} FPS) and "
             f"{_f(_lat(main, platform, 'pipeline'))} ms for the whole pipeline on {platform}."]
    timed = [r for r in rows if _lat(r, platform) is not None]
    if len(timed) > 1:
        fast = min(timed, key=lambda r: _lat(r, platform))
        base = _lat(main, platform)
        if fast is not main and base:
            parts.append(f"Fastest row: {fast.label}, {_f(_lat(fast, platform))} ms "
                         f"({base / _lat(fast, platform):.2f}x the main model's speed), mAP@0.5 "
                         f"{_pct(fast.accuracy.get('map50'))} %.")
        fam = [r for r in rows if r.family == main.family and r is not main and r.accuracy.get("map50") is not None]
        for r in fam:
            d = (r.accuracy["map50"] - (a.get("map50") or 0.0)) * 100
            parts.append(f"{r.precision.upper()}: mAP@0.5 {d:+.2f} points, {_f(_lat(r, platform))} ms.")
    if rob:
        res = rob["results"].get(main.label)
        if res:
            worst = min(res.items(), key=lambda kv: kv[1]["map50"] if kv[1]["map50"] is not None else 1.0)
            gs = [m["grasp_success"] for m in res.values() if m["grasp_success"] is not None]
            parts.append(f"Robustness: lowest mAP@0.5 under '{worst[0]}' ({_pct(worst[1]['map50'], 1)} %); grasp "
                         f"success {_pct(min(gs), 1) if gs else '-'} to {_pct(max(gs), 1) if gs else '-'} % across "
                         "conditions.")
    return " ".join(parts)


def _shapes_of(row: Row) -> list[Any]:
    try:
        from edgegrasp.runtime import read_model_info

        return list(read_model_info(row.spec.path).shapes) if row.kind == "edgegrasp" else []
    except Exception:
        return []


def _csv(rows: Sequence[Row], rob: dict | None, throughput: dict | None = None) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["section", "model", "precision", "item", "metric", "value"])

    def put(section, r, item, metric, value):
        if value is None or isinstance(value, (dict, list, str, bool)):
            return
        w.writerow([section, r.family if r else "", r.precision if r else "", item, metric, repr(float(value))
                    if isinstance(value, float) else value])

    for r in rows:
        for k in ("params", "gflops"):
            put("complexity", r, "", k, r.complexity.get(k))
        put("complexity", r, "", "file_mb", r.spec.file_mb)
        for k, v in r.accuracy.items():
            if k == "micro":
                for mk, mv in v.items():
                    put("accuracy", r, "micro", mk, mv)
            else:
                put("accuracy", r, "", k, v)
        for cname, m in r.per_class.items():
            for k, v in m.items():
                put("per_class", r, cname, k, v)
        for plat, res in r.latency.items():
            for part in ("inference", "pipeline"):
                for k, v in res[part].items():
                    if k == "p50_ci95_ms":
                        put("latency", r, plat, f"{part}_p50_ci95_lo_ms", v[0])
                        put("latency", r, plat, f"{part}_p50_ci95_hi_ms", v[1])
                    elif k == "stages_p50_ms":
                        for sk, sv in v.items():
                            put("latency", r, plat, f"pipeline_{sk.replace('_ms', '')}_p50_ms", sv)
                    else:
                        put("latency", r, plat, f"{part}_{k}", v)
            put("latency", r, plat, "load_ms", res.get("load_ms"))
            for k, v in (res.get("memory") or {}).items():
                put("memory", r, plat, k, v)
    if rob:
        by_label = {r.label: r for r in rows}
        for lab, res in rob["results"].items():
            r = by_label.get(lab)
            for cond, m in res.items():
                for k, v in m.items():
                    put("robustness", r, cond, k, v)
    if throughput:
        by_label = {r.label: r for r in rows}
        for t in throughput["results"]:
            r = by_label.get(t["model"])
            for kind in ("sequential", "staged", "streams"):
                for k in ("fps", "frame_ms_p50", "latency_ms_p50"):
                    if k in t[kind]:
                        put("throughput", r, kind, k, t[kind][k])
            put("throughput", r, "staged", "speedup", t["staged_speedup"])
            put("throughput", r, "streams", "speedup", t["speedup"])
    return buf.getvalue()


__all__ = ["ABLATION", "PHASE_DRIFT_MAX", "Row", "build_report", "evaluate_rows", "phase_drift_notes", "resolve_rows"]

"""`edgegrasp report`: every file, tables and embedded plots, numbers equal to the evaluator's, ablation rule."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from edgegrasp.bench.report import build_report, evaluate_rows, resolve_rows
from edgegrasp.cli import app


@pytest.fixture(scope="module")
def neck_models(make_toy, bench_dir, preds_of, names):
    folder = bench_dir / "necks"
    gs = make_toy("yolo-gs", name="neck-gs-fp32.onnx", folder=folder)
    gs16 = make_toy("yolo-gs", "fp16", name="neck-gs-fp16.onnx", folder=folder)  # a sibling: found by name
    ghost = make_toy("yolo-gs-ghost", name="neck-ghost-fp32.onnx", folder=folder)
    weak = preds_of([(20, 20, 10, 10, 0.6, 3, 0.9)], len(names))
    conv = make_toy("yolo-gs-conv", preds=weak, name="neck-conv-fp32.onnx", folder=folder)
    return gs, gs16, ghost, conv


@pytest.fixture(scope="module")
def peer(bench_dir, onnx_const, names, truth_preds):
    """A YOLOv8-layout peer predicting the same boxes as the toys (no objectness: prob = obj * cls)."""
    p = truth_preds[0]
    v8 = np.zeros((4 + len(names), p.shape[0]), np.float32)
    v8[:4] = p[:, :4].T
    v8[4:] = (p[:, 5:] * p[:, 4:5]).T
    return onnx_const(bench_dir / "peers" / "v8toy.onnx", v8[None], output_name="output0")


@pytest.fixture(scope="module")
def report(neck_models, peer, tiny_data, bench_dir):
    gs, _, ghost, conv = neck_models
    out = bench_dir / "report"
    res = build_report([str(gs), str(ghost), str(conv)], tiny_data, out, precisions=["fp32", "fp16"],
                       peers=[f"{peer}:yolov8"], robustness=1, threads=[1, 2], runs=3, warmup=1, frames=2,
                       memory=False, streams=2)
    return out, res


def test_report_writes_every_file(report):
    out, res = report
    for f in ("report.md", "report.html", "results.json", "results.csv", "plots/map_vs_params.png",
              "plots/map_vs_gflops.png", "plots/map_vs_fps.png", "plots/pr_curves.png", "plots/robustness.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    labels = [m["label"] for m in res["models"]]
    assert labels == ["neck-gs fp32", "neck-gs fp16", "neck-ghost fp32", "neck-conv fp32", "v8toy (yolov8) fp32"]
    assert any("no fp16 model" in n for n in res["notes"])  # ghost / conv have no fp16 file and no checkpoint


def test_html_is_self_contained_with_tables_and_images(report):
    out, res = report
    html = (out / "report.html").read_text()
    for tid in ("table-accuracy", "table-platforms", "table-per-class", "table-ablation", "table-latency",
                "table-throughput", "table-robustness", "environment"):
        assert f'id="{tid}"' in html, tid
    assert len(re.findall(r'src="data:image/png;base64,[A-Za-z0-9+/=]{200,}"', html)) == 5
    assert not re.search(r'(src|href)="(https?:|plots/|file:)', html)  # nothing outside the file
    assert "<style>" in html and "CPU 1 thread" in html and "CPU 2 threads" in html
    md = (out / "report.md").read_text()
    assert "](plots/pr_curves.png)" in md and "| Model | Precision |" in md and "Neck ablation" in md
    assert res["settings"]["map"]["vote_iou"] == 0.65 and "box voting IoU 0.65" in md  # how the boxes were scored
    thr = res["throughput"]
    assert [r["model"] for r in thr["results"]] == ["neck-gs fp32", "neck-gs fp16"]  # the main family only
    assert thr["settings"]["threads"] == 2 and "Pipeline throughput" in md
    with open(out / "results.csv", newline="") as f:
        thr_csv = [row for row in csv.DictReader(f) if row["section"] == "throughput"]
    assert {(row["item"], row["metric"]) for row in thr_csv} >= {("streams", "fps"), ("sequential", "fps")}


def test_numbers_equal_the_evaluator(report, tiny_data, neck_models):
    from edgegrasp.datasets import load_dataset, load_image
    from edgegrasp.evaluation import evaluate
    from edgegrasp.runtime import Detector

    out, _ = report
    ds = load_dataset(tiny_data, "val")
    det = Detector(neck_models[0], conf=0.001, iou=0.6, max_det=300)
    imgs = [load_image(s.image) for s in ds.samples]
    ev = evaluate(ds, [det.detect(i) for i in imgs], conf=0.5, iou=0.5)
    op = evaluate(ds, [det.detect(i, conf=0.5, iou=0.3) for i in imgs], conf=0.5, iou=0.5)
    assert 0 < ev.map50 < 1  # the toy finds the first image's dishes only
    data = json.loads((out / "results.json").read_text())
    row = data["models"][0]
    assert row["main"] and row["accuracy"]["map50"] == pytest.approx(ev.map50, abs=1e-12)
    assert row["accuracy"]["map50_95"] == pytest.approx(ev.map50_95, abs=1e-12)
    assert row["accuracy"]["map75"] == pytest.approx(ev.map75, abs=1e-12)
    assert row["accuracy"]["f1"] == pytest.approx(op.f1, abs=1e-12)
    name = next(n for n, m in op.per_class.items() if m.tp > 0)
    assert row["per_class"][name]["recall"] == pytest.approx(op.per_class[name].recall)
    assert row["per_class"][name]["ap50"] == pytest.approx(ev.per_class[name].ap50)
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    got = {(r["section"], r["model"], r["precision"], r["item"], r["metric"]): r["value"] for r in rows}
    assert float(got[("accuracy", "neck-gs", "fp32", "", "map50")]) == pytest.approx(ev.map50, abs=1e-12)
    assert float(got[("accuracy", "neck-gs", "fp32", "", "precision")]) == pytest.approx(op.precision, abs=1e-12)
    assert float(got[("per_class", "neck-gs", "fp32", name, "tp")]) == op.per_class[name].tp
    lat = data["models"][0]["latency"]["CPU 2 threads"]["inference"]["p50_ms"]
    assert float(got[("latency", "neck-gs", "fp32", "CPU 2 threads", "inference_p50_ms")]) == pytest.approx(lat)
    # the peer scores the same boxes, so the same mAP
    assert data["models"][-1]["accuracy"]["map50"] == pytest.approx(ev.map50, abs=1e-9)
    assert data["models"][-1]["kind"] == "peer"
    # GFLOPs come from the graph: the toys have no convolutions; params n/a, recorded as such
    assert ("complexity", "neck-gs", "fp32", "", "gflops") not in got


def test_report_map_is_edgegrasp_evals(make_toy, truth_preds, tiny_data, bench_dir):
    """The report's mAP equals `edgegrasp eval MODEL.onnx`'s exactly, on a model where the NMS settings matter."""
    from edgegrasp.datasets import load_dataset
    from edgegrasp.runtime.evaluate import evaluate_onnx

    p = truth_preds.copy()
    c = int(np.argmax(p[0, 0, 5:]))
    p[0, 0, 5 + c] = 0.5  # the first dish's true class comes second, behind a wrong one: multi-label NMS keeps both
    p[0, 0, 5 + (c + 1) % (p.shape[2] - 5)] = 0.9
    model = make_toy("yolo-gs", preds=p, name="multilabel-fp32.onnx", folder=bench_dir / "multilabel")
    r = CliRunner().invoke(app, ["eval", str(model), "--data", str(tiny_data), "--threads", "1", "--json"])
    assert r.exit_code == 0, r.output
    ev = json.loads(r.stdout)
    ds = load_dataset(tiny_data, "val")
    rows, _ = resolve_rows([str(model)], ["fp32"], bench_dir / "multilabel-report", tiny_data)
    evaluate_rows(rows, ds, threads=1)
    acc = rows[0].accuracy
    assert (acc["map50_95"], acc["map50"], acc["map75"]) == (ev["map50_95"], ev["map50"], ev["map75"])
    assert {n: m["ap50_95"] for n, m in rows[0].per_class.items()} == {n: m["ap50_95"]
                                                                       for n, m in ev["per_class"].items()}
    one_class, _ = evaluate_onnx(model, ds, threads=1, multi_label=False)
    assert one_class.map50_95 != ev["map50_95"]  # the model tells the settings apart


def test_ablation_and_environment(report):
    out, res = report
    ab = res["ablation"]
    assert ab["precision"] == "fp32" and [r["variant"] for r in ab["rows"]] == ["yolo-gs", "yolo-gs-ghost",
                                                                              "yolo-gs-conv"]
    env = res["environment"]
    assert env["cpu"] and env["date"] and env["libraries"]["onnxruntime"] and env["threads"] == [1, 2]
    html = (out / "report.html").read_text()
    assert env["cpu"] in html and f"onnxruntime {env['libraries']['onnxruntime']}" in html and env["date"] in html
    rob = res["robustness"]
    assert list(rob["results"]) == ["neck-gs fp32", "neck-gs fp16"]  # the main model's precisions
    assert len(rob["conditions"]) == 15


def test_no_ablation_without_all_three_necks_and_cli(neck_models, tiny_data, bench_dir, exported_model):
    gs, _, ghost, _ = neck_models
    out = bench_dir / "report2"
    # a shell glob after --models puts the extra files in positional arguments
    r = CliRunner().invoke(app, ["report", "--models", str(exported_model), str(ghost), "--data", str(tiny_data),
                                 "--out", str(out), "--precisions", "fp32", "--runs", "2", "--warmup", "0",
                                 "--frames", "1", "--threads", "1", "--no-memory", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout[r.stdout.index("{"):])
    assert d["ablation"] is None and d["robustness"] is None
    assert [m["label"] for m in d["models"]] == ["tiny-gs fp32", "neck-ghost fp32"]
    real = d["models"][0]["complexity"]
    assert real["gflops"] > 0 and real["params"] > 500_000  # the exported yolo-gs: graph FLOPs, zoo params
    html = (out / "report.html").read_text()
    assert 'id="table-ablation"' not in html and 'id="table-robustness"' not in html
    bad = CliRunner().invoke(app, ["report", "--models", str(gs), "--data", str(tiny_data), "--out", str(out),
                                   "--precisions", "fp64"])
    assert bad.exit_code == 2 and "--precisions" in bad.output


def test_ablation_with_two_yolo_gs_families_needs_a_choice(neck_models, make_toy, preds_of, names, tiny_data,
                                                          bench_dir):
    gs, _, ghost, conv = neck_models
    # a second yolo-gs (say, the longer-trained shipped model) next to the three trained the same way
    other = make_toy("yolo-gs", preds=preds_of([(30, 30, 8, 8, 0.7, 1, 0.8)], len(names)), name="long-gs-fp32.onnx",
                     folder=bench_dir / "necks2")
    fast = dict(precisions=["fp32"], threads=[1], runs=1, warmup=0, frames=1, memory=False)
    models = [str(other), str(gs), str(ghost), str(conv)]
    res = build_report(models, tiny_data, bench_dir / "report3", **fast)
    assert res["ablation"] is None
    assert any("several families" in n and "long-gs" in n and "neck-gs" in n for n in res["notes"])
    res = build_report(models, tiny_data, bench_dir / "report4", ablation_families=["neck-gs", "neck-ghost",
                                                                                     "neck-conv"], **fast)
    assert [r["label"] for r in res["ablation"]["rows"]] == ["neck-gs fp32", "neck-ghost fp32", "neck-conv fp32"]
    assert "Neck ablation" in (bench_dir / "report4" / "report.md").read_text()
    common = ["report", *models, "--data", str(tiny_data), "--out", str(bench_dir / "report5"), "--precisions", "fp32",
              "--threads", "1", "--runs", "1", "--no-memory"]
    r = CliRunner().invoke(app, common + ["--ablation", "neck-gs,long-gs,neck-conv"])  # two yolo-gs, no ghost
    assert r.exit_code == 2 and "one family per neck variant" in r.output and "long-gs (yolo-gs)" in r.output
    r = CliRunner().invoke(app, common + ["--ablation", "neck-gs,nothing,neck-conv"])
    assert r.exit_code == 2 and "nothing is not a yolo-gs" in r.output
    assert not (bench_dir / "report5" / "report.md").exists()  # refused before any evaluation or timing


def test_phase_drift_notes_flag_a_machine_that_changed_speed_between_sections():
    """The throughput section's one-pipeline frame time against the latency section's pipeline p50 of the
    same model and threads: within PHASE_DRIFT_MAX no note; 3x off (a report of 2026-12-21) a note naming
    the model and both times; a model without a latency row gets no ratio."""
    from edgegrasp.bench.benchmark import BenchResult
    from edgegrasp.bench.report import PHASE_DRIFT_MAX, phase_drift_notes

    def row(label, p50_by_threads):
        return [{"model": label, "threads": t, "pipeline": {"p50_ms": v}} for t, v in p50_by_threads.items()]

    def result(label, frame_ms, threads=2):
        return {"model": label, "sequential": {"threads": threads, "fps": 1000 / frame_ms, "frame_ms_p50": frame_ms}}

    rows = BenchResult({}, {}, [], row("steady int8", {1: 30.0, 2: 17.53}) + row("drifted int8", {1: 20.0, 2: 13.62})
                       + row("faster fp32", {2: 43.09}))
    tp = {"results": [result("steady int8", 17.30), result("drifted int8", 41.03), result("faster fp32", 19.12),
                      result("peer without latency", 10.0)]}
    notes = phase_drift_notes(rows, tp)
    assert [r["latency_section_ratio"] for r in tp["results"]] == [0.987, 3.012, 0.444, None]
    assert len(notes) == 2
    assert "drifted int8" in notes[0] and "41.03 ms" in notes[0] and "13.62 ms" in notes[0] and "3.01x" in notes[0]
    assert "faster fp32" in notes[1] and "0.44x" in notes[1]
    # the bound is inclusive on both sides
    edge = {"results": [result("steady int8", 17.53 * PHASE_DRIFT_MAX * 0.999),
                        result("drifted int8", 13.62 / PHASE_DRIFT_MAX * 1.001)]}
    assert phase_drift_notes(rows, edge) == []


def test_tta_rows_score_as_edgegrasp_eval_tta(make_toy, truth_preds, tiny_data, bench_dir):
    """--tta: after the main model's row comes "<precision>+tta", scored exactly as `edgegrasp eval --tta`
    scores the file, and timed with both passes (its inference is the two session runs)."""
    model = make_toy("yolo-gs", name="ttarep-fp32.onnx", folder=bench_dir / "ttarep")
    res = build_report([str(model)], tiny_data, bench_dir / "ttarep-out", precisions=["fp32"], threads=[1], runs=2,
                       warmup=0, frames=2, memory=False, tta=True)
    assert [m["label"] for m in res["models"]] == ["ttarep fp32", "ttarep fp32+tta"] and res["settings"]["tta"] is True
    plain, tta = res["models"]
    for m, flags in ((plain, []), (tta, ["--tta"])):
        r = CliRunner().invoke(app, ["eval", str(model), "--data", str(tiny_data), "--threads", "1", "--json", *flags])
        assert r.exit_code == 0, r.output
        ev = json.loads(r.stdout)
        assert (m["accuracy"]["map50_95"], m["accuracy"]["map50"]) == (ev["map50_95"], ev["map50"])
    # the toy's boxes do not move with the image: its mirrored pass adds each box's mirror image
    assert tta["eval_counts"]["detections_map"] > plain["eval_counts"]["detections_map"]
    assert "| ttarep | fp32+tta |" in (bench_dir / "ttarep-out" / "report.md").read_text()  # its row in the tables

"""`edgegrasp bench`: fields, statistics, interleaving, memory probes, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from edgegrasp.bench.benchmark import _per_detection, parse_threads, round_robin, run_benchmark, summarize
from edgegrasp.bench.frames import bench_frames
from edgegrasp.bench.models import BenchError, resolve_models
from edgegrasp.cli import app

STAT_KEYS = {"runs", "p50_ms", "p95_ms", "mean_ms", "min_ms", "max_ms", "std_ms", "fps", "p50_ci95_ms"}


def test_summarize_orders_percentiles_and_brackets_the_median():
    rng = np.random.default_rng(0)
    ms = rng.lognormal(1.0, 0.4, 200)
    s = summarize(ms)
    assert set(s) == STAT_KEYS and s["runs"] == 200
    assert s["min_ms"] <= s["p50_ms"] <= s["p95_ms"] <= s["max_ms"]
    assert s["p50_ci95_ms"][0] <= s["p50_ms"] <= s["p50_ci95_ms"][1]
    assert s["fps"] == pytest.approx(1000 / s["p50_ms"], rel=1e-3)
    assert summarize([])["p50_ms"] is None


def test_round_robin_rotates_the_first_unit():
    assert round_robin(3, 4) == [[0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 1, 2]]
    assert round_robin(2, 2, rotate=False) == [[0, 1], [0, 1]]
    assert parse_threads("1,2,2") == [1, 2]
    with pytest.raises(BenchError):
        parse_threads("0")


@pytest.fixture(scope="module")
def frames():
    return bench_frames(2, 96)


def test_benchmark_json_has_every_field_and_interleaves(make_toy, bench_dir, frames):
    a, b = make_toy(name="bench-a-fp32.onnx"), make_toy(name="bench-b-fp32.onnx")
    specs = resolve_models([str(a), str(b)], bench_dir)
    res = run_benchmark(specs, threads=[1, 2], runs=6, warmup=1, frames=frames[0], frames_desc=frames[1],
                        memory=True, memory_runs=2)
    d = json.loads(json.dumps(res.to_dict()))
    assert set(d) == {"environment", "settings", "models", "results"}
    env = d["environment"]
    for k in ("date", "machine", "cpu", "cores", "threads", "libraries", "onnxruntime_providers"):
        assert k in env
    assert env["libraries"]["onnxruntime"] and env["libraries"]["numpy"] and env["threads"] == [1, 2]
    assert len(d["results"]) == 4
    for r in d["results"]:
        for k in ("model", "precision", "threads", "platform", "file_mb", "load_ms", "memory", "inference",
                  "pipeline", "ratios", "imgsz", "providers"):
            assert k in r, k
        for part in ("inference", "pipeline"):
            assert STAT_KEYS <= set(r[part]) and r[part]["runs"] == 6
            assert 0 < r[part]["p50_ms"] <= r[part]["p95_ms"]
        assert set(r["pipeline"]["stages_p50_ms"]) == {"preprocess_ms", "inference_ms", "nms_ms", "grasp_ms"}
        assert r["pipeline"]["detections_mean"] > 0  # the toy predicts the first scene's boxes: NMS + grasps ran
        assert 0 < r["pipeline"]["grasp_ms_per_detection"] <= r["pipeline"]["p95_ms"]
        assert 0 < r["pipeline"]["grasp_ms_p50_per_detection"] <= r["pipeline"]["p95_ms"]
        mem = r["memory"]
        assert "error" not in mem, mem
        assert mem["peak_delta_mb"] >= mem["loaded_delta_mb"] >= 0 and mem["load_ms"] > 0
        assert mem["hwm_reset"] in (True, False) and mem["method"]
    first = [r for r in d["results"] if r["model"] == "bench-a-fp32"]
    assert all(r["ratios"]["inference_p50"] == 1.0 and r["ratios"]["relative_to"] == "bench-a-fp32" for r in first)
    # interleaving: every round runs each of the 4 units once, the first unit rotating
    keys = ["bench-a-fp32 @ 1t", "bench-a-fp32 @ 2t", "bench-b-fp32 @ 1t", "bench-b-fp32 @ 2t"]
    rounds = [res.schedule[i:i + 4] for i in range(0, len(res.schedule), 4)]
    assert len(rounds) == 6 and all(sorted(r) == sorted(keys) for r in rounds)
    warm = 1
    for i, r in enumerate(rounds):
        assert r == [keys[(i + warm + j) % 4] for j in range(4)]


def test_checkpoint_without_export_is_a_clear_error(tmp_path, monkeypatch):
    import builtins

    ck = tmp_path / "m.pt"
    ck.write_bytes(b"not really")
    real = builtins.__import__

    def no_export(name, *a, **k):
        if name.startswith("edgegrasp.export"):
            raise ImportError("No module named 'torch'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_export)
    with pytest.raises(BenchError, match="edgegrasp.export"):
        resolve_models([str(ck)], tmp_path)


def test_bench_cli_json_with_a_checkpoint_exported_on_the_fly(make_toy, exported_model):
    toy = make_toy(name="cli-toy-fp32.onnx")
    ckpt = exported_model.with_name("tiny-gs.pt")
    r = CliRunner().invoke(app, ["bench", str(ckpt), str(toy), "--runs", "3", "--warmup", "1",
                                 "--frames", "2", "--threads", "1", "--no-memory", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout[r.stdout.index("{"):])
    assert [x["model"] for x in d["results"]] == ["tiny-gs", "cli-toy-fp32"]
    assert d["models"][0]["checkpoint"] == str(ckpt) and d["models"][0]["model"] == "yolo-gs"
    assert d["results"][0]["memory"] is None and d["settings"]["memory"] == "not measured"
    assert d["results"][1]["ratios"]["relative_to"] == "tiny-gs"


def test_bench_cli_table_and_bad_input(make_toy):
    toy = make_toy(name="cli-table-fp32.onnx")
    r = CliRunner().invoke(app, ["bench", str(toy), "--runs", "2", "--warmup", "0", "--frames", "1", "--threads",
                                 "1", "--no-memory"])
    assert r.exit_code == 0, r.output
    assert "cli-table-fp32" in r.stdout and "CPU:" in r.stdout and "onnxruntime" in r.stdout
    r = CliRunner().invoke(app, ["bench", "missing.onnx"])
    assert r.exit_code == 2 and "missing.onnx" in r.output
    r = CliRunner().invoke(app, ["bench", str(toy), "--threads", "x"])
    assert r.exit_code == 2 and "--threads" in r.output


def test_grasp_ms_per_detection_is_the_stage_time_over_all_detections():
    # frames of 4 ms / 2 detections, 9 ms / 3, 1 ms / 1 and 0.3 ms / none: 14.3 ms over 6
    assert _per_detection([4.0, 9.0, 1.0, 0.3], [2, 3, 1, 0]) == pytest.approx(14.3 / 6, abs=1e-4)
    assert _per_detection([0.2, 0.1], [0, 0]) is None


def test_no_grasp_cost_per_detection_without_grasps(make_toy, bench_dir, frames):
    specs = resolve_models([str(make_toy(name="bench-nograsp-fp32.onnx"))], bench_dir)
    res = run_benchmark(specs, threads=[1], runs=2, warmup=0, frames=frames[0], frames_desc=frames[1],
                        memory=False, pipeline=False)
    r = res.to_dict()["results"][0]
    assert r["pipeline"]["detections_mean"] > 0 and r["pipeline"]["grasp_ms_per_detection"] is None
    assert r["pipeline"]["grasp_ms_p50_per_detection"] is None
    assert res.table_rows()[0][res.HEADERS.index("grasp / det")] == "-"
    assert res.table_rows()[0][res.HEADERS.index("grasp p50")] == "-"


def test_tta_units_follow_their_model_and_run_two_passes(make_toy, bench_dir, frames, monkeypatch):
    """--tta adds "<label> +tta" after each edgegrasp model; its inference and its pipeline each make two
    session.run calls per frame, the plain unit's one (counted, not timed)."""
    import onnxruntime as ort

    from edgegrasp.runtime import read_model_info

    toy = make_toy(name="bench-tta-fp32.onnx")
    input_name = read_model_info(toy).input_name
    specs = resolve_models([str(toy)], bench_dir, tta=True)
    assert [(s.label, s.tta) for s in specs] == [("bench-tta-fp32", False), ("bench-tta-fp32 +tta", True)]
    calls: dict[int, int] = {}
    real = ort.InferenceSession.run

    def counting(self, output_names, input_feed, *a, **k):
        if input_name in input_feed and input_feed[input_name].shape[-1] == 64:  # the toy's, not the grasp network's
            calls[id(self)] = calls.get(id(self), 0) + 1
        return real(self, output_names, input_feed, *a, **k)

    monkeypatch.setattr(ort.InferenceSession, "run", counting)
    res = run_benchmark(specs, threads=[1], runs=3, warmup=1, frames=frames[0], frames_desc=frames[1], memory=False)
    d = res.to_dict()
    assert [r["model"] for r in d["results"]] == ["bench-tta-fp32", "bench-tta-fp32 +tta"]
    assert len(calls) == 2  # the two units' sessions
    plain, tta = sorted(calls.values())
    assert tta == 2 * plain > 0

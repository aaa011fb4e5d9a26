"""scripts/bench_grasp.py runs end to end on a couple of rendered scenes (accuracy rows, timing options)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest



def test_bench_grasp_rows_and_repeat(tmp_path: Path, load_script) -> None:
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_grasp")
    out = tmp_path / "r.json"
    assert bench.main(["--scenes", "2", "--seed", "5000", "--repeat", "2", "--json", str(out), "--cache", str(tmp_path / "c")]) == 0
    res = json.loads(out.read_text())
    assert res["config"]["repeat"] == 2 and res["config"]["cv_threads"] == 1
    row = res["rows"]["all"]
    assert row["n"] > 0 and row["ok"] > 0.5 and row["cpu_ms_med"] > 0 and row["px_med"] is not None
    assert row["ms_first_med"] >= row["ms_med"] > 0  # the first run is one of the runs the fastest is taken from


@pytest.mark.parametrize("flags", [["--compare", '{"work_px": 0}'], ["--compare-numpy"]])
def test_bench_grasp_compares_a_second_setting_interleaved(tmp_path: Path, flags: list[str], load_script) -> None:
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_grasp")
    out = tmp_path / "r.json"
    assert bench.main(["--scenes", "2", "--seed", "5000", "--json", str(out), "--cache", str(tmp_path / "c"), *flags]) == 0
    res = json.loads(out.read_text())
    row = res["rows"]["all"]
    assert row["ms_med_b"] > 0 and row["ms_ratio"] == pytest.approx(row["ms_med_b"] / row["ms_med"], rel=0.02)
    if "--compare-numpy" in flags:  # the numpy forms give the same grasps
        assert (row["px_med_b"], row["px_p95_b"]) == (row["px_med"], row["px_p95"])
        assert res["config"]["compare"] == "numpy kernels"
    from edgegrasp.grasp import kernels

    assert kernels.outline_support is getattr(kernels, "outline_support_" + ("loop" if kernels.COMPILED else "np"))


def test_bench_grasp_pools_several_seed_ranges(tmp_path: Path, load_script) -> None:
    """--seed A,B evaluates --scenes scenes from each start, pooled: the counts add up."""
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_grasp")
    cache = str(tmp_path / "c")
    n = {}
    for seeds in ("5000", "9000", "5000,9000"):
        out = tmp_path / f"r{seeds}.json"
        assert bench.main(["--scenes", "2", "--seed", seeds, "--json", str(out), "--cache", cache]) == 0
        res = json.loads(out.read_text())
        n[seeds] = {shape: row["n"] for shape, row in res["rows"].items()}
    assert res["config"]["seed"] == [5000, 9000]
    assert n["5000,9000"]["all"] == n["5000"]["all"] + n["9000"]["all"] > 0
    with pytest.raises(SystemExit, match="--seed"):
        bench.main(["--scenes", "1", "--seed", "5000,x"])
    with pytest.raises(SystemExit, match="overlap"):
        bench.main(["--scenes", "300", "--seed", "5000,5200"])


def test_bench_grasp_quality_levels_match_refusing_below_them(tmp_path: Path, load_script) -> None:
    """--quality-levels L reports, from the same fits, what --params '{"min_quality": L}' measures."""
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_grasp")
    cache = str(tmp_path / "c")
    common = ["--scenes", "3", "--seed", "5000", "--cache", cache]
    out = tmp_path / "levels.json"
    assert bench.main([*common, "--quality-levels", "0,0.6", "--json", str(out)]) == 0
    levels = json.loads(out.read_text())["quality_levels"]
    ref = tmp_path / "ref.json"
    assert bench.main([*common, "--params", '{"min_quality": 0.6}', "--json", str(ref)]) == 0
    refused = json.loads(ref.read_text())["rows"]
    plain = json.loads(out.read_text())["rows"]
    for shape, row in refused.items():
        assert {k: levels["0.6"][shape][k] for k in ("n", "ok", "px_med", "px_p95")} == {k: row[k] for k in ("n", "ok", "px_med", "px_p95")}
        assert {k: levels["0"][shape][k] for k in ("ok", "px_med", "px_p95")} == {k: plain[shape][k] for k in ("ok", "px_med", "px_p95")}
    assert levels["0.6"]["all"]["ok"] < levels["0"]["all"]["ok"]  # some grasps of these scenes are doubtful at 0.6
    with pytest.raises(SystemExit, match="quality-levels"):
        bench.main([*common, "--quality-levels", "1.5"])


def test_bench_grasp_bootstrap_intervals_on_known_samples(load_script) -> None:
    """Scene-bootstrap intervals: a constant error has a zero-width interval; the median of 0..99 (one
    dish per scene) has a standard error near 3.6, so its 95 % interval is about 49.5 +- 7."""
    bench = load_script("bench_grasp")
    scenes = list(range(100))
    const = {"px": [2.0] * 300, "px_scene": [s for s in scenes for _ in range(3)]}
    ramp = {"px": [float(v) for v in range(100)], "px_scene": scenes}
    ci = bench._bootstrap_intervals({"const": const, "ramp": ramp}, scenes, 1000, 0)
    assert ci["const"]["px_med_ci"] == [2.0, 2.0] and ci["const"]["px_p95_ci"] == [2.0, 2.0]
    lo, hi = ci["ramp"]["px_med_ci"]
    assert 38 < lo < 49.5 < hi < 61
    lo, hi = ci["ramp"]["px_p95_ci"]
    assert 85 < lo <= 94.05 <= hi <= 99
    # a scene without any dish of the shape still counts as a scene: the resamples are of all scenes
    sparse = bench._bootstrap_intervals({"one": {"px": [1.0], "px_scene": [7]}}, scenes, 200, 0)
    assert sparse["one"]["px_p95_ci"] == [1.0, 1.0]


def test_bench_grasp_reports_intervals_and_a_paired_difference(tmp_path: Path, load_script) -> None:
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_grasp")
    out = tmp_path / "r.json"
    common = ["--scenes", "3", "--seed", "5000", "--cache", str(tmp_path / "c"), "--json", str(out)]
    assert bench.main([*common, "--compare", "{}", "--ci", "200"]) == 0  # B = A's settings: same grasps
    res = json.loads(out.read_text())
    assert res["config"]["ci_resamples"] == 200
    for row in res["rows"].values():
        lo, hi = row["px_p95_ci"]
        assert lo <= row["px_p95"] + 1e-9 and row["px_p95"] - 1e-9 <= hi
        assert row["px_p95_b_minus_a_ci"] == [0.0, 0.0]
    assert bench.main([*common, "--ci", "0"]) == 0
    assert "px_p95_ci" not in json.loads(out.read_text())["rows"]["all"]


def test_bench_grasp_compare_alternates_which_setting_runs_first(tmp_path: Path, load_script, monkeypatch) -> None:
    """The second of two back-to-back runs finds the crop warm, so A and B take turns going first."""
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_grasp")
    calls: list[tuple[tuple, str]] = []
    real = bench.extract_grasp

    def spy(image, box, shape, **kw):
        calls.append(((tuple(np.round(box, 6)), shape), "B" if kw["params"].work_px == 0 else "A"))
        return real(image, box, shape, **kw)

    monkeypatch.setattr(bench, "extract_grasp", spy)
    out = tmp_path / "r.json"
    assert bench.main(["--scenes", "4", "--seed", "5000", "--cache", str(tmp_path / "c"), "--ci", "0",
                       "--compare", '{"work_px": 0}', "--json", str(out)]) == 0
    firsts: dict[tuple, str] = {}
    timed = {key for key, who in calls if who == "B"}  # detections timed with both (not cut / touching)
    for key, who in calls:
        if key in timed:
            firsts.setdefault(key, who)
    order = list(firsts.values())
    assert len(order) >= 4 and order == ["A", "B"] * (len(order) // 2) + ["A"] * (len(order) % 2)
    rows = json.loads(out.read_text())["rows"]
    assert rows["all"]["ms_med_b"] > 0 and rows["all"]["ms_first_med"] > 0


def test_bench_grasp_takes_the_detectors_tta_boxes(tmp_path: Path, load_script) -> None:
    """--model with --tta: the boxes come from Detector(tta=True), recorded in the config; --tta alone is refused."""
    pytest.importorskip("edgegrasp.synth")
    from edgegrasp.weights import WEIGHTS_DIR

    bench = load_script("bench_grasp")
    model = str(WEIGHTS_DIR / "yolo-gs-relu-synth_int8.onnx")
    common = ["--scenes", "2", "--seed", "5000", "--cache", str(tmp_path / "c"), "--ci", "0", "--model", model]
    rows = {}
    for flag in ([], ["--tta"]):
        out = tmp_path / f"r{len(flag)}.json"
        assert bench.main([*common, *flag, "--json", str(out)]) == 0
        res = json.loads(out.read_text())
        assert res["config"]["tta"] is bool(flag)
        rows[bool(flag)] = res["rows"]["all"]
    assert rows[True]["n"] > 0 and rows[False]["n"] > 0
    # other boxes, other grasps (a fit that lands on the same pixels can keep one dish's error, so both figures)
    assert (rows[True]["px_med"], rows[True]["px_p95"]) != (rows[False]["px_med"], rows[False]["px_p95"])
    with pytest.raises(SystemExit, match="--tta needs --model"):
        bench.main(["--scenes", "1", "--seed", "5000", "--tta"])

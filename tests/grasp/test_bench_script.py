"""scripts/bench_grasp.py runs end to end on a couple of rendered scenes (accuracy rows, timing options)."""

from __future__ import annotations

import json
from pathlib import Path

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

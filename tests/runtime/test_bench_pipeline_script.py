"""scripts/bench_pipeline.py runs end to end on a few rendered scenes: frames/s and per-detection times of one
pipeline, of the staged pipeline and of the grasp stage alone, per shape, against the runtime issue's targets."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def test_bench_pipeline_passes_shapes_and_targets(tmp_path: Path, load_script, capsys) -> None:
    pytest.importorskip("edgegrasp.synth")
    bench = load_script("bench_pipeline")
    out = tmp_path / "r.json"
    assert bench.main(["--scenes", "3", "--passes", "2", "--cache", str(tmp_path / "c"), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    res = json.loads(out.read_text())
    kinds = ["sequential", "staged", "grasps_only"]
    assert res["config"]["kinds"] == kinds and res["targets"] == {"median_ms": 1.0, "fps": 62.0}
    assert [p["pass"] for p in res["passes"]] == [1, 2]
    for p in res["passes"]:
        for kind in kinds:
            assert p[kind]["fps"] > 0 and p[kind]["detections"] > 0 and p[kind]["median_ms"] > 0
            assert p[kind]["detections"] == p["sequential"]["detections"]  # the same frames, the same boxes
        for kind in ("sequential", "staged"):  # the context's cost: the same pass's medians divided
            assert p[kind]["median_vs_grasps_only"] == pytest.approx(
                p[kind]["median_ms"] / p["grasps_only"]["median_ms"], abs=2e-3)
        assert "median_vs_grasps_only" not in p["grasps_only"]
    for kind in kinds:
        rows = res["shapes"][kind]
        assert rows["all"]["n"] == sum(q["n"] for s, q in rows.items() if s != "all") == 2 * p[kind]["detections"]
        assert rows["all"]["p25"] <= rows["all"]["median"] <= rows["all"]["p75"]
    assert "passes at 62 frames/s or more" in printed and "staged:" in printed
    assert "grasps_only: the grasp stage alone" in printed and "with the detections made beforehand" in printed
    seq_ratios = ", ".join(f"{p['sequential']['median_vs_grasps_only']:.2f}x" for p in res["passes"])
    assert f"sequential's median detection over the grasp stage alone's, pass by pass: {seq_ratios}" in printed
    assert bench.main(["--scenes", "2", "--passes", "1", "--no-staged", "--no-grasps-only", "--cache", str(tmp_path / "c"),
                       "--json", "-"]) == 0
    only = json.loads(capsys.readouterr().out)
    assert only["config"]["kinds"] == ["sequential"] and set(only["passes"][0]) == {"pass", "sequential"}
    assert "median_vs_grasps_only" not in only["passes"][0]["sequential"]  # nothing to divide by
    with pytest.raises(SystemExit):
        bench.main(["--passes", "0"])


def test_bench_pipeline_refuses_grasps_that_differ(tmp_path: Path, load_script, monkeypatch) -> None:
    pytest.importorskip("edgegrasp.synth")
    from edgegrasp.runtime import GraspPipeline

    bench = load_script("bench_pipeline")
    finish = GraspPipeline.finish

    def moved(self, *a, **k):  # the grasp stage alone, one grasp a pixel off
        r = finish(self, *a, **k)
        for g in r.grasps or []:
            if g.ok:
                g.u += 1.0
                break
        return r

    monkeypatch.setattr(GraspPipeline, "finish", moved)
    with pytest.raises(RuntimeError, match="grasps of grasps_only differ"):
        bench.main(["--scenes", "3", "--passes", "1", "--no-staged", "--cache", str(tmp_path / "c"), "--json", "-"])

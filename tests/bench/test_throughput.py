"""`edgegrasp bench --streams`: throughput of the staged pipeline and of side-by-side pipelines against one, on
the same frames."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from edgegrasp.bench.frames import bench_frames
from edgegrasp.bench.models import BenchError, resolve_models
from edgegrasp.bench.throughput import run_throughput, throughput_table
from edgegrasp.cli import app


@pytest.fixture(scope="module")
def frames():
    return bench_frames(2, 96)


def test_throughput_fields_and_consistency(make_toy, bench_dir, frames):
    a = make_toy(name="thr-a-fp32.onnx")
    specs = resolve_models([str(a)], bench_dir)
    res = run_throughput(specs, streams=2, threads=2, frames=frames[0], frames_per_block=4, blocks=2)
    d = json.loads(json.dumps(res))
    st = d["settings"]
    assert (st["streams"], st["threads"], st["threads_per_stream"], st["blocks"]) == (2, 2, 1, 2)
    (r,) = d["results"]
    assert r["model"] == "thr-a-fp32"
    for part in ("sequential", "staged", "streams"):
        assert len(r[part]["blocks_fps"]) == 2 and all(f > 0 for f in r[part]["blocks_fps"])
        assert r[part]["fps"] == pytest.approx(sum(r[part]["blocks_fps"]) / 2, abs=0.02)  # median of two blocks
        assert r[part]["frame_ms_p50"] > 0
        if part != "sequential":  # from hand-over to result: at least the frame's own pipeline time
            assert r[part]["latency_ms_p50"] >= 0.5 * r[part]["frame_ms_p50"]
    assert r["speedup"] == pytest.approx(r["streams"]["fps"] / r["sequential"]["fps"], rel=0.01)
    assert r["staged_speedup"] == pytest.approx(r["staged"]["fps"] / r["sequential"]["fps"], rel=0.01)
    row = throughput_table(d)[0]
    assert row[0] == "thr-a-fp32" and len(row) == 8 and row[-1].endswith("x") and " / " in row[-1]
    with pytest.raises(BenchError, match="at least 2"):
        run_throughput(specs, streams=1)


def test_bench_cli_streams(make_toy):
    toy = make_toy(name="thr-cli-fp32.onnx")
    args = ["bench", str(toy), "--runs", "2", "--warmup", "0", "--frames", "1", "--threads", "2", "--no-memory",
            "--streams", "2", "--stream-frames", "3"]
    r = CliRunner().invoke(app, args + ["--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout[r.stdout.index("{"):])
    assert d["throughput"]["results"][0]["streams"]["threads_per_stream"] == 1
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "pipeline throughput" in r.stdout and "2 streams FPS" in r.stdout and "staged FPS" in r.stdout
    r = CliRunner().invoke(app, args[:-4] + ["--streams", "1"])
    assert r.exit_code == 2 and "--streams" in r.output

"""scripts/ab_grasp_code.py: two versions of the fitters in one process. This checkout against itself
gives identical grasps, and extraction is left on this checkout's modules afterwards."""

from __future__ import annotations

from pathlib import Path

import pytest

from edgegrasp.grasp import crop_net
from edgegrasp.grasp import extract as ex
from edgegrasp.grasp import kernels, shapes

ROOT = Path(__file__).resolve().parents[2]


def test_this_checkout_against_itself_is_identical(load_script, capsys) -> None:
    ab = load_script("ab_grasp_code")
    assert ab.main(["--ref", str(ROOT), "--scenes", "2", "--seed", "5000", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "grasps identical" in out and out.splitlines()[2].startswith("all")
    r = ab.run(ab.argparse.Namespace(ref=str(ROOT / "grasp"), seed="5000", scenes=1, imgsz=416, repeat=1, cache=None))
    assert r["identical"] == r["runs"] == r["dishes"] > 0 and r["all"]["a_ms"] > 0 and r["all"]["ratio"] > 0
    assert ex._shapes is shapes and all(m.kernels is kernels for m in ab.USERS) and crop_net in ab.USERS
    # the reference's shapes module used the reference's kernels, not this package's
    k_ref, s_ref = ab.load_reference(ROOT / "grasp")
    assert s_ref.kernels is k_ref and k_ref is not kernels


def test_a_missing_reference_is_named(load_script, tmp_path) -> None:
    ab = load_script("ab_grasp_code")
    with pytest.raises(SystemExit, match="kernels.py"):
        ab.main(["--ref", str(tmp_path), "--scenes", "1"])


def test_inside_the_pipeline_against_itself_is_identical(load_script, capsys) -> None:
    ab = load_script("ab_grasp_code")
    model = ROOT / "weights" / "yolo-gs-relu-synth_int8.onnx"
    assert ab.main(["--ref", str(ROOT), "--scenes", "2", "--seed", "5000", "--pipeline", str(model)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "4 frames through the pipeline with each: grasps identical"
    assert out[1].startswith("A: ") and out[2].startswith("B: ") and out[3].startswith("B / A: median detection")
    assert ex._shapes is shapes and all(m.kernels is kernels for m in ab.USERS)

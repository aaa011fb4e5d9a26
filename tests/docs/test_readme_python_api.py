"""The README's "Python API (robot side)" block runs as written (wrapped in a main() under the __main__
guard, as the README tells a script to do: the stream workers start with "spawn"), on a table with a
plate drawn in the block's box and a folder of rendered frames with depth, through the stream and the
staged pipelines."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def _api_block() -> str:
    text = README.read_text()
    section = text[text.index("## Python API (robot side)"):]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "no python block in the README's Python API section"
    return m.group(1)


def test_readme_python_api_block_runs(tmp_path: Path) -> None:
    pytest.importorskip("edgegrasp.synth")
    from edgegrasp.synth import render_scene

    block = _api_block()
    box = [float(v) for v in re.search(r"extract_grasp\(image, \(([\d, ]+)\), \"circle\"", block).group(1).split(",")]
    cx, cy, r = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2, (box[2] - box[0]) / 2
    # an empty table, a plate filling the block's box, its top 25 mm nearer the camera than the table
    image = np.full((416, 416, 3), (96, 120, 150), np.uint8)
    image += np.random.default_rng(0).integers(0, 12, image.shape, dtype=np.uint8)
    cv2.circle(image, (int(cx), int(cy)), int(r), (225, 225, 220), -1, cv2.LINE_AA)
    cv2.circle(image, (int(cx), int(cy)), int(0.7 * r), (205, 205, 200), 2, cv2.LINE_AA)
    depth = np.full((416, 416), 600, np.uint16)
    cv2.circle(depth, (int(cx), int(cy)), int(r), 575, -1)
    cv2.imwrite(str(tmp_path / "table.png"), image)
    cv2.imwrite(str(tmp_path / "table_depth.png"), depth)
    (tmp_path / "frames").mkdir()
    (tmp_path / "depth").mkdir()
    for s in (8, 9, 10):
        f = render_scene(s, imgsz=416)
        cv2.imwrite(str(tmp_path / "frames" / f"f{s}.png"), f.image)
        cv2.imwrite(str(tmp_path / "depth" / f"f{s}.png"), f.depth_mm)
    script = tmp_path / "api.py"
    script.write_text("def main():\n" + textwrap.indent(block, "    ") + "\n\nif __name__ == '__main__':\n    main()\n")
    r_ = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert r_.returncode == 0, r_.stderr[-3000:]
    lines = r_.stdout.strip().splitlines()
    ok, reason, u, v, yaw = lines[0].split()[:5]
    assert (ok, reason) == ("True", "None")
    assert np.hypot(float(u) - cx, float(v) - (cy - r)) < 3.0 and float(yaw) == -90.0  # the rim point above the centre
    assert "0.575" in lines[0]  # depth_m: the plate's top
    frame = json.loads(lines[1])
    assert frame["image_size"] == [416, 416] and "timings" in frame and isinstance(frame["objects"], list)
    streams, staged = lines[2:5], lines[5:]
    names = [ln.split()[0] for ln in streams]
    assert names == ["f8.png", "f9.png", "f10.png"]  # the folder's files in natural order, each with its depth
    assert [ln.split()[0] for ln in staged] == names  # the staged pipeline: the same frames, the same pick orders
    def order(line: str) -> str:
        return line[line.index("["):line.index("]") + 1]

    assert [order(ln) for ln in staged] == [order(ln) for ln in streams]
    assert all(float(ln.rsplit(None, 1)[1]) > 0 for ln in staged)  # grasp_ms

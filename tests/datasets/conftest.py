"""Small on-disk datasets built per test (tiny images, hand-written label rows)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest
import yaml

NAMES = ["plate", "bowl", "fork"]
W, H = 80, 60


def write_image(path: Path, w: int = W, h: int = H, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(path.suffix, img)
    assert ok
    path.write_bytes(buf.tobytes())
    return path


@pytest.fixture
def make_yolo(tmp_path) -> Callable[..., Path]:
    """make_yolo({"train": {"a.jpg": "0 0.5 0.5 0.2 0.2\\n", "b.png": None}}) -> data.yaml.

    A label value of None writes no label file (a background image).
    """

    def build(splits: dict[str, dict[str, str | None]], names=NAMES, extra: dict | None = None,
              root: Path | None = None) -> Path:
        root = root or tmp_path / "ds"
        seed = 0
        for split, files in splits.items():
            for fname, rows in files.items():
                write_image(root / split / "images" / fname, seed=seed)
                seed += 1
                if rows is not None:
                    lab = root / split / "labels" / (Path(fname).stem + ".txt")
                    lab.parent.mkdir(parents=True, exist_ok=True)
                    lab.write_text(rows)
        cfg = {"path": ".", **{s: f"{s}/images" for s in splits}, "names": dict(enumerate(names))}
        cfg.update(extra or {})
        (root / "data.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
        return root / "data.yaml"

    return build


@pytest.fixture
def write_img() -> Callable[..., Path]:
    """write_img(path, w=80, h=60, seed=0): a random-noise image file in the path's format."""
    return write_image

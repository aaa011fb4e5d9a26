import cv2
import numpy as np
import pytest


def write_tiny_dataset(root, n_train=8, n_val=4, size=64, seed=0):
    """Coloured rectangles (class 0) and discs (class 1) on grey, YOLO layout with data.yaml."""
    rng = np.random.default_rng(seed)
    for split, n in (("train", n_train), ("val", n_val)):
        (root / split / "images").mkdir(parents=True)
        (root / split / "labels").mkdir(parents=True)
        for i in range(n):
            img = np.full((size, size, 3), 90, np.uint8)
            rows = []
            for _ in range(2):
                c = int(rng.integers(0, 2))
                w, h = rng.integers(size // 6, size // 3, 2)
                x, y = rng.integers(0, size - w), rng.integers(0, size - h)
                color = (40, 200, 40) if c == 0 else (200, 40, 200)
                if c == 0:
                    cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), color, -1)
                else:
                    cv2.ellipse(img, (int(x + w / 2), int(y + h / 2)), (int(w / 2), int(h / 2)), 0, 0, 360, color, -1)
                rows.append(f"{c} {(x + w / 2) / size:.6f} {(y + h / 2) / size:.6f} {w / size:.6f} {h / size:.6f}")
            cv2.imwrite(str(root / split / "images" / f"{i:03d}.png"), img)
            (root / split / "labels" / f"{i:03d}.txt").write_text("\n".join(rows) + "\n")
    (root / "data.yaml").write_text(
        "path: .\ntrain: train/images\nval: val/images\nnames:\n  0: box\n  1: disc\nshapes:\n  0: square\n  1: circle\n"
    )
    return root / "data.yaml"


@pytest.fixture
def tiny_data(tmp_path):
    return write_tiny_dataset(tmp_path / "tiny")

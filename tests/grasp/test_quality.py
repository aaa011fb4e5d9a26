"""Grasp.quality (how well the fitted outline fits the image) and GraspParams.min_quality, on drawn dishes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import drawing as D  # noqa: E402

from edgegrasp.grasp import GraspParams, extract_grasp  # noqa: E402

OUTLINES = {
    "circle": lambda: D.circle_pts(120, 100, 40),
    "square": lambda: D.regular_polygon_pts(120, 100, 50, 4, 20),
    "polygon": lambda: D.regular_polygon_pts(120, 100, 50, 6, 10),
    "ellipse": lambda: D.ellipse_pts(120, 100, 55, 32, 25),
    "irregular": lambda: D.leaf_pts(120, 100, 110, 50, 25),
}


def drawn(shape: str, kind: str = "texture", shadow_from: float | None = None):
    """A dish on a table; with shadow_from, the image right of that fraction of the box is table-dark
    (the dish's outline there has no edge)."""
    rng = np.random.default_rng(3)
    pts = OUTLINES[shape]()
    img = D.background(200, 240, np.random.default_rng(5), kind)
    D.dish(img, pts, rng, color=np.array([220.0, 220.0, 220.0]))
    box = D.bbox(pts)
    if shadow_from is not None:
        img[:, int(box[0] + shadow_from * (box[2] - box[0])) :] = 70
    return D.noise(img, rng), box


@pytest.mark.parametrize("shape", sorted(OUTLINES))
@pytest.mark.parametrize("kind", ["flat", "texture"])
def test_a_clean_outline_has_high_quality(shape: str, kind: str) -> None:
    img, box = drawn(shape, kind)
    g = extract_grasp(img, box, shape)
    assert g.ok
    assert 0.9 <= g.quality <= 1.0
    assert g.to_dict()["quality"] == round(g.quality, 3)


@pytest.mark.parametrize("shape", ["circle", "square"])
def test_quality_falls_with_the_share_of_the_outline_without_edges(shape: str) -> None:
    # the box as given: the square's box refiner would shrink the box to the lit part of the dish
    given = GraspParams(square_box_refiner_model="")
    img, box = drawn(shape, "flat")
    full = extract_grasp(img, box, shape, params=given)
    img2, _ = drawn(shape, "flat", shadow_from=0.7)  # about a third of the outline shows no edge
    part = extract_grasp(img2, box, shape, params=given)
    assert full.ok and part.ok
    assert full.quality > 0.95
    assert 0.4 < part.quality < 0.8


def test_min_quality_refuses_doubtful_fits_and_keeps_their_quality() -> None:
    img, box = drawn("circle", "flat", shadow_from=0.7)
    g = extract_grasp(img, box, "circle")
    assert g.ok
    kept = extract_grasp(img, box, "circle", params=GraspParams(min_quality=g.quality - 0.05))
    assert kept.ok and (kept.u, kept.v) == (g.u, g.v)
    refused = extract_grasp(img, box, "circle", params=GraspParams(min_quality=g.quality + 0.05))
    assert not refused.ok
    assert refused.reason.startswith(f"doubtful fit: quality {g.quality:.2f} < min_quality")
    assert refused.quality == g.quality
    assert refused.to_dict()["pixel"] is None
    clean_img, clean_box = drawn("circle", "flat")
    assert extract_grasp(clean_img, clean_box, "circle", params=GraspParams(min_quality=g.quality + 0.05)).ok


def test_a_band_has_no_outline_and_quality_zero() -> None:
    img, _, box, _ = D.stick_scene(700)
    p = GraspParams(irregular_stick_score=10.0, note_method=True, irregular_centroid_model="",
                    irregular_box_refiner_model="")  # the band in the box as given
    g = extract_grasp(img, box, "irregular", params=p)
    assert g.ok and g.reason.startswith("band along the box diagonal")
    assert g.quality == 0.0
    assert not extract_grasp(img, box, "irregular", params=p.replace(min_quality=0.01)).ok


def test_no_quality_where_nothing_was_fitted() -> None:
    img, _ = drawn("circle")
    g = extract_grasp(img, [0, 0, 50, 50], "circle")  # touches the image border: refused before any fit
    assert not g.ok and g.quality is None
    assert g.to_dict()["quality"] is None
    assert extract_grasp(img, [10, 10, 10, 40], "circle").quality is None  # degenerate box

"""The irregular-dish centroid network: its input maps, grid coordinates, the shipped model's symmetry,
its errors against the hull centroid on held-out synthetic scenes, and clear errors for bad model files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edgegrasp.grasp import GraspParams, extract_grasp
from edgegrasp.grasp import centroid_net as cn

from . import drawing as D


def _crop(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    img = D.background(90, 110, rng)
    pts = D.leaf_pts(55, 45, 60, 26, 35, seed=seed)
    D.dish(img, pts, rng, rim_frac=0.85)
    b = D.bbox(pts)
    return D.noise(img, rng), np.array([b[0] - 0.5, b[1] - 0.5, b[2] - 0.5, b[3] - 0.5])  # centre coordinates


def test_input_maps_do_not_depend_on_the_channel_order() -> None:
    img, box = _crop()
    a, reg_a = cn.network_input(img, box)
    b, reg_b = cn.network_input(np.ascontiguousarray(img[:, :, ::-1]), box)
    assert a.shape == (3, cn.INPUT_PX, cn.INPUT_PX) and a.dtype == np.float32 and reg_a == reg_b
    np.testing.assert_allclose(a, b, atol=1e-5)
    # the maps are standardised; the colour distance is near zero on the margin ring and high on the dish
    assert np.allclose(a.mean(axis=(1, 2)), 0.0, atol=1e-4)
    k = cn.INPUT_PX // 2
    assert a[1, k, k] > a[1, 0, 0] + 1.0


def test_input_region_is_the_box_plus_margin_clipped_to_the_pixels() -> None:
    box = np.array([19.5, 9.5, 59.5, 29.5])  # centre coordinates: pixel edges 20..60 x 10..30
    assert cn.input_region(box, (100, 100)) == (14, 7, 66, 33)  # 15 % of 40 = 6 px, of 20 = 3 px
    assert cn.input_region(box, (31, 62)) == (14, 7, 62, 31)


def test_grid_coordinates_round_trip_and_edges() -> None:
    reg = (10, 20, 42, 36)
    edges = np.array([[9.5, 19.5], [41.5, 35.5], [25.5, 27.5]])  # region corners (pixel edges) and centre
    np.testing.assert_allclose(cn.to_grid(edges, reg), [[-1, -1], [1, 1], [0, 0]], atol=1e-12)
    pts = np.random.default_rng(1).uniform(10, 40, (20, 2))
    np.testing.assert_allclose(cn.from_grid(cn.to_grid(pts, reg), reg), pts, atol=1e-9)


def test_shipped_model_answers_a_half_turn_with_the_turned_point() -> None:
    net = cn.load("shipped")
    img, box = _crop(3)
    maps, reg = cn.network_input(img, box)
    q = net.grid_point(maps)
    q_turned = net.grid_point(np.ascontiguousarray(maps[:, ::-1, ::-1]))
    np.testing.assert_allclose(q_turned, -q, atol=1e-4)
    assert np.all(np.abs(q) < 1.0)
    assert cn.load("shipped") is net  # one session per model and process


def test_shipped_model_finds_a_drawn_leaf_centroid() -> None:
    """A drawn leaf is not one of the synthetic dishes the network was trained on."""
    img, box = _crop(5)
    pts = D.leaf_pts(55, 45, 60, 26, 35, seed=5)
    cen, _ = D.hull_centroid(pts)
    p = cn.load("shipped").point(img, box)
    assert np.hypot(*(p - cen)) < 3.0, (p, cen)


def _heldout_irregular(n_scenes: int):
    synth = pytest.importorskip("edgegrasp.synth")
    for seed in range(3000, 3000 + n_scenes):  # bench_grasp's held-out range (never used to tune)
        sc = synth.render_scene(seed, imgsz=416)
        H, W = sc.image.shape[:2]
        for o in sc.objects:
            b = np.asarray(o.bbox, float)
            if o.shape == "irregular" and o.fully_visible and o.occluded_fraction == 0 and b[0] > 2 and b[1] > 2 and b[2] < W - 3 and b[3] < H - 3:
                yield sc.image, b, np.asarray(o.grasp_candidates_uv, float).reshape(-1, 2)


def test_network_beats_the_hull_centroid_on_heldout_scenes() -> None:
    """Why the network is on by default: on scenes no parameter or weight was chosen on, grasp points
    are closer to the truth with it than with the fitted hull's centroid alone, at the median and the tail."""
    errs: dict[str, list[float]] = {"default": [], "hull": [], "network": []}
    given = GraspParams(irregular_box_refiner_model="")  # the truth box as given: this measures the centroid alone
    params = {
        "default": given,
        "hull": given.replace(irregular_centroid_model=""),
        "network": given.replace(irregular_centroid_below=float("inf"), irregular_centroid_agree=0.0),
    }
    for img, b, truth in _heldout_irregular(60):
        for k, prm in params.items():
            g = extract_grasp(img, b, "irregular", params=prm)
            assert g.ok, g.reason
            errs[k].append(float(np.min(np.hypot(truth[:, 0] - g.u, truth[:, 1] - g.v))))
    e = {k: np.array(v) for k, v in errs.items()}
    assert len(e["hull"]) >= 35
    for k in ("default", "network"):
        assert np.median(e[k]) < np.median(e["hull"]) and np.median(e[k]) < 1.0
        assert np.percentile(e[k], 90) < np.percentile(e["hull"], 90) and np.percentile(e[k], 90) < 6.0


def test_a_fitting_outline_keeps_its_own_centroid() -> None:
    """The default only asks the network when the outline is doubtful: a clean drawn leaf (a shape the
    network never saw) is grasped at its hull's centroid, as the paper does."""
    img, box = _crop(2)
    pts = D.leaf_pts(55, 45, 60, 26, 35, seed=2)
    cen, _ = D.hull_centroid(pts)
    # the box as given: with the box refiner the grasp is the refiner's centroid (test_box_refiner.py)
    g = extract_grasp(img, box + 0.5, "irregular", params=GraspParams(note_method=True, irregular_box_refiner_model=""))
    assert g.ok and "centroid network" not in (g.reason or "")
    assert np.hypot(g.u - cen[0], g.v - cen[1]) < 1.0


def test_band_fallback_takes_the_network_point_and_keeps_the_band_yaw() -> None:
    img, stick, box, d = D.stick_scene(700)
    p = GraspParams(irregular_stick_score=10.0, note_method=True, irregular_centroid_agree=0.0,
                    irregular_box_refiner_model="")  # the band in the box as given
    g = extract_grasp(img, box, "irregular", params=p)
    assert g.ok and "centroid network (yaw from the band along the box diagonal" in (g.reason or "")
    cen = stick.mean(0)  # a straight stick: its centroid is its middle
    assert np.hypot(g.u - cen[0], g.v - cen[1]) < 3.0
    stick_yaw = np.degrees(np.arctan2(d[1], d[0]))
    assert abs(((g.yaw_deg - stick_yaw) % 180.0) - 90.0) < 10.0  # still closing across the stick


def test_gray_frames_get_a_grasp_from_the_network() -> None:
    img, box = _crop(7)
    pts = D.leaf_pts(55, 45, 60, 26, 35, seed=7)
    cen, _ = D.hull_centroid(pts)
    p = GraspParams(note_method=True, irregular_centroid_below=float("inf"), irregular_centroid_agree=0.0)
    g = extract_grasp(img.mean(axis=2).astype(np.uint8), box + 0.5, "irregular", params=p)
    assert g.ok and "centroid network" in (g.reason or "")
    assert np.hypot(g.u - cen[0], g.v - cen[1]) < 4.0


def test_missing_or_truncated_model_is_a_clear_error(tmp_path: Path) -> None:
    img, box = _crop()
    missing = tmp_path / "nothing.onnx"
    with pytest.raises(cn.CentroidModelError, match="nothing.onnx"):
        extract_grasp(img, box + 0.5, "irregular", params=GraspParams(irregular_centroid_model=str(missing)))
    bad = tmp_path / "cut.onnx"
    bad.write_bytes(cn.shipped_path().read_bytes()[:300])
    with pytest.raises(cn.CentroidModelError, match="cut.onnx"):
        extract_grasp(img, box + 0.5, "irregular", params=GraspParams(irregular_centroid_model=str(bad)))
    wrong = tmp_path / "wrong.onnx"  # a valid ONNX file that is not a centroid model
    from onnx import TensorProto, helper, save

    x = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", 3, cn.INPUT_PX, cn.INPUT_PX])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", 3, cn.INPUT_PX, cn.INPUT_PX])
    save(helper.make_model(helper.make_graph([helper.make_node("Identity", ["maps"], ["y"])], "g", [x], [y]),
                           opset_imports=[helper.make_opsetid("", 17)]), str(wrong))
    with pytest.raises(cn.CentroidModelError, match="wrong.onnx.*expected \\[N, 2\\]"):
        cn.CentroidNet(wrong)
    # other shapes never open the model
    assert extract_grasp(img, box + 0.5, "polygon", params=GraspParams(irregular_centroid_model=str(missing))).ok

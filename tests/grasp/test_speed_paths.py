"""The speed-oriented parameters and code paths: each alternative still finds the drawn dish, shared
maps give the same pixels as their plain OpenCV counterparts, and batched helpers equal their one-at-a-time forms."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import drawing as D  # noqa: E402

from edgegrasp.grasp import GraspParams, extract_grasp  # noqa: E402
from edgegrasp.grasp import shapes as S  # noqa: E402
from edgegrasp.grasp.depth import top_surface_depth  # noqa: E402

PX_TOL = 2.0


def _scene(seed: int, h: int = 200, w: int = 240):
    rng = np.random.default_rng(seed)
    return D.background(h, w, rng), rng


def _crop(seed: int = 0) -> S.Crop:
    img, rng = _scene(seed)
    pts = D.circle_pts(120, 100, 40)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    box = np.array(D.bbox(pts)) - np.array([60, 40, 60, 40]) - 0.5
    return S.Crop(gray=None, box=box, color=np.ascontiguousarray(img[40:160, 60:180]))


def _circle_scene(seed: int, r: float = 40.0):
    img, rng = _scene(seed)
    xc, yc = 120 + rng.uniform(-5, 5), 100 + rng.uniform(-5, 5)
    pts = D.circle_pts(xc, yc, r)
    D.dish(img, pts, rng)
    return D.noise(img, rng), D.bbox(pts), (xc, yc - r)


# ------------------------------------------------------------------ shared maps


def test_strongest_channel_sobel_gives_opencv_colour_canny() -> None:
    c = _crop()
    lo, hi = c.canny_thresholds
    assert np.array_equal(c.edges, cv2.Canny(c.blurred_color, lo, hi, L2gradient=True))


@pytest.mark.parametrize("support_px", [1.5, 1.0, 2.5])
@pytest.mark.parametrize("first", ["edges", "_support_near", "edge_points", "support_edges"])
def test_shared_edge_maps_are_opencvs_whatever_is_asked_first(support_px: float, first: str) -> None:
    """The Canny maps, the edge points and the support map's dilation come from one kernel call
    (kernels.canny_pair; its 3 x 3 dilation where `support_px` makes the disc that square): the same
    pixels as the OpenCV calls, in whichever order the fitters ask for them."""
    c0 = _crop(2)
    c = S.Crop(gray=None, box=c0.box, color=c0.color, params=c0.params.replace(support_px=support_px))
    getattr(c, first)
    lo, hi = c.canny_thresholds
    k = c.params.support_canny_scale
    dx, dy = c.sobel
    weak = cv2.Canny(dx, dy, lo * k, hi * k, L2gradient=True)
    assert np.array_equal(c.edges, cv2.Canny(dx, dy, lo, hi, L2gradient=True))
    assert np.array_equal(c.support_edges, weak)
    assert np.array_equal(c.edge_points, cv2.findNonZero(c.edges).reshape(-1, 2).astype(np.float64))
    assert np.array_equal(c._support_near, cv2.dilate(weak, S._disc_kernel(support_px)))


def test_blur_is_opencvs_gaussian_within_one_grey_level() -> None:
    c = _crop()
    ref = cv2.GaussianBlur(c.color, (0, 0), c.params.blur_sigma)  # OpenCV's own kernel side (9 for 1.2)
    for blurred in (c.blurred_color, S.Crop(gray=None, box=c.box, color=c.color, params=c.params.replace(blur_ksize=0)).blurred_color):
        d = np.abs(blurred.astype(int) - ref)
        assert d.max() <= 1 and (d > 0).mean() < 0.05


def test_colour_mask_matches_a_histogram_reference() -> None:
    c = _crop(3)
    src, bm = c.blurred_color, c.box_mask > 0
    q = (src >> 5).astype(np.int64)
    idx = q[..., 0] * 64 + q[..., 1] * 8 + q[..., 2]
    h_in = np.bincount(idx[bm], minlength=512) / bm.sum()
    h_out = np.bincount(idx[~bm], minlength=512) / (~bm).sum()
    fg = (h_in > c.params.color_ratio * h_out + 0.002).astype(np.uint8) * 255
    ref = cv2.morphologyEx(fg[idx] & c.box_mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    assert np.array_equal(c.color_mask, ref)


def test_support_counts_edges_along_the_normal_only() -> None:
    c = _crop()
    b = c.box
    xc, yc, r = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) / 2
    circ = np.array([[xc, yc, r], [xc, yc, 0.6 * r]])
    pts = circ[:, None, :2] + circ[:, None, 2:3] * S._UNIT72[None]
    s_true, s_inner = c.support(pts, S._UNIT72[None])
    assert s_true > 0.8 > 0.3 > s_inner
    # tangential normals: the rim's gradient is radial, so it does not support a tangent-normal outline
    tang = S._UNIT72[:, ::-1] * [1, -1]
    assert c.support(pts[0], tang) < 0.2
    # off the crop counts as no support
    assert c.support(pts[0] + 1000.0, S._UNIT72) == 0.0


# ------------------------------------------------------------------ batched helpers


def test_batched_contour_scores_equal_single_polygon_scores() -> None:
    """`_contour_fits` scores M polygons in one kernel call; each must score as `Crop.score` of its own
    outline samples (the polylines kernel run on it alone) and have its own area."""
    from edgegrasp.grasp import kernels as K

    c = _crop(5)
    rng = np.random.default_rng(0)
    b = c.box
    polys = [rng.uniform(b[:2], b[2:], (k, 2)) for k in (3, 4, 17, 60)]
    polys.append(cv2.convexHull(np.round(polys[-1]).astype(np.int32)))  # int32 (K, 1, 2), as contours come
    fits, areas = S._contour_fits(c, polys)
    for j, poly in enumerate(polys):
        pts = np.ascontiguousarray(poly.reshape(-1, 2), np.float64)
        q, nrm, lo, hi, area = K.polylines_samples(pts, np.array([0]), np.array([len(pts)]), S._frac(96), 2)
        assert fits[j] == c.score(q[0], lo[0], hi[0], normals=nrm[0])
        assert np.allclose(lo[0], pts.min(axis=0)) and np.allclose(hi[0], pts.max(axis=0))
        assert areas[j] * S._box_area(c) == pytest.approx(cv2.contourArea(pts.astype(np.float32)), rel=1e-5)
    args = (c._support_near, *c.sobel, c._cos_support, c.box, c.wall_allow, c.misfit_weight)
    P = np.concatenate([p.reshape(-1, 2) for p in polys]).astype(np.float64)
    ends = np.cumsum([len(p) for p in polys])
    a, b2 = K.contour_scores_np(P, ends - [len(p) for p in polys], ends, S._frac(96), 2, *args), \
        K.contour_scores_loop(P, ends - [len(p) for p in polys], ends, S._frac(96), 2, *args)
    assert np.allclose(a[0], b2[0], rtol=0, atol=1e-12) and np.allclose(a[1], b2[1])


def test_snapping_several_rectangles_equals_one_at_a_time() -> None:
    img, rng = _scene(5)
    corners = D.regular_polygon_pts(120, 100, 55, 4, 45 + 12)
    D.dish(img, corners, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(corners), "square")
    assert g.ok
    box = np.array(D.bbox(corners)) - np.array([50, 30, 50, 30]) - 0.5
    c = S.Crop(gray=None, box=box, color=np.ascontiguousarray(img[30:170, 50:190]))
    rects = [S.cvc.min_area_rect(corners - (50, 30) + d) for d in ((0, 0), (2, -1), (-3, 2))]
    many = S._snap_sides_many(c, rects)
    for r, m in zip(rects, many):
        assert np.allclose(S._snap_sides_many(c, [r])[0].corners, m.corners)


def test_circle_lsq_closed_form_matches_lstsq() -> None:
    rng = np.random.default_rng(1)
    t = rng.uniform(0, 2 * np.pi, 80)
    pts = np.stack([30 + 12 * np.cos(t), 40 + 12 * np.sin(t)], 1) + rng.normal(0, 0.3, (80, 2))
    xc, yc, r = S.fit_circle_lsq(pts)
    A = np.stack([pts[:, 0], pts[:, 1], np.ones(80)], 1)
    sol = np.linalg.lstsq(A, (pts**2).sum(1), rcond=None)[0]
    assert (xc, yc) == pytest.approx((sol[0] / 2, sol[1] / 2), abs=1e-9)
    assert r == pytest.approx(np.sqrt(sol[2] + xc * xc + yc * yc), abs=1e-9)
    assert S.fit_circle_lsq(np.stack([np.arange(10.0), np.arange(10.0)], 1)) is None  # collinear


# ------------------------------------------------------------------ alternative parameters


@pytest.mark.parametrize(
    "changes",
    [
        {"circle_hough_px": 0},
        {"circle_hough_px": 32},
        {"circle_hough_px": 48},
        {"circle_peak_centres": 1},
        {"circle_peak_centres": 0},
        {"circle_mask_outlines": ("Otsu", "colour"), "early_accept_score": 2.0},
        {"blur_ksize": 0},
    ],
)
def test_circle_parameters(changes: dict) -> None:
    img, box, top = _circle_scene(21)
    g = extract_grasp(img, box, "circle", params=GraspParams(**changes))
    assert g.ok, g.reason
    assert np.hypot(g.u - top[0], g.v - top[1]) < PX_TOL


@pytest.mark.parametrize("r, slack, scaled", [(52, 1.2, False), (52, 1.0, True), (62, 1.2, True)])
def test_work_crop_is_downscaled_only_beyond_the_slack(r: float, slack: float, scaled: bool) -> None:
    """Boxes up to work_px * work_px_slack (96 * 1.2 = 115 px) are fitted at full resolution, longer
    ones on a crop downscaled to work_px; the grasp lands on the rim either way."""
    from edgegrasp.grasp.extract import _work_crop

    img, rng = _scene(23, 240, 260)
    pts = D.circle_pts(130.0, 120.0, r)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    p = GraspParams(work_px_slack=slack)
    box = D.bbox(pts)
    crop, _, (sx, sy) = _work_crop(img, box, None, p)
    assert (sx < 1.0) == scaled and (sy < 1.0) == scaled
    if scaled:
        assert max(crop.box[2] - crop.box[0], crop.box[3] - crop.box[1]) == pytest.approx(p.work_px, abs=1.5)
    g = extract_grasp(img, box, "circle", params=p)
    assert g.ok and np.hypot(g.u - 130.0, g.v - (120.0 - r)) < PX_TOL


@pytest.mark.parametrize("outlines", [(), ("Otsu",), ("Otsu", "colour")])
def test_square_and_ellipse_mask_outlines(outlines: tuple) -> None:
    img, rng = _scene(31)
    corners = D.regular_polygon_pts(120, 100, 52, 4, 45 + 20)
    D.dish(img, corners, rng)
    img = D.noise(img, rng)
    p = GraspParams(square_mask_outlines=outlines, ellipse_mask_outlines=outlines, early_accept_score=2.0)
    g = extract_grasp(img, D.bbox(corners), "square", params=p)
    assert g.ok, g.reason
    mids = (corners + np.roll(corners, -1, 0)) / 2
    assert np.min(np.hypot(mids[:, 0] - g.u, mids[:, 1] - g.v)) < PX_TOL
    img, rng = _scene(32)
    pts = D.ellipse_pts(120, 100, 60, 38, 25)
    D.dish(img, pts, rng)
    g = extract_grasp(D.noise(img, rng), D.bbox(pts), "ellipse", params=p)
    assert g.ok, g.reason


def test_from_dict_checks_types_and_names_the_field() -> None:
    p = GraspParams.from_dict({"min_box_px": 5, "use_fallbacks": False, "square_box_refiner_model": ""})
    assert p.min_box_px == 5.0 and isinstance(p.min_box_px, float) and p.use_fallbacks is False
    for d, msg in (({"min_box_px": "5"}, "GraspParams.min_box_px: expected float, got str"),
                   ({"use_fallbacks": 1}, "GraspParams.use_fallbacks: expected bool, got int"),
                   ({"crop_margin_min_px": True}, "GraspParams.crop_margin_min_px: expected int, got bool"),
                   ({"crop_margin_min_px": 4.5}, "expected int, got float"),
                   ({"square_box_refiner_model": 0}, "GraspParams.square_box_refiner_model: expected str"),
                   ({"irregular_stick_widths": 0.1}, "expected tuple, got float")):
        with pytest.raises(ValueError, match=msg):
            GraspParams.from_dict(d)


def test_tuple_parameters_from_json_lists() -> None:
    p = GraspParams.from_dict({"square_mask_outlines": ["Otsu"], "irregular_stick_widths": [0.1], "early_accept_score": 2.0})
    img, rng = _scene(22)
    corners = D.regular_polygon_pts(120, 100, 52, 4, 45 + 10)
    D.dish(img, corners, rng)
    g = extract_grasp(D.noise(img, rng), D.bbox(corners), "square", params=p)
    assert g.ok, g.reason
    img, pts = _leaf(2)
    assert extract_grasp(img, D.bbox(pts), "irregular", params=p.replace(irregular_stick_score=10.0)).ok


def _leaf(seed: int):
    img, rng = _scene(600 + seed)
    pts = D.leaf_pts(120, 100, 130, 55, 30 * seed, seed=seed)
    D.dish(img, pts, rng, rim_frac=0.85)
    return D.noise(img, rng), pts


@pytest.mark.parametrize("source", ["chains", "hough"])
@pytest.mark.parametrize("precheck", [0.0, 0.75])
def test_irregular_hull_sources(source: str, precheck: float) -> None:
    img, pts = _leaf(1)
    p = GraspParams(irregular_hull_source=source, irregular_long_precheck=precheck)
    g = extract_grasp(img, D.bbox(pts), "irregular", params=p)
    assert g.ok, g.reason
    cen, _ = D.hull_centroid(pts)
    assert np.hypot(g.u - cen[0], g.v - cen[1]) < PX_TOL


def test_irregular_falls_back_to_the_box_diagonal_when_nothing_fits() -> None:
    """A thin stick on a textured table: forced onto the band path it grasps the box centre across the stick."""
    img, _, box, d = D.stick_scene(700)
    p = GraspParams(irregular_stick_score=10.0, note_method=True, irregular_centroid_model="",
                    irregular_box_refiner_model="")  # the band in the box as given
    g = extract_grasp(img, box, "irregular", params=p)
    assert g.ok and "band along the box diagonal" in (g.reason or "")
    assert np.hypot(g.u - (box[0] + box[2]) / 2 + 0.5, g.v - (box[1] + box[3]) / 2 + 0.5) < 0.5
    stick_yaw = np.degrees(np.arctan2(d[1], d[0]))
    assert abs(((g.yaw_deg - stick_yaw) % 180.0) - 90.0) < 10.0  # closing across the stick
    g0 = extract_grasp(img, box, "irregular", params=GraspParams(irregular_stick_score=-1.0))
    assert g0.ok


def test_strided_centre_depth_matches_full() -> None:
    rng = np.random.default_rng(3)
    depth = np.full((200, 240), 800, np.uint16)
    yy, xx = np.mgrid[0:200, 0:240]
    inside = (xx - 120) ** 2 + (yy - 100) ** 2 < 50**2
    depth[inside] = 760 + rng.integers(-2, 3, inside.sum())
    depth[rng.random(depth.shape) < 0.05] = 0
    img, r2 = _scene(40)
    pts = D.regular_polygon_pts(120, 100, 52, 6, 10)
    D.dish(img, pts, r2)
    img = D.noise(img, r2)
    zs = [extract_grasp(img, D.bbox(pts), "polygon", depth=depth, params=GraspParams(depth_stride_px=k)).depth_m for k in (0, 10**9)]
    assert zs[0] == pytest.approx(0.760, abs=0.0015) and zs[1] == pytest.approx(0.760, abs=0.0015)


def test_top_surface_depth_integer_and_float_agree() -> None:
    rng = np.random.default_rng(4)
    d = rng.integers(700, 720, (30, 30)).astype(np.uint16)
    d[rng.random(d.shape) < 0.1] = 0
    win = np.array([5, 5, 25, 25])
    zi, _ = top_surface_depth(d, win, depth_scale=0.001)
    f = d.astype(np.float32) / 1000.0
    zf, _ = top_surface_depth(f, win, depth_scale=0.001)
    assert zi == pytest.approx(zf, abs=1e-6)
    assert top_surface_depth(d, win, depth_scale=0.0)[0] is None  # no scale, no depth


def test_extract_grasps_geometry_times_each_detection() -> None:
    from edgegrasp.grasp import extract_grasps_geometry
    from edgegrasp.results import Detections

    img, box, _ = _circle_scene(4)
    dets = Detections(xyxy=np.array([box, box], np.float32), confidence=np.array([0.9, 0.8], np.float32),
                      class_id=np.array([0, 0]), names=["plate"])
    times: list[float] = []
    grasps, _ = extract_grasps_geometry(img, dets, ["circle"], times_ms=times)
    assert len(times) == 2 and all(0 < t < 10_000 for t in times)
    assert grasps[0].ok and repr(grasps[0]) == repr(grasps[1])
    grasps2, _ = extract_grasps_geometry(img, dets, ["circle"])  # without the list: the same grasps
    assert repr(grasps2) == repr(grasps)


def test_circle_scores_kernel_equals_crop_score() -> None:
    from edgegrasp.grasp import kernels as K

    c = _crop(5)
    b = c.box
    xc, yc, r = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) / 2
    circles = np.array([[xc, yc, r], [xc + 3, yc - 2, 0.8 * r], [xc, yc, 1.3 * r], [5.0, 5.0, 4.0]])
    pts = circles[:, None, :2] + circles[:, None, 2:3] * S._UNIT72[None]
    want = c.score(pts, circles[:, :2] - circles[:, 2:3], circles[:, :2] + circles[:, 2:3], normals=S._UNIT72[None])
    assert np.array_equal(S._circle_scores(c, circles), want)
    args = (S._UNIT72, c._support_near, *c.sobel, c._cos_support, c.box, c.wall_allow, c.params.box_weight / c.side)
    assert np.array_equal(K.circle_scores_np(circles, *args), K.circle_scores_loop(circles, *args))
    assert want[0] > want[1] and want[0] > want[3]  # the dish's own rim scores best


def test_score_is_support_minus_the_weighted_misfit_in_one_kernel() -> None:
    from edgegrasp.grasp import kernels as K

    c = _crop(6)
    b = c.box
    xc, yc, r = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) / 2
    rng = np.random.default_rng(6)
    pts = np.array([xc, yc]) + np.array([1.0, 0.7])[:, None, None] * r * S._UNIT72[None] + rng.normal(0, 0.5, (2, 72, 2))
    lo, hi = pts.min(axis=1), pts.max(axis=1)
    over = np.array([0.0, 3.0])
    w = c.params.box_weight / c.side
    want = c.support(pts, S._UNIT72[None]) - w * c.misfit(lo, hi, over)
    assert np.array_equal(c.score(pts, lo, hi, over, normals=S._UNIT72[None]), want)
    assert c.score(pts[0], lo[0], hi[0], normals=S._UNIT72) == want[0]  # one outline (K, 2), no overhang: a float
    args = (c._support_near, *c.sobel, pts, S._UNIT72[None], c._cos_support, lo, hi, over, c.box, c.wall_allow, w)
    assert np.allclose(K.outline_scores_np(*args), K.outline_scores_loop(*args), rtol=0, atol=1e-12)


def test_ellipse_scores_kernel_equals_crop_score() -> None:
    from edgegrasp.grasp import kernels as K

    c = _crop(5)
    b = c.box
    xc, yc, a = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, (b[2] - b[0]) / 2
    E = np.array([[xc, yc, a, 0.9 * a, 10.0], [xc + 3, yc - 2, 0.8 * a, 0.5 * a, -40.0], [xc, yc, 1.3 * a, 1.2 * a, 0.0], [5.0, 5.0, 4.0, 3.0, 80.0]])
    over = c.params.ellipse_overhang_frac * c.side
    pts, nrm, lo, hi = K.ellipse_samples(E, S._COS72, S._SIN72)
    want = c.score(pts, lo, hi, over, normals=nrm)
    es = [S.cvc.Ellipse(center=e[:2].copy(), a=float(e[2]), b=float(e[3]), major_deg=float(e[4])) for e in E]
    assert np.array_equal(S._ellipse_scores(c, es), want)
    args = (S._COS72, S._SIN72, c._support_near, *c.sobel, c._cos_support, over, c.box, c.wall_allow, c.misfit_weight)
    assert np.allclose(K.ellipse_scores_np(E, *args), K.ellipse_scores_loop(E, *args), rtol=0, atol=1e-12)
    assert want[0] > want[3]  # an outline near the dish's rim scores above one in the corner


def test_rect_scores_kernel_equals_crop_score() -> None:
    from edgegrasp.grasp import cvcompat as cvc
    from edgegrasp.grasp import kernels as K

    c = _crop(5)
    b = c.box
    ctr, half = (b[:2] + b[2:]) / 2, (b[2:] - b[:2]) / 2
    rects = [cvc.min_area_rect(np.array([[ctr[0] + sx * w, ctr[1] + sy * h] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]))
             for w, h in ((half[0], half[1]), (0.7 * half[0], 0.9 * half[1]))]
    rects.append(cvc.min_area_rect(cv2.boxPoints(((float(ctr[0]), float(ctr[1])), (30.0, 18.0), 27.0))))
    C = np.stack([r.corners for r in rects])
    e = np.roll(C, -1, axis=1) - C
    T = S._RECT_T
    pts = (C[:, :, None, :] + e[:, :, None, :] * T[:, None]).reshape(len(C), -1, 2)
    lens = np.hypot(e[..., 0], e[..., 1])
    nrm = np.repeat(np.stack([-e[..., 1], e[..., 0]], -1) / lens[..., None], len(T), axis=1)
    want = c.score(pts, C.min(axis=1), C.max(axis=1), overhang_ok=0.08 * lens.max(axis=1), normals=nrm)
    assert np.array_equal(S._rect_scores(c, rects), want)
    args = (T, c._support_near, *c.sobel, c._cos_support, c.box, c.wall_allow, c.misfit_weight)
    assert np.allclose(K.rect_scores_np(C, *args), K.rect_scores_loop(C, *args), rtol=0, atol=1e-12)


def test_work_crop_points_map_back_as_the_array_arithmetic_does() -> None:
    """extract._to_crop_px (Python floats, for the grasp point and centre) gives the outline's numpy
    arithmetic bit for bit."""
    from edgegrasp.grasp.extract import _to_crop_px

    rng = np.random.default_rng(5)
    for _ in range(500):
        q = rng.uniform(-2, 120, 2)
        sx, sy = (float(v) for v in rng.uniform(0.3, 1.0, 2))
        assert np.array_equal(_to_crop_px(q, sx, sy), (q + 0.5) / np.array([sx, sy]) - 0.5)


@pytest.mark.parametrize("whole", [False, True])
def test_otsu_mask_is_the_opencv_steps(whole: bool) -> None:
    """Crop.otsu's mask (kernels.otsu_mask; with a box over the whole crop, the polarity from the
    crop's outermost pixels) equals threshold, polarity, cut and opening done with OpenCV."""
    c0 = _crop(4)
    h, w = c0.hw
    box = np.array([-1.0, -1.0, w, h]) if whole else c0.box
    c = S.Crop(gray=None, box=box, color=c0.color)
    t = c.otsu_split[0]
    m = cv2.threshold(c.blurred, t, 255, cv2.THRESH_BINARY)[1]
    bm = c.box_mask
    if whole:
        assert bm.all()
        ring = np.concatenate([m[0], m[-1], m[:, 0], m[:, -1]])
        flip = np.mean(ring > 0) > 0.5
    else:
        flip = cv2.countNonZero(m) - cv2.countNonZero(cv2.bitwise_and(m, bm)) > 0.5 * (bm.size - cv2.countNonZero(bm))
    if flip:
        m = cv2.bitwise_not(m)
    want = cv2.morphologyEx(cv2.bitwise_and(m, bm), cv2.MORPH_OPEN, S._ellipse_kernel(c.params.polygon_open_px))
    assert c.otsu[0] == t and np.array_equal(c.otsu[1], want)

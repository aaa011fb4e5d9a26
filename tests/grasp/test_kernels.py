"""The kernels of grasp extraction, both forms (numpy, and the loops numba compiles), against
independent references of the same steps."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from edgegrasp.grasp import kernels as K

COS25 = float(np.cos(np.radians(25.0)))
K_EVERY = np.zeros((0, 0), bool)  # near_surface: every pixel of the window
FORMS = ["np", "loop"]


def _k(name: str, form: str):
    return getattr(K, f"{name}_{form}")


def test_public_kernels_are_the_compiled_loops_when_numba_is_present() -> None:
    try:
        import numba  # noqa: F401
    except ImportError:
        assert not K.COMPILED and K.outline_support is K.outline_support_np
    else:
        assert K.COMPILED == (not __import__("os").environ.get("EDGEGRASP_NO_NUMBA"))
    expect = "loop" if K.COMPILED else "np"
    for name in K.NAMES:
        assert getattr(K, name) is _k(name, expect)


def _maps(seed: int, h: int = 41, w: int = 53):
    rng = np.random.default_rng(seed)
    near = (rng.random((h, w)) < 0.4).astype(np.uint8) * 255
    dx = rng.integers(-900, 900, (h, w)).astype(np.int16)
    dy = rng.integers(-900, 900, (h, w)).astype(np.int16)
    dx[0, 0] = dy[0, 0] = 0  # a zero gradient supports nothing
    near[0, 0] = 255
    return rng, near, dx, dy


def _support_reference(near, dx, dy, pts, normals, cos_min):
    """cv2.remap (nearest pixel, off the crop = 0) of the near map and of the unit gradient."""
    gx, gy = dx.astype(np.float32), dy.astype(np.float32)
    mag = cv2.magnitude(gx, gy) + np.float32(1e-6)
    nf = (near > 0).astype(np.float32)
    u = cv2.merge([gx * nf / mag, gy * nf / mag])
    xy = pts.astype(np.float32)
    g = cv2.remap(u, xy, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    dot = (g * normals).sum(axis=-1)
    return np.count_nonzero(np.abs(dot) >= cos_min, axis=-1) / pts.shape[1]


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("shared", [False, True])
def test_outline_support_equals_a_remap_reference(shared: bool, form: str) -> None:
    rng, near, dx, dy = _maps(0)
    M, Kp = 7, 96
    pts = rng.uniform(-5, 58, (M, Kp, 2))  # some points off the crop
    pts[0, :3] = [0.2, 0.1]  # the zero-gradient pixel
    pts[1] = np.round(pts[1]) + 0.3  # away from rounding ties (remap rounds its float32 copy)
    ang = rng.uniform(0, 2 * np.pi, (1 if shared else M, Kp))
    nrm = np.stack([np.cos(ang), np.sin(ang)], -1)
    got = _k("outline_support", form)(near, dx, dy, pts, nrm, COS25)
    ref = _support_reference(near, dx, dy, pts, np.broadcast_to(nrm, pts.shape), COS25)
    assert got.shape == (M,)
    assert np.allclose(got, ref)
    assert 0 < got.max() <= 1


@pytest.mark.parametrize("form", FORMS)
def test_outline_support_counts_gradients_along_the_normal_only(form: str) -> None:
    f = _k("outline_support", form)
    near = np.full((5, 5), 255, np.uint8)
    dx = np.full((5, 5), 100, np.int16)
    dy = np.zeros((5, 5), np.int16)
    pts = np.array([[[2.0, 2.0], [1.0, 3.0], [9.0, 9.0]]])
    along = np.array([[[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]]])  # either sign counts; off the crop does not
    across = np.array([[[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]])
    assert f(near, dx, dy, pts, along, COS25)[0] == pytest.approx(2 / 3)
    assert f(near, dx, dy, pts, across, COS25)[0] == 0.0
    near[2, 2] = 0
    assert f(near, dx, dy, pts, along, COS25)[0] == pytest.approx(1 / 3)
    # non-finite or far-off points are off the crop
    bad = np.array([[[1.0, 3.0], [np.nan, 1.0], [np.inf, 2.0], [-np.inf, np.nan], [1e300, 2.0]]])
    assert f(near, dx, dy, bad, np.array([[[1.0, 0.0]] * 5]), COS25)[0] == pytest.approx(1 / 5)


def _polyline_reference(poly: np.ndarray, n: int, smooth: int):
    """Arc-length resampling by searchsorted, normals from the chord over +- smooth samples."""
    P = poly.astype(np.float64)
    seg = np.roll(P, -1, axis=0) - P
    L = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(L)])
    s = cum[-1] * np.arange(n) / n
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(P) - 1)
    q = P[i] + seg[i] * ((s - cum[i]) / np.maximum(L[i], 1e-12))[:, None]
    d = np.roll(q, -smooth, axis=0) - np.roll(q, smooth, axis=0)
    nrm = np.stack([-d[:, 1], d[:, 0]], 1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    return q, nrm


@pytest.mark.parametrize("form", FORMS)
def test_polylines_samples_equal_a_reference(form: str) -> None:
    f = _k("polylines_samples", form)
    rng = np.random.default_rng(1)
    polys = [rng.uniform(0, 50, (k, 2)) for k in (3, 4, 17, 60)]
    polys.append(np.array([[5.0, 5.0], [5.0, 5.0], [9.0, 5.0], [9.0, 9.0]]))  # a repeated vertex
    sizes = np.array([len(p) for p in polys])
    ends = np.cumsum(sizes)
    frac = np.arange(96) / 96
    q, nrm, lo, hi, area = f(np.concatenate(polys), ends - sizes, ends, frac, 2)
    for j, p in enumerate(polys):
        rq, rn = _polyline_reference(p, 96, 2)
        assert np.allclose(q[j], rq) and np.allclose(nrm[j], rn)
        assert np.allclose(lo[j], p.min(axis=0)) and np.allclose(hi[j], p.max(axis=0))
        assert area[j] == pytest.approx(cv2.contourArea(p.astype(np.float32)), rel=1e-5)
    # a polygon of one repeated point has no length: samples on it, zero normals
    q, nrm, *_ = f(np.full((3, 2), 4.0), np.array([0]), np.array([3]), frac, 2)
    assert np.allclose(q, 4.0) and not nrm.any()


@pytest.mark.parametrize("form", FORMS)
def test_radial_peaks_find_concentric_rims(form: str) -> None:
    rng = np.random.default_rng(2)
    rims = []
    for r in (12.3, 20.6):  # about one edge pixel per pixel of rim, as Canny gives
        t = rng.uniform(0, 2 * np.pi, int(2 * np.pi * r))
        rims.append(np.stack([30 + r * np.cos(t), 30 + r * np.sin(t)], 1))
    pts = np.concatenate(rims + [rng.uniform(0, 60, (40, 2))])
    centres = np.array([[30.0, 30.0], [5.0, 5.0]])
    ci, rr = _k("radial_peaks", form)(pts, centres, 8.0, 26.0, 0.25)
    assert np.allclose(rr[ci == 0], [12.3, 20.6], atol=0.35)  # both rims about the true centre
    # about a centre off the rims the profile is flat: no peak passes the support of a whole rim
    assert len(_k("radial_peaks", form)(pts, centres[1:], 8.0, 26.0, 0.25)[0]) == 0


def test_radial_peaks_forms_agree() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        pts = rng.uniform(0, 60, (rng.integers(1, 600), 2))
        centres = rng.uniform(20, 40, (rng.integers(1, 7), 2))
        rmin = rng.uniform(3, 10)
        rmax = rmin + rng.uniform(2, 30)
        a, b = K.radial_peaks_np(pts, centres, rmin, rmax, 0.1), K.radial_peaks_loop(pts, centres, rmin, rmax, 0.1)
        assert np.array_equal(a[0], b[0]) and np.allclose(a[1], b[1])


_UNIT72 = np.stack([np.cos(np.linspace(0, 2 * np.pi, 72, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 72, endpoint=False))], 1)


def _circle_inputs(seed: int):
    """A box, edge points on a rim of radius 11.4 about (26, 20) plus clutter, and random score maps."""
    rng, near, dx, dy = _maps(seed)
    box = np.array([8.0, 6.0, 44.0, 35.0])
    t = rng.uniform(0, 2 * np.pi, 200)
    pts = np.concatenate([np.stack([26 + 11.4 * np.cos(t), 20 + 11.4 * np.sin(t)], 1), rng.uniform(0, 50, (60, 2))])
    maps = (near, dx, dy, COS25, np.array([0.0, 1.5, 0.0, 0.0]), 0.02)  # ..., wall allowance, misfit weight
    return rng, box, pts, maps


@pytest.mark.parametrize("form", FORMS)
def test_circle_candidates_are_the_box_circles_their_rims_and_the_inscribed_one(form: str) -> None:
    _, box, pts, maps = _circle_inputs(7)
    circles = np.array([[26.0, 20.0, 8.0], [60.0, 20.0, 8.0], [20.0, 15.0, 9.0], [26.2, 19.8, 11.3]])  # the second: outside the box
    inside = circles[[0, 2, 3]]
    f = _k("circle_candidates", form)
    score = lambda q: K.circle_scores_np(np.asarray(q, np.float64).reshape(-1, 3), _UNIT72, *maps[:4], box, *maps[4:])  # noqa: E731
    # every centre's rims (< 0) that an edge pixel per rim pixel supports (1.0): the 11.4 rim about (26, 20); about (26.2, 19.8) it is within 1 px of
    # that circle's own radius (dropped); none about (20, 15)
    c, s, n_paper = f(circles, box, 5.0, 20.0, -1, 1.0, True, pts, _UNIT72, *maps)
    assert n_paper == 4 and len(c) == 5
    assert np.array_equal(c[:3], inside)
    assert np.allclose(c[3, :2], [26.0, 20.0]) and abs(c[3, 2] - 11.4) < 0.3
    assert np.allclose(c[4], [26.0, 20.5, (36.0 + 29.0) / 4])  # inscribed: the box centre, the mean half side
    assert np.array_equal(s, score(c))
    # rims about the best-scoring centre only (1)
    best = inside[int(np.argmax(score(inside)))]
    c1, s1, n1 = f(circles, box, 5.0, 20.0, 1, 1.0, False, pts, _UNIT72, *maps)
    assert len(c1) == n1 >= 3 and np.array_equal(c1[:3], inside) and np.array_equal(s1, score(c1))
    assert all(np.array_equal(q[:2], best[:2]) and abs(q[2] - best[2]) > 1.0 for q in c1[3:])
    # no rims (0), none inscribed
    c0, s0, n0 = f(circles, box, 5.0, 20.0, 0, 1.0, False, pts, _UNIT72, *maps)
    assert n0 == 3 and np.array_equal(c0, inside) and np.array_equal(s0, score(c0))
    # nothing in the box: only the inscribed circle
    ce, se, ne = f(circles[1:2], box, 5.0, 20.0, 1, 1.0, True, pts, _UNIT72, *maps)
    assert ne == 0 and ce.shape == (1, 3) and np.array_equal(se, score(ce))


def test_circle_candidates_forms_agree() -> None:
    rng, box, pts, maps = _circle_inputs(8)
    for _ in range(40):
        n = int(rng.integers(0, 9))
        circles = np.column_stack([rng.uniform(0, 55, (n, 2)), rng.uniform(4, 16, n)])
        args = (box, 5.0, float(rng.uniform(8, 24)), int(rng.integers(-1, 3)), 0.15, bool(rng.integers(0, 2)),
                pts[: rng.integers(0, len(pts))], _UNIT72, *maps)
        a, b = K.circle_candidates_np(circles, *args), K.circle_candidates_loop(circles, *args)
        assert a[2] == b[2] and np.array_equal(a[0], b[0]) and np.allclose(a[1], b[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("form", FORMS)
def test_scale_peaks_are_the_supported_local_maxima_away_from_one(form: str) -> None:
    f = _k("scale_peaks", form)
    hist = np.zeros(40)
    hist[[5, 6, 7]] = [4, 30, 5]  # a rim at scale kmin + 6.5 step
    hist[[19, 20, 21]] = [10, 40, 10]  # about scale 1 (kmin 0.7, step 0.015): the ellipse itself, not a copy
    hist[[30, 31]] = [2, 3]  # too weak for support 0.1 of circumference 100 k
    ks = f(hist, 0.7, 0.015, 100.0, 0.1)
    assert np.allclose(ks, [0.7 + 6.5 * 0.015])
    assert len(f(np.zeros(40), 0.7, 0.015, 100.0, 0.0)) == 0


def test_scale_peaks_forms_agree() -> None:
    rng = np.random.default_rng(9)
    for _ in range(60):
        hist = rng.poisson(rng.uniform(0.5, 6), rng.integers(3, 60)).astype(np.float64)
        args = (float(rng.uniform(0.6, 0.8)), float(rng.uniform(0.01, 0.05)), float(rng.uniform(20, 300)), float(rng.uniform(0, 0.2)))
        assert np.array_equal(K.scale_peaks_np(hist, *args), K.scale_peaks_loop(hist, *args))


@pytest.mark.parametrize("form", FORMS)
def test_strongest_channel_equals_the_float_magnitude_selection(form: str) -> None:
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur((rng.random((37, 45, 3)) * 255).astype(np.uint8), (5, 5), 1.0)
    img[10:20, 10:20] = (0, 255, 0)  # saturated steps: the largest magnitudes there are
    img[25:30, 5:15] = (200, 200, 200)  # equal steps in all channels: ties go to the first
    sx, sy = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3), cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3)
    dx, dy = _k("strongest_channel", form)(sx, sy)
    mag = np.sqrt(sx.astype(np.float32) ** 2 + sy.astype(np.float32) ** 2)  # (H, W, 3)
    c = np.argmax(mag, axis=2)[..., None]  # the first channel on ties
    bx, by = np.take_along_axis(sx, c, 2)[..., 0], np.take_along_axis(sy, c, 2)[..., 0]
    assert np.array_equal(dx, bx) and np.array_equal(dy, by)


def _nonzero_xy(edges: np.ndarray) -> np.ndarray:
    nz = cv2.findNonZero(edges)
    return np.zeros((0, 2)) if nz is None else nz.reshape(-1, 2).astype(np.float64)


@pytest.mark.parametrize("form", FORMS)
def test_nonzero_points_are_the_set_pixels_row_by_row(form: str) -> None:
    rng = np.random.default_rng(4)
    for h, w in ((1, 1), (1, 9), (7, 1), (23, 31)):
        m = ((rng.random((h, w)) < 0.3) * rng.integers(1, 256, (h, w))).astype(np.uint8)
        want = np.argwhere(m)[:, ::-1].astype(np.float64).reshape(-1, 2)  # (row, col) -> (x, y)
        got = _k("nonzero_points", form)(m)
        assert got.dtype == np.float64 and np.array_equal(got, want)
    assert _k("nonzero_points", form)(np.zeros((5, 6), np.uint8)).shape == (0, 2)


@pytest.mark.parametrize("form", FORMS)
def test_canny_pair_marks_a_step_on_the_first_of_two_equal_columns(form: str) -> None:
    img = np.zeros((20, 30), np.uint8)
    img[:, 10:] = 200  # Sobel-3 gives 800 on columns 9 and 10: the tie goes to the first
    dx, dy = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3), cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3)
    strong, weak, pts, near = _k("canny_pair", form)(dx, dy, 100.0, 900.0, 50.0, 700.0)
    want = np.zeros_like(img)
    want[:, 9] = 255
    assert np.array_equal(weak, want)
    assert not strong.any() and pts.shape == (0, 2)  # 800 is under the first pair's high threshold
    assert np.array_equal(np.flatnonzero(near.any(axis=0)), [8, 9, 10]) and near[:, 8:11].all()
    strong, _, pts, _ = _k("canny_pair", form)(dx, dy, 100.0, 700.0, 50.0, 700.0)
    assert np.array_equal(strong, want)
    assert np.array_equal(pts, np.stack([np.full(20, 9.0), np.arange(20.0)], 1))


@pytest.mark.parametrize("form", FORMS)
def test_canny_pair_equals_two_opencv_cannys(form: str) -> None:
    """Blurred noise, quantised gradients (ties in the non-maximum suppression) and thin or tiny
    crops: the same maps as cv2.Canny with each pair, the first map's points as cv2.findNonZero,
    the second map's 3 x 3 dilation as cv2.dilate."""
    rng = np.random.default_rng(8)
    for t in range(60):
        h, w = (int(v) for v in rng.integers(1, 45, 2))
        img = rng.integers(0, 256, (h, w), np.uint8)
        if t % 3:
            img = cv2.GaussianBlur(img, (5, 5), 1.5)
        dx, dy = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3), cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3)
        if t % 4 == 0:
            dx, dy = (dx // 16 * 16).astype(np.int16), (dy // 16 * 16).astype(np.int16)
        lo, hi = (float(v) for v in rng.uniform(0, 300, 2))  # either order: OpenCV swaps them
        strong, weak, pts, near = _k("canny_pair", form)(dx, dy, lo, hi, 0.35 * lo, 0.35 * hi)
        want = cv2.Canny(dx, dy, lo, hi, L2gradient=True)
        want_weak = cv2.Canny(dx, dy, 0.35 * lo, 0.35 * hi, L2gradient=True)
        assert np.array_equal(strong, want) and np.array_equal(weak, want_weak)
        assert np.array_equal(pts, _nonzero_xy(want))
        assert np.array_equal(near, cv2.dilate(want_weak, np.ones((3, 3), np.uint8)))


@pytest.mark.parametrize("form", FORMS)
def test_box_misfit_sums_overhang_and_shortfall_per_side(form: str) -> None:
    box = np.array([10.0, 20.0, 50.0, 60.0])
    allow = np.array([0.0, 3.0, 0.0, 0.0])  # the top side may fall short by 3 px (a dish wall)
    lo = np.array([[10.0, 20.0], [8.0, 24.0], [12.0, 22.0]])
    hi = np.array([[50.0, 60.0], [53.0, 60.0], [50.0, 60.0]])
    over = np.array([0.0, 1.0, 0.0])
    got = _k("box_misfit", form)(lo, hi, over, box, allow)
    # 1: left overhang 2 - 1 allowed, top short 4 - 3 allowed, right overhang 3 - 1; 2: left short 2
    assert np.allclose(got, [0.0, 1.0 + 1.0 + 2.0, 2.0])
    # one overhang for all candidates
    assert np.allclose(_k("box_misfit", form)(lo, hi, np.array([1.0]), box, allow), [0.0, 4.0, 2.0])


@pytest.mark.parametrize("form", FORMS)
def test_circle_refine_finds_the_rim_and_stops_on_too_few_points(form: str) -> None:
    f = _k("circle_refine", form)
    rng = np.random.default_rng(5)
    t = rng.uniform(0, 2 * np.pi, 300)
    rim = np.stack([40 + 20 * np.cos(t), 35 + 20 * np.sin(t)], 1) + rng.normal(0, 0.2, (300, 2))
    clutter = rng.uniform(0, 80, (200, 2))
    pts = np.concatenate([rim, clutter])
    xc, yc, r = f(pts, 41.5, 34.0, 19.0, 3.0, 2)  # a Hough circle 1.5 px off
    assert np.hypot(xc - 40, yc - 35) < 0.15 and abs(r - 20) < 0.15
    # both forms agree to rounding
    assert np.allclose((xc, yc, r), _k("circle_refine", "np")(pts, 41.5, 34.0, 19.0, 3.0, 2), atol=1e-9)
    # fewer than max(12, r / 2) points near the circle: returned unchanged
    assert f(rim[:10], 41.5, 34.0, 19.0, 3.0, 2) == (41.5, 34.0, 19.0)


@pytest.mark.parametrize("form", FORMS)
def test_ellipse_samples_lie_on_the_ellipse_with_outward_normals(form: str) -> None:
    t = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    E = np.array([[30.0, 20.0, 12.0, 5.0, 30.0], [0.0, 0.0, 7.0, 7.0, -80.0]])
    pts, nrm, lo, hi = _k("ellipse_samples", form)(E, np.cos(t), np.sin(t))
    for m, (xc, yc, a, b, deg) in enumerate(E):
        th = np.radians(deg)
        rel = pts[m] - (xc, yc)
        u, v = rel @ [np.cos(th), np.sin(th)], rel @ [-np.sin(th), np.cos(th)]
        assert np.allclose((u / a) ** 2 + (v / b) ** 2, 1.0)
        # the normal is the gradient of the ellipse equation: outward, unit length
        g = np.stack([u / a**2, v / b**2], 1) @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        assert np.allclose(nrm[m], g)
        dense = np.linspace(0, 2 * np.pi, 20000)
        x = xc + a * np.cos(dense) * np.cos(th) - b * np.sin(dense) * np.sin(th)
        y = yc + a * np.cos(dense) * np.sin(th) + b * np.sin(dense) * np.cos(th)
        assert np.allclose(lo[m], (x.min(), y.min()), atol=1e-3) and np.allclose(hi[m], (x.max(), y.max()), atol=1e-3)


def _scaled_ellipse_points(xc, yc, a, b, deg, k, t):
    """Points on the ellipse scaled by k about its centre, at parameter angles t."""
    th = np.radians(deg)
    x, y = k * a * np.cos(t), k * b * np.sin(t)
    return np.stack([xc + x * np.cos(th) - y * np.sin(th), yc + x * np.sin(th) + y * np.cos(th)], 1)


@pytest.mark.parametrize("form", FORMS)
def test_ellipse_band_keeps_the_points_near_the_outline_in_order(form: str) -> None:
    xc, yc, a, b, deg = 40.0, 30.0, 20.0, 10.0, 35.0
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    # along the ray from the centre the outline is r / k away: on the major axis (t = 0) at scale k
    # that is (k - 1) * a px, on the minor axis (k - 1) * b px
    on = _scaled_ellipse_points(xc, yc, a, b, deg, 1.0, t)
    near = _scaled_ellipse_points(xc, yc, a, b, deg, 1.08, t[:2])  # 1.6 px (t = 0) and < 1.6 px off
    far = _scaled_ellipse_points(xc, yc, a, b, deg, 1.3, t[:5])  # 3-6 px off
    inner = _scaled_ellipse_points(xc, yc, a, b, deg, 0.5, t[:3])
    pts = np.concatenate([far[:2], on[:25], inner, near, on[25:], far[2:]])
    got = _k("ellipse_band", form)(pts, xc, yc, a, b, deg, 2.0)
    assert np.array_equal(got, np.concatenate([on[:25], near, on[25:]]))
    assert _k("ellipse_band", form)(pts[:0], xc, yc, a, b, deg, 2.0).shape == (0, 2)


@pytest.mark.parametrize("form", FORMS)
def test_ellipse_scale_hist_counts_rings_of_points_by_scale(form: str) -> None:
    xc, yc, a, b, deg = 50.0, 45.0, 25.0, 12.0, -20.0
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    rings = {0.75: 40, 1.0: 40, 1.21: 20, 1.6: 40}  # 1.6: beyond kmax, not counted
    pts = np.concatenate([_scaled_ellipse_points(xc, yc, a, b, deg, k, t[:n]) for k, n in rings.items()])
    step = 1.0 / a
    hist = _k("ellipse_scale_hist", form)(pts, xc, yc, a, b, deg, 0.7, 1.4, step, int(0.7 / step) + 1)
    assert hist.shape == (int(0.7 / step) + 1,) and hist.sum() == 100
    for k, n in list(rings.items())[:3]:
        assert hist[int(round((k - 0.7) / step, 6))] == n  # the ring's bin, exactly


def test_ellipse_kernels_forms_agree_on_random_points() -> None:
    rng = np.random.default_rng(12)
    for _ in range(20):
        pts = rng.uniform(0, 100, (int(rng.integers(0, 400)), 2))
        xc, yc, a = (*rng.uniform(30, 70, 2), float(rng.uniform(8, 40)))
        e = (xc, yc, a, a * float(rng.uniform(0.3, 1.0)), float(rng.uniform(-90, 90)))
        assert np.array_equal(K.ellipse_band_np(pts, *e, 2.5), K.ellipse_band_loop(pts, *e, 2.5))
        step = 1.0 / a
        n = int(0.7 / step) + 1
        assert np.array_equal(K.ellipse_scale_hist_np(pts, *e, 0.7, 1.4, step, n), K.ellipse_scale_hist_loop(pts, *e, 0.7, 1.4, step, n))


@pytest.mark.parametrize("form", FORMS)
def test_second_moments_about_a_point(form: str) -> None:
    rng = np.random.default_rng(13)
    pts = rng.normal((30, 20), (5, 2), (300, 2)).astype(np.float32)
    rel = pts.astype(np.float64) - (31.0, 19.5)
    want = ((rel[:, 0] ** 2).sum(), (rel[:, 0] * rel[:, 1]).sum(), (rel[:, 1] ** 2).sum())
    assert _k("second_moments", form)(pts, 31.0, 19.5) == pytest.approx(want, rel=1e-9)


def _noisy_conic(rng, arc: float) -> np.ndarray:
    n = int(rng.integers(20, 400))
    t = rng.uniform(0, arc, n)
    a, b, th = rng.uniform(8, 80), rng.uniform(4, 60), rng.uniform(0, np.pi)
    x, y = a * np.cos(t), b * np.sin(t)
    pts = np.stack([60 + np.cos(th) * x - np.sin(th) * y, 50 + np.sin(th) * x + np.cos(th) * y], 1)
    return (pts + rng.normal(0, rng.choice([0.3, 1.0]), pts.shape)).astype(np.float32)


@pytest.mark.parametrize("form", FORMS)
def test_ellipse_direct_gives_opencvs_numbers(form: str) -> None:
    """Noisy ellipses, whole and as arcs, and pixel outlines: the same float32 box as cv2.fitEllipseDirect."""
    rng = np.random.default_rng(12)
    sets = [_noisy_conic(rng, arc) for arc in (2 * np.pi, 2.0, 1.0) for _ in range(40)]
    r = rng.uniform(5, 60, 20)
    t = np.linspace(0, 2 * np.pi, 90)
    sets += [np.round(np.stack([40 + ri * np.cos(t), 40 + 0.7 * ri * np.sin(t)], 1)).astype(np.float32) for ri in r]
    ok = 0
    for pts in sets:
        got = _k("ellipse_direct", form)(pts)
        if got[0]:
            ok += 1
            (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts)
            assert got[1:] == (cx, cy, w, h, ang)
    assert ok >= 0.95 * len(sets)


def test_ellipse_direct_leaves_degenerate_points_to_opencv(monkeypatch) -> None:
    """Collinear points (where two eigen solvers disagree on nonsense; OpenCV retries with random
    offsets) and too few points: not ok, so cvcompat.fit_ellipse asks OpenCV, which raises on the
    four points as before."""
    from edgegrasp.grasp import cvcompat as cvc

    x = np.linspace(0, 50, 30)
    line = np.stack([x, 0.5 * x + 3], 1).astype(np.float32)
    four = np.array([[0, 0], [10, 0], [10, 5], [0, 5]], np.float32)
    for pts in (line, four):
        assert not K.ellipse_direct_loop(pts)[0]  # the numpy form is OpenCV's own call
    asked, real = [], cv2.fitEllipseDirect
    monkeypatch.setattr(cvc.cv2, "fitEllipseDirect", lambda p: asked.append(len(p)) or real(p))
    cvc.fit_ellipse(line)
    with pytest.raises(cv2.error):
        cvc.fit_ellipse(four)
    assert asked == [30, 4]


@pytest.mark.parametrize("form", FORMS)
def test_colour_mask_marks_the_colours_of_the_box(form: str) -> None:
    rng = np.random.default_rng(6)
    img = rng.integers(0, 256, (40, 50, 3)).astype(np.uint8)  # noise: every colour both in and out
    img[10:30, 15:35] = (200, 40, 90)  # the dish, inside the box only
    img[12, 17] = (20, 20, 20)  # a dark pixel on the dish, a colour common outside the box too
    bm = np.zeros((40, 50), np.uint8)
    bm[8:32, 13:37] = 255
    got = _k("colour_mask", form)(img, bm, 3.0)
    q = (img >> 5).astype(np.int64)
    idx = q[..., 0] * 64 + q[..., 1] * 8 + q[..., 2]
    h_in = np.bincount(idx[bm > 0], minlength=512) / np.count_nonzero(bm)
    h_out = np.bincount(idx[bm == 0], minlength=512) / np.count_nonzero(bm == 0)
    ref = np.where((h_in > 3.0 * h_out + 0.002)[idx] & (bm > 0), 255, 0).astype(np.uint8)
    assert np.array_equal(got, ref)
    assert got[10:30, 15:35].mean() > 250 and got[12, 17] == 0 and not got[bm == 0].any()


@pytest.mark.parametrize("form", FORMS)
def test_otsu_contrast_is_the_step_between_two_levels(form: str) -> None:
    g = np.full((30, 40), 60, np.uint8)
    g[:, 25:] = 190
    t, contrast = _k("otsu_contrast", form)(g)
    assert 60 <= t < 190 and contrast == pytest.approx(130.0)
    assert _k("otsu_contrast", form)(np.full((8, 8), 77, np.uint8))[1] == 0.0  # one class only


def test_otsu_contrast_loop_takes_opencvs_threshold() -> None:
    rng = np.random.default_rng(7)
    for i in range(300):
        h, w = rng.integers(5, 90, 2)
        if i % 2:
            g = rng.integers(0, 256, (h, w)).astype(np.uint8)
        else:
            g = np.clip(rng.normal(rng.uniform(30, 220), rng.uniform(1, 40), (h, w)), 0, 255).astype(np.uint8)
        t_cv = cv2.threshold(g, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)[0]
        t, c = K.otsu_contrast_loop(g)
        assert t == t_cv
        assert c == pytest.approx(K.otsu_contrast_np(g)[1], abs=1e-9)


@pytest.mark.parametrize("form", FORMS)
def test_otsu_mask_is_the_dish_class_cut_to_the_box(form: str) -> None:
    """A bright dish on a dark table and a dark dish on a bright one: the dish's class either way,
    0 outside the box; a box over the whole crop leaves the polarity to the caller."""
    box = np.zeros((40, 50), np.uint8)
    box[5:35, 8:42] = 255
    for dish, table in ((200, 40), (40, 200)):
        g = np.full((40, 50), table, np.uint8)
        cv2.circle(g, (25, 20), 12, dish, -1)
        ok, m = _k("otsu_mask", form)(g, 120.0, box)
        want = np.zeros_like(g)
        want[(g == dish) & (box > 0)] = 255
        assert ok and np.array_equal(m, want)
    assert not _k("otsu_mask", form)(g, 120.0, np.full_like(box, 255))[0]


def test_otsu_mask_forms_agree_on_random_crops() -> None:
    """Random levels and boxes, thresholds between levels too (8-bit thresholds floor them)."""
    rng = np.random.default_rng(9)
    for _ in range(200):
        h, w = (int(v) for v in rng.integers(3, 60, 2))
        g = rng.integers(0, 256, (h, w)).astype(np.uint8)
        box = np.zeros((h, w), np.uint8)
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        box[y0 : y0 + int(rng.integers(1, h + 1)), x0 : x0 + int(rng.integers(1, w + 1))] = 255
        t = float(rng.integers(0, 255)) + float(rng.choice([0.0, 0.5, 0.9]))
        a, b = K.otsu_mask_np(g, t, box), K.otsu_mask_loop(g, t, box)
        assert a[0] == b[0] and (not a[0] or np.array_equal(a[1], b[1]))


def _square_edges(rng, noise: int = 60):
    """Edge pixels of an axis-aligned 40 x 30 rectangle [10, 50] x [20, 50] with an inner rim 6 px in,
    plus scattered noise."""
    edge = np.zeros((70, 70), np.uint8)
    cv2.rectangle(edge, (10, 20), (50, 50), 255, 1)
    cv2.rectangle(edge, (16, 26), (44, 44), 255, 1)  # a rim inside: the outermost edge must win
    pts = np.argwhere(edge > 0)[:, ::-1].astype(np.float64)
    return np.concatenate([pts, rng.integers(0, 70, (noise, 2)).astype(np.float64)])


@pytest.mark.parametrize("form", FORMS)
def test_snap_sides_move_each_side_to_the_outermost_parallel_edge(form: str) -> None:
    pts = _square_edges(np.random.default_rng(8))
    # a rectangle a little inside and turned 2 degrees; a second one far off (nothing to snap to)
    t = np.radians(2.0)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    r1 = (np.array([[13.0, 23.0], [47.0, 23.0], [47.0, 47.0], [13.0, 47.0]]) - 30) @ R.T + 30
    r2 = np.array([[60.0, 60.0], [69.0, 60.0], [69.0, 69.0], [60.0, 69.0]])
    corners, moved = _k("snap_sides", form)(pts, np.stack([r1, r2]), 0.3, 0.4, 3.0)
    assert moved[0]
    assert np.allclose(corners[0], [[10, 20], [50, 20], [50, 50], [10, 50]], atol=0.3)
    assert np.allclose(corners[1], r2)  # no edges near it: its sides stay where they were


def test_snap_sides_forms_agree_on_random_rectangles() -> None:
    rng = np.random.default_rng(9)
    pts = _square_edges(rng, noise=200)
    for _ in range(20):
        c = rng.uniform(25, 35, 2)
        a, b, t = rng.uniform(10, 25), rng.uniform(10, 25), rng.uniform(-0.3, 0.3)
        u, v = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
        r = np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v, c - a * u + b * v])[None]
        (c1, m1), (c2, m2) = K.snap_sides_np(pts, r, 0.3, 0.4, 3.0), K.snap_sides_loop(pts, r, 0.3, 0.4, 3.0)
        assert np.array_equal(m1, m2) and np.allclose(c1, c2, atol=1e-9)


@pytest.mark.parametrize("form", FORMS)
def test_segment_intersections_are_the_corners_of_right_angles(form: str) -> None:
    lines = np.array([
        [0.0, 0.0, 10.0, 0.0],   # along x
        [12.0, 2.0, 12.0, 20.0],  # along y, 2 px beyond the first's end: corner (12, 0)
        [0.0, 5.0, 10.0, 5.5],   # nearly parallel to the first: no corner with it; one with the second
        [30.0, 30.0, 30.0, 40.0],  # along y but far beyond the first's end
        [3.0, 3.0, 3.0, 3.0],    # zero length: skipped
    ])
    got = _k("segment_intersections", form)(lines, 5.0, 4.0)
    assert np.allclose(got, [[12.0, 0.0], [12.0, 5.6]])  # the third line meets the second at x = 12
    rng = np.random.default_rng(10)
    many = np.round(rng.uniform(0, 60, (40, 4)))
    assert np.allclose(K.segment_intersections_np(many, 5.0, 6.0), K.segment_intersections_loop(many, 5.0, 6.0))


@pytest.mark.parametrize("form", FORMS)
def test_centroid_maps_of_a_block_on_a_plain_ground(form: str) -> None:
    """Ground (50, 60, 70) with a (200, 100, 100) block: the known mean, distance and chroma, standardised."""
    c = np.empty((16, 16, 3), np.uint8)
    c[:] = (50, 60, 70)
    c[5:11, 4:12] = (200, 100, 100)
    m = _k("centroid_maps", form)(c, 3)
    inside = np.zeros((16, 16), bool)
    inside[5:11, 4:12] = True
    f = inside.mean()
    for q, (ground, block) in enumerate(((60.0, 400 / 3), (0.0, float(np.sqrt(150**2 + 40**2 + 30**2))), (20.0, 100.0))):
        mean = ground + f * (block - ground)
        sd = abs(block - ground) * np.sqrt(f * (1 - f)) + 4.0
        np.testing.assert_allclose(m[q][inside], (block - mean) / sd, rtol=1e-5)
        np.testing.assert_allclose(m[q][~inside], (ground - mean) / sd, rtol=1e-5)
    assert m.dtype == np.float32 and m.shape == (3, 16, 16)


def test_centroid_maps_forms_agree_on_random_crops() -> None:
    rng = np.random.default_rng(2)
    for shape, k in (((32, 32, 3), 4), ((32, 32, 1), 4), ((20, 27, 3), 4), ((32, 160, 3), 3), ((7, 9, 3), 1), ((5, 6, 1), 3)):
        c = rng.integers(0, 256, shape).astype(np.uint8)
        np.testing.assert_allclose(K.centroid_maps_loop(c, k), K.centroid_maps_np(c, k), atol=1e-5)
    # few levels: the ring's median falls between two equal or two different middle values
    for levels in ((10, 200), (0, 255, 40)):
        c = rng.choice(np.array(levels, np.uint8), (12, 13, 3))
        np.testing.assert_allclose(K.centroid_maps_loop(c, 2), K.centroid_maps_np(c, 2), atol=1e-5)


@pytest.mark.parametrize("form", FORMS)
def test_area_resize_averages_blocks_on_an_integer_factor(form: str) -> None:
    """Factor 3: each output pixel is the mean of its 3 x 3 block (rounded), per channel."""
    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (12, 15, 3)).astype(np.uint8)
    got = _k("area_resize", form)(img.reshape(12, 45), 3, 5, 4).reshape(4, 5, 3)
    want = np.rint(img.reshape(4, 3, 5, 3, 3).astype(np.float64).mean(axis=(1, 3)))
    assert np.array_equal(got, want)


@pytest.mark.parametrize("form", FORMS)
def test_area_resize_weighs_partly_covered_pixels(form: str) -> None:
    """5 -> 2 pixels: the output pixel covers 2.5 source pixels, the middle one half."""
    row = np.array([[10, 20, 100, 40, 50]], np.uint8)
    got = _k("area_resize", form)(row, 1, 2, 1)
    assert got.tolist() == [[round((10 + 20 + 50) / 2.5), round((50 + 40 + 50) / 2.5)]]


def test_resize_area_matches_opencv_on_views_of_a_frame() -> None:
    """Random crops of a smooth frame (colour, gray, strided views, contiguous copies): OpenCV's
    INTER_AREA within one grey level (float sums in another order), on almost every pixel exactly;
    upscaling goes to OpenCV itself."""
    rng = np.random.default_rng(6)
    frame = cv2.GaussianBlur(rng.integers(0, 256, (300, 300, 3)).astype(np.uint8), (0, 0), 1.5)
    diff = n = 0
    for _ in range(60):
        h, w = (int(v) for v in rng.integers(8, 200, 2))
        y0, x0 = (int(v) for v in rng.integers(0, 300 - 200, 2))
        nw, nh = max(1, int(w * rng.uniform(0.2, 1.0))), max(1, int(h * rng.uniform(0.2, 1.0)))
        view = frame[y0 : y0 + h, x0 : x0 + w]
        for img in (view, view[:, :, 1], np.ascontiguousarray(view)):
            want = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
            got = K.resize_area(img, (nw, nh))
            assert got.shape == want.shape and got.dtype == np.uint8
            d = np.abs(got.astype(int) - want)
            assert d.max() <= 1
            diff, n = diff + int((d > 0).sum()), n + d.size
    assert diff / n < 1e-3
    up = frame[:20, :30]
    assert np.array_equal(K.resize_area(up, (40, 25)), cv2.resize(up, (40, 25), interpolation=cv2.INTER_AREA))


def _near_surface_reference(win, sel, percentile, tol):
    v = np.sort((win if sel.shape[0] == 0 else win[sel]).ravel().astype(np.float64))
    v = v[v > 0]
    if not v.size:
        return None, 0
    anchor = v[int(round(percentile / 100 * (v.size - 1)))]
    near = v[np.abs(v - anchor) < tol]
    return (float(np.median(near)) if near.size else float(anchor)), v.size


@pytest.mark.parametrize("form", FORMS)
def test_near_surface_is_the_median_near_the_low_percentile(form: str) -> None:
    """A dish top at 700 units over a table at 760, holes and a few too-near outliers: the anchor
    at the 10th percentile lands on the top, whose median (not the outliers, not the table) comes back."""
    rng = np.random.default_rng(7)
    win = np.full((20, 20), 760, np.uint16)
    win[4:16, 4:16] = 700 + rng.integers(-2, 3, (12, 12))
    win[5, 5], win[6, 6] = 300, 310  # too near: below the 10th percentile
    win[rng.random(win.shape) < 0.1] = 0
    z, n = _k("near_surface", form)(win, K_EVERY, 10.0, 6.0)
    assert n == int((win > 0).sum())
    assert z == _near_surface_reference(win, K_EVERY, 10.0, 6.0)[0]
    assert 698 <= z <= 702
    sel = np.zeros(win.shape, bool)
    sel[8:12, 8:12] = True  # the mask: only the top's inner pixels
    z2, n2 = _k("near_surface", form)(win, sel, 10.0, 6.0)
    assert (z2, n2) == _near_surface_reference(win, sel, 10.0, 6.0)
    assert np.isnan(_k("near_surface", form)(np.zeros((3, 3), np.uint16), K_EVERY, 10.0, 6.0)[0])
    assert _k("near_surface", form)(win, K_EVERY, 10.0, 0.0)[0] == _near_surface_reference(win, K_EVERY, 10.0, 0.0)[0]


def test_near_surface_forms_agree_on_random_windows() -> None:
    rng = np.random.default_rng(8)
    for t in range(200):
        h, w = (int(v) for v in rng.integers(1, 12, 2))
        win = rng.integers(0, 30, (h, w)).astype(np.uint16)  # many zeros (holes), odd and even counts
        sel = rng.random((h, w)) < 0.7 if t % 2 else K_EVERY
        for tol in (0.0, 3.0, 100.0):
            a, b = K.near_surface_loop(win, sel, 10.0, tol), K.near_surface_np(win, sel, 10.0, tol)
            assert a[1] == b[1] and (a[0] == b[0] or (np.isnan(a[0]) and np.isnan(b[0])))
            if a[1]:
                assert a[0] == _near_surface_reference(win, sel, 10.0, tol)[0]
    # windows spanning 4096 units or more take the partitions instead of the histogram
    for t in range(40):
        win = rng.integers(0, 20000, (9, 7)).astype(np.uint16)
        win[0, 0], win[0, 1] = 1, 19999 if t % 2 else 4097
        for tol in (0.0, 500.0, 30000.0):
            a = K.near_surface_loop(win, K_EVERY, 25.0, tol)
            assert a[0] == _near_surface_reference(win, K_EVERY, 25.0, tol)[0] and a == K.near_surface_np(win, K_EVERY, 25.0, tol)


def test_extraction_gives_the_same_grasps_with_the_numpy_forms(monkeypatch) -> None:
    """Whole extractions on drawn dishes of every shape, once per kernel form."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    import drawing as D

    from edgegrasp.grasp import extract_grasp

    rng = np.random.default_rng(4)
    scenes = []
    for shape, pts in (
        ("circle", D.circle_pts(120, 100, 45)),
        ("square", D.regular_polygon_pts(120, 100, 55, 4, 57)),
        ("polygon", D.regular_polygon_pts(120, 100, 50, 6, 10)),
        ("ellipse", D.ellipse_pts(120, 100, 60, 35, 20)),
        ("irregular", D.leaf_pts(120, 100, 110, 50, 25)),
    ):
        img = D.background(200, 240, rng)
        D.dish(img, pts, rng)
        scenes.append((D.noise(img, rng), D.bbox(pts), shape))

    def run():
        return [extract_grasp(img, box, shape) for img, box, shape in scenes]

    loops = run()
    for name in K.NAMES:
        monkeypatch.setattr(K, name, _k(name, "np"))
    for a, b in zip(loops, run()):
        assert a.ok and b.ok
        assert (a.u, a.v, a.yaw_deg) == pytest.approx((b.u, b.v, b.yaw_deg), abs=1e-9)


def test_warm_up_compiles_every_kernel_that_extraction_uses() -> None:
    """In a fresh process: after warm_up, real extractions (colour and gray, every shape, with depth)
    need no new compiled signature, so the first real frame does not wait for numba."""
    if not K.COMPILED:
        pytest.skip("numba is not installed: nothing to compile")
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import sys
        sys.path.insert(0, %r)
        import numpy as np, drawing as D
        from edgegrasp.grasp import warm_up, extract_grasp, CameraIntrinsics, kernels as K
        assert warm_up() > 0
        n = {k: len(getattr(K, k).signatures) for k in K.NAMES}
        inner = ('outline_support', 'box_misfit', 'outline_scores', 'radial_peaks', 'polylines_samples', 'ellipse_samples')  # run inside other kernels only
        assert all(v for k, v in n.items() if k not in inner), n
        rng = np.random.default_rng(0)
        cam = CameraIntrinsics(fx=300.0, fy=300.0, cx=120.0, cy=100.0, width=240, height=200)
        for shape, pts in (("circle", D.circle_pts(120, 100, 70)), ("square", D.regular_polygon_pts(120, 100, 80, 4, 20)),
                           ("polygon", D.regular_polygon_pts(120, 100, 40, 6, 0)), ("ellipse", D.ellipse_pts(120, 100, 60, 35, 20)),
                           ("irregular", D.leaf_pts(120, 100, 110, 50, 25))):
            img = D.background(200, 240, rng)
            D.dish(img, pts, rng)
            depth = np.full((200, 240), 700, np.uint16)
            assert extract_grasp(img, D.bbox(pts), shape, depth=depth, camera=cam).ok
            extract_grasp(img[:, :, 1], D.bbox(pts), shape)
        new = {k: len(getattr(K, k).signatures) - n[k] for k in K.NAMES}
        assert not any(new.values()), new
        print("ok")
        """
    ) % str(Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


@pytest.mark.parametrize("form", FORMS)
def test_points_in_box_keeps_the_rows_inside_the_grown_box_in_order(form: str) -> None:
    rng = np.random.default_rng(21)
    pts = rng.integers(0, 60, (400, 2)).astype(np.float64)
    box = np.array([10.5, 20.0, 40.0, 45.5])
    got = _k("points_in_box", form)(pts, box, 2.0)
    want = np.array([p for p in pts if 8.5 <= p[0] <= 42.0 and 18.0 <= p[1] <= 47.5]).reshape(-1, 2)
    assert np.array_equal(got, want) and got.dtype == np.float64
    assert _k("points_in_box", form)(np.zeros((0, 2)), box, 2.0).shape == (0, 2)

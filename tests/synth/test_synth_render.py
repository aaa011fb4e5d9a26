"""Truth geometry checked against the drawn pixels by independent reasoning."""

import math

import cv2
import numpy as np
import pytest

from edgegrasp.synth import render_scene
from edgegrasp.synth.depth import depth_sigma_m


def dish_mask(scene, tol=12):
    """Pixels that differ from the (uniform, clean) table colour."""
    img = scene.image.astype(int)
    table = img[2, 2]
    return np.abs(img - table).max(-1) > tol


def one(name, uv=(207.5, 207.5), **kw):
    objs = [{"name": name, "uv": uv, **{k: kw.pop(k) for k in ("yaw_deg", "size_m") if k in kw}}]
    s = render_scene(kw.pop("seed", 1), objects=objs, table="plain", clean=kw.pop("clean", True), **kw)
    assert len(s.objects) == 1
    return s, s.objects[0]


def test_same_seed_same_bytes_and_seeds_differ():
    a, b, c = render_scene(7), render_scene(7), render_scene(8)
    assert a.image.tobytes() == b.image.tobytes() and a.depth_mm.tobytes() == b.depth_mm.tobytes()
    assert [o.to_dict() for o in a.objects] == [o.to_dict() for o in b.objects]
    assert a.image.tobytes() != c.image.tobytes()
    seq = np.random.SeedSequence(7)
    assert render_scene(seq).image.tobytes() == a.image.tobytes()


def test_circle_rim_edge_passes_through_grasp_point_and_bbox_matches_pixels():
    s, o = one("round-plate", uv=(200.3, 190.7))
    m = dish_mask(s)
    ys, xs = np.nonzero(m)
    bbox = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    assert np.abs(np.array(bbox) - o.bbox).max() <= 1
    u, v = o.grasp_uv
    col = m[:, int(round(u))]
    top = np.argmax(col)  # first dish pixel from the top in the grasp column
    assert abs(top - v) <= 1.0
    # the edge: the grasp point's pixel neighbourhood holds both table and dish pixels
    iu, iv = int(round(u)), int(round(v))
    win = m[iv - 1:iv + 2, iu - 1:iu + 2]
    assert win.any() and not win.all()
    # rendered area ~ pi r^2 with r from the truth (centre to grasp point)
    r = o.center_uv[1] - v
    assert m.sum() == pytest.approx(math.pi * r * r, rel=0.03)


@pytest.mark.parametrize("name,yaw", [("square-plate", 23.0), ("oval-plate", -35.0), ("towel-dish", 70.0)])
def test_candidates_lie_on_the_drawn_outline(name, yaw):
    s, o = one(name, yaw_deg=yaw)
    m = dish_mask(s)
    for u, v in o.grasp_candidates_uv:
        iu, iv = int(round(u)), int(round(v))
        win = m[iv - 1:iv + 2, iu - 1:iu + 2]
        assert win.any() and not win.all(), (u, v)
    vmin = min(c[1] for c in o.grasp_candidates_uv)
    tied = [c for c in o.grasp_candidates_uv if c[1] <= vmin + 1.0]  # CONTRACTS: ties within 1 px -> smaller u
    assert o.grasp_uv == min(tied)


def test_polygon_grasp_is_the_pixel_centroid():
    s, o = one("hexagon-plate", yaw_deg=11.0)
    ys, xs = np.nonzero(dish_mask(s))
    assert np.hypot(xs.mean() - o.grasp_uv[0], ys.mean() - o.grasp_uv[1]) < 0.5
    assert o.yaw_symmetry_deg == 60 and -30 <= o.yaw_deg < 30


@pytest.mark.parametrize("name", ["leaf-dish", "fish-dish", "spoon", "chopsticks"])
def test_irregular_grasp_is_hull_centroid_of_pixels(name):
    s, o = one(name, yaw_deg=40.0)
    ys, xs = np.nonzero(dish_mask(s, tol=25))
    hull = cv2.convexHull(np.stack([xs, ys], 1).astype(np.float32))
    m = cv2.moments(hull)
    assert np.hypot(m["m10"] / m["m00"] - o.grasp_uv[0], m["m01"] / m["m00"] - o.grasp_uv[1]) < 1.5
    assert o.yaw_symmetry_deg == 180


def test_cut_by_border_is_not_fully_visible_and_bbox_is_clipped():
    s, o = one("round-plate", uv=(10.0, 200.0))
    assert not o.fully_visible
    assert o.bbox[0] == 0 and o.bbox[2] < 200
    assert o.grasp_uv[0] == pytest.approx(10.0, abs=1e-6)
    s, o = one("round-plate", uv=(207.5, 207.5))
    assert o.fully_visible and o.occluded_fraction == 0


def test_occlusion_truth():
    s = render_scene(3, objects=[{"name": "round-plate", "uv": (180, 200)}, {"name": "rice-bowl", "uv": (250, 200)}],
                     table="plain", clean=True)
    plate, bowl = s.objects
    assert 0.05 < plate.occluded_fraction < 0.6 and bowl.occluded_fraction == 0
    # the visible box of the plate comes from its own unhidden pixels
    ys, xs = np.nonzero(s.instance_map == 0)
    assert plate.bbox == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    # the bowl rests on the plate: its rim is higher than its own height
    assert bowl.height_m > 0.055


def test_depth_rim_matches_grasp_z_and_has_holes():
    s, o = one("round-plate", clean=False, seed=5)
    d = s.depth_mm
    assert d.dtype == np.uint16 and d.shape == s.image.shape[:2]
    z = o.grasp_xyz[2]
    # rim band: pixels between 0.85 r and 0.95 r from the centre
    vv, uu = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    r = o.center_uv[1] - o.grasp_uv[1]
    rr = np.hypot(uu - o.center_uv[0], vv - o.center_uv[1])
    band = (rr > 0.85 * r) & (rr < 0.95 * r) & (d > 0)
    sigma_mm = 1000 * depth_sigma_m(z)
    assert abs(np.median(d[band]) - 1000 * z) <= 1.0
    assert np.std(d[band].astype(float) - 1000 * z) < 3 * sigma_mm + 1
    table = (rr > 1.2 * r) & (d > 0)
    assert abs(np.median(d[table]) - 1000 * s.table_z) <= 1.0
    assert (d == 0).any()  # holes (edges, occlusion band, dropouts)


def test_grasp_xyz_reprojects_to_grasp_uv():
    for seed in range(6):
        s = render_scene(seed)
        cam = s.camera
        for o in s.objects:
            X, Y, Z = o.grasp_xyz
            assert 0.3 < Z < 0.8
            assert cam.cx + cam.fx * X / Z == pytest.approx(o.grasp_uv[0], abs=0.01)
            assert cam.cy + cam.fy * Y / Z == pytest.approx(o.grasp_uv[1], abs=0.01)
            assert Z == pytest.approx(s.table_z - o.height_m, abs=1e-4)
            x1, y1, x2, y2 = o.bbox
            assert 0 <= x1 < x2 <= cam.width and 0 <= y1 < y2 <= cam.height
            assert 0 <= o.occluded_fraction < 0.6


@pytest.mark.parametrize("name", list(__import__("edgegrasp.synth.catalogue", fromlist=["NAMES"]).NAMES))
def test_every_class_bbox_matches_pixels_and_outline(name):
    s, o = one(name, uv=(207.5, 207.5), yaw_deg=30.0)  # at the principal point the wall hides under the rim
    ys, xs = np.nonzero(dish_mask(s))
    assert np.abs(np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]) - o.bbox).max() <= 1
    ol = np.array(o.outline)
    # outline (pixel-centre convention) vs pixel-edge bbox: within a pixel
    assert np.abs(np.r_[ol.min(0) + 0.5, ol.max(0) + 0.5] - o.bbox).max() <= 1.0
    assert o.shape == s.objects[0].shape and o.fully_visible


def test_occlusion_band_holes_left_of_tall_dish():
    s, o = one("soup-bowl", uv=(207.5, 207.5), clean=False, seed=2)
    d = s.depth_mm
    r = o.center_uv[1] - o.grasp_uv[1]
    cu, cv = o.center_uv
    rows = slice(int(cv - 0.3 * r), int(cv + 0.3 * r))
    left = d[rows, int(cu - r) - 4:int(cu - r) - 1]  # just left of the rim: seen by one imager only
    right = d[rows, int(cu + r) + 2:int(cu + r) + 5]
    assert (left == 0).mean() > 0.5 > (right == 0).mean()

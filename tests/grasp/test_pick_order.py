"""Pick order on a hand-built clutter scene (pure geometry: boxes and grasps, no images)."""

from __future__ import annotations

import numpy as np
import pytest

from edgegrasp.grasp import CameraIntrinsics, GraspGeometry, GripperSpec, plan_picks
from edgegrasp.grasp.pick_order import jaw_footprints, rect_intersects_box
from edgegrasp.results import Detections, Grasp, ShapeType

G = GripperSpec(max_opening=90, jaw_width=18, jaw_thickness=8, clearance=3, rim_opening=14)


def centre_grasp(box, yaw=0.0, shape=ShapeType.POLYGON, depth=None) -> Grasp:
    return Grasp(shape=shape, ok=True, u=(box[0] + box[2]) / 2, v=(box[1] + box[3]) / 2, yaw_deg=yaw, depth_m=depth)


def rim_grasp(box, depth=None) -> Grasp:  # circle: the rim point above the centre, yaw -90
    return Grasp(shape=ShapeType.CIRCLE, ok=True, u=(box[0] + box[2]) / 2, v=box[1], yaw_deg=-90.0, depth_m=depth)


def dets(boxes, conf=None) -> Detections:
    n = len(boxes)
    return Detections(np.array(boxes, np.float32), np.array(conf or [0.9] * n), np.zeros(n, np.int64))


def test_rect_box_intersection() -> None:
    jaws = jaw_footprints(np.array([50.0, 50.0]), 0.0, 20.0, G)  # jaws centred at x = 50 +- 14
    assert rect_intersects_box(jaws[0], np.array([60, 40, 70, 60]))
    assert not rect_intersects_box(jaws[0], np.array([70, 40, 80, 60]))
    assert not rect_intersects_box(jaws[0], np.array([60, 70, 70, 80]))
    rot = jaw_footprints(np.array([50.0, 50.0]), 45.0, 20.0, G)[0]
    assert not rect_intersects_box(rot, np.array([64, 40, 80, 48]))  # the box corner lies in the gap of a 45-degree jaw
    assert rect_intersects_box(rot, np.array([55, 55, 65, 65]))


def test_clutter_scene_order_blocking_and_release() -> None:
    """
    0: free hexagon plate (centre grasp) far from the drop point
    1: small polygon dish squeezed between 2 and 3 on its closing axis; across it 4 sits below -> blocked
    2, 3: neighbours left and right of 1 (free themselves)
    4: neighbour below 1
    5: a cup nearest the drop point (rim grasp)
    """
    boxes = [
        [300, 300, 380, 380],  # 0
        [100, 100, 140, 140],  # 1
        [60, 100, 95, 140],  # 2: 5 px left of 1
        [145, 100, 180, 140],  # 3: 5 px right of 1
        [100, 145, 140, 180],  # 4: 5 px below 1
        [20, 20, 50, 50],  # 5
    ]
    grasps = [centre_grasp(b) for b in boxes[:5]] + [rim_grasp(boxes[5])]
    plan = plan_picks(dets(boxes), grasps, gripper=G, drop_point_uv=(0, 0))
    st = {s.index: s for s in plan.objects}
    assert st[1].status == "pick" and set(st[1].blocked_by) == {2, 3, 4}
    # 1 becomes reachable only once its closing-axis neighbours (2 and 3) or the one across (4) are gone
    pos = {i: k for k, i in enumerate(plan.order)}
    assert pos[1] > min(max(pos[2], pos[3]), pos[4])
    assert plan.order[0] == 5  # nearest the drop point and free
    assert sorted(plan.order) == [0, 1, 2, 3, 4, 5]
    assert st[5].axis == "rim" and st[1].yaw_deg is not None
    assert plan.to_dict()["order"] == plan.order


def test_never_free_and_no_grasp() -> None:
    boxes = [[100, 100, 140, 140], [60, 100, 96, 140], [144, 100, 180, 140], [100, 60, 140, 96], [100, 144, 140, 180]]
    grasps = [centre_grasp(boxes[0])] + [Grasp.failed("polygon", "cut off by the image border")] * 4
    plan = plan_picks(dets(boxes), grasps, gripper=G, drop_point_uv=(0, 0))
    assert plan.order == []
    assert plan.objects[0].status == "blocked" and set(plan.objects[0].blocked_by) == {1, 2, 3, 4}
    assert all(plan.objects[i].status == "no_grasp" and plan.objects[i].reason for i in range(1, 5))
    assert plan.waiting == [0, 1, 2, 3, 4]


def test_large_plate_rim_grasp_vs_centre_grasp() -> None:
    big = [50, 50, 250, 250]  # 200 px: wider than the 90 px opening on both axes
    plan = plan_picks(dets([big]), [rim_grasp(big)], gripper=G)
    assert plan.order == [0] and plan.objects[0].axis == "rim" and plan.objects[0].opening == G.rim_opening
    plan2 = plan_picks(dets([big]), [centre_grasp(big)], gripper=G)
    assert plan2.order == [] and plan2.objects[0].status == "too_large"


def test_centre_grasp_uses_the_axis_that_fits() -> None:
    box = [100, 100, 220, 150]  # 120 x 50: too long for the opening along x, fits across
    plan = plan_picks(dets([box]), [centre_grasp(box, yaw=0.0)], gripper=G)
    assert plan.objects[0].axis == "across" and plan.objects[0].yaw_deg == pytest.approx(-90.0)
    assert plan.objects[0].opening == pytest.approx(50 + 2 * G.clearance)  # the dish's 50 px across, plus clearance
    # with a neighbour above, across is blocked too
    plan2 = plan_picks(dets([box, [100, 60, 220, 95]]), [centre_grasp(box, yaw=0.0), Grasp.failed("polygon", "x")], gripper=G)
    assert plan2.objects[0].status == "blocked" and plan2.objects[0].blocked_by == [1]


def test_geometry_extents_override_the_box() -> None:
    box = [100, 100, 200, 200]  # a 45-degree rotated slim dish: the box is much wider than the dish
    g = centre_grasp(box, yaw=45.0)
    geo = GraspGeometry(center_uv=(150, 150), extent_closing=40.0, extent_across=140.0, rim=False)
    assert plan_picks(dets([box]), [g], gripper=G).objects[0].status == "too_large"
    assert plan_picks(dets([box]), [g], gripper=G, geometries=[geo]).objects[0].axis == "closing"


def test_cup_on_a_plate_goes_first() -> None:
    plate = [100, 100, 300, 300]
    cup = [170, 170, 230, 230]
    plan = plan_picks(dets([plate, cup]), [rim_grasp(plate), rim_grasp(cup)], gripper=G, drop_point_uv=(200, 100))
    assert plan.order == [1, 0]  # the plate is nearer the drop point, but it carries the cup
    assert plan.objects[0].blocked_by == [1]


def test_metres_and_drop_point_in_3d() -> None:
    cam = CameraIntrinsics(fx=400, fy=400, cx=200, cy=200, width=400, height=400)
    boxes = [[100, 100, 140, 140], [250, 250, 290, 290]]
    grasps = [centre_grasp(b, depth=0.5) for b in boxes]
    for g in grasps:
        g.camera_xyz = cam.deproject(g.u, g.v, g.depth_m)
    # 0.05 m opening at 0.5 m = 40 px: a 40 px dish plus clearance does not fit, 0.1 m does
    small = GripperSpec(max_opening=0.05, jaw_width=0.02, jaw_thickness=0.01, clearance=0.003, rim_opening=0.015, units="m")
    big = GripperSpec(max_opening=0.1, jaw_width=0.02, jaw_thickness=0.01, clearance=0.003, rim_opening=0.015, units="m")
    assert plan_picks(dets(boxes), grasps, gripper=small, camera=cam).order == []
    plan = plan_picks(dets(boxes), grasps, gripper=big, camera=cam, drop_point_xyz=(0.2, 0.2, 0.5))
    assert plan.order == [1, 0] and plan.units == "m"
    # the opening in metres: the 40 px dish at 0.5 m (fx 400: 800 px per metre) plus 3 mm on each side
    assert all(s.opening == pytest.approx(40 / 800 + 2 * 0.003) for s in plan.objects)
    assert plan.to_dict()["objects"][0]["opening"] == plan.objects[0].opening
    with pytest.raises(ValueError):
        plan_picks(dets(boxes), grasps, gripper=big)  # metres without a camera
    with pytest.raises(ValueError):
        GripperSpec(units="inch")


def test_without_drop_point_confidence_orders() -> None:
    boxes = [[10, 10, 40, 40], [200, 200, 230, 230]]
    plan = plan_picks(dets(boxes, conf=[0.5, 0.9]), [centre_grasp(b) for b in boxes], gripper=G)
    assert plan.order == [1, 0]


def test_mismatched_lengths_raise() -> None:
    with pytest.raises(ValueError):
        plan_picks(dets([[0, 0, 10, 10]]), [], gripper=G)


def _free_axes(i, boxes, grasps, geoms, present, g=G):
    """Reference: the (axis, yaw, opening) options of centre grasp i whose jaws touch no box in `present`."""
    out = []
    for axis, yaw, ext in (("closing", grasps[i].yaw_deg, geoms[i].extent_closing),
                           ("across", (grasps[i].yaw_deg + 180.0) % 180.0 - 90.0, geoms[i].extent_across)):
        opening = ext + 2 * g.clearance
        if opening > g.max_opening:
            continue
        jaws = jaw_footprints(np.array([grasps[i].u, grasps[i].v]), yaw, opening, g)
        if not any(rect_intersects_box(c, np.array(boxes[j], np.float64)) for j in present if j != i for c in jaws):
            out.append((axis, yaw, opening))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_random_clutter_plans_against_a_geometric_reference(seed: int) -> None:
    """Random tables of centre-grasped dishes (no stacking): every pick's jaws are free of everything still
    on the table, the pick is the most confident dish free at that moment, and what is left is not free."""
    rng = np.random.default_rng(seed)
    n = 10
    c = rng.uniform(40, 260, (n, 2))
    wh = rng.uniform(20, 70, (n, 2))
    boxes = np.concatenate([c - wh / 2, c + wh / 2], 1).tolist()
    grasps = [centre_grasp(b, yaw=float(rng.uniform(-90, 90))) for b in boxes]
    geoms = [GraspGeometry((g.u, g.v), float(w.max()), float(w.min()), False) for g, w in zip(grasps, wh)]
    conf = rng.uniform(0.5, 1.0, n).tolist()
    keep = [i for i in range(n) if all(  # no box mostly inside another: stacking is tested above
        _overlap(boxes[i], boxes[j]) < 0.9 for j in range(n) if j != i)]
    boxes, grasps, geoms, conf = ([x[i] for i in keep] for x in (boxes, grasps, geoms, conf))
    plan = plan_picks(dets(boxes, conf), grasps, gripper=G, geometries=geoms)
    present = set(range(len(boxes)))
    for i in plan.order:
        step = plan.objects[i]
        free_now = {k: _free_axes(k, boxes, grasps, geoms, present) for k in present}
        assert (step.axis, step.yaw_deg, step.opening) == free_now[i][0]
        assert conf[i] == max(conf[k] for k, opts in free_now.items() if opts)
        present.discard(i)
    assert not any(_free_axes(k, boxes, grasps, geoms, present) for k in present)
    assert {s.index for s in plan.objects if s.status == "blocked"} == present
    assert len(plan.order) >= 1


def _overlap(a, b) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    return w * h / ((a[2] - a[0]) * (a[3] - a[1]))

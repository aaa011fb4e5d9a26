"""Pick order: which dishes a parallel-jaw gripper can take without touching a neighbour, in order.

Model (top-down view, in pixels by default):

- The gripper's two jaws are rectangles `jaw_thickness` long along the
  closing axis and `jaw_width` across it, centred on the closing axis at
  +- (opening / 2 + jaw_thickness / 2) from the grasp centre.
- **Rim grasps** (circle, square, ellipse: the grasp point lies on the rim)
  grip the rim wall: the jaws straddle the rim at the grasp point along the
  radial closing axis, opened to `rim_opening` (rim wall plus clearance). The
  dish's size does not matter, so a dish wider than `max_opening` on both
  axes is still pickable this way. One jaw lies inside the dish, one outside.
- **Centre grasps** (polygon, irregular: the grasp point is the centre) must
  straddle the whole dish: on the closing axis (the grasp's yaw) or across
  it, the opening is the dish's extent on that axis plus 2 * `clearance`,
  which must not exceed `max_opening`; the first axis whose jaws fit and
  touch nothing is used (`PickStep.axis`, `PickStep.yaw_deg`). A dish too
  wide on both axes is "too_large".
- A jaw touches a neighbour when its rectangle intersects the neighbour's
  detection box (boxes are conservative: a round dish's box corners are
  empty). Every other detection still on the table is an obstacle,
  including those without a grasp.
- Stacking: a detection whose box lies mostly (`contained_frac`) inside
  another's is taken to rest on or in it (a cup on a plate): it does not
  count as blocked by the one below, and the one below is blocked by it
  until it is gone, whatever the jaws (no dish is lifted with another on it).
- Order: among the dishes pickable now, the one nearest the drop point
  (`drop_point_uv` in pixels, or `drop_point_xyz` in metres, robot frame
  when every grasp has robot_xyz, else camera frame); without a drop point,
  the highest confidence first. It is removed, and the rest are re-evaluated
  (removal is simulated until nothing more can be picked), so a blocked dish
  becomes pickable once its blocking neighbours are gone.

Units: with `GripperSpec(units="m")` the gripper sizes are metres and are
converted per dish to pixels at the dish's grasp depth (`camera` required;
a grasp without depth uses the median depth of the others).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from edgegrasp.grasp.camera import CameraIntrinsics
from edgegrasp.results import Detections, Grasp, ShapeType

RIM_SHAPES = (ShapeType.CIRCLE, ShapeType.SQUARE, ShapeType.ELLIPSE)


@dataclass(frozen=True)
class GripperSpec:
    """Parallel-jaw gripper footprint, in `units` ("px" or "m")."""

    max_opening: float = 90.0
    """Widest jaw opening."""
    jaw_width: float = 18.0
    """Jaw extent across the closing axis."""
    jaw_thickness: float = 8.0
    """Jaw extent along the closing axis."""
    clearance: float = 3.0
    """Free space between each jaw and the dish for a centre grasp."""
    rim_opening: float = 14.0
    """Opening for a rim grasp: the rim wall plus clearance on both sides."""
    units: str = "px"

    def __post_init__(self) -> None:
        if self.units not in ("px", "m"):
            raise ValueError(f"GripperSpec.units must be 'px' or 'm', got {self.units!r}")

    def scaled(self, k: float) -> "GripperSpec":
        return GripperSpec(
            self.max_opening * k, self.jaw_width * k, self.jaw_thickness * k, self.clearance * k,
            self.rim_opening * k, "px",
        )  # fmt: skip


@dataclass
class PickStep:
    """Status of one detection in a plan.

    status: "pick" (in `PickPlan.order` at position `order`), "blocked"
    (never became reachable; `blocked_by` lists the neighbours in the way
    at the end), "too_large" (a centre grasp wider than the gripper on both
    axes), "no_grasp" (the grasp failed; `reason` says why). For picks,
    `blocked_by` lists the neighbours that blocked it at the start (empty if
    it was free from the start). axis: "closing" (the grasp's yaw), "across"
    (yaw + 90, centre grasps only) or "rim". yaw_deg: the yaw to execute.
    opening: the jaw opening to approach with (the one checked against the
    neighbours: `rim_opening`, or the dish's extent on that axis plus twice
    `clearance`), in the plan's units (pixels, or metres for a gripper in
    metres).
    """

    index: int
    status: str
    order: int | None = None
    axis: str | None = None
    yaw_deg: float | None = None
    blocked_by: list[int] = field(default_factory=list)
    reason: str | None = None
    opening: float | None = None


@dataclass
class PickPlan:
    order: list[int]
    """Detection indices in pick order."""
    objects: list[PickStep]
    """One entry per detection, in detection order."""
    units: str = "px"

    @property
    def waiting(self) -> list[int]:
        """Detections left on the table (blocked, too large or without a grasp)."""
        return [s.index for s in self.objects if s.status != "pick"]

    def to_dict(self) -> dict:
        return {"order": list(self.order), "units": self.units, "objects": [asdict(s) for s in self.objects]}


# ------------------------------------------------------------------ geometry


def _rect_corners(center: np.ndarray, d: np.ndarray, length: float, width: float) -> np.ndarray:
    n = np.array([-d[1], d[0]])
    hl, hw = length / 2.0, width / 2.0
    return np.array([center + s * hl * d + t * hw * n for s, t in ((1, 1), (-1, 1), (-1, -1), (1, -1))])


def rect_intersects_box(corners: np.ndarray, box: np.ndarray, eps: float = 1e-6) -> bool:
    """Separating-axis test: rotated rectangle (4, 2) vs axis-aligned box x1, y1, x2, y2 (touching = no).

    In Python floats: the planner makes a few hundred of these per frame, and numpy's fixed cost per
    call on four points was most of its time."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = np.asarray(corners, np.float64).tolist()
    bx1, by1, bx2, by2 = (float(v) for v in box[:4])
    xs, ys = (x0, x1, x2, x3), (y0, y1, y2, y3)
    if max(xs) <= min(bx1, bx2) + eps or max(bx1, bx2) <= min(xs) + eps:
        return False
    if max(ys) <= min(by1, by2) + eps or max(by1, by2) <= min(ys) + eps:
        return False
    for ex, ey in ((x1 - x0, y1 - y0), (x2 - x1, y2 - y1)):
        nrm = math.hypot(ex, ey)
        if nrm < 1e-12:
            continue
        ax, ay = ex / nrm, ey / nrm
        a = (x0 * ax + y0 * ay, x1 * ax + y1 * ay, x2 * ax + y2 * ay, x3 * ax + y3 * ay)
        b = (bx1 * ax + by1 * ay, bx2 * ax + by1 * ay, bx2 * ax + by2 * ay, bx1 * ax + by2 * ay)
        if max(a) <= min(b) + eps or max(b) <= min(a) + eps:
            return False
    return True


def _overlap_frac(inner: np.ndarray, outer: np.ndarray) -> float:
    """Fraction of box `inner`'s area inside box `outer`."""
    w = max(0.0, min(inner[2], outer[2]) - max(inner[0], outer[0]))
    h = max(0.0, min(inner[3], outer[3]) - max(inner[1], outer[1]))
    area = max(1e-9, (inner[2] - inner[0]) * (inner[3] - inner[1]))
    return w * h / area


def _unit(deg: float) -> np.ndarray:
    t = np.radians(deg)
    return np.array([np.cos(t), np.sin(t)])


def _fold(deg: float) -> float:
    return float((deg + 90.0) % 180.0 - 90.0)


def jaw_footprints(center: np.ndarray, closing_deg: float, opening: float, g: GripperSpec) -> list[np.ndarray]:
    """The two jaw rectangles (each (4, 2) corners) for an opening centred at `center`."""
    d = _unit(closing_deg)
    off = opening / 2.0 + g.jaw_thickness / 2.0
    return [_rect_corners(center + s * off * d, d, g.jaw_thickness, g.jaw_width) for s in (1, -1)]


# ------------------------------------------------------------------ planner


def plan_picks(
    detections: Detections,
    grasps: Sequence[Grasp],
    gripper: GripperSpec = GripperSpec(),
    drop_point_uv: Sequence[float] | None = None,
    drop_point_xyz: Sequence[float] | None = None,
    geometries: Sequence | None = None,
    camera: CameraIntrinsics | None = None,
    contained_frac: float = 0.9,
) -> PickPlan:
    """Plan the pick sequence for one frame (see the module docstring for the model).

    detections / grasps: one grasp per detection (`extract_grasps`).
    geometries: optional `GraspGeometry` per detection (`extract_grasps_geometry`)
    giving the dish centre and extents; without it they are estimated from
    the box (the box's extent along each axis: conservative for rotated dishes).
    """
    n = len(detections)
    if len(grasps) != n:
        raise ValueError(f"{len(grasps)} grasps for {n} detections")
    if geometries is not None and len(geometries) != n:
        raise ValueError(f"{len(geometries)} geometries for {n} detections")
    boxes = detections.xyxy.astype(np.float64)

    # Per-dish gripper in pixels.
    specs: list[GripperSpec] = []
    px_per_unit = [1.0] * n  # gripper units -> pixels, per dish
    if gripper.units == "m":
        if camera is None:
            raise ValueError("a gripper in metres needs the camera intrinsics")
        zs = [g.depth_m for g in grasps if g.ok and g.depth_m is not None and np.isfinite(g.depth_m)]
        if not zs:
            raise ValueError("a gripper in metres needs grasp depths (pass depth to extract_grasps)")
        zmed = float(np.median(zs))
        for i, g in enumerate(grasps):
            z = g.depth_m if (g.depth_m is not None and np.isfinite(g.depth_m) and g.depth_m > 0) else zmed
            px_per_unit[i] = camera.metres_to_px(1.0, z)
            specs.append(gripper.scaled(px_per_unit[i]))
    else:
        specs = [gripper] * n

    # Dish centre and extents.
    centers, ext = [], []
    for i in range(n):
        b = boxes[i]
        geo = geometries[i] if geometries is not None else None
        if geo is not None:
            centers.append(np.asarray(geo.center_uv, np.float64))
            ext.append((float(geo.extent_closing), float(geo.extent_across)))
        else:
            centers.append(np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]))
            yaw = grasps[i].yaw_deg if np.isfinite(grasps[i].yaw_deg) else 0.0
            d = np.abs(_unit(yaw))
            w, h = b[2] - b[0], b[3] - b[1]
            ext.append((w * d[0] + h * d[1], w * d[1] + h * d[0]))

    # Stacking: on_top[j] = detections resting on/in j.
    on_top: list[set[int]] = [set() for _ in range(n)]
    below: list[set[int]] = [set() for _ in range(n)]
    for i in range(n):
        for j in range(n):
            if i != j and _overlap_frac(boxes[i], boxes[j]) >= contained_frac and _overlap_frac(boxes[j], boxes[i]) < contained_frac:
                on_top[j].add(i)
                below[i].add(j)

    def options(i: int) -> list[tuple[str, float, float, list[np.ndarray]]]:
        """(axis, yaw, opening in px, jaw rectangles) for each way the gripper could take dish i."""
        g, sp = grasps[i], specs[i]
        p = np.array([g.u, g.v])
        if g.shape in RIM_SHAPES:
            out = p - centers[i]
            yaw = _fold(np.degrees(np.arctan2(out[1], out[0]))) if np.hypot(*out) > 1e-6 else g.yaw_deg
            return [("rim", g.yaw_deg, sp.rim_opening, jaw_footprints(p, yaw, sp.rim_opening, sp))]
        res = []
        for axis, yaw, e in (("closing", g.yaw_deg, ext[i][0]), ("across", _fold(g.yaw_deg + 90.0), ext[i][1])):
            opening = e + 2 * sp.clearance
            if opening <= sp.max_opening:
                res.append((axis, yaw, opening, jaw_footprints(p, yaw, opening, sp)))
        return res

    # Per candidate and jaw option, every detection its jaws touch: the geometry does not change while
    # dishes leave the table, so each round below only intersects these sets with what is present.
    steps = [PickStep(index=i, status="no_grasp", reason=grasps[i].reason) for i in range(n)]
    candidates = []
    touched: dict[int, list[tuple[str, float, frozenset[int]]]] = {}
    for i, g in enumerate(grasps):
        if not (g.ok and np.isfinite(g.u) and np.isfinite(g.v)):
            continue
        opts = options(i)
        if not opts:
            steps[i] = PickStep(index=i, status="too_large", reason="wider than the gripper's opening on both axes")
            continue
        candidates.append(i)
        touched[i] = [
            (axis, yaw, opening, frozenset(j for j in range(n)
                                           if j != i and j not in below[i] and any(rect_intersects_box(c, boxes[j]) for c in jaws)))
            for axis, yaw, opening, jaws in opts
        ]  # fmt: skip

    def evaluate(i: int, present: set[int]) -> tuple[tuple[str, float, float] | None, list[int]]:
        """((axis, yaw, opening in px) of the first way that is free, or None; blockers) for candidate i
        with `present` others on the table."""
        stacked = sorted(on_top[i] & present)
        blockers: set[int] = set(stacked)
        for axis, yaw, opening, hits in touched[i]:
            hit = hits & present
            if not hit and not stacked:
                return (axis, yaw, opening), []
            blockers |= hit
        return None, sorted(blockers)

    def distance(i: int) -> float:
        g = grasps[i]
        if drop_point_xyz is not None:
            use_robot = all(grasps[j].robot_xyz is not None for j in candidates)
            xyz = g.robot_xyz if use_robot else g.camera_xyz
            if xyz is not None:
                return float(np.linalg.norm(np.subtract(xyz, drop_point_xyz)))
            return float("inf")
        if drop_point_uv is not None:
            return float(np.hypot(g.u - drop_point_uv[0], g.v - drop_point_uv[1]))
        return -float(detections.confidence[i])

    present = set(range(n))
    first_blockers = {i: evaluate(i, present - {i})[1] for i in candidates}
    todo = set(candidates)
    order: list[int] = []
    while todo:
        free = []
        for i in todo:
            way, _ = evaluate(i, present - {i})
            if way is not None:
                free.append((distance(i), i, way))
        if not free:
            break
        _, i, (axis, yaw, opening) = min(free)
        steps[i] = PickStep(
            index=i, status="pick", order=len(order), axis=axis, yaw_deg=yaw, blocked_by=first_blockers[i],
            opening=float(opening / px_per_unit[i]),
        )  # fmt: skip
        order.append(i)
        todo.discard(i)
        present.discard(i)
    for i in sorted(todo):
        blockers = evaluate(i, present - {i})[1]
        steps[i] = PickStep(index=i, status="blocked", blocked_by=blockers, reason="jaws would touch a neighbour" if blockers else None)
    return PickPlan(order=order, objects=steps, units="m" if gripper.units == "m" else "px")

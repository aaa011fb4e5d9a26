"""Grasp extraction for detection boxes: crop, per-shape fit, depth, camera and robot frames.

`extract_grasp` never raises on bad input data (an empty, degenerate,
non-finite or out-of-image box, an image of the wrong shape, an OpenCV
error on a strange crop): it returns `Grasp.failed(shape, reason)`. Only
programming errors (an unknown shape name, a camera that is not a
`CameraIntrinsics`) raise.

Meaning of `ok` and `reason`: `ok` is about the 2-D grasp. A grasp found in
pixels stays ok when depth is missing or unusable; `reason` then carries a
note ("depth: ..."; "no camera intrinsics: ..." when depth came without a
camera). With `GraspParams.note_method` it also says which non-paper
candidate won. Several notes are joined with "; ". A missing depth frame
(None) is not an issue: depth fields stay None, reason None.

`quality` is the fitted outline's score (`ShapeFit.score`) clipped to 0..1,
on ok grasps and on those refused after the fit (`GraspParams.min_quality`:
"doubtful fit: ..."); None where nothing was fitted. The README ("Grasp
quality") measures what refusing below 0.4 / 0.5 buys per shape.

Steps: validate the box (pixel-edge convention, `box_pixel_edges`), refuse a
box touching the image border ("cut off by the image border",
`reject_cut_off`, `border_margin_px`), for irregular and square dishes correct the box by that
shape's box refiner (`irregular_box_refiner_model`, `square_box_refiner_model`) and refuse it again
if the corrected box touches the border, crop with a margin (a view, no copy, when possible), downscale big
crops to `work_px`, fit the shape (`edgegrasp.grasp.shapes`), map back to
full-image pixels, then depth (`params.depth_mode`: the top surface of the
dish where the jaws close), camera XYZ (`CameraIntrinsics.deproject`) and
robot XYZ (`cam_to_robot`).

How the defaults (`GraspParams`) were tuned on the synthetic scenes, what each step costs inside
the pipeline, and what was tried and dropped: `docs/grasp-notes.md` (the measurement log).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import cv2
import numpy as np

from edgegrasp.datasets.dataset import box_iou
from edgegrasp.grasp import box_refiner, centroid_net, kernels, stick_net
from edgegrasp.grasp import shapes as _shapes
from edgegrasp.grasp.camera import CameraIntrinsics, as_transform, camera_to_robot
from edgegrasp.grasp.depth import depth_at, top_surface_depth
from edgegrasp.grasp.params import GraspParams
from edgegrasp.results import Detections, Grasp, ShapeType

CUT_OFF_REASON = "cut off by the image border"
_DEFAULT_PARAMS = GraspParams()  # frozen: one shared instance
_SQUARE3 = np.ones((3, 3), np.uint8)


@dataclass
class GraspGeometry:
    """What the pick planner needs beyond a `Grasp`, in image pixels.

    center_uv: the dish centre. extent_closing / extent_across: the dish's
    extent along the closing axis (yaw) and across it. rim: the gripper
    grips the rim at the grasp point (circle, square, ellipse) rather than
    straddling the whole dish (polygon, irregular).
    """

    center_uv: tuple[float, float]
    extent_closing: float
    extent_across: float
    rim: bool


def _to_u8(crop: np.ndarray) -> np.ndarray:
    """Any supported crop (gray, BGR/RGB, BGRA, 8/16-bit or float) -> uint8, HxW or HxWx3 whose pixels are
    contiguous (rows may keep the image's stride: OpenCV takes such views without a copy)."""
    if crop.ndim == 3:
        if crop.shape[2] == 1:
            crop = crop[:, :, 0]
        elif crop.shape[2] in (3, 4):
            crop = crop[:, :, :3]
        else:
            raise ValueError(f"image has {crop.shape[2]} channels")
    if crop.dtype == np.uint8:
        pix = crop.strides[-1] == 1 and (crop.ndim == 2 or crop.strides[-2] == crop.shape[-1])
        return crop if pix else np.ascontiguousarray(crop)
    f = crop.astype(np.float32)
    f[~np.isfinite(f)] = 0
    lo, hi = float(f.min()), float(f.max())
    if hi - lo < 1e-12:
        return np.zeros(f.shape, np.uint8)
    return np.clip((f - lo) * (255.0 / (hi - lo)) + 0.5, 0, 255).astype(np.uint8)


def _to_crop_px(q, sx: float, sy: float) -> np.ndarray:
    """A work-crop point (x, y) in crop pixels (pixel centres map onto pixel centres); on Python floats,
    the same numbers as the array arithmetic applied to the outline."""
    x, y = np.asarray(q, np.float64).tolist()
    return np.array([(x + 0.5) / sx - 0.5, (y + 0.5) / sy - 0.5])


def _join(*notes: str | None) -> str | None:
    out = [n for n in notes if n]
    return "; ".join(out) if out else None


def extract_grasp_geometry(
    image: np.ndarray,
    box_xyxy: Sequence[float],
    shape: "ShapeType | str",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
    class_name: str | None = None,
) -> tuple[Grasp, GraspGeometry | None]:
    """As `extract_grasp`, also returning the fitted dish geometry (None when the grasp failed)."""
    return _extract(image, box_xyxy, shape, depth, camera, cam_to_robot, params, class_name, None)


def _extract(image, box_xyxy, shape, depth, camera, cam_to_robot, params, class_name,
             first_pass: "_RefinerPass | None") -> tuple[Grasp, GraspGeometry | None]:
    """`extract_grasp_geometry`, with the box refiner's first pass over this box when the frame's
    batch already ran it (`_RefinerBatch`)."""
    shape = ShapeType.parse(shape)
    p = params or _DEFAULT_PARAMS
    if camera is not None and not isinstance(camera, CameraIntrinsics):
        raise TypeError(f"camera: expected CameraIntrinsics or None, got {type(camera).__name__}"
                        + (" (CameraIntrinsics.from_dict makes one)" if isinstance(camera, dict) else ""))
    try:
        img = np.asarray(image)
        if img.ndim not in (2, 3) or img.shape[0] == 0 or img.shape[1] == 0:
            return Grasp.failed(shape, f"invalid image of shape {img.shape}"), None
        H, W = img.shape[:2]
        box = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)
        problem = _box_problem(box, H, W, p)
        if problem:
            return Grasp.failed(shape, problem), None
        x1, y1, x2, y2 = box.tolist()
        m = p.border_margin_px
        bx1, by1, bx2, by2 = max(x1, 0.0), max(y1, 0.0), min(x2, W - 1.0), min(y2, H - 1.0)
        refiner = box_refiner.setting(p, shape.value)
        refined_point = None
        if refiner:
            (x1, y1, x2, y2), refined_point = _refined_box(img, box, refiner, shape.value, p, class_name, first_pass)
            if p.reject_cut_off and touches_border((x1, y1, x2, y2), (H, W), m):
                return Grasp.failed(shape, CUT_OFF_REASON), None
            bx1, by1, bx2, by2 = max(x1, 0.0), max(y1, 0.0), min(x2, W - 1.0), min(y2, H - 1.0)
            if min(bx2 - bx1, by2 - by1) < p.min_box_px:
                return Grasp.failed(shape, "box too small (after the box refiner)"), None
        crop, (cx0, cy0), (sx, sy) = _work_crop(img, (bx1, by1, bx2, by2), camera, p)
        if refined_point is not None and shape is ShapeType.IRREGULAR:
            crop.caller_point_below = p.irregular_refiner_point_below
        fit = _shapes.FITTERS[shape.value](crop)
        if sx != 1.0 or sy != 1.0:
            inv = 1.0 / math.sqrt(sx * sy)
            fit.point, fit.center = _to_crop_px(fit.point, sx, sy), _to_crop_px(fit.center, sx, sy)
            if fit.outline is not None:
                fit.outline = (np.asarray(fit.outline, np.float64) + 0.5) / np.array([sx, sy]) - 0.5
            fit.extent_closing *= inv
            fit.extent_across *= inv
    except _shapes.NoGrasp as e:
        return Grasp.failed(shape, str(e)), None
    except (cv2.error, ValueError, FloatingPointError, np.linalg.LinAlgError, ZeroDivisionError) as e:
        return Grasp.failed(shape, f"grasp extraction error: {type(e).__name__}: {str(e).strip()[:120]}"), None

    u, v = float(fit.point[0]) + cx0, float(fit.point[1]) + cy0
    quality = min(max(float(fit.score), 0.0), 1.0) if not math.isnan(fit.score) else None
    if refined_point is not None and shape is ShapeType.IRREGULAR and (quality or 0.0) < p.irregular_refiner_point_below:
        u, v = (float(t) for t in refined_point())
        fit.center = np.array([u - cx0, v - cy0])  # an irregular dish's point is its centroid
        fit.note = "box refiner's centroid" + (f" (yaw from the {fit.note})" if fit.note else "")
    if shape is ShapeType.IRREGULAR and class_name in p.irregular_stick_classes and p.irregular_stick_model \
            and p.use_fallbacks and img.ndim == 3 and img.shape[2] in (3, 4) and math.isfinite(u + v + fit.yaw_deg) \
            and fit.extent_closing <= p.irregular_stick_max_aspect * fit.extent_across:
        try:  # the model was trained on the point and box that reach here, in colour frames
            u, v = (float(t) for t in stick_net.load(p.irregular_stick_model).point(
                img, np.array([u, v]), fit.yaw_deg, np.array([x1, y1, x2, y2]), p.irregular_stick_mirrors, _to_u8))
            fit.center = np.array([u - cx0, v - cy0])
            fit.note = "stick network" + (f" (yaw from the {fit.note})" if fit.note else "")
        except (ValueError, cv2.error, FloatingPointError):  # e.g. a box too short along the sticks: the point stays
            pass
    if p.reject_cut_off and p.square_cut_overshoot_px > 0 and shape is ShapeType.SQUARE:
        if _overshoot(fit, cx0, cy0, W, H) > p.square_cut_overshoot_px:
            return Grasp.failed(shape, CUT_OFF_REASON), None
    if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(fit.yaw_deg)) or not (-1 <= u <= W and -1 <= v <= H):
        return Grasp.failed(shape, "grasp point outside the image"), None
    if p.min_quality > 0 and (quality or 0.0) < p.min_quality:
        reason = f"doubtful fit: quality {quality or 0.0:.2f} < min_quality {p.min_quality:g}"
        return Grasp(shape=shape, ok=False, reason=reason, quality=quality), None
    center = (float(fit.center[0]) + cx0, float(fit.center[1]) + cy0)
    geom = GraspGeometry(center, float(fit.extent_closing), float(fit.extent_across), fit.rim)

    outline = None if fit.outline is None else fit.outline + (cx0, cy0)
    depth_m, cam_xyz, rob_xyz, depth_note = _depth_and_frames(
        depth, u, v, center, fit.rim, outline, camera, cam_to_robot, p
    )
    g = Grasp(
        shape=shape, ok=True, u=u, v=v, yaw_deg=float(fit.yaw_deg), depth_m=depth_m,
        camera_xyz=cam_xyz, robot_xyz=rob_xyz, reason=_join(fit.note if p.note_method else None, depth_note),
        quality=quality,
    )  # fmt: skip
    return g, geom


def _box_problem(box: np.ndarray, H: int, W: int, p: GraspParams) -> str | None:
    """Why a detection's box (float64, the caller's convention) gets no grasp before any fitting, or
    None."""
    if box.size != 4:
        return "invalid box (not four finite numbers)"
    x1, y1, x2, y2 = box.tolist()
    if not (math.isfinite(x1) and math.isfinite(y1) and math.isfinite(x2) and math.isfinite(y2)):
        return "invalid box (not four finite numbers)"
    if x2 <= x1 or y2 <= y1:
        return "degenerate box"
    if x2 <= 0 or y2 <= 0 or x1 >= W - 1 or y1 >= H - 1:
        return "box outside the image"
    if p.reject_cut_off and touches_border((x1, y1, x2, y2), (H, W), p.border_margin_px):
        return CUT_OFF_REASON
    if min(min(x2, W - 1.0) - max(x1, 0.0), min(y2, H - 1.0) - max(y1, 0.0)) < p.min_box_px:
        return "box too small"
    return None


def touches_border(box: Sequence[float], hw: tuple[int, int], margin: float) -> bool:
    """Whether a box (the caller's convention) comes within `margin` px of the image's outermost pixel
    centres: the cut-off test (`GraspParams.border_margin_px`)."""
    H, W = hw
    return bool(box[0] <= margin or box[1] <= margin or box[2] >= W - 1 - margin or box[3] >= H - 1 - margin)


@dataclass
class _RefinerPass:
    """One run of a box refiner over a box: its box (pixel edges) and centroid (pixel centres), the
    input region, the input maps and the answers (one row per symmetry element)."""

    box: np.ndarray
    centroid: np.ndarray
    region: tuple[int, int, int, int]
    maps: np.ndarray
    answers: np.ndarray


def _refiner_input(img: np.ndarray, b: np.ndarray) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """The input region and maps of a box refiner for a pixel-edge box `b` in the image."""
    reg = box_refiner.input_region(b, img.shape[:2])
    return reg, box_refiner.network_input(_to_u8(img[reg[1]:reg[3], reg[0]:reg[2]]), reg)


def _refiner_pass(reg, maps, answers: np.ndarray) -> _RefinerPass:
    return _RefinerPass(*box_refiner.to_image(answers.mean(0), reg), reg, maps, answers)


def _refiner_symmetries(shape: str, p: GraspParams) -> "tuple[int, ...]":
    return box_refiner.symmetry_elements(p.irregular_refiner_symmetries if shape == "irregular" else 1)


class _RefinerBatch:
    """A frame's box refiner first passes, one network run per refiner over all its boxes (the inputs
    made, the runs and their answers turned into `_RefinerPass`es), when the first detection asks.
    Why: each run has a cost of its own, which inside the pipeline is most of it (a refiner's run of
    one crop ~550-590 us there, of two ~990, against ~220-290 us warm), and a batch pays it once per
    frame. Keeps the time it took (ms) and which detection asked first."""

    def __init__(self, img, boxes, kinds, names, p: GraspParams, refined: "set[int]") -> None:
        self.refined = refined  # the detections whose shape type has a refiner
        self._frame = (img, boxes, kinds, names, p, refined)  # what `_refiner_first_passes` takes
        self.ran: "dict[int, _RefinerPass]" = {}
        self.asked_by: int | None = None
        self.spent_ms = 0.0

    def get(self, i: int) -> "_RefinerPass | None":
        """Detection i's first pass; None where the batch left its box out (its extraction then runs
        the pass itself) or where it has no refiner."""
        if self.asked_by is None and i in self.refined:
            self.asked_by = i
            t0 = time.perf_counter()
            try:
                self.ran = _refiner_first_passes(*self._frame)
            finally:
                self.spent_ms = (time.perf_counter() - t0) * 1e3
        return self.ran.get(i)


def _with_refiner(shapes: "list[ShapeType]", p: GraspParams) -> "set[int]":
    """The indices of the detections whose shape type has a box refiner under `p`."""
    return {i for i, k in enumerate(shapes) if box_refiner.setting(p, k.value)}


def _refiner_first_passes(img: np.ndarray, boxes: np.ndarray, shapes: "list[ShapeType]",
                          class_names: "list[str | None]", p: GraspParams,
                          refined: "set[int] | None" = None) -> "dict[int, _RefinerPass]":
    """The box refiners' first passes over a frame's boxes (the caller's convention) of the detections
    in `refined` (default `_with_refiner`: those whose shape type has a refiner), by detection index,
    one network run per refiner. Boxes refused before the refiner are left out, and so is a
    box whose input fails here, or a batch whose run fails (non-finite answers): their extractions
    run the pass themselves and meet the error there, as alone."""
    half = 0.0 if p.box_pixel_edges else 0.5
    H, W = img.shape[:2]
    groups: dict[str, list] = {}
    for i in sorted(_with_refiner(shapes, p) if refined is None else refined):
        box, shape, name = np.asarray(boxes[i], np.float64).reshape(-1), shapes[i], class_names[i]
        if _box_problem(box, H, W, p):
            continue
        try:
            reg, maps = _refiner_input(img, box + half)
        except (ValueError, OverflowError, cv2.error):
            continue
        groups.setdefault(shape.value, []).append((i, reg, maps, name if p.box_refiner_class else None))
    out: dict[int, _RefinerPass] = {}
    for shape, items in groups.items():
        net = box_refiner.load(box_refiner.setting(p, shape), shape)
        elements = _refiner_symmetries(shape, p)
        try:
            got = net.answers_many([(maps, name, elements) for _, _, maps, name in items])
        except ValueError:
            continue
        for (i, reg, maps, _), answers in zip(items, got):
            out[i] = _refiner_pass(reg, maps, answers)
    return out


def _refined_box(img: np.ndarray, box: np.ndarray, model: str, shape: str, p: GraspParams,
                 class_name: str | None, first_pass: "_RefinerPass | None" = None,
                 ) -> "tuple[list[float], Callable[[], np.ndarray] | None]":
    """The box refiner's box in the caller's convention (the refiner works on pixel edges), and a
    function that gives its centroid (pixel centres) averaged over `irregular_refiner_point_symmetries`
    (run only when the centroid becomes the grasp point); the given box and None when the refined one
    is too far from it (`box_refiner_min_iou`), or when the given box is near the image border and the
    refined one does not reach it (`box_refiner_border_px`). An irregular box that the first pass moved
    far is refined again from the answer (`irregular_second_pass_cells`). `first_pass`: the first pass
    over this box, already run (the frame's `_RefinerBatch`)."""
    half = 0.0 if p.box_pixel_edges else 0.5
    given = box + half
    H, W = img.shape[:2]
    name = class_name if p.box_refiner_class else None
    net = box_refiner.load(model, shape)
    elements = _refiner_symmetries(shape, p)

    def run(b: np.ndarray) -> _RefinerPass:
        reg, maps = _refiner_input(img, b)
        return _refiner_pass(reg, maps, net.answers(maps, name, elements))

    first = first_pass if first_pass is not None else run(given)
    b, reg = first.box, first.region
    cells = p.irregular_second_pass_cells
    if shape == "irregular" and cells >= 0:
        cell = np.array([reg[2] - reg[0], reg[3] - reg[1]] * 2) / box_refiner.GRID_CELLS
        if (np.abs(b - given) / cell).max() > cells:
            # A box that far off may have left part of the dish outside the first input region (a
            # chopstick pair's box that snapped to the bowl under it); the region around the answer holds it.
            second = run(b)
            if box_iou(second.box, given)[0, 0] >= p.box_refiner_min_iou:  # else the first answer stands
                first = second
    b, reg, maps, answers = first.box, first.region, first.maps, first.answers
    if box_iou(b, given)[0, 0] < p.box_refiner_min_iou:
        return box.tolist(), None
    if min(given[0], given[1], W - given[2], H - given[3]) <= p.box_refiner_border_px:
        # The refiners never saw a dish cut by the border: on such a crop they answer a smaller, whole
        # dish, which would pass the border check (and the square overshoot check). Near the border the
        # refined box only decides whether the dish is cut off (it reaches the border); else the given box.
        if not touches_border(b - half, (H, W), p.border_margin_px):
            return box.tolist(), None

    def point() -> np.ndarray:
        # The mean over more symmetries errs less, and costs a network run per symmetry: only for the
        # dishes whose grasp point it becomes, and past the half turn only where the first two disagree.
        # The answers of the pass itself are reused.
        got = dict(zip(elements, answers))

        def mean_of(group: "tuple[int, ...]") -> np.ndarray:
            rest = tuple(g for g in group if g not in got)
            if rest:
                got.update(zip(rest, net.answers(maps, name, rest)))
            return np.mean([got[g] for g in group], 0)

        want = box_refiner.symmetry_elements(p.irregular_refiner_point_symmetries)
        if len(want) > 2 and p.irregular_refiner_point_agree_px > 0:
            two = box_refiner.SYMMETRIES[2]
            c = mean_of(two)
            c0, c1 = (box_refiner.to_image(got[g], reg)[1] for g in two)
            if math.hypot(*(c0 - c1)) <= p.irregular_refiner_point_agree_px:
                return box_refiner.to_image(c, reg)[1]
        return box_refiner.to_image(mean_of(want), reg)[1]

    return (b - half).tolist(), point


def _overshoot(fit: "_shapes.ShapeFit", cx0: float, cy0: float, W: int, H: int) -> float:
    """How far (px) the fitted rectangle (centre, closing axis yaw, extents) reaches beyond the image's
    pixel centres 0 .. W - 1, 0 .. H - 1 (negative: how far inside it stays)."""
    t = math.radians(fit.yaw_deg)
    c, s = abs(math.cos(t)), abs(math.sin(t))
    hx = 0.5 * (fit.extent_closing * c + fit.extent_across * s)
    hy = 0.5 * (fit.extent_closing * s + fit.extent_across * c)
    x, y = float(fit.center[0]) + cx0, float(fit.center[1]) + cy0
    return max(hx - x, hy - y, x + hx - (W - 1), y + hy - (H - 1))


def _work_crop(img: np.ndarray, box, camera: CameraIntrinsics | None, p: GraspParams):
    """The `Crop` that the shape fitters see for a pixel-edge box inside the image: the box plus a
    margin, as uint8, downscaled to `work_px`; also the crop's origin (cx0, cy0) in the image and
    the scale (sx, sy) from crop to work pixels."""
    H, W = img.shape[:2]
    bx1, by1, bx2, by2 = box
    margin = max(p.crop_margin_min_px, p.crop_margin_frac * min(bx2 - bx1, by2 - by1))
    cx0, cy0 = max(0, math.floor(bx1 - margin)), max(0, math.floor(by1 - margin))
    cx1, cy1 = min(W, math.ceil(bx2 + margin) + 1), min(H, math.ceil(by2 + margin) + 1)
    col = _to_u8(img[cy0:cy1, cx0:cx1])
    half = 0.5 if p.box_pixel_edges else 0.0
    crop_box = [bx1 - cx0 - half, by1 - cy0 - half, bx2 - cx0 - half, by2 - cy0 - half]
    if camera is not None:
        ppx, ppy = camera.cx - cx0, camera.cy - cy0
    else:
        ppx, ppy = (W - 1) / 2.0 - cx0, (H - 1) / 2.0 - cy0
    # Work at reduced resolution on big boxes (speed); coordinates map by pixel centres.
    sx = sy = 1.0
    big = max(bx2 - bx1, by2 - by1)
    if p.work_px > 0 and big > p.work_px * max(1.0, p.work_px_slack):
        h0, w0 = col.shape[:2]
        nw, nh = max(1, round(w0 * p.work_px / big)), max(1, round(h0 * p.work_px / big))
        col = kernels.resize_area(col, (nw, nh))
        sx, sy = nw / w0, nh / h0
        crop_box = [(crop_box[0] + 0.5) * sx - 0.5, (crop_box[1] + 0.5) * sy - 0.5,
                    (crop_box[2] + 0.5) * sx - 0.5, (crop_box[3] + 0.5) * sy - 0.5]  # fmt: skip
        ppx, ppy = (ppx + 0.5) * sx - 0.5, (ppy + 0.5) * sy - 0.5
    crop_box = np.array(crop_box)
    pp = np.array([ppx, ppy])
    if col.ndim == 3:
        crop = _shapes.Crop(gray=None, box=crop_box, params=p, pp=pp, color=col)
    else:
        crop = _shapes.Crop(gray=col, box=crop_box, params=p, pp=pp)
    return crop, (cx0, cy0), (sx, sy)


def _grasp_depth(depth, u, v, center, rim, outline, scale, p: GraspParams):
    """The grasp height per `params.depth_mode` (see GraspParams.depth_mode)."""
    if p.depth_mode == "median":
        return depth_at(depth, u, v, scale, p)
    if rim or outline is None or len(outline) < 3:
        du, dv = u, v
        if rim and p.rim_depth_inset_px > 0:
            vx, vy = center[0] - u, center[1] - v
            n = math.hypot(vx, vy)
            if n > 1e-6:
                step = min(p.rim_depth_inset_px, 0.5 * n)
                du, dv = u + vx / n * step, v + vy / n * step
        r = max(0, int(p.rim_depth_window_px) // 2)
        iu, iv = int(round(du)), int(round(dv))
        return top_surface_depth(depth, np.array([iu - r, iv - r, iu + r + 1, iv + r + 1]), depth_scale=scale, params=p)
    dd = np.asarray(depth)
    if dd.ndim < 2:
        return top_surface_depth(dd, np.zeros((1, 1), bool), (0, 0), scale, p)  # the frame's error note
    H, W = dd.shape[:2]
    (lx, ly), (hx, hy) = outline.min(axis=0).tolist(), outline.max(axis=0).tolist()
    x0, y0 = max(math.floor(lx), 0), max(math.floor(ly), 0)
    x1, y1 = min(math.ceil(hx) + 1, W), min(math.ceil(hy) + 1, H)
    if x1 <= x0 or y1 <= y0:
        return None, "depth: grasp region outside the depth frame"
    # Big outlines: every `st`-th pixel in both directions (the statistics are robust; 4x fewer pixels).
    st = 2 if (x1 - x0) * (y1 - y0) > p.depth_stride_px else 1
    mask = np.zeros(((y1 - y0 + st - 1) // st, (x1 - x0 + st - 1) // st), np.uint8)
    cv2.fillPoly(mask, [np.round((outline - (x0, y0)) * (4.0 / st)).astype(np.int32).reshape(-1, 1, 2)], 1, cv2.LINE_8, 2)
    if min(mask.shape) > 6:  # keep off the outline itself (mixed and dropped-out depth)
        mask = cv2.erode(mask, _SQUARE3)
    return top_surface_depth(dd[y0:y1:st, x0:x1:st], mask.view(bool), (0, 0), scale, p)


def _depth_and_frames(depth, u, v, center, rim, outline, camera, cam_to_robot, p: GraspParams):
    if depth is None:
        return None, None, None, None
    scale = camera.depth_scale if camera is not None else 0.001
    try:
        z, note = _grasp_depth(depth, u, v, center, rim, outline, scale, p)
    except (ValueError, TypeError, cv2.error) as e:
        return None, None, None, f"depth: {e}"
    if z is None:
        return None, None, None, note
    if camera is None:
        return z, None, None, "no camera intrinsics: camera and robot XYZ not computed"
    cam = camera.deproject(u, v, z)
    rob = None
    if cam_to_robot is not None:
        try:
            rob = camera_to_robot(cam, as_transform(cam_to_robot))
        except ValueError as e:
            return z, cam, None, str(e)
    return z, cam, rob, None


def extract_grasp(
    image: np.ndarray,
    box_xyxy: Sequence[float],
    shape: "ShapeType | str",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
    class_name: str | None = None,
) -> Grasp:
    """The grasp for one detection box.

    image: HxW or HxWxC (C = 1, 3 or 4; BGR or RGB, it is grayed), uint8,
    uint16 or float. box_xyxy: x1, y1, x2, y2 in image pixels. shape: the
    class's `ShapeType`. depth: optional HxW depth aligned with the image
    (uint16 in camera.depth_scale units, default millimetres, 0 = hole; or
    float metres). camera: intrinsics for camera-frame XYZ. cam_to_robot:
    4x4 camera-to-robot transform for robot-frame XYZ. params: tuning
    (`GraspParams`). class_name: the detector's class of the box, which the
    shipped irregular box refiner uses to tell which dish the box is meant to
    be where dishes overlap (optional: without it the refiner guesses from
    the crop). Never raises on bad data: see the module docstring.
    """
    return extract_grasp_geometry(image, box_xyxy, shape, depth, camera, cam_to_robot, params, class_name)[0]


def _shape_for(shapes: "Sequence[ShapeType | str] | dict", cid: int) -> ShapeType:
    if isinstance(shapes, dict):
        s = shapes.get(cid, shapes.get(str(cid), ShapeType.IRREGULAR))
    else:
        s = shapes[cid] if 0 <= cid < len(shapes) else ShapeType.IRREGULAR
    return ShapeType.parse(s)


def extract_grasps_geometry(
    image: np.ndarray,
    detections: Detections,
    shapes: "Sequence[ShapeType | str] | dict",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
    times_ms: list[float] | None = None,
) -> tuple[list[Grasp], list[GraspGeometry | None]]:
    """As `extract_grasps`, also returning each detection's `GraspGeometry` (for `plan_picks`).

    The box refiners' first passes over the frame's boxes run as one batch per refiner
    (`_RefinerBatch`), when the first detection that needs one asks; the grasps are the same as
    one `extract_grasp_geometry` per detection. times_ms: a list that gets each detection's
    extraction time (ms) appended, in order; the batch's time is shared out evenly over the boxes
    it ran for."""
    p = params or _DEFAULT_PARAMS
    n = len(detections)
    kinds = [_shape_for(shapes, int(detections.class_id[i])) for i in range(n)]
    names = [detections.class_name(i) for i in range(n)]
    img = np.asarray(image)
    refined = _with_refiner(kinds, p)
    batch = None
    if img.ndim in (2, 3) and img.size and refined:
        batch = _RefinerBatch(img, detections.xyxy, kinds, names, p, refined)
    grasps, geoms, spent = [], [], []
    for i in range(n):
        t0 = time.perf_counter()
        first = batch.get(i) if batch is not None else None
        g, geo = _extract(image, detections.xyxy[i], kinds[i], depth, camera, cam_to_robot, params, names[i], first)
        spent.append((time.perf_counter() - t0) * 1e3)
        grasps.append(g)
        geoms.append(geo)
    if times_ms is not None:
        if batch is not None and batch.ran:
            # the batch ran inside the first asking detection's time: each box it ran for gets its share instead
            spent[batch.asked_by] -= batch.spent_ms
            for i in batch.ran:
                spent[i] += batch.spent_ms / len(batch.ran)
        times_ms.extend(spent)
    return grasps, geoms


def extract_grasps(
    image: np.ndarray,
    detections: Detections,
    shapes: "Sequence[ShapeType | str] | dict",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
) -> list[Grasp]:
    """One `Grasp` per detection, in order. shapes: the shape type of each class id (a list indexed
    by class id, or a dict); class ids without one are treated as irregular."""
    return extract_grasps_geometry(image, detections, shapes, depth, camera, cam_to_robot, params)[0]


def warm_up(params: GraspParams | None = None) -> float:
    """Run one extraction of every shape type on a drawn dish (with depth), so that the first real
    frame does not pay for compiling (or loading from the disk cache) the numba kernels or for opening
    the sessions of the crop networks (the centroid network, the box refiners and the stick network: a missing or broken
    model raises `CropModelError` here);
    seconds taken. Without numba it only touches OpenCV's lazy initialisation, in a few milliseconds."""
    t0 = time.perf_counter()
    img = np.full((96, 96, 3), 90, np.uint8)
    cv2.circle(img, (48, 48), 30, (220, 210, 200), -1)
    cv2.rectangle(img, (38, 38), (58, 58), (120, 60, 40), -1)
    depth = np.full((96, 96), 600, np.uint16)
    cam = CameraIntrinsics(fx=100.0, fy=100.0, cx=48.0, cy=48.0, width=96, height=96)
    for pixels in (img, img[:, :, 0], img[8:, 8:], img[8:, 8:, 0]):  # both array layouts of the area resize
        kernels.resize_area(pixels, (40, 40))
    for sel in (np.ones((4, 4), bool), np.ones((6, 6), bool)[1:5, 1:5]):  # an outline's mask, whole or clipped
        kernels.near_surface(depth[2:6, 2:6], sel, 10.0, 4.0)
    kernels.second_moments(np.zeros((5, 2), np.float32), 0.0, 0.0)  # the drawn dish is round: no axis check
    for shape in ShapeType:
        extract_grasp_geometry(img, (17.5, 17.5, 79.5, 79.5), shape, depth=depth, camera=cam, params=params)
        extract_grasp_geometry(img[:, :, 0], (17.5, 17.5, 79.5, 79.5), shape, params=params)  # gray frames
    p = params or _DEFAULT_PARAMS
    if p.use_fallbacks and p.irregular_centroid_model:  # whether or not the drawn dish needed it
        net = centroid_net.load(p.irregular_centroid_model)
        for pixels in (img, img[:, :, 0]):
            net.point(pixels, np.array([17.0, 17.0, 79.0, 79.0]))
    for shape in box_refiner.SHIPPED:
        model = box_refiner.setting(p, shape)
        if model:
            box_refiner.load(model, shape).refine_box(img, np.array([17.5, 17.5, 79.5, 79.5]))
    if p.use_fallbacks and p.irregular_stick_model and p.irregular_stick_classes:
        stick_net.load(p.irregular_stick_model).point(img, np.array([48.0, 48.0]), 45.0, np.array([17.5, 17.5, 79.5, 79.5]))
    return time.perf_counter() - t0

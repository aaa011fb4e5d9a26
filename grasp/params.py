"""Every OpenCV tuning parameter of grasp extraction, in one typed dataclass.

Lengths marked `_frac` are fractions of the detection box's shorter side, so
the same parameters work for small and large dishes; `_px` are pixels.
Defaults were tuned on the synthetic scenes of `edgegrasp.synth` with
scripts/bench_grasp.py (the tuning record is in the docstring of
`edgegrasp.grasp.extract`) and checked on the drawn images of tests/grasp/.
Override with `GraspParams(...)`, `.replace(**changes)` or
`GraspParams.from_dict(json)` (the bench's --params, `predict` / `serve --grasp-params`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any


@dataclass(frozen=True)
class GraspParams:
    # ---- crop and border -------------------------------------------------
    crop_margin_frac: float = 0.12
    """Margin added on each side of the detection box before cropping (fraction of the box's shorter side)."""
    crop_margin_min_px: int = 4
    """Lower bound of that margin in pixels."""
    reject_cut_off: bool = True
    """Fail a dish whose box touches the image border: the robot must not grasp a dish it cannot see whole."""
    border_margin_px: float = 2.0
    """A box touches the border when x1 <= m, y1 <= m, x2 >= W - 1 - m or y2 >= H - 1 - m (m = this).
    With pixel-edge boxes (x2 = last column + 1) m = 2 flags a dish whose pixels reach the outermost
    three columns / rows: enough that a detector box a couple of pixels short of the border still
    counts (synthetic scenes, boxes jittered +-2 px: all 248 cut dishes refused, 9 of 817 whole
    dishes touching the border refused too)."""
    square_cut_overshoot_px: float = 4.0
    """A square whose fitted rectangle reaches more than this beyond the image is cut off by the border
    even when its box is not: detector boxes of cut dishes often end a few pixels short of the border,
    and the square fitter is the one whose sides may leave the box (snapped to the outermost straight
    edges). Held out (seeds 3000, 9000, 11000), boxes from weights/yolo-gs-synth_int8.onnx: whole squares
    reached at most 3.6 px past the image, 9 of the 19 cut squares the box test let through 3.9-13 px;
    tuning seeds 5000 and 1000: whole at most 2.9, 4 of 10 cut ones 6.2-10.3. 0 = no such test."""
    min_box_px: float = 6.0
    """Boxes with a side shorter than this fail ("box too small")."""
    box_pixel_edges: bool = True
    """Boxes are pixel-edge boxes (x1 = first column, x2 = last column + 1: COCO, YOLO, the synthetic
    truth and the detector), so the dish's extent in CONTRACTS centre coordinates is [x1 - 0.5, x2 - 0.5].
    False: boxes already are in centre coordinates."""

    # ---- scoring of candidate outlines -----------------------------------
    support_px: float = 1.5
    """An outline sample point is supported when a Canny edge pixel lies within this many pixels
    (a (2 floor(support_px) + 1)-pixel square: 1.5 -> the 3 x 3 neighbourhood)..."""
    support_canny_scale: float = 0.35
    """Candidates are scored on a Canny map with the thresholds scaled by this (weaker edges count)."""
    support_angle_deg: float = 25.0
    """...and the image gradient there must run within this angle of the outline's normal."""
    box_weight: float = 2.5
    """Weight of the box misfit (in box sides) against the edge support (a share, 0..1)."""
    wall_allow_frac: float = 0.15
    """On the box sides facing the principal point a deep dish's outer wall may widen the box by up
    to this fraction of the box centre's distance from the principal point."""
    early_accept_score: float = 0.9
    """When the paper's candidate scores at least this, the costlier alternatives are not built (speed;
    the circle inscribed in the box is cheap and always scored with the Hough circles)."""
    prefer_paper_margin: float = 0.03
    """The paper's candidate wins when it scores within this of the best one."""
    note_method: bool = False
    """Put which candidate won into an ok grasp's `reason` when it is not the paper's (for debugging)."""
    min_score: float = 0.2
    """The best candidate must score at least this, else the grasp fails."""
    min_quality: float = 0.0
    """Refuse a grasp whose `Grasp.quality` (the fitted outline's score, clipped to 0..1) is below this,
    with the reason "doubtful fit: ..." (0 = never). For the robot's policy, not tuned here: a refused
    dish is one the robot does not try (another view may fit better). For circles, squares, polygons and
    ellipses the quality is the score that `min_score` already bounds; for irregular dishes it is the
    fitted hull's, whose centroid the centroid network may replace, and a band (no outline) has 0. The
    trade-off per shape is measured in the README ("Grasp quality")."""

    work_px: int = 96
    """Crops whose box is longer than this are downscaled to it before fitting (speed; the errors
    scale back up by the same factor, so keep it well above the accuracy you need; 0 = never)."""
    work_px_slack: float = 1.2
    """...but only when it is longer than work_px times this: the area resize of a crop a little over
    work_px costs more than fitting its few extra pixels saves."""

    # ---- edges -----------------------------------------------------------
    color_edges: bool = True
    """Canny on the colour crop (strongest channel per pixel) rather than on its gray levels."""
    canny_auto: bool = True
    """Derive Canny thresholds from the crop's Otsu threshold (high = otsu * canny_auto_high, low = high * canny_low_ratio)."""
    canny_auto_high: float = 0.5
    canny_low: float = 40.0
    """Fixed Canny low threshold (when canny_auto is False, and the floor of the auto thresholds)."""
    canny_high: float = 100.0
    """Fixed Canny high threshold (when canny_auto is False)."""
    canny_low_ratio: float = 0.5
    canny_min_high: float = 30.0
    """Floor of the automatic high threshold: below it, texture noise would pass."""
    canny_max_high: float = 200.0
    """Ceiling of the automatic high threshold (a very bright neighbour in the crop must not hide the dish)."""
    blur_sigma: float = 1.2
    """Sigma of the Gaussian blur applied before thresholding / after Canny for Hough circles."""
    blur_ksize: int = 7
    """Kernel side of that blur (odd; 0 = OpenCV's choice from the sigma: 9 for 1.2, whose outer taps
    round to 0 on 8-bit images, so 7 gives the same pixels, faster)."""

    # ---- circle ----------------------------------------------------------
    circle_hough_px: int = 40
    """HoughCircles runs on the blurred edge map downscaled to this long side (speed; 0 = work size).
    48 -> 40 (session 28): circles 0.90-0.94x the time, px median / p95 with truth boxes 0.451 / 3.56
    -> 0.417 / 3.41 (seed 5000), 0.366 / 2.72 -> 0.366 / 2.51 (1000), held out 0.337 / 2.86 -> 0.316 /
    3.02 (3000), 0.320 / 3.07 -> 0.320 / 2.69 (9000), 0.319 / 3.19 -> 0.327 / 2.99 (11000); detector
    boxes (seed 5000) 0.648 / 4.15 -> 0.641 / 3.61; ok shares unchanged. 32: 0.85-0.87x, worse medians."""
    circle_dp: float = 1.0
    circle_param1: float = 100.0
    """HoughCircles' internal Canny high threshold (it runs on the blurred Canny map, so edges are strong)."""
    circle_param2: float = 12.0
    """HoughCircles' accumulator threshold (lower finds more, weaker circles)."""
    circle_r_min_frac: float = 0.3
    """Smallest plausible radius (fraction of the box's shorter side; a whole flat dish has r ~ 0.5)."""
    circle_r_max_frac: float = 0.56
    """Largest plausible radius (fraction of the box's longer side)."""
    circle_max_candidates: int = 6
    """Hough circles (strongest first) used as candidate centres."""
    circle_peak_centres: int = -1
    """Concentric candidates come from the radial edge profiles of this many of the best-scoring Hough
    centres (-1: all)."""
    circle_peak_support: float = 0.25
    """A concentric radius is a candidate when this share of its circumference has edge pixels."""
    circle_mask_outlines: tuple = ()
    """Mask outlines ("Otsu", "colour") that circles are also fitted to when the paper's circles score
    below early_accept_score. None by default: on seeds 5000-5299 and 1000-1299 they never changed the
    circle px median / p95 (another candidate was as good) and cost about a tenth of a circle's time."""
    circle_refine_band_px: float = 3.0
    """Least-squares refinement uses the Canny pixels within this distance of the Hough circle."""
    circle_refine_iters: int = 2
    circle_tilted_aspect: float = 0.9
    """A round dish seen at an angle is an ellipse: when no circle fits a box whose short side is under
    this fraction of its long side, the ellipse fitter takes it (the rim point nearest the top of the
    image; with note_method the reason says so). Only with use_fallbacks; 0 = never. On the real
    tableware photos' round dishes (truth boxes, 672 whole ones, 478 of them with boxes under 0.85)
    circles fitted 113 and ellipses 502; on the synthetic top-down scenes no box is that flat."""

    # ---- lines (square, irregular) ---------------------------------------
    hough_rho: float = 1.0
    hough_theta_deg: float = 1.0
    """Angle step of the squares' HoughLinesP (the side snapping refits the angles; 0.5 -> 1.0: half the
    Hough time, square p95 3.8 / 5.3 -> 4.2 / 4.4 px on seeds 5000 / 1000)."""
    hough_threshold: int = 15
    hough_min_line_frac: float = 0.15
    """Minimum segment length for squares (fraction of the box's shorter side)."""
    hough_max_gap_px: float = 4.0
    square_angle_tol_deg: float = 5.0
    """Line pairs crossing at 90 +- this many degrees give corners (the paper's 85..95)."""
    square_corner_reach_frac: float = 0.25
    """An intersection must lie within this distance of both segments (fraction of the box's shorter side)."""
    square_mask_outlines: tuple = ("colour",)
    """Mask outlines ("Otsu", "colour") whose minAreaRect is a square candidate (the Otsu one never won
    on seeds 5000-5299 / 1000-1299)."""
    square_refine: bool = True
    """Also try each candidate with its sides moved to the outermost parallel straight edge (line fits)."""
    square_snap_frac: float = 0.3
    """How far (fraction of the other side's length) a side may move when snapped."""
    square_snap_support: float = 0.4
    """A parallel edge must cover this share of the side's middle 70 % to be snapped to."""
    square_refine_band_px: float = 3.0
    square_box_side: bool = True
    """Where straight edges give three sides of a rectangle (both long sides, one end), a candidate whose
    fourth side is where the rectangle meets the box (an end lost in shadow or against a like-coloured table)."""
    irregular_hull_source: str = "chains"
    """The irregular outline's first candidate: "hough" (the paper: convex hull of the end points of short
    HoughLinesP segments) or "chains" (hull of the Canny edge chains at least irregular_min_line_px long:
    the same outline in practice, seeds 5000 / 1000 irregular px med 0.83 / 1.11 -> 0.89 / 1.09,
    p95 6.1 / 6.8 -> 6.3 / 6.9, for a tenth of the time)."""
    irregular_min_line_px: float = 4.0
    """Minimum segment (or chain) length for irregular outlines (short: curves break into short segments)."""
    irregular_threshold: int = 6
    irregular_theta_deg: float = 0.5
    """Angle step of that Hough (irregular outlines; squares use hough_theta_deg)."""
    irregular_long_frac: float = 0.5
    """Long-edge hull candidate: straight edges at least this fraction of the box diagonal."""
    irregular_long_theta_deg: float = 1.0
    """Angle step of the long-edge Hough."""
    irregular_long_precheck: float = 0.75
    """The long-edge Hough runs only when the longest edge chain (or short Hough segment) is this fraction
    of the long-edge length (speed; on seeds 5000-5299 it skipped 40 % of them and lost no long-edge hull;
    0 = always)."""
    irregular_stick_score: float = 0.1
    """When no irregular candidate scores this much (none fits the box: sticks across textured dishes,
    parts in shadow), the best of the bands along the box diagonals competes too and wins when it scores
    better: the box centre, with the yaw across that diagonal (seeds 5000-5299: irregular p95
    11.1 -> 6.3 px; -1 = never)."""
    irregular_stick_widths: tuple = (0.05, 0.08, 0.12)
    """Widths (fractions of the box diagonal) of those bands."""
    irregular_area_weight: float = 0.6
    """Irregular hulls: score penalty per box area of hull (background only ever adds area)."""
    irregular_centroid_model: str = "shipped"
    """Where the grasp point of an irregular dish comes from: "shipped" (the centroid network
    weights/grasp-centroid.onnx, `edgegrasp.grasp.centroid_net`), the path of another such ONNX model,
    or "" (the area centroid of the fitted hull, as the paper). The fitted hull still gives the yaw,
    the extents and the outline. Only with use_fallbacks. See the module notes of
    `edgegrasp.grasp.extract` ("Centroid network") for the figures."""
    irregular_centroid_below: float = 0.5
    """The network's centroid is taken when the fitted hull scores below this (its outline is doubtful)
    or only a band fits; a hull that fits better keeps its own centroid (the network learned synthetic
    dishes; a clean outline is right on any dish). -inf: only for bands; inf: always."""
    irregular_centroid_agree: float = 0.015
    """...and when the network's centroid lies farther than this (fraction of the box diagonal) from the
    fitted hull's: closer, the two agree and the hull's centroid stays (0: the network's always wins)."""

    irregular_box_refiner_model: str = "shipped"
    """A network that corrects the detector's box of an irregular dish before the fit
    (`edgegrasp.grasp.box_refiner`): "shipped" (weights/grasp-box-refiner.onnx), the path of another
    such ONNX model, or "" (the box as given). Only with use_fallbacks."""
    square_box_refiner_model: str = "shipped"
    """The same for square dishes ("shipped": weights/grasp-box-refiner-square.onnx)."""
    box_refiner_class: bool = True
    """Give a refiner that takes the detector's class (`box_refiner`, "class" input) the detection's
    class name; False: none (zeros, as for a class the model does not know)."""
    irregular_refiner_symmetries: int = 1
    """How many of the square's symmetries the irregular refiner's box is averaged over (1, 2, 4 or 8;
    `box_refiner.SYMMETRIES`): the crop is also turned and mirrored, each answer turned back, and the
    mean taken. Each one more costs one more run of the network."""
    irregular_refiner_point_symmetries: int = 8
    """The same for the irregular refiner's centroid when it becomes the grasp point
    (`irregular_refiner_point_below`); the runs of the box's own symmetries are reused."""
    irregular_refiner_point_agree_px: float = 1.5
    """...but when the centroids of the crop and of its half turn lie within this many pixels of each
    other, their mean is the point and the other symmetries are not run (0: always all of them)."""
    irregular_second_pass_cells: float = 2.0
    """The irregular refiner runs a second time, on its own box, when its first answer moved a side of
    the given box by more than this many of its 32 grid cells (a box that was far off: the dish may
    reach past the first input region); a negative value: never. Pooled over the eight benchmark
    ranges about a quarter of the irregular boxes get the second pass (README, "Box refiners")."""
    irregular_refiner_point_below: float = 0.8
    """An irregular dish's grasp point is the box refiner's centroid output (of its last pass) when the
    fit in the refined box scores below this, and the refined box was taken; a fit that scores this or
    more keeps its own point (a clean outline is right on any dish; the refiner learned synthetic
    ones, and on drawn leaves unlike them its centroid was 4 px off). The fit still gives the yaw,
    the extents and the outline; the dish's centre (`GraspGeometry.center_uv`) is the point, and the
    centroid network (`irregular_centroid_below`) is not run for it. With the detector's class the
    refiner's centroid is the closer one (pooled over the eight benchmark ranges, p95 6.70 px against
    7.41 for the fit in the same boxes; README, "Box refiners"). 0: never; above 1: always."""
    box_refiner_border_px: float = 8.0
    """A box with a side within this many pixels of the image border is fitted as given, unless the
    refined box reaches the border (then the dish is refused as cut off). The refiners were trained on
    whole dishes only; on a dish cut by the border they answer a smaller, whole one, which would pass the
    border checks (pooled over the eight benchmark ranges, 9 more cut squares were taken without this
    rule). -1: no such rule."""
    irregular_stick_model: str = "shipped"
    """A network that places a stick pair's grasp point from a full-resolution strip along the pair
    (`edgegrasp.grasp.stick_net`): "shipped" (weights/grasp-stick.onnx), the path of another such ONNX
    model, or "" (none). It replaces the point (box refiner's or fit's) of irregular dishes whose
    detector class is in `irregular_stick_classes`, in colour frames. Only with use_fallbacks."""
    irregular_stick_classes: tuple = ("chopsticks",)
    """The detector classes (`extract_grasp(..., class_name=)`) that are stick pairs."""
    irregular_stick_max_aspect: float = 0.14
    """...and only where the fit's outline is at most this wide for its length (`extent_closing` over
    `extent_across`): the network learned pairs of 0.06 to about 0.15, and drawn pairs of 0.17 it
    misplaced by 8-10 px (`scripts/bench_stick_drawn.py`); inf: any."""
    irregular_stick_mirrors: int = 2
    """How many mirrored strips the stick network's answer is averaged over (1, 2 or 4: the strip, its
    half turn, its two single mirrors; a network run each, in one batch)."""
    box_refiner_min_iou: float = 0.3
    """A refined box that overlaps the given box by less IoU than this is not taken (the given box
    stays): the refiners were trained on boxes at IoU 0.35 or more with the truth, so an answer that far
    off is a crop they do not understand."""

    color_ratio: float = 3.0
    """Colour mask: a colour belongs to the dish when its share inside the box is this many times its
    share in the margin outside the box."""

    # ---- polygon ---------------------------------------------------------
    polygon_open_px: int = 3
    """Morphological opening (kernel size) after Otsu, cutting thin bridges to the background."""

    # ---- ellipse ---------------------------------------------------------
    ellipse_close_px: int = 5
    """Morphological closing kernel joining the Canny outline before the largest contour is taken."""
    ellipse_max_chains: int = 3
    """Ellipses are also fitted to this many of the longest edge chains (fallbacks; 6 -> 3: the same
    px errors on seeds 5000-5299 / 1000-1299, 7 % less ellipse time)."""
    ellipse_mask_outlines: tuple = ("colour",)
    """Mask outlines ("Otsu", "colour") an ellipse is fitted to as a candidate (the Otsu one never changed
    the ellipse errors on seeds 5000-5299 / 1000-1299)."""
    ellipse_overhang_frac: float = 0.03
    """An ellipse may overhang the box by this fraction of the box's shorter side at no cost: a
    detector's box of a pale dish on a pale table ends a few pixels inside its faint outer rim (the
    ellipse's own outer concentric search looks on the weak Canny map of the whole crop for the same
    reason). With the default detector's boxes, held out (seeds 3000, 9000, 11000), ellipse px
    median / p95 0.515 / 6.92 -> 0.461 / 5.45 together; truth boxes 0.413 / 4.27 -> 0.404 / 4.25.
    Chosen on seeds 5000 + 1000 (detector boxes p95 7.59 -> 6.51 / 3.67 / 3.43 at 0.03 alone, 0.03
    and 0.05 with the search; truth boxes 1.99 -> 1.81 / 1.92 for the last two). Those were plain-NMS
    boxes; with box voting (`edgegrasp.runtime.nms.BOX_VOTE_IOU`) 0 / 0.02 / 0.03 / 0.05 give
    0.475 / 3.68, 0.385 / 5.83, 0.373 / 4.21 and 0.382 / 4.07 on 5000 + 1000 (not monotonic), and
    held out 0 / 0.03: 0.571 / 6.25 and 0.470 / 5.70, so 0.03 stays."""
    ellipse_refine_band_px: float = 3.0
    """Refit the ellipse to the Canny pixels within this distance of the first fit."""
    ellipse_axis: str = "any"
    """Which axis ends are grasp candidates: "any" (all four, as CONTRACTS and the synthetic truth
    define them), "major" or "minor"."""

    # ---- shared fallbacks -----------------------------------------------
    use_fallbacks: bool = True
    """Score alternative candidates beside the paper's (Otsu outline, edge chains...); when one wins,
    `reason` notes it. False: the paper's candidate only."""
    min_fill_frac: float = 0.15
    """A contour covering less than this fraction of the box is not the dish."""

    # ---- depth -----------------------------------------------------------
    depth_window_px: int = 7
    """Side of the square window around the grasp point whose median is the depth."""
    depth_min_valid: int = 3
    """Fewer valid (non-zero, finite) pixels than this in the window -> no depth."""
    depth_outlier_mad_k: float = 3.0
    """Pixels farther than k * 1.4826 * MAD (at least depth_outlier_min_m) from the median are ignored."""
    depth_outlier_min_m: float = 0.004
    depth_mode: str = "surface"
    """How `extract_grasp` measures the grasp height. "surface" (default): the depth of the dish's top
    where the jaws close: for rim grasps the nearest surface in a window at the grasp point (the rim
    top, not the table beside it or the well inside it), for centre grasps (polygon, irregular) the
    nearest surface over the dish's outline (its rim plane; the centre pixel may be a well floor or,
    for chopsticks, the table). "median": `depth_at`'s robust median at the grasp pixel."""
    depth_near_percentile: float = 10.0
    """"surface" mode: anchor percentile of the valid depths (low = near; not 0, to skip stray near pixels)."""
    depth_near_tol_m: float = 0.004
    """"surface" mode: depths closer than this to the anchor form the top surface (their median is the result)."""
    depth_stride_px: int = 3000
    """"surface" mode, centre grasps: outlines whose bounding box has more pixels than this are sampled on
    every second pixel in both directions (speed; 0 = always)."""
    rim_depth_window_px: int = 9
    """"surface" mode, rim grasps: side of the window."""
    rim_depth_inset_px: float = 2.0
    """Rim grasps: the depth window's centre is moved this far from the grasp point towards the dish centre."""

    def __post_init__(self) -> None:
        for k in ("irregular_refiner_symmetries", "irregular_refiner_point_symmetries"):
            if getattr(self, k) not in (1, 2, 4, 8):
                raise ValueError(f"GraspParams.{k}: expected 1, 2, 4 or 8, got {getattr(self, k)!r}")
        if self.irregular_stick_mirrors not in (1, 2, 4):
            raise ValueError(f"GraspParams.irregular_stick_mirrors: expected 1, 2 or 4, got {self.irregular_stick_mirrors!r}")

    def replace(self, **changes: Any) -> "GraspParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "GraspParams":
        """From JSON-like values: lists become tuples, integers may stand for floats; an unknown field or
        a value of the wrong type is a ValueError that names the field (a bad value would otherwise
        fail later, on some dish)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown GraspParams field(s): {', '.join(unknown)}")
        out = {}
        for k, v in d.items():
            want = type(getattr(cls, k))
            if want is tuple and isinstance(v, list):
                v = tuple(v)
            elif want is float and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if not isinstance(v, want) or (isinstance(v, bool) and want is not bool):
                raise ValueError(f"GraspParams.{k}: expected {want.__name__}, got {type(v).__name__} {v!r}")
            out[k] = v
        return cls(**out)

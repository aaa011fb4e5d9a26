"""Every OpenCV tuning parameter of grasp extraction, in one typed dataclass.

Lengths marked `_frac` are fractions of the detection box's shorter side, so
the same parameters work for small and large dishes; `_px` are pixels.
Defaults were tuned on the synthetic scenes of `edgegrasp.synth` (see the
tuning note in `edgegrasp.grasp.extract`) and on the drawn images of
tests/grasp/.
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
    """A box edge within this many pixels of the image border counts as touching it."""
    min_box_px: float = 8.0
    """Boxes with a side shorter than this fail ("box too small")."""

    # ---- edges -----------------------------------------------------------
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
    blur_sigma: float = 1.2
    """Sigma of the Gaussian blur applied before thresholding / after Canny for Hough circles."""

    # ---- circle ----------------------------------------------------------
    circle_dp: float = 1.0
    circle_param1: float = 100.0
    """HoughCircles' internal Canny high threshold (it runs on the blurred Canny map, so edges are strong)."""
    circle_param2: float = 12.0
    """HoughCircles' accumulator threshold (lower finds more, weaker circles)."""
    circle_r_min_frac: float = 0.35
    circle_r_max_frac: float = 0.62
    """Plausible radius range (fraction of the box's shorter side; a whole dish has r ~ 0.5)."""
    circle_center_tol_frac: float = 0.2
    """Reject circles whose centre lies farther than this from the box centre."""
    circle_refine_band_px: float = 3.0
    """Least-squares refinement uses the Canny pixels within this distance of the Hough circle."""
    circle_refine_iters: int = 2

    # ---- lines (square, irregular) ---------------------------------------
    hough_rho: float = 1.0
    hough_theta_deg: float = 0.5
    hough_threshold: int = 15
    hough_min_line_frac: float = 0.15
    """Minimum segment length for squares (fraction of the box's shorter side)."""
    hough_max_gap_px: float = 4.0
    square_angle_tol_deg: float = 5.0
    """Line pairs crossing at 90 +- this many degrees give corners (the paper's 85..95)."""
    square_corner_reach_frac: float = 0.25
    """An intersection must lie within this distance of both segments (fraction of the box's shorter side)."""
    square_refine: bool = True
    """Refine each side of the rectangle by a line fit to the Canny pixels near it."""
    square_refine_band_px: float = 3.0
    irregular_min_line_px: float = 4.0
    """Minimum segment length for irregular outlines (short: curves break into short segments)."""
    irregular_threshold: int = 6

    # ---- polygon ---------------------------------------------------------
    polygon_open_px: int = 3
    """Morphological opening (kernel size) after Otsu, cutting thin bridges to the background."""

    # ---- ellipse ---------------------------------------------------------
    ellipse_close_px: int = 5
    """Morphological closing kernel joining the Canny outline before the largest contour is taken."""
    ellipse_refine_band_px: float = 3.0
    """Refit the ellipse to the Canny pixels within this distance of the first fit."""
    ellipse_axis: str = "major"
    """Which axis ends are grasp candidates: "major" (the paper's intent), "minor" or "any"."""

    # ---- shared fallbacks -----------------------------------------------
    use_fallbacks: bool = True
    """When the paper's primary path finds nothing, fall back to the contour of an Otsu mask (noted in `reason`)."""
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
    rim_depth_inset_px: float = 3.0
    """For rim grasps (circle, square, ellipse) the depth window is moved this far towards the dish
    centre so that it lies on the rim rather than straddling rim and table."""

    def replace(self, **changes: Any) -> "GraspParams":
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "GraspParams":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown GraspParams field(s): {', '.join(unknown)}")
        return cls(**d)

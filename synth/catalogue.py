"""The 20 synthetic dish classes (in the spirit of the YOLO-GS paper's Dish-20 set).

One typed `DishSpec` per class, in class-id order. Sizes are physical (metres);
the camera looks down from 0.5..0.8 m, so the apparent size of one class
varies by about 1.6x between scenes. Classes of one shape type are therefore
kept apart by more than size alone: rim proportions (`well_frac`), depth
(plates vs bowls, seen as inner-wall shading), aspect ratio, corner count,
contents (tea, sauce) and material (glass, wood), and partly by colour.

Field meanings:
    size_m        range of the outer length along the major axis (diameter for
                  circles, side for squares, corner-to-corner for polygons).
    aspect        range of minor/major outer size (1 for circles and squares).
    height_m      rim height above the table (or the surface the dish rests on).
    well_frac     inner well outline as a fraction of the outer outline
                  (1 - well_frac = relative width of the rim band); 0 = no well.
    floor_frac    well floor height as a fraction of the rim height.
    foot_frac     foot (base) outline as a fraction of the rim outline; the
                  outer wall seen in perspective spans rim to foot.
    colours       typical glaze colours (RGB 0..255); one is picked and jittered.
    patterns      decorations that may be drawn (see render.py).
    sides         corner count for polygons (0 otherwise).
    gloss         specular strength 0..1.
    contents      optional liquid drawn in the well ("tea", "sauce") or "".
    material      "ceramic", "glass" or "wood".
"""

from __future__ import annotations

from dataclasses import dataclass

from edgegrasp.results import ShapeType


@dataclass(frozen=True)
class DishSpec:
    name: str
    shape: ShapeType
    size_m: tuple[float, float]
    aspect: tuple[float, float]
    height_m: tuple[float, float]
    well_frac: float
    floor_frac: float
    foot_frac: float
    colours: tuple[tuple[int, int, int], ...]
    patterns: tuple[str, ...] = ("plain",)
    sides: int = 0
    gloss: float = 0.6
    contents: str = ""
    material: str = "ceramic"
    layer: int = 1  # drawing / stacking order: 0 large flat dishes, 1 bowls, 2 cups, 3 utensils

    @property
    def deep(self) -> bool:
        """Bowls and cups: tall enough that the inner wall and outer wall show."""
        return self.height_m[0] >= 0.035


C, E, S, P, I = ShapeType.CIRCLE, ShapeType.ELLIPSE, ShapeType.SQUARE, ShapeType.POLYGON, ShapeType.IRREGULAR

WHITE = (238, 236, 230)
CREAM = (236, 226, 200)
IVORY = (245, 240, 225)

CATALOGUE: tuple[DishSpec, ...] = (
    # --- circle -------------------------------------------------------------
    DishSpec("round-plate", C, (0.25, 0.29), (1, 1), (0.020, 0.028), 0.60, 0.45, 0.55,
             (WHITE, CREAM, IVORY, (200, 215, 230)), ("plain", "band", "band2", "speckle"), layer=0),
    DishSpec("small-plate", C, (0.14, 0.17), (1, 1), (0.015, 0.020), 0.82, 0.50, 0.60,
             ((170, 200, 185), (150, 180, 215), WHITE, (225, 205, 160)), ("plain", "edge", "speckle"), layer=0),
    DishSpec("rice-bowl", C, (0.11, 0.13), (1, 1), (0.055, 0.065), 0.92, 0.15, 0.45,
             (WHITE, IVORY, (215, 225, 240)), ("band", "dots", "plain"), layer=1),
    DishSpec("soup-bowl", C, (0.17, 0.20), (1, 1), (0.070, 0.085), 0.80, 0.12, 0.45,
             ((110, 70, 45), (40, 38, 36), (160, 40, 35), (90, 110, 95)), ("plain", "speckle", "band"), layer=1),
    DishSpec("tea-cup", C, (0.070, 0.085), (1, 1), (0.060, 0.075), 0.88, 0.20, 0.60,
             ((120, 160, 120), (235, 235, 228), (70, 50, 40)), ("plain", "speckle"), contents="tea", layer=2),
    DishSpec("wine-cup", C, (0.050, 0.060), (1, 1), (0.070, 0.090), 0.90, 0.10, 0.80,
             ((215, 230, 235),), ("plain",), gloss=1.0, material="glass", layer=2),
    # --- ellipse ------------------------------------------------------------
    DishSpec("oval-plate", E, (0.30, 0.35), (0.62, 0.72), (0.020, 0.028), 0.72, 0.40, 0.60,
             (WHITE, CREAM, (190, 210, 230)), ("plain", "band", "speckle"), layer=0),
    DishSpec("oval-bowl", E, (0.19, 0.23), (0.72, 0.80), (0.055, 0.070), 0.90, 0.15, 0.50,
             ((200, 120, 60), (80, 120, 160), (230, 228, 220)), ("plain", "band", "speckle"), layer=1),
    DishSpec("sauce-boat", E, (0.14, 0.17), (0.45, 0.55), (0.050, 0.065), 0.86, 0.25, 0.55,
             (IVORY, (200, 200, 205)), ("plain",), contents="sauce", layer=1),
    # --- square -------------------------------------------------------------
    DishSpec("square-plate", S, (0.21, 0.25), (1, 1), (0.018, 0.025), 0.70, 0.40, 0.70,
             (WHITE, (35, 35, 38), (205, 195, 180)), ("plain", "edge", "speckle"), layer=0),
    DishSpec("square-bowl", S, (0.12, 0.15), (1, 1), (0.050, 0.065), 0.84, 0.15, 0.55,
             ((235, 233, 225), (170, 60, 45), (60, 90, 120)), ("plain", "band"), layer=1),
    DishSpec("towel-dish", S, (0.20, 0.23), (0.38, 0.46), (0.012, 0.016), 0.86, 0.50, 0.90,
             ((150, 105, 65), (40, 40, 42), (225, 225, 220)), ("plain", "grain"), layer=0),
    # --- polygon ------------------------------------------------------------
    DishSpec("hexagon-plate", P, (0.23, 0.27), (1, 1), (0.018, 0.025), 0.70, 0.40, 0.65,
             (WHITE, (120, 165, 200), (230, 215, 170)), ("plain", "band", "speckle"), sides=6, layer=0),
    DishSpec("octagon-plate", P, (0.20, 0.24), (1, 1), (0.018, 0.025), 0.78, 0.40, 0.65,
             (IVORY, (200, 80, 60), (90, 140, 110)), ("plain", "edge", "speckle"), sides=8, layer=0),
    DishSpec("hexagon-bowl", P, (0.12, 0.15), (1, 1), (0.050, 0.065), 0.86, 0.15, 0.55,
             ((230, 230, 225), (50, 80, 140), (130, 90, 60)), ("plain", "band"), sides=6, layer=1),
    # --- irregular ----------------------------------------------------------
    DishSpec("leaf-dish", I, (0.22, 0.27), (0.42, 0.52), (0.018, 0.024), 0.82, 0.45, 0.80,
             ((110, 160, 80), (80, 130, 90), (190, 175, 90)), ("veins",), layer=0),
    DishSpec("fish-dish", I, (0.26, 0.31), (0.36, 0.44), (0.020, 0.026), 0.82, 0.45, 0.80,
             ((235, 235, 230), (90, 150, 200), (220, 180, 120)), ("scales",), layer=0),
    DishSpec("chopsticks", I, (0.22, 0.25), (0.06, 0.09), (0.006, 0.008), 0.0, 1.0, 1.0,
             ((150, 100, 55), (30, 28, 28), (170, 40, 35), (215, 190, 140)), ("plain",), gloss=0.3,
             material="wood", layer=3),
    DishSpec("chopstick-rest", I, (0.050, 0.065), (0.32, 0.42), (0.010, 0.014), 0.0, 1.0, 1.0,
             ((235, 235, 230), (110, 170, 200), (200, 120, 150)), ("plain",), layer=3),
    DishSpec("spoon", I, (0.125, 0.145), (0.30, 0.36), (0.025, 0.035), 0.60, 0.30, 0.80,
             (WHITE, (220, 225, 235), (235, 220, 190)), ("plain", "edge"), layer=3),
)

NAMES: tuple[str, ...] = tuple(d.name for d in CATALOGUE)
SHAPES: tuple[ShapeType, ...] = tuple(d.shape for d in CATALOGUE)
BY_NAME: dict[str, DishSpec] = {d.name: d for d in CATALOGUE}


def class_id(name: str) -> int:
    try:
        return NAMES.index(name)
    except ValueError:
        raise KeyError(f"unknown synthetic class {name!r}; known: {', '.join(NAMES)}") from None


__all__ = ["DishSpec", "CATALOGUE", "NAMES", "SHAPES", "BY_NAME", "class_id"]

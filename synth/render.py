"""Render one top-down tabletop scene of dishes with exact per-object truth.

Geometry first: every dish is a 3-D object (outline in its own frame, rim
height above the surface it rests on) placed on the table plane Z = table_z
under a pinhole camera looking straight down. The rim outline lies on the
plane Z_rim = table_z - base - height, so its projection is exact (a
similarity map); the image outline that is drawn is the outline the truth is
computed from. Deep dishes also show their outer wall in perspective: the
convex hull of the rim and the foot projections (the foot lies on Z = table_z
- base). Pixels are drawn by filling polygons on 4x supersampled crops and
area-averaging (anti-aliased coverage), composited back to front.

Bounding boxes are pixel-edge boxes of the visible pixels (a pixel counts when
the dish covers >= 50 % of it and no later dish does): x1 = first column,
x2 = last column + 1, the same numbers as COCO's [x, y, w, h] and the YOLO
rows. grasp_uv, center_uv and outline use the CONTRACTS image convention
(origin at the top-left pixel's centre). fully_visible is False when any part
of the dish's silhouette lies outside the image; occluded_fraction is the
share of the dish's in-image silhouette that later (higher) dishes hide.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Sequence

import cv2
import numpy as np

from edgegrasp.results import ShapeType
from edgegrasp.synth import geometry as geo
from edgegrasp.synth.camera import Camera
from edgegrasp.synth.catalogue import BY_NAME, CATALOGUE, NAMES, DishSpec
from edgegrasp.synth.depth import stereo_depth
from edgegrasp.synth.textures import hsv_jitter, smooth_noise, table_texture

SS = 4  # supersampling factor for coverage
SHIFT = 4  # fixed-point bits for cv2 polygon coordinates
CAMERA_HEIGHT_M = (0.5, 0.8)
MAX_OBJECTS = 8


@dataclass
class ObjectTruth:
    class_id: int
    name: str
    shape: str
    bbox: list[float]
    fully_visible: bool
    occluded_fraction: float
    grasp_uv: list[float]
    grasp_candidates_uv: list[list[float]]
    grasp_xyz: list[float]
    yaw_deg: float
    yaw_symmetry_deg: float
    center_uv: list[float]
    outline: list[list[float]]
    height_m: float = 0.0  # rim height above the table (base + own height)
    visible_px: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Scene:
    image: np.ndarray  # H x W x 3 RGB uint8
    depth_mm: np.ndarray  # H x W uint16, 0 = hole
    camera: Camera
    objects: list[ObjectTruth]
    table_z: float
    meta: dict = field(default_factory=dict)
    depth_true_m: np.ndarray | None = None  # exact Z (float32), for tests and benchmarks
    instance_map: np.ndarray | None = None  # H x W int16, -1 = table, k = objects[k]

    def truth_dict(self, image_name: str = "") -> dict:
        return {"image": image_name, "camera": self.camera.to_dict(), "table_z_m": round(self.table_z, 5),
                "objects": [o.to_dict() for o in self.objects]}


# ----------------------------------------------------------------------------- drawing helpers

def _fix(pts: np.ndarray, ox: float, oy: float, scale: int) -> np.ndarray:
    """Image-space points -> fixed-point int32 coordinates on a crop scaled by `scale`."""
    p = (np.asarray(pts, np.float64) - (ox, oy) + 0.5) * scale - 0.5
    return np.round(p * (1 << SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def coverage(polys: Sequence[np.ndarray], box: tuple[int, int, int, int], ss: int = SS) -> np.ndarray:
    """Fraction (0..1) of each pixel of crop box (x0, y0, x1, y1) covered by the union of polys.

    ss x ss samples per pixel (3 x 3 on crops over 160 px: the edge is still placed within 0.2 px)."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    if ss > 3 and w * h > 160 * 160:
        ss = 3
    hi = np.zeros((h * ss, w * ss), np.uint8)
    for p in polys:  # one call per polygon: fillPoly would XOR overlapping polygons
        cv2.fillPoly(hi, [_fix(p, x0, y0, ss)], 255, cv2.LINE_8, SHIFT)
    if ss == 1:
        return hi.astype(np.float32) / 255.0
    return cv2.resize(hi, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def stroke(shape: tuple[int, int], polys: Sequence[np.ndarray], box_origin: tuple[int, int], thickness: float,
           closed: bool = True) -> np.ndarray:
    """Anti-aliased polyline mask (0..1) on a crop."""
    m = np.zeros(shape, np.uint8)
    ox, oy = box_origin
    cv2.polylines(m, [_fix(p, ox, oy, 1) for p in polys], closed, 255, max(1, int(round(thickness))),
                  cv2.LINE_AA, SHIFT)
    return m.astype(np.float32) / 255.0


def blend(dst: np.ndarray, colour: np.ndarray, alpha: np.ndarray) -> None:
    """dst = dst * (1 - a) + colour * a, in place. colour: [3] or [h, w, 3]."""
    t = colour - dst
    t *= alpha[..., None]
    dst += t


def poly_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


# ----------------------------------------------------------------------------- the dish instance

@dataclass
class _Dish:
    spec: DishSpec
    cid: int
    size: float
    aspect: float
    h: float
    yaw: float
    local_parts: list[np.ndarray]
    local_well: np.ndarray | None
    rc: float = 0.0  # corner rounding (squares)
    X: float = 0.0
    Y: float = 0.0
    base: float = 0.0
    # image-space geometry (set by place())
    parts: list[np.ndarray] = field(default_factory=list)
    well: np.ndarray | None = None
    wall: np.ndarray | None = None
    z_rim: float = 0.0
    c_img: np.ndarray | None = None
    s: float = 1.0

    @property
    def silhouette(self) -> list[np.ndarray]:
        return self.parts + ([self.wall] if self.wall is not None else [])

    def place(self, cam: Camera, table_z: float, X: float, Y: float, base: float) -> None:
        self.X, self.Y, self.base = X, Y, base
        self.z_rim = table_z - base - self.h
        R = geo.rot(self.yaw)

        def img(p: np.ndarray, z: float, scale: float = 1.0) -> np.ndarray:
            return cam.plane_to_image((p * scale) @ R.T + (X, Y), z)

        self.parts = [img(p, self.z_rim) for p in self.local_parts]
        self.well = None if self.local_well is None else img(self.local_well, self.z_rim)
        self.c_img = cam.plane_to_image(np.array([X, Y]), self.z_rim)
        self.s = cam.fx / self.z_rim
        self.wall = None
        if self.spec.deep and self.spec.shape is not ShapeType.IRREGULAR:
            foot = img(self.local_parts[0], table_z - base, self.spec.foot_frac)
            both = np.concatenate([self.parts[0], foot]).astype(np.float32)
            self.wall = cv2.convexHull(both).reshape(-1, 2).astype(np.float64)

    def outline_img(self) -> np.ndarray:
        if len(self.parts) == 1:
            return self.parts[0]
        return cv2.convexHull(np.concatenate(self.parts).astype(np.float32)).reshape(-1, 2).astype(np.float64)

    def shape_params(self) -> dict:
        sh = self.spec.shape
        c = self.c_img
        if sh is ShapeType.CIRCLE:
            return {"c": c, "r": self.s * self.size / 2}
        if sh in (ShapeType.ELLIPSE, ShapeType.SQUARE):
            return {"c": c, "a": self.s * self.size / 2, "b": self.s * self.size * self.aspect / 2, "theta": self.yaw}
        if sh is ShapeType.POLYGON:
            return {"c": c, "r_corner": self.s * self.size / 2, "n": self.spec.sides, "theta": self.yaw}
        return {"outline": np.concatenate(self.parts)}


def make_dish(spec: DishSpec, rng: np.random.Generator, size: float | None = None, yaw: float | None = None) -> _Dish:
    size = float(rng.uniform(*spec.size_m)) if size is None else float(size)
    aspect = float(rng.uniform(*spec.aspect))
    h = float(rng.uniform(*spec.height_m))
    yaw = float(rng.uniform(-np.pi, np.pi)) if yaw is None else float(yaw)
    sh, wf = spec.shape, spec.well_frac
    well = None
    rc = 0.0
    if sh is ShapeType.CIRCLE:
        out = geo.circle_pts(size / 2)
    elif sh is ShapeType.ELLIPSE:
        out = geo.ellipse_pts(size / 2, aspect * size / 2)
    elif sh is ShapeType.SQUARE:
        rc = float(rng.uniform(0.04, 0.10 if not spec.deep else 0.25)) * size / 2
        out = geo.rounded_rect_pts(size / 2, aspect * size / 2, rc)
        a, b = size / 2, aspect * size / 2
        band = (1 - wf) * min(a, b)
        well = geo.rounded_rect_pts(a - band, b - band, max(rc - band, 0.15 * (b - band)))
    elif sh is ShapeType.POLYGON:
        out = geo.regular_polygon_pts(spec.sides, size / 2)
    elif spec.name == "leaf-dish":
        out = geo.leaf_pts(size, aspect * size)
    elif spec.name == "fish-dish":
        out = geo.fish_pts(size, aspect * size)
    elif spec.name == "chopsticks":
        parts = geo.chopstick_pair(size, aspect * size, rng)
        return _Dish(spec, NAMES.index(spec.name), size, aspect, h, yaw, parts, None)
    elif spec.name == "chopstick-rest":
        out = geo.chopstick_rest_pts(size, aspect * size)
    elif spec.name == "spoon":
        out, well = geo.spoon_pts(size, aspect * size)
    else:
        raise ValueError(f"no outline for {spec.name}")
    if well is None and wf > 0:
        well = out * wf
    return _Dish(spec, NAMES.index(spec.name), size, aspect, h, yaw, [out], well, rc)


# ----------------------------------------------------------------------------- scene sampling

def _rng(seed: Any) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    return np.random.default_rng(np.random.SeedSequence(int(seed)))


def _mask(polys: Sequence[np.ndarray], hw: tuple[int, int]) -> np.ndarray:
    m = np.zeros(hw, np.uint8)
    for p in polys:
        cv2.fillPoly(m, [_fix(p, 0, 0, 1)], 1, cv2.LINE_8, SHIFT)
    return m.astype(bool)


def _place_all(dishes: list[_Dish], requests: list[dict], cam: Camera, table_z: float,
               rng: np.random.Generator, p_border: float) -> list[_Dish]:
    H, W = cam.height, cam.width
    idmap = np.full((H, W), -1, np.int16)
    hmap = np.zeros((H, W), np.float32)
    placed: list[_Dish] = []
    own: list[int] = []  # in-image silhouette pixels of each placed dish
    for d, req in zip(dishes, requests):
        tries = 1 if "uv" in req else 40
        for _ in range(tries):
            r_px = cam.fx * d.size / 2 / (table_z - d.h)
            if "uv" in req:
                u, v = req["uv"]
            elif rng.random() < p_border:  # near a border: likely cut off
                side = rng.integers(4)
                t = rng.uniform(0, W if side < 2 else H)
                off = rng.uniform(-0.45, 0.6) * r_px
                u, v = [(off, t), (W - 1 - off, t), (t, off), (t, H - 1 - off)][side]
            else:
                m_in = min(1.05 * r_px, W / 2 - 1)
                u, v = rng.uniform(m_in, W - 1 - m_in), rng.uniform(m_in, H - 1 - m_in)
            base = float(req.get("base", 0.0))
            X, Y = (u - cam.cx) * (table_z - d.h) / cam.fx, (v - cam.cy) * (table_z - d.h) / cam.fy
            d.place(cam, table_z, X, Y, base)
            m = _mask(d.silhouette, (H, W))
            if "base" not in req and m.any():
                base = float(hmap[m].max())
                if base > 0.0:
                    if base > 0.045 and d.spec.layer < 3:
                        continue  # would rest on a bowl's rim: not plausible for a dish
                    Zr = table_z - base - d.h
                    X, Y = (u - cam.cx) * Zr / cam.fx, (v - cam.cy) * Zr / cam.fy
                    d.place(cam, table_z, X, Y, base)
                    m = _mask(d.silhouette, (H, W))
            n_in = int(m.sum())
            full = sum(poly_area(p) for p in d.parts) if d.wall is None else poly_area(d.wall)
            if "uv" not in req:
                if n_in < 120 or n_in < 0.35 * full:
                    continue
                ok = True
                for j, pj in enumerate(placed):
                    vis_after = int(((idmap == j) & ~m).sum())
                    if vis_after < 0.45 * own[j] or vis_after < 80:
                        ok = False
                        break
                if not ok:
                    continue
            idmap[m] = len(placed)
            hmap[m] = np.maximum(hmap[m], d.base + d.h)
            placed.append(d)
            own.append(n_in)
            break
    return placed


# ----------------------------------------------------------------------------- the renderer

def _light(rng: np.random.Generator, clean: bool) -> dict:
    az = float(rng.uniform(-np.pi, np.pi))
    return {
        "dir": np.array([math.cos(az), math.sin(az)]),  # towards the light, image plane
        "tan_zenith": 0.0 if clean else float(rng.uniform(0.15, 0.9)),
        "shadow": 0.0 if clean else float(rng.uniform(0.25, 0.6)),
        "shade": 0.0 if clean else float(rng.uniform(0.05, 0.18)),
    }


PATTERN_COLOURS = ((40, 70, 150), (185, 145, 60), (160, 40, 40), (30, 30, 30), (60, 120, 90))


def _draw_dish(img: np.ndarray, zmap: np.ndarray, spec_map: np.ndarray, hole_map: np.ndarray, d: _Dish,
               light: dict, table_z: float, rng: np.random.Generator, clean: bool
               ) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Composite one dish onto img / zmap; returns its coverage (float32) on its crop box, and the box."""
    H, W = zmap.shape
    spec = d.spec
    sil = d.silhouette
    allp = np.concatenate(sil)
    height_px = (d.base + d.h) * d.s
    shadow_off = -light["dir"] * height_px * light["tan_zenith"]
    pad = int(abs(shadow_off).max() + 4 + 2 * (1 + 0.3 * height_px))
    x0, y0 = (np.floor(allp.min(0)) - pad).astype(int)
    x1, y1 = (np.ceil(allp.max(0)) + pad + 1).astype(int)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), np.float32), (0, 0, 0, 0)
    box = (x0, y0, x1, y1)
    crop = img[y0:y1, x0:x1]
    ch, cw = y1 - y0, x1 - x0
    uu = np.arange(x0, x1, dtype=np.float32)[None, :]
    vv = np.arange(y0, y1, dtype=np.float32)[:, None]
    c = d.c_img
    R_px = max(d.s * d.size / 2, 1.0)
    L = light["dir"]
    lin = ((uu - c[0]) * L[0] + (vv - c[1]) * L[1]) / R_px  # -1..1 across the dish, + towards the light

    # 1. drop shadow (and contact shadow)
    if light["shadow"] > 0:
        sh = coverage([p + shadow_off for p in sil], box, 1)
        sig = 1.0 + 0.35 * height_px * light["tan_zenith"] + 0.02 * R_px
        sh = cv2.GaussianBlur(sh, (0, 0), sig)
        contact = cv2.GaussianBlur(coverage(sil, box, 1), (0, 0), 1.5)
        crop *= (1 - light["shadow"] * np.maximum(sh, 0.6 * contact))[..., None]

    glaze = hsv_jitter(spec.colours[rng.integers(len(spec.colours))], rng)
    shade = light["shade"]
    glass = spec.material == "glass"
    wood = spec.material == "wood"
    cov_top = coverage(d.parts, box)
    cov_sil = coverage(sil, box) if d.wall is not None else cov_top
    z_rim = d.z_rim
    z_base = table_z - d.base

    # one colour layer for the whole dish: wall, top face, well, decorations; composited once
    layer = np.broadcast_to(glaze, (ch, cw, 3)).copy()
    layer *= (1 + shade * np.clip(lin, -1.5, 1.5))[..., None]
    if d.wall is not None:  # outer wall (deep dishes, seen in perspective): darker
        wall_col = glaze * (0.72 + 0.5 * shade * np.clip(lin, -1.5, 1.5))[..., None]
        blend(layer, wall_col, np.clip(cov_sil - cov_top, 0, 1))
    pats = spec.patterns
    pattern = str(rng.choice(pats)) if not clean else pats[0]
    if wood:  # grain along the sticks
        ex = np.array([math.cos(d.yaw), math.sin(d.yaw)])
        along = (uu - c[0]) * ex[0] + (vv - c[1]) * ex[1]
        layer *= (1 + 0.08 * np.sin(along * rng.uniform(0.4, 1.2) + rng.uniform(0, 6)))[..., None]
    if pattern == "grain":
        ex = np.array([math.cos(d.yaw), math.sin(d.yaw)])
        across = -(uu - c[0]) * ex[1] + (vv - c[1]) * ex[0]
        layer *= (1 + 0.07 * np.sin(across * 1.3 + 2.0 * smooth_noise(rng, ch, cw, 3)))[..., None]

    zc = zmap[y0:y1, x0:x1]
    hard_sil = cov_sil >= 0.5
    zc[hard_sil] = z_rim + 0.5 * (z_base - z_rim) if d.wall is not None else z_rim
    zc[cov_top >= 0.5] = z_rim
    spec_c = spec_map[y0:y1, x0:x1]
    cov_w = None
    rho = None
    if d.well is not None:  # inner well
        cov_w = coverage([d.well], box)
        wm = (cov_w >= 0.5).astype(np.uint8)
        dist = cv2.distanceTransform(wm, cv2.DIST_L2, 3)
        rho = 1 - dist / max(float(dist.max()), 1.0)  # 0 centre .. 1 edge
        floor = spec.floor_frac * d.h
        p = 1.7 if spec.deep else 6.0
        hgt = floor + (d.h - floor) * rho ** p
        if spec.deep:
            ao = 1 - 0.45 * rho ** 2.5
            well_shade = ao * (1 - 1.6 * shade * np.clip(lin, -1.2, 1.2) * rho)
        else:
            well_shade = 1 - 0.8 * shade * np.clip(lin, -1.2, 1.2) * rho ** 4
        wcol = glaze * 0.93 * well_shade[..., None]
        if not glass:
            edge = stroke((ch, cw), [d.well], (x0, y0), 1.0)
            blend(wcol, glaze * (1.1 if spec.deep else 0.8), edge * 0.6)
        blend(layer, wcol, cov_w)
        wz = (d.z_rim + (d.h - hgt)).astype(np.float32)
        sel = wm.astype(bool)
        zc[sel] = wz[sel]
        if spec.contents:
            liq = {"tea": [(150, 95, 30), (160, 150, 60), (110, 60, 25)], "sauce": [(110, 60, 30), (170, 110, 40)]}
            lc = hsv_jitter(liq[spec.contents][rng.integers(len(liq[spec.contents]))], rng)
            lev = float(rng.uniform(0.6, 0.85))
            lpoly = c + (d.well - c) * (0.55 + 0.4 * lev)
            cov_l = coverage([lpoly], box)
            blend(layer, lc * (1 - 0.15 * rho[..., None]), cov_l * 0.92)
            zc[cov_l >= 0.5] = z_rim + d.h * (1 - lev)
        if glass:
            hole_map[y0:y1, x0:x1] |= sel & (rng.random((ch, cw)) < 0.7)
        elif not clean and not spec.contents and rng.random() < 0.3:  # leftovers: sauce smears, crumbs
            food = np.zeros((ch, cw), np.uint8)
            wr = max(2.0, 0.5 * spec.well_frac * R_px)
            for _ in range(int(rng.integers(1, 4))):
                pc = c + rng.uniform(-0.6, 0.6, 2) * wr
                ax = (max(1, int(rng.uniform(0.1, 0.35) * wr)), max(1, int(rng.uniform(0.05, 0.2) * wr)))
                cen = tuple(int(t) for t in _fix(pc[None], x0, y0, 1).reshape(2))
                cv2.ellipse(food, cen, (ax[0] << SHIFT, ax[1] << SHIFT), float(rng.uniform(0, 180)), 0, 360, 255, -1,
                            cv2.LINE_AA, SHIFT)
            fa = cv2.GaussianBlur(food.astype(np.float32) / 255, (0, 0), 1.0) * cov_w
            fc = hsv_jitter(((120, 60, 25), (150, 110, 50), (90, 40, 20), (200, 160, 90))[rng.integers(4)], rng)
            blend(layer, fc, fa * float(rng.uniform(0.4, 0.85)))
    if pattern == "speckle" and not clean:
        spk = rng.random((ch, cw)) < 0.015
        layer[spk] *= 0.55
    if pattern in ("band", "band2", "edge", "dots") and (d.well is not None or pattern == "edge"):
        pc = hsv_jitter(PATTERN_COLOURS[rng.integers(len(PATTERN_COLOURS))], rng)
        outer = d.parts[0]
        wf = spec.well_frac if spec.well_frac > 0 else 0.8
        if pattern == "edge":
            fracs = [0.985]
        elif pattern == "band2":
            fracs = [1 - (1 - wf) * 0.25, 1 - (1 - wf) * 0.7]
        else:
            fracs = [(1 + wf) / 2]
        th = max(1.0, min(0.035 * R_px, 0.25 * (1 - wf) * R_px))
        if pattern == "dots":
            m = np.zeros((ch, cw), np.uint8)
            ring = c + (outer - c) * (1 + wf) / 2
            step = max(1, len(ring) // 24)
            for p in ring[::step]:
                cv2.circle(m, tuple(int(t) for t in _fix(p[None], x0, y0, 1).reshape(2)),
                           max(1, int(0.3 * (1 - wf) * R_px)) << SHIFT, 255, -1, cv2.LINE_AA, SHIFT)
            pa = m.astype(np.float32) / 255
        else:
            pa = stroke((ch, cw), [c + (outer - c) * f for f in fracs], (x0, y0), th)
        blend(layer, pc, pa * 0.9)
    if spec.name == "leaf-dish":
        ex = np.array([math.cos(d.yaw), math.sin(d.yaw)])
        ey = np.array([-ex[1], ex[0]])
        Lp = d.s * d.size / 2
        Wp = d.s * d.size * d.aspect / 2
        lines = [np.array([c - ex * Lp * 0.85, c + ex * Lp * 0.8])]
        for t in np.linspace(-0.6, 0.5, 6):
            base_pt = c + ex * Lp * t
            for sg in (-1, 1):
                lines.append(np.array([base_pt, base_pt + ex * Lp * 0.22 + sg * ey * Wp * 0.6 * (1 - abs(t) * 0.6)]))
        va = stroke((ch, cw), lines, (x0, y0), max(1.0, 0.02 * Lp), closed=False)
        blend(layer, glaze * 0.6, va * 0.7)
    if spec.name == "fish-dish":
        ex = np.array([math.cos(d.yaw), math.sin(d.yaw)])
        ey = np.array([-ex[1], ex[0]])
        Lp = d.s * d.size
        Wp = d.s * d.size * d.aspect
        m = np.zeros((ch, cw), np.uint8)
        eye = c + ex * Lp * 0.33 + ey * Wp * 0.12
        cv2.circle(m, tuple(int(t) for t in _fix(eye[None], x0, y0, 1).reshape(2)),
                   max(1, int(0.035 * Lp)) << SHIFT, 255, -1, cv2.LINE_AA, SHIFT)
        arcs = []
        for i in np.linspace(-0.25, 0.2, 5):
            t = np.linspace(-1, 1, 9)
            arcs.append(np.stack([c + ex * Lp * (i + 0.05 * (1 - tt * tt)) + ey * Wp * 0.3 * tt for tt in t]))
        pa = np.maximum(m.astype(np.float32) / 255, stroke((ch, cw), arcs, (x0, y0), max(1.0, 0.012 * Lp), False))
        blend(layer, glaze * 0.45, pa * 0.8)
    # outer rim edge line (a glaze lip)
    if not clean and not wood and not glass:
        edge = stroke((ch, cw), d.parts, (x0, y0), 1.0)
        blend(layer, glaze * 0.7, edge * 0.35)
    if glass:
        a_l = np.clip(cov_sil * 0.22, 0, 1)
        blend(crop, layer, a_l)
        rim = stroke((ch, cw), [d.parts[0]] + ([d.well] if d.well is not None else []), (x0, y0),
                     max(1.0, 0.05 * R_px))
        blend(crop, np.array([0.95, 0.97, 0.98], np.float32), rim * 0.8 * cov_sil)
    else:
        blend(crop, layer, cov_sil)

    # 5. specular highlights
    if not clean:
        g = spec.gloss * rng.uniform(0.5, 1.0)
        spots = [(c + L * R_px * 0.7 * (1 + spec.well_frac) / 2, 0.10 * R_px, cov_top - (cov_w if cov_w is not None else 0))]
        if cov_w is not None:
            spots.append((c - L * R_px * (0.55 if spec.deep else 0.3), (0.10 if spec.deep else 0.12) * R_px, cov_w))
        hl = np.zeros((ch, cw), np.float32)
        for (pu, pv), sig, mask in spots:
            blob = np.exp(-((uu - pu) ** 2 + (vv - pv) ** 2) / (2 * max(sig, 1.0) ** 2))
            hl = np.maximum(hl, blob * np.clip(mask, 0, 1))
        hl *= g
        crop += hl[..., None] * np.float32(0.9)
        spec_c[:] = np.maximum(spec_c, hl * cov_sil)

    return cov_sil, box


def _crumbs(img: np.ndarray, rng: np.random.Generator, n: int) -> None:
    H, W = img.shape[:2]
    m = np.zeros((H, W), np.uint8)
    cols = ((235, 232, 220), (150, 100, 50), (90, 60, 30), (200, 170, 110))
    col = hsv_jitter(cols[rng.integers(len(cols))], rng)
    cx, cy = rng.uniform(0, W), rng.uniform(0, H)
    spread = rng.uniform(15, 120)
    for _ in range(n):
        p = np.array([cx, cy]) + rng.normal(0, spread, 2)
        ax = (max(1, int(rng.uniform(0.5, 2.5) * 16)), max(1, int(rng.uniform(0.5, 1.2) * 16)))
        cv2.ellipse(m, (int(p[0] * 16), int(p[1] * 16)), ax, float(rng.uniform(0, 180)), 0, 360, 255, -1,
                    cv2.LINE_AA, SHIFT)
    blend(img, col, m.astype(np.float32) / 255 * 0.9)


def render_scene(seed: Any = 0, imgsz: int = 416, *, n_objects: int | None = None,
                 objects: Sequence[str | dict] | None = None, table: str | None = None,
                 camera_height: float | None = None, clean: bool = False, p_border: float = 0.15) -> Scene:
    """Render one scene. Deterministic for `seed` (int, SeedSequence or Generator).

    objects: optional list of class names or dicts {"name", "uv": (u, v) image position of the rim
    centre, "yaw_deg", "size_m", "base"} to place instead of random ones (given positions are used as
    is, without overlap checks). clean: no shadows, shading, patterns, highlights, blur, sensor noise
    or depth noise/holes (for tests). table: "plain" | "wood" | "cloth" | "gingham" | "stone".
    """
    rng = _rng(seed)
    cam = Camera.from_fov(imgsz)
    H, W = cam.height, cam.width
    table_z = float(rng.uniform(*CAMERA_HEIGHT_M)) if camera_height is None else float(camera_height)
    img, table_kind = table_texture(rng, H, W, table)
    if clean and table in (None, "plain"):  # a uniform dark green unlike every glaze, for pixel tests
        img = np.broadcast_to(np.array([0.12, 0.30, 0.16], np.float32), img.shape).copy()
    light = _light(rng, clean)
    if not clean and rng.random() < 0.3:  # unlabelled clutter on the table: crumbs, rice grains
        _crumbs(img, rng, int(rng.integers(3, 40)))

    if objects is None:
        n = int(rng.integers(1, MAX_OBJECTS + 1)) if n_objects is None else int(n_objects)
        reqs: list[dict] = [{"name": NAMES[int(rng.integers(len(NAMES)))]} for _ in range(n)]
    else:
        reqs = [{"name": o} if isinstance(o, str) else dict(o) for o in objects]
    dishes = []
    for r in reqs:
        spec = BY_NAME[r["name"]]
        yaw = math.radians(r["yaw_deg"]) if "yaw_deg" in r else None
        dishes.append(make_dish(spec, rng, r.get("size_m"), yaw))
    order = sorted(range(len(dishes)), key=lambda i: (dishes[i].spec.layer, -dishes[i].size)) if objects is None \
        else list(range(len(dishes)))
    dishes = [dishes[i] for i in order]
    reqs = [reqs[i] for i in order]
    placed = _place_all(dishes, reqs, cam, table_z, rng, p_border)

    zmap = np.full((H, W), table_z, np.float32)
    spec_map = np.zeros((H, W), np.float32)
    hole_map = np.zeros((H, W), bool)
    idmap = np.full((H, W), -1, np.int16)
    covs = []
    for k, d in enumerate(placed):
        cov, (x0, y0, x1, y1) = _draw_dish(img, zmap, spec_map, hole_map, d, light, table_z, rng, clean)
        idmap[y0:y1, x0:x1][cov >= 0.5] = k
        covs.append((cov, (x0, y0, x1, y1)))

    # global lighting, optics and sensor
    if not clean:
        # smooth gain field (brightness, light gradient, vignetting) computed on a coarse grid
        gh, gw = max(H // 8, 2), max(W // 8, 2)
        vv = np.linspace(0, H, gh, dtype=np.float32)[:, None]
        uu = np.linspace(0, W, gw, dtype=np.float32)[None, :]
        bright = rng.uniform(0.6, 1.25)
        t = rng.uniform(-1, 1)
        tint = np.array([1 + 0.08 * t, 1.0, 1 - 0.10 * t], np.float32)
        gdir = rng.uniform(-np.pi, np.pi)
        grad = 1 + rng.uniform(0, 0.25) * ((uu - W / 2) * math.cos(gdir) + (vv - H / 2) * math.sin(gdir)) / W
        r2 = ((uu - W / 2) ** 2 + (vv - H / 2) ** 2) / (0.5 * (W * W + H * H) / 2)
        vign = 1 - rng.uniform(0, 0.3) * r2
        gain = cv2.resize((bright * grad * vign).astype(np.float32), (W, H), interpolation=cv2.INTER_LINEAR)
        img *= gain[..., None] * tint
        if rng.random() < 0.5:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.1))
        elif rng.random() < 0.15:
            k = int(rng.integers(3, 8))
            ker = np.zeros((k, k), np.float32)
            ker[k // 2, :] = 1.0 / k
            M = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), float(rng.uniform(0, 180)), 1.0)
            ker = cv2.warpAffine(ker, M, (k, k))
            img = cv2.filter2D(img, -1, ker / max(ker.sum(), 1e-6))
        a, b = rng.uniform(0, 0.0008), rng.uniform(2e-5, 3e-4)
        np.maximum(img, 0, out=img)
        sd = np.sqrt(img * np.float32(a) + np.float32(b))
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * sd
    np.maximum(img, 0, out=img)
    out = cv2.convertScaleAbs(img, alpha=255.0)  # round and saturate to uint8
    if not clean and rng.random() < 0.3:
        ok, enc = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(55, 96))])
        out = np.ascontiguousarray(cv2.imdecode(enc, cv2.IMREAD_COLOR)[..., ::-1])
    depth = stereo_depth(zmap, cam.fx, rng, specular=spec_map, holes=hole_map, clean=clean)

    truths = []
    remap = np.full(len(placed) + 1, -1, np.int16)  # instance ids -> index in `objects` (-1: table)
    for k, d in enumerate(placed):
        cov, (x0, y0, x1, y1) = covs[k]
        ys, xs = np.nonzero(idmap[y0:y1, x0:x1] == k)
        xs, ys = xs + x0, ys + y0
        own = int((cov >= 0.5).sum())
        if len(xs) == 0:
            continue
        remap[k] = len(truths)
        allp = np.concatenate(d.silhouette)
        fully = bool(allp[:, 0].min() >= -0.5 and allp[:, 1].min() >= -0.5 and
                     allp[:, 0].max() <= W - 0.5 and allp[:, 1].max() <= H - 0.5)
        gt = geo.grasp_truth(d.spec.shape, d.shape_params())
        xyz = cam.backproject(np.array(gt.uv), d.z_rim)
        outline = d.outline_img()
        truths.append(ObjectTruth(
            class_id=d.cid, name=d.spec.name, shape=d.spec.shape.value,
            bbox=[float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)],
            fully_visible=fully, occluded_fraction=round(1 - len(xs) / max(own, 1), 4),
            grasp_uv=[round(float(gt.uv[0]), 3), round(float(gt.uv[1]), 3)],
            grasp_candidates_uv=[[round(float(a), 3), round(float(b), 3)] for a, b in gt.candidates],
            grasp_xyz=[round(float(x), 5) for x in xyz],
            yaw_deg=round(gt.yaw_deg, 3), yaw_symmetry_deg=gt.sym_deg,
            center_uv=[round(float(d.c_img[0]), 3), round(float(d.c_img[1]), 3)],
            outline=[[round(float(a), 2), round(float(b), 2)] for a, b in outline],
            height_m=round(d.base + d.h, 5), visible_px=int(len(xs)),
        ))
    meta = {"table": table_kind, "table_z_m": table_z, "n_placed": len(placed)}
    idmap = remap[idmap]  # idmap == -1 indexes the last entry, which is -1
    return Scene(out, depth, cam, truths, table_z, meta, depth_true_m=zmap, instance_map=idmap)

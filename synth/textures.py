"""Procedural table textures and noise fields (float32 RGB in 0..1)."""

from __future__ import annotations

import cv2
import numpy as np


def smooth_noise(rng: np.random.Generator, h: int, w: int, cells: int | tuple[int, int],
                 channels: int = 1) -> np.ndarray:
    """Zero-mean, unit-ish std smooth noise: a grid of cells (rows, cols) upsampled bicubically."""
    cy, cx = (cells, cells) if np.isscalar(cells) else cells
    cy, cx = max(2, int(cy)), max(2, int(cx))
    g = rng.standard_normal((cy + 3, cx + 3, channels), dtype=np.float32)
    py, px = max(h // cy, 1), max(w // cx, 1)
    big = cv2.resize(g, (w + 3 * px, h + 3 * py), interpolation=cv2.INTER_CUBIC)
    out = big[py:py + h, px:px + w]
    return out.reshape(h, w, channels) if channels > 1 else out.reshape(h, w)


def hsv_jitter(rgb: tuple[int, int, int], rng: np.random.Generator, dh: float = 6, ds: float = 0.12,
               dv: float = 0.10) -> np.ndarray:
    """Jitter an RGB (0..255) colour in HSV; returns float32 RGB 0..1."""
    px = np.uint8([[list(rgb)]])
    hsv = cv2.cvtColor(px, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)[0, 0]
    hsv[0] = (hsv[0] + rng.uniform(-dh, dh) * 256 / 360) % 256
    hsv[1] = np.clip(hsv[1] * (1 + rng.uniform(-ds, ds)) + rng.uniform(-6, 6), 0, 255)
    hsv[2] = np.clip(hsv[2] * (1 + rng.uniform(-dv, dv)), 0, 255)
    out = cv2.cvtColor(np.uint8([[hsv]]), cv2.COLOR_HSV2RGB_FULL)[0, 0]
    return out.astype(np.float32) / 255.0


TABLE_KINDS = ("plain", "wood", "cloth", "gingham", "stone")

WOODS = ((150, 105, 70), (120, 80, 50), (190, 150, 105), (95, 65, 45), (205, 175, 135))
PLAINS = ((200, 200, 195), (90, 95, 100), (170, 160, 145), (60, 60, 62), (215, 210, 200), (140, 150, 140))
CLOTHS = ((180, 40, 40), (40, 70, 130), (220, 215, 205), (70, 110, 80), (200, 170, 110), (120, 120, 125))


def table_texture(rng: np.random.Generator, h: int, w: int, kind: str | None = None) -> tuple[np.ndarray, str]:
    kind = kind or str(rng.choice(TABLE_KINDS, p=[0.25, 0.35, 0.15, 0.1, 0.15]))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == "plain":
        base = hsv_jitter(PLAINS[rng.integers(len(PLAINS))], rng, 8, 0.3, 0.15)
        img = np.broadcast_to(base, (h, w, 3)).copy()
        img *= (1 + 0.03 * smooth_noise(rng, h, w, 4))[..., None]
    elif kind == "wood":
        base = hsv_jitter(WOODS[rng.integers(len(WOODS))], rng, 5, 0.15, 0.15)
        S = int(np.ceil(np.hypot(h, w))) + 4
        ys = np.arange(S, dtype=np.float32)[:, None]
        warp = rng.uniform(8, 30) * smooth_noise(rng, S, S, 2) + rng.uniform(1, 5) * smooth_noise(rng, S, S, 6)
        period = rng.uniform(7, 24)
        ring = np.sin((ys + warp) * np.float32(2 * np.pi / period))
        ring = np.sign(ring) * np.abs(ring) ** 0.5  # sharper late-wood lines
        streak = smooth_noise(rng, S, S, (S // 3, 5))  # fine streaks along the grain
        grain = 0.06 * ring + 0.06 * streak + 0.05 * smooth_noise(rng, S, S, 4)
        if rng.random() < 0.7:  # planks: own tone each, dark seams
            pw = rng.uniform(70, 170)
            plank = np.floor((ys + rng.uniform(0, pw)) / pw)
            tone = 0.08 * np.sin(plank * 12.9898 + rng.uniform(0, 6)).astype(np.float32)
            seam = (((ys + rng.uniform(0, pw)) % pw) < 1.6).astype(np.float32)
            grain = grain + tone - 0.35 * seam
        M = cv2.getRotationMatrix2D((S / 2, S / 2), float(rng.uniform(0, 180)), 1.0)
        grain = cv2.warpAffine(grain.astype(np.float32), M, (S, S), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
        oy, ox = (S - h) // 2, (S - w) // 2
        grain = grain[oy:oy + h, ox:ox + w]
        img = base[None, None, :] * (1 + grain[..., None])
    elif kind in ("cloth", "gingham"):
        base = hsv_jitter(CLOTHS[rng.integers(len(CLOTHS))], rng, 6, 0.2, 0.15)
        a = rng.uniform(-0.3, 0.3)
        u = xx * np.cos(a) + yy * np.sin(a)
        v = -xx * np.sin(a) + yy * np.cos(a)
        p = rng.uniform(2.2, 3.5)
        weave = 0.05 * np.sin(u * 2 * np.pi / p) * np.sin(v * 2 * np.pi / p)
        img = base[None, None, :] * (1 + weave[..., None] + 0.05 * smooth_noise(rng, h, w, 6)[..., None])
        if kind == "gingham":
            cell = rng.uniform(14, 40)
            su = ((u % cell) < cell / 2).astype(np.float32)
            sv = ((v % cell) < cell / 2).astype(np.float32)
            white = np.array([0.93, 0.93, 0.92], np.float32)
            mix = (0.5 * (su + sv))[..., None]
            img = img * (1 - mix) + white * mix * (1 + weave[..., None])
        # folds / wrinkles
        img *= (1 + 0.06 * smooth_noise(rng, h, w, 3))[..., None]
    else:  # stone / laminate speckle
        base = hsv_jitter(PLAINS[rng.integers(len(PLAINS))], rng, 10, 0.2, 0.2)
        spk = rng.standard_normal((h, w)).astype(np.float32)
        spk = cv2.GaussianBlur(spk, (0, 0), 0.8)
        img = base[None, None, :] * (1 + 0.08 * spk[..., None] + 0.03 * smooth_noise(rng, h, w, 8)[..., None])
    return np.clip(img, 0, 1).astype(np.float32), kind

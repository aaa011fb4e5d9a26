"""Procedural table textures and noise fields (float32 RGB in 0..1)."""

from __future__ import annotations

import cv2
import numpy as np


def smooth_noise(rng: np.random.Generator, h: int, w: int, cells: int, channels: int = 1) -> np.ndarray:
    """Zero-mean, unit-ish std smooth noise: a cells x cells grid upsampled bicubically."""
    cells = max(2, int(cells))
    g = rng.standard_normal((cells + 3, cells + 3, channels)).astype(np.float32)
    big = cv2.resize(g, (w + 2 * (w // cells), h + 2 * (h // cells)), interpolation=cv2.INTER_CUBIC)
    oy, ox = h // cells, w // cells
    out = big[oy:oy + h, ox:ox + w]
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
        a = rng.uniform(0, np.pi)
        along = xx * np.cos(a) + yy * np.sin(a)
        across = -xx * np.sin(a) + yy * np.cos(a)
        warp = 14 * smooth_noise(rng, h, w, 3) + 3 * smooth_noise(rng, h, w, 12)
        period = rng.uniform(5, 14)
        g = np.sin((across + warp + 0.02 * along) * 2 * np.pi / period)
        fine = smooth_noise(rng, h, w, 60)
        grain = 0.10 * g + 0.04 * fine + 0.05 * smooth_noise(rng, h, w, 5)
        img = base[None, None, :] * (1 + grain[..., None]) ** np.float32(1.3)
        # planks
        if rng.random() < 0.6:
            pw = rng.uniform(60, 160)
            seam = (np.abs(((across + rng.uniform(0, pw)) % pw)) < 1.5)
            img[seam] *= 0.55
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
        img = base[None, None, :] * (1 + 0.10 * spk[..., None] + 0.06 * smooth_noise(rng, h, w, 8)[..., None])
    return np.clip(img, 0, 1).astype(np.float32), kind

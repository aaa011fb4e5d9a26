#!/usr/bin/env python
"""Grasp points of drawn tapered chopstick pairs, with and without the stick network, by proportion.

The synthetic generator's pairs have one range of width to length (about 0.06-0.09); this draws pairs
outside it too (tests/grasp/drawing.py's `chopstick_pair` on its flat and textured backgrounds, the
pair's true box) and prints, per background and width-to-length ratio, the grasp-point error median
and 90th percentile with the stick network (`--model`, default the shipped file) and without it, and
how many pairs either setting placed more than 2 px better than the other.

    .venv/bin/python scripts/bench_stick_drawn.py
    .venv/bin/python scripts/bench_stick_drawn.py --pairs 40 --model /tmp/other-stick.onnx
    .venv/bin/python scripts/bench_stick_drawn.py --params '{"irregular_stick_max_aspect": 0.2}'
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "grasp"))
import drawing as D  # noqa: E402

from edgegrasp.grasp import GraspParams, extract_grasp  # noqa: E402

SCALES = (0.6, 1.0, 1.3, 1.7, 2.2)  # stick thickness and gap, times a pair of the generator's proportions (width to length about 0.075)


def pair_errors(seed: int, background: str, scale: float, params: GraspParams, off: GraspParams) -> tuple:
    rng = np.random.default_rng(1000 + seed)
    img = D.background(220, 260, rng, background)
    L, a = rng.uniform(110, 150), rng.uniform(0, np.pi)
    c0 = np.array([130.0, 110.0]) + rng.uniform(-15, 15, 2)
    d = np.array([np.cos(a), np.sin(a)])
    wb, gb = rng.uniform(3.3, 4.2) * scale, rng.uniform(1.5, 3.0) * scale
    corners = D.chopstick_pair(img, c0 - d * L / 2, c0 + d * L / 2, rng, w_back=wb, w_tip=wb * rng.uniform(0.45, 0.6),
                               gap_back=gb, gap_tip=gb * rng.uniform(0.2, 1.2))
    img = D.noise(img, rng)
    cen, _ = D.hull_centroid(corners)
    box = D.bbox(corners)
    errs = []
    for p in (params, off):
        g = extract_grasp(img, box, "irregular", params=p, class_name="chopsticks")
        errs.append(float(np.hypot(g.u - cen[0], g.v - cen[1])) if g.ok else np.nan)
    return (*errs, (2 * wb + gb) / L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=40, help="pairs per background and proportion")
    ap.add_argument("--model", default="shipped", help="GraspParams.irregular_stick_model")
    ap.add_argument("--params", default="{}", help="other GraspParams of the setting with the network, as JSON")
    a = ap.parse_args(argv)
    params = GraspParams.from_dict({**json.loads(a.params), "irregular_stick_model": a.model})
    off = GraspParams(irregular_stick_model="")
    print("background  width/length  with: median / p90 px   without: median / p90 px   better by 2 px: with / without")
    for background in ("flat", "texture"):
        for scale in SCALES:
            E = np.array([pair_errors(s, background, scale, params, off) for s in range(a.pairs)])
            w, wo = E[:, 0], E[:, 1]
            print(f"{background:10s}  {np.mean(E[:, 2]):12.3f}  {np.nanmedian(w):8.2f} / {np.nanpercentile(w, 90):5.2f}"
                  f"            {np.nanmedian(wo):8.2f} / {np.nanpercentile(wo, 90):5.2f}"
                  f"                 {int((w < wo - 2).sum()):3d} / {int((wo < w - 2).sum()):3d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

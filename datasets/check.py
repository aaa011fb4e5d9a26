"""Checks across splits: the same scene in train and val inflates validation scores.

`split_leaks` compares every image of one split with every image of another
by a 16x16 grey thumbnail, normalised to zero mean and unit variance
(robust to brightness and JPEG re-encoding, not to flips or crops), and
reports pairs whose correlation reaches `threshold`: identical files score
1.0, neighbouring video frames and burst photos 0.93 to 0.999; different
photos of similar objects on white backgrounds stayed below 0.89 on
tableware-real.
"""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

from edgegrasp.datasets.dataset import DatasetError, DetectionDataset, Issue, IssueKind, Severity
from edgegrasp.datasets.images import load_image

LEAK_THRESHOLD = 0.92


def fingerprint(path, size: int = 16) -> np.ndarray:
    """Zero-mean unit-variance grey thumbnail, flattened (float32 [size * size])."""
    grey = cv2.cvtColor(load_image(path), cv2.COLOR_BGR2GRAY)
    t = cv2.resize(grey, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    return (t - t.mean()) / (t.std() + 1e-6)


def _fingerprints(ds: DetectionDataset) -> tuple[np.ndarray, list[int]]:
    rows, keep = [], []
    for i, s in enumerate(ds.samples):
        try:
            rows.append(fingerprint(s.image))
            keep.append(i)
        except DatasetError:
            continue
    return (np.stack(rows) if rows else np.zeros((0, 256), np.float32)), keep


def split_leaks(splits: Mapping[str, DetectionDataset], threshold: float = LEAK_THRESHOLD) -> list[Issue]:
    """One warning per image of a later split that nearly repeats an image of an earlier split."""
    names = list(splits)
    prints = {n: _fingerprints(splits[n]) for n in names}
    issues: list[Issue] = []
    for a_i, a in enumerate(names):
        fa, ka = prints[a]
        for b in names[a_i + 1 :]:
            fb, kb = prints[b]
            if not len(fa) or not len(fb):
                continue
            corr = fb @ fa.T / fa.shape[1]
            best = corr.argmax(1)
            for j, (i, c) in enumerate(zip(best, corr[np.arange(len(best)), best])):
                if c >= threshold:
                    other = splits[a].samples[ka[i]].image
                    issues.append(Issue(
                        str(splits[b].samples[kb[j]].image), None, None,
                        f"{'identical to' if c > 0.9995 else 'near-duplicate of'} {a} image {other.name} "
                        f"(thumbnail correlation {c:.3f}): the {b} split is not independent of {a}",
                        Severity.WARNING, IssueKind.SPLIT_LEAK,
                    ))
    return issues

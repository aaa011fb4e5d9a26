"""The one in-memory form of a detection dataset, whatever format it came from.

Every reader (YOLO data.yaml, COCO json, Pascal VOC) produces a
`DetectionDataset`: class names, a grasp shape type per class, and one
`Sample` per usable image with its boxes in pixels (float32 xyxy) and class ids
(int64). Problems in the files never raise half-way through: each is an
`Issue` (file, line, field, message, severity); a bad row or a bad image is
skipped and the issue says so. Only a dataset that cannot be read at all (no
data.yaml, a split folder that does not exist) raises `DatasetError`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Iterator

import numpy as np

from edgegrasp.results import ShapeType


class DatasetError(ValueError):
    """A dataset, label file or image that cannot be used; the message names the file.

    `path` is the offending file (when there is one) and `kind` one of the
    `IssueKind` values, so a caller can turn the error into an `Issue`.
    """

    def __init__(self, message: str, path: str | Path | None = None, kind: str = "unreadable"):
        super().__init__(message)
        self.path = None if path is None else Path(path)
        self.kind = kind


class Severity(str, Enum):
    """ERROR: something was dropped (a row, an image). WARNING: kept, but repaired or suspicious."""

    ERROR = "error"
    WARNING = "warning"


class IssueKind(str, Enum):
    # Row level (a YOLO line, a COCO annotation, a VOC <object>)
    FIELD_COUNT = "field_count"  # wrong number of fields
    NOT_A_NUMBER = "not_a_number"  # a field that does not parse (or is nan/inf)
    CLASS_OUT_OF_RANGE = "class_out_of_range"  # class id not in names / unknown class name
    OUT_OF_BOUNDS = "out_of_bounds"  # coordinates outside the image beyond the tolerance
    NON_POSITIVE_SIZE = "non_positive_size"  # zero or negative width/height
    POLYGON_CONVERTED = "polygon_converted"  # a segment row, replaced by its bounding box
    DUPLICATE_BOX = "duplicate_box"  # same class, IoU > 0.99 with an earlier box: dropped
    CROWD_SKIPPED = "crowd_skipped"  # COCO iscrowd annotation, not a box to learn
    # Sample level
    MISSING_IMAGE = "missing_image"
    CORRUPT_IMAGE = "corrupt_image"  # not decodable
    TRUNCATED_IMAGE = "truncated_image"  # decodable prefix, data missing at the end
    UNREADABLE_LABEL = "unreadable_label"  # label file not text / xml that does not parse
    SIZE_MISMATCH = "size_mismatch"  # size in the annotation differs from the image
    ORPHAN_LABEL = "orphan_label"  # label file with no image
    DUPLICATE_IMAGE = "duplicate_image"  # same image listed twice in a split
    BAD_ROW_IMAGE_DROPPED = "bad_row_image_dropped"  # drop_image_on_bad_row=True
    # Between splits (edgegrasp.datasets.check.split_leaks)
    SPLIT_LEAK = "split_leak"  # the same or a near-identical image in two splits


#: kinds whose ERROR issues mean a whole image was dropped
SAMPLE_KINDS = frozenset(
    {
        IssueKind.MISSING_IMAGE,
        IssueKind.CORRUPT_IMAGE,
        IssueKind.TRUNCATED_IMAGE,
        IssueKind.UNREADABLE_LABEL,
        IssueKind.BAD_ROW_IMAGE_DROPPED,
    }
)


@dataclass
class Issue:
    """One problem found while reading a dataset.

    file: the label/annotation file (or the image for image problems);
    line: 1-based line in that file, None where lines do not apply (json,
    xml, images); field: the offending field (``"class"``, ``"cx"``,
    ``"bbox"``, ``"object[2].bndbox.xmin"``), None for a whole row or file.
    """

    file: str
    line: int | None
    field: str | None
    message: str
    severity: Severity
    kind: IssueKind

    @property
    def location(self) -> str:
        return f"{self.file}:{self.line}" if self.line is not None else self.file

    def __str__(self) -> str:
        where = self.location + (f" [{self.field}]" if self.field else "")
        return f"{self.severity.value}: {where}: {self.message}"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["severity"] = self.severity.value
        d["kind"] = self.kind.value
        return d


def _empty_boxes() -> np.ndarray:
    return np.zeros((0, 4), np.float32)


def _empty_ids() -> np.ndarray:
    return np.zeros(0, np.int64)


@dataclass
class Sample:
    """One image and its boxes.

    boxes: float32 [N, 4] x1, y1, x2, y2 in pixels (edges: a box covering the
    whole W x H image is 0, 0, W, H); class_ids: int64 [N]. width/height: the
    image size in pixels where known. label: the label file the boxes came
    from (None: no label file, a background image).
    """

    image: Path
    width: int | None = None
    height: int | None = None
    boxes: np.ndarray = field(default_factory=_empty_boxes)
    class_ids: np.ndarray = field(default_factory=_empty_ids)
    label: Path | None = None

    def __post_init__(self) -> None:
        self.image = Path(self.image)
        self.boxes = np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)
        self.class_ids = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        if len(self.boxes) != len(self.class_ids):
            raise ValueError(f"{self.image}: {len(self.boxes)} boxes but {len(self.class_ids)} class ids")

    def __len__(self) -> int:
        return len(self.boxes)

    @property
    def is_background(self) -> bool:
        return len(self.boxes) == 0


@dataclass
class DetectionDataset:
    """One split of a dataset: names, a shape type per class, samples and what went wrong."""

    names: list[str]
    shapes: list[ShapeType]
    samples: list[Sample]
    root: Path | None = None
    issues: list[Issue] = field(default_factory=list)
    split: str | None = None
    format: str | None = None  # "yolo" | "coco" | "voc" | None (built in memory)

    def __post_init__(self) -> None:
        self.names = [str(n) for n in self.names]
        self.shapes = [ShapeType.parse(s) for s in self.shapes]
        if len(self.shapes) != len(self.names):
            raise ValueError(f"{len(self.names)} class names but {len(self.shapes)} shape types")

    def __len__(self) -> int:
        return len(self.samples)

    def __iter__(self) -> Iterator[Sample]:
        return iter(self.samples)

    def __getitem__(self, i: int) -> Sample:
        return self.samples[i]

    @property
    def num_classes(self) -> int:
        return len(self.names)

    @property
    def errors(self) -> list[Issue]:
        return [i for i in self.issues if i.severity is Severity.ERROR]

    @property
    def warnings(self) -> list[Issue]:
        return [i for i in self.issues if i.severity is Severity.WARNING]

    @property
    def dropped_images(self) -> int:
        return sum(1 for i in self.errors if i.kind in SAMPLE_KINDS)

    @property
    def dropped_rows(self) -> int:
        return sum(1 for i in self.errors if i.kind not in SAMPLE_KINDS)

    @property
    def num_boxes(self) -> int:
        return sum(len(s) for s in self.samples)

    @property
    def num_background(self) -> int:
        return sum(1 for s in self.samples if s.is_background)

    def box_counts(self) -> list[int]:
        """Boxes per class id."""
        counts = np.zeros(self.num_classes, np.int64)
        for s in self.samples:
            np.add.at(counts, s.class_ids[(s.class_ids >= 0) & (s.class_ids < self.num_classes)], 1)
        return counts.tolist()

    def image_counts(self) -> list[int]:
        """Images holding at least one box of each class id."""
        counts = np.zeros(self.num_classes, np.int64)
        for s in self.samples:
            ids = np.unique(s.class_ids)
            counts[ids[(ids >= 0) & (ids < self.num_classes)]] += 1
        return counts.tolist()

    def issue_counts(self) -> dict[str, int]:
        return dict(sorted(Counter(i.kind.value for i in self.issues).items()))

    def summary(self) -> dict:
        """Counts for reports and `edgegrasp data check --json`."""
        boxes, images = self.box_counts(), self.image_counts()
        return {
            "split": self.split,
            "format": self.format,
            "root": None if self.root is None else str(self.root),
            "images": len(self.samples),
            "labelled_images": sum(1 for s in self.samples if s.label is not None),
            "background_images": self.num_background,
            "images_without_label_file": sum(1 for s in self.samples if s.label is None),
            "boxes": self.num_boxes,
            "classes": [
                {"id": i, "name": n, "shape": sh.value, "boxes": boxes[i], "images": images[i]}
                for i, (n, sh) in enumerate(zip(self.names, self.shapes))
            ],
            "dropped_images": self.dropped_images,
            "dropped_rows": self.dropped_rows,
            "errors": len(self.errors),
            "warnings": len(self.warnings),
            "issues_by_kind": self.issue_counts(),
        }


class IssueLog:
    """Collects the issues of one read; the format readers share it."""

    def __init__(self) -> None:
        self.issues: list[Issue] = []

    def add(
        self,
        kind: IssueKind,
        file: str | Path,
        message: str,
        *,
        line: int | None = None,
        field: str | None = None,
        severity: Severity = Severity.ERROR,
    ) -> Issue:
        issue = Issue(str(file), line, field, message, Severity(severity), IssueKind(kind))
        self.issues.append(issue)
        return issue

    def error(self, kind: IssueKind, file: str | Path, message: str, **kw) -> Issue:
        return self.add(kind, file, message, severity=Severity.ERROR, **kw)

    def warn(self, kind: IssueKind, file: str | Path, message: str, **kw) -> Issue:
        return self.add(kind, file, message, severity=Severity.WARNING, **kw)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU between xyxy boxes a [N, 4] and b [M, 4] -> [N, M]."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    if len(a) == 1 and len(b) == 1:
        # one pair (the grasp side's box checks, once or twice a detection): the same arithmetic on
        # Python floats, a fifth of the time of the array path below
        ax0, ay0, ax1, ay1 = a[0].tolist()
        bx0, by0, bx1, by1 = b[0].tolist()
        inter = max(min(ax1, bx1) - max(ax0, bx0), 0.0) * max(min(ay1, by1) - max(ay0, by0), 0.0)
        union = (ax1 - ax0) * (ay1 - ay0) + (bx1 - bx0) * (by1 - by0) - inter
        return np.array([[inter / union if union > 0 else 0.0]])
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def duplicate_mask(boxes: np.ndarray, class_ids: np.ndarray, iou: float = 0.99) -> np.ndarray:
    """True for each box that repeats an earlier box of the same class (IoU > iou)."""
    n = len(boxes)
    dup = np.zeros(n, bool)
    if n < 2:
        return dup
    ious = box_iou(boxes, boxes)
    same = class_ids[:, None] == class_ids[None, :]
    for j in range(1, n):
        earlier = np.flatnonzero((ious[:j, j] > iou) & same[:j, j] & ~dup[:j])
        dup[j] = len(earlier) > 0
    return dup

"""Detection datasets: one in-memory form, YOLO / COCO / VOC readers and writers, validation.

    from edgegrasp.datasets import load_dataset
    ds = load_dataset("data.yaml", "val")        # or a COCO json, or a VOC folder
    for s in ds: s.image, s.boxes, s.class_ids   # xyxy pixels float32, int64
    for issue in ds.issues: print(issue)         # what was skipped, with file:line

torch-free (numpy, cv2, yaml).
"""

from edgegrasp.datasets.dataset import (
    DatasetError,
    DetectionDataset,
    Issue,
    IssueKind,
    Sample,
    Severity,
    box_iou,
)
from edgegrasp.datasets.check import split_leaks
from edgegrasp.datasets.images import IMAGE_SUFFIXES, check_image, load_image, read_image_size
from edgegrasp.datasets.loader import FORMATS, available_splits, convert, detect_format, load_dataset, load_splits
from edgegrasp.datasets.shapes import infer_shape, resolve_shapes

__all__ = [
    "DatasetError",
    "DetectionDataset",
    "FORMATS",
    "IMAGE_SUFFIXES",
    "Issue",
    "IssueKind",
    "Sample",
    "Severity",
    "available_splits",
    "box_iou",
    "check_image",
    "convert",
    "detect_format",
    "infer_shape",
    "load_dataset",
    "load_image",
    "load_splits",
    "read_image_size",
    "resolve_shapes",
    "split_leaks",
]

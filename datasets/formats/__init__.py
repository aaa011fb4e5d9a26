"""One module per on-disk format, each with `read` and `write`: yolo (data.yaml), coco (json), voc (xml)."""

from edgegrasp.datasets.formats import coco, voc, yolo

__all__ = ["coco", "voc", "yolo"]

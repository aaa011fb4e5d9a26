"""Small real sample data shipped with edgegrasp (see each folder's ATTRIBUTION.md)."""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def tableware_yaml() -> Path:
    """data.yaml of six real tableware photos (8 classes, YOLO labels, CC BY 4.0)."""
    path = _HERE / "tableware" / "data.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: this install lacks the sample data (package-data globs for edgegrasp.samples)"
        )
    return path


__all__ = ["tableware_yaml"]

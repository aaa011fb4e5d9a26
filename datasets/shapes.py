"""Grasp shape type of a class, from a data.yaml `shapes:` entry or inferred from its name.

`infer_shape("soup_bowl")` -> circle. The name is split into words (on
spaces, `_`, `-`, camelCase); the first rule that any word matches wins, in
this order, so that "oval plate" is an ellipse and "fish plate" irregular:

    ellipse   oval, ellipse, elliptic(al)
    square    square, tray, rectangle, rectangular, box
    polygon   polygon, pentagon, hexagon, octagon (and -al forms)
    irregular fork, knife, spoon, chopstick(s), leaf, fish, ladle, spatula, tongs, ...
    circle    bowl, plate, cup, glass, pot, saucer, mug, dish, pan, lid, ...

Compound words ("teacup", "soupbowl") match by substring as a fallback.
Unknown names are irregular (the convex-hull centroid works for any outline).
"""

from __future__ import annotations

import re
from typing import Mapping, Sequence

from edgegrasp.results import ShapeType

_RULES: tuple[tuple[ShapeType, frozenset[str]], ...] = (
    (ShapeType.ELLIPSE, frozenset({"oval", "ellipse", "elliptic", "elliptical", "ovoid"})),
    (ShapeType.SQUARE, frozenset({"square", "tray", "rectangle", "rectangular", "box", "bento", "board"})),
    (
        ShapeType.POLYGON,
        frozenset({"polygon", "polygonal", "pentagon", "pentagonal", "hexagon", "hexagonal", "octagon", "octagonal"}),
    ),
    (
        ShapeType.IRREGULAR,
        frozenset(
            {
                "fork", "knife", "spoon", "chopstick", "chopsticks", "leaf", "fish", "ladle", "spatula",
                "tong", "tongs", "whisk", "cutlery", "teaspoon", "tablespoon", "spork", "straw",
            }
        ),
    ),
    (
        ShapeType.CIRCLE,
        frozenset(
            {
                "bowl", "plate", "cup", "glass", "pot", "saucer", "mug", "dish", "pan", "lid", "tumbler",
                "teacup", "teapot", "platter", "wok", "ramekin", "jar", "can", "round", "circle", "circular", "beaker", "goblet",
            }
        ),
    ),
)


def _words(name: str) -> list[str]:
    name = re.sub(r"([a-z])([A-Z])", r"\1 \2", str(name))  # camelCase -> camel Case
    words = [w for w in re.split(r"[^a-z0-9]+", name.lower()) if w]
    out = []
    for w in words:
        out.append(w)
        if w.endswith("es") and len(w) > 4:
            out.append(w[:-2])  # dishes -> dish
        if w.endswith("s") and len(w) > 3:
            out.append(w[:-1])  # bowls -> bowl
    return out


def infer_shape(name: str) -> ShapeType:
    """The grasp shape type a class name suggests (irregular when nothing matches)."""
    words = _words(name)
    for shape, keys in _RULES:
        if any(w in keys for w in words):
            return shape
    joined = "".join(words)
    for shape, keys in _RULES:
        if any(len(k) >= 4 and k in joined for k in keys):
            return shape
    return ShapeType.IRREGULAR


def resolve_shapes(
    names: Sequence[str], shapes: Mapping | Sequence | None = None, *, source: str = "data.yaml"
) -> list[ShapeType]:
    """One ShapeType per class: explicit entries (dict by id or by name, or a list) win, the rest inferred.

    Raises ValueError naming `source` for an unknown shape name or class id.
    """
    result = [infer_shape(n) for n in names]
    if shapes is None:
        return result
    if isinstance(shapes, Mapping):
        items = list(shapes.items())
    else:
        items = list(enumerate(shapes))
    for key, value in items:
        if isinstance(key, str) and not key.strip().lstrip("-").isdigit():
            if key not in names:
                raise ValueError(f"{source}: shapes entry {key!r} is not a class name")
            idx = list(names).index(key)
        else:
            idx = int(key)
            if not 0 <= idx < len(names):
                raise ValueError(f"{source}: shapes entry for class id {idx}, but there are {len(names)} classes")
        try:
            result[idx] = ShapeType.parse(str(value).strip().lower())
        except ValueError as exc:
            raise ValueError(f"{source}: shapes[{key}]: {exc}") from None
    return result

from edgegrasp.results import ShapeType
from edgegrasp.synth.catalogue import CATALOGUE, NAMES, SHAPES, DishSpec

EXPECTED = {
    "circle": ["round-plate", "small-plate", "rice-bowl", "soup-bowl", "tea-cup", "wine-cup"],
    "ellipse": ["oval-plate", "oval-bowl", "sauce-boat"],
    "square": ["square-plate", "square-bowl", "towel-dish"],
    "polygon": ["hexagon-plate", "octagon-plate", "hexagon-bowl"],
    "irregular": ["leaf-dish", "fish-dish", "chopsticks", "chopstick-rest", "spoon"],
}


def test_names_shapes_and_order():
    names = [n for group in EXPECTED.values() for n in group]
    assert list(NAMES) == names
    assert [s.value for s in SHAPES] == [k for k, g in EXPECTED.items() for _ in g]


def test_entries_are_sane():
    for d in CATALOGUE:
        assert isinstance(d, DishSpec) and isinstance(d.shape, ShapeType)
        assert 0 < d.size_m[0] <= d.size_m[1] < 0.5
        assert 0 < d.aspect[0] <= d.aspect[1] <= 1
        assert 0 < d.height_m[0] <= d.height_m[1] < 0.15
        assert 0 <= d.well_frac < 1 and d.colours
        if d.shape is ShapeType.POLYGON:
            assert d.sides in (6, 8)
        if d.shape is ShapeType.CIRCLE:
            assert d.aspect == (1, 1)

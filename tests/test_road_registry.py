"""Road types register themselves: one lookup builds a road from a scenario's mapping."""

from pathlib import Path

import pytest

from halfcar.roads.profiles import (
    BUMP_HEIGHT,
    BUMP_WIDTH,
    ROAD_BUILDERS,
    ROAD_TYPES,
    FlatRoad,
    ParabolicBump,
    register_road,
    road_from_dict,
)

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_every_road_type_is_registered_and_documented():
    assert set(ROAD_TYPES) == set(ROAD_BUILDERS)
    table = next(line for line in (DOCS / "scenario.md").read_text().splitlines()
                 if line.startswith("| `road` |"))
    missing = [t for t in ROAD_TYPES if f"`{t}`" not in table]
    assert not missing, f"docs/scenario.md's road row does not name {missing}"


def test_the_default_road_is_the_papers_bump():
    assert road_from_dict({}) == ParabolicBump() == ParabolicBump(BUMP_HEIGHT, BUMP_WIDTH, 5.0)
    assert (BUMP_HEIGHT, BUMP_WIDTH) == (0.04, 0.40)  # the paper's Fig. 5: 4 cm x 40 cm


def test_a_bad_type_or_field_names_it():
    with pytest.raises(ValueError, match=r"unknown road type 'cobbles'; known: bump, step"):
        road_from_dict({"type": "cobbles"})
    with pytest.raises(ValueError, match=r"road of type 'flat': unexpected keys \['height'\]"):
        road_from_dict({"type": "flat", "height": 1.0})
    with pytest.raises(ValueError, match=r"road of type 'bump'.*heigth"):
        road_from_dict({"type": "bump", "heigth": 0.05})


def test_a_new_road_type_registers_itself_once():
    name = "test_flat_registry"
    try:
        @register_road(name)
        def _build(d):
            return FlatRoad()

        assert isinstance(road_from_dict({"type": name}), FlatRoad)
        with pytest.raises(ValueError, match="registered already"):
            register_road(name)(_build)
    finally:
        ROAD_BUILDERS.pop(name, None)

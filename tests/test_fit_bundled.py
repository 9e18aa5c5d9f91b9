"""``halfcar fit`` and ``halfcar compare`` on the bundled phone bags with their scenarios."""

import json
from pathlib import Path

import pytest

from halfcar.cli import main
from halfcar.vehicle.params import VehicleParams

ROOT = Path(__file__).resolve().parents[1]
TABLE3 = VehicleParams()


def bundled(name):
    bag = ROOT / "bags" / name
    if not (bag / "metadata.yaml").is_file():
        pytest.skip(f"bundled bag {name} is not in this checkout")
    return bag, ROOT / "scenarios" / f"{name}.yaml"


def test_fit_recovers_table3_from_the_bundled_tilted_phone_bag(tmp_path):
    # the phone is 0.4 m ahead of the CoG, rolled, pitched and yawed: the scenario's mount
    bag, scenario = bundled("suv_bump_tilted_phone")
    js = tmp_path / "fit.json"
    assert main(["fit", str(bag), "--scenario", str(scenario), "-o", str(tmp_path / "v.yaml"),
                 "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    for p in d["parameters"][:4]:
        truth = float(getattr(TABLE3, p["name"]))
        assert abs(p["value"] - truth) < 4 * p["std_error"], p


def test_compare_writes_the_report_for_a_bundled_bag(tmp_path):
    bag, scenario = bundled("suv_bump_10kmh")
    out = tmp_path / "report"
    assert main(["compare", str(bag), "--scenario", str(scenario), "--out", str(out)]) == 0
    d = json.loads((out / "compare.json").read_text())
    # the scenario's datasheet guess is 10-20 % off Table 3: visible, and named
    assert not d["whiteness"]["white"]
    assert all((out / f"compare_{k}.png").is_file() for k in ("overlay", "resid", "spectrum"))

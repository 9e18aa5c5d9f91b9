#!/usr/bin/env python3
"""Regenerate the bundled phone drives in bags/ from the simulator.

Each drive is a :class:`halfcar.sim.drive_recipe.DriveRecipe`; for each this writes

* ``bags/<name>/``          rosbag2 (sqlite3): ``/imu`` (sensor_msgs/Imu, 10 Hz phone)
                            and the ground truth on ``/truth/*`` (docs/bags.md);
* ``bags/<name>.truth.csv`` the same ground truth as CSV (SI units, labelled);
* ``bags/<name>.json``      the recipe, a description, peak values (and hidden effects);
* ``bags/<name>.scenario.yaml`` what a user would know (docs/scenario.md), for
                            ``halfcar fit`` / ``halfcar compare``.

Usage: ``python bags/make_bags.py [--out DIR] [--only NAME ...]``.
tests/test_bundled_bags.py regenerates into a temporary folder and compares.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from halfcar.io.bag_write import write_imu_bag
from halfcar.sim.drive_recipe import DriveRecipe
from halfcar.sim.solver import DEFAULT_SPEED

HERE = Path(__file__).resolve().parent

#: name -> (recipe, one-line description for bags/README.md)
RECIPES = {
    "suv_bump_4p6kmh": (
        # the paper's drive, kept with an ideal (point-sampling) sensor: the estimator's replay
        # test compares its output with the body truth at the stamps
        DriveRecipe(speed=DEFAULT_SPEED, seed=1),
        "Table 3 SUV over the paper's 4 cm x 40 cm bump at the default speed "
        f"({3.6 * DEFAULT_SPEED:.2f} km/h); phone level at the CoG, 10 Hz, PHONE_NOISE, "
        "ideal sensor (no low-pass)"),
    "suv_bump_10kmh": (
        DriveRecipe(speed=10.0 / 3.6, seed=2, sensor="phone"),
        "the same at 10 km/h; phone level at the CoG, 10 Hz, PHONE_NOISE, PHONE_SENSOR"),
    "suv_bump_tilted_phone": (
        DriveRecipe(speed=DEFAULT_SPEED, seed=3, sensor="phone",
                    mount_position=(0.4, 0.15, 0.2), mount_rpy_deg=(4.0, -7.0, 20.0)),
        "default speed; phone in a cup holder 0.4 m ahead, 0.15 m left, 0.2 m above the CoG, "
        "tilted roll 4, pitch -7, yaw 20 deg; 10 Hz, PHONE_NOISE, PHONE_SENSOR"),
}


def effect_recipes() -> dict:
    """The drive with a physical effect the base (linear) model lacks, for model-vs-measurement.

    Dampers 2.3 times stiffer in rebound than in compression (``damper_asymmetry``,
    a = 0.4; the mean coefficient stays Table 3's), simulated by the nonlinear
    ``halfcar.sim.effects_sim.simulate_effects``. Its scenario file does not mention
    the effect: finding it is the diagnosis tools' job (the JSON says what it is).
    Empty when the effect library is not installed.
    """
    try:
        from halfcar.effects import effect_from_spec
    except ImportError:
        return {}
    effect = effect_from_spec({"name": "damper_asymmetry", "asymmetry": 0.4})
    return {"suv_bump_10kmh_effect": (
        DriveRecipe(speed=10.0 / 3.6, seed=4, sensor="phone", effects=(effect,)),
        "10 km/h over the bump with a hidden effect: dampers stiffer in rebound "
        "(damper_asymmetry a = 0.4, rebound/compression 2.3); phone level at the CoG, 10 Hz, "
        "PHONE_NOISE, PHONE_SENSOR")}


def all_recipes() -> dict:
    return {**RECIPES, **effect_recipes()}


def build(name: str, out: Path) -> list[Path]:
    """Write one drive's bag, truth CSV and JSON into ``out``; returns the paths."""
    recipe, description = all_recipes()[name]
    imu, truth = recipe.simulate()
    out.mkdir(parents=True, exist_ok=True)
    bag = write_imu_bag(out / name, imu, truth=truth, overwrite=True)
    csv = out / f"{name}.truth.csv"
    truth.to_frame().to_csv(csv, index=False, float_format="%.17g", lineterminator="\n")
    info = {
        "name": name,
        "description": description,
        "recipe": recipe.to_dict(),
        "samples": len(imu),
        "topics": {"/imu": "sensor_msgs/msg/Imu", "/truth/*": "geometry_msgs/msg/Vector3Stamped"},
        "truth_peaks_at_samples": {
            "pitch_deg": math.degrees(float(abs(truth.pitch).max())),
            "heave_acceleration_m_s2": float(abs(truth.heave_acceleration).max()),
            "vertical_acceleration_at_phone_m_s2": float(abs(truth.vertical_acceleration).max()),
        },
    }
    if recipe.effects:
        info["hidden_effects"] = [e.to_dict() for e in recipe.effects]
    js = out / f"{name}.json"
    js.write_text(json.dumps(info, indent=2) + "\n")
    sc = out / f"{name}.scenario.yaml"
    sc.write_text(scenario_yaml(name, recipe, description))
    return [bag, csv, js, sc]


def scenario_yaml(name: str, recipe: DriveRecipe, description: str) -> str:
    """What a user would know about the drive (docs/scenario.md): no effects, no truth."""
    import yaml

    doc = {
        "name": f"bundled drive {name}",
        "vehicle": dict(recipe.vehicle),
        "speed": float(recipe.speed),
        "road": dict(recipe.road),
        "imu": {"rate": float(recipe.rate), "topic": "/imu",
                "mount": {"position": [float(v) for v in recipe.mount_position],
                          "rpy_deg": [float(v) for v in recipe.mount_rpy_deg]}},
    }
    head = (f"# Scenario for bags/{name} (made by bags/make_bags.py): {description}.\n"
            "# Only what a user would know; physical effects of the drive are not listed.\n")
    return head + yaml.safe_dump(doc, sort_keys=False)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=HERE, help="output folder (default: bags/)")
    p.add_argument("--only", nargs="+", default=None, help="build only these drives")
    args = p.parse_args(argv)
    names = args.only or list(all_recipes())
    unknown = [n for n in names if n not in all_recipes()]
    if unknown:
        p.error(f"unknown drive {', '.join(unknown)}; known: {', '.join(all_recipes())}")
    if not effect_recipes():
        print("note: no effect drive (halfcar.effects is not installed)", file=sys.stderr)
    for n in names:
        paths = build(n, args.out)
        print(f"{n}: " + ", ".join(str(x) for x in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())

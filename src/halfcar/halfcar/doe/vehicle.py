"""Load a (calibrated) vehicle from YAML.

Accepted shapes: a top-level mapping of Table 3 names (``m1, m2, m3, I3, kfs,
krs, kft, krt, bf, br, lf, lr``), or the same mapping under a ``vehicle:`` key
(what the model-vs-measurement fit tool writes, next to its own metadata).
Names missing from the file keep their Table 3 value; :func:`load_vehicle`
returns which names came from the file so reports can say so.
"""

from __future__ import annotations

from pathlib import Path

from halfcar.vehicle.params import VehicleParams


def vehicle_from_mapping(data, source: str = "vehicle") -> tuple[VehicleParams, list[str]]:
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a mapping of vehicle parameters; got "
                         f"{type(data).__name__}")
    if "vehicle" in data:
        data = data["vehicle"]
        source = f"{source}: vehicle"
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a mapping of vehicle parameters; got "
                             f"{type(data).__name__}")
    if not data:
        raise ValueError(f"{source}: no vehicle parameters found")
    return VehicleParams.from_dict(data, source=source), sorted(data)


def load_vehicle(path: str | Path) -> tuple[VehicleParams, list[str]]:
    """``(vehicle, names given in the file)`` from a YAML file.

    The file is read by the one vehicle-YAML reader,
    :func:`halfcar.io.scenario.read_vehicle_yaml` (its errors are ValueError subclasses naming
    the file and the key).
    """
    from halfcar.io.scenario import read_vehicle_yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"vehicle YAML {path} does not exist")
    return read_vehicle_yaml(path)

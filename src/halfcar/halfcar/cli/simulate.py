"""``halfcar simulate``: one drive over a road, peaks printed, series written as CSV."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from halfcar.roads.profiles import road_from_dict
from halfcar.sim.solver import DEFAULT_SPEED, simulate
from halfcar.vehicle.params import VehicleParams


def register(sub):
    p = sub.add_parser("simulate", help="simulate the half-car over a road and print peaks")
    p.add_argument("--speed", type=speed_arg, default=DEFAULT_SPEED, metavar="SPEED",
                   help="speed: m/s, or with a unit: 10km/h, 3mph, 1.2m/s "
                   f"(default {DEFAULT_SPEED:.4g} m/s)")
    p.add_argument("--road", default="bump", choices=["bump", "step", "sine", "iso8608"])
    p.add_argument("--rate", type=float, default=1000.0, help="output rate (Hz)")
    p.add_argument("--duration", type=float, default=None, help="time span (s)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a vehicle parameter, e.g. --set kfs=80000")
    p.add_argument("--csv", type=Path, help="write time series to this CSV file")
    p.add_argument("--force", action="store_true", help="replace an existing --csv file")
    p.set_defaults(func=run)


#: Peak bytes per output sample of a single simulation (states, inputs, outputs, CSV frame).
BYTES_PER_SAMPLE = 64 * 8
_SPEED_UNITS = {"m/s": 1.0, "mps": 1.0, "km/h": 1 / 3.6, "kmh": 1 / 3.6, "kph": 1 / 3.6,
                "mph": 0.44704}


def speed_arg(text: str) -> float:
    """A speed in m/s from ``1.27``, ``1.27m/s``, ``4.57km/h`` or ``3mph``."""
    import re

    m = re.fullmatch(r"\s*([-+0-9.eE]+|inf|nan)\s*([a-zA-Z/]*)\s*", str(text))
    unit = m.group(2).lower() if m else None
    if m is None or (unit and unit not in _SPEED_UNITS):
        raise argparse.ArgumentTypeError(
            f"expected a speed such as 1.27 (m/s), 4.57km/h or 3mph; got {text!r}")
    try:
        return float(m.group(1)) * _SPEED_UNITS.get(unit or "m/s")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number; got {text!r}") from None


def planned_duration(params, road, speed: float, duration) -> float:
    """The time span a simulation covers (the solver's default when ``duration`` is None)."""
    from halfcar.sim.solver import LEAD_TIME, TAIL_TIME

    if duration is not None:
        return float(duration)
    feats = road.features
    x0 = feats[0][0] - LEAD_TIME * speed if feats else 0.0
    end = feats[-1][1] if feats else x0 + 10.0 * speed
    return (end - x0 + float(np.max(params.wheelbase))) / speed + TAIL_TIME


def check_request(params, road, speed: float, duration, rate: float, what="simulate"):
    """Refuse a bad or oversized request before allocating (one-line messages)."""
    from halfcar.common.budget import require

    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"--speed must be finite and > 0 m/s; got {speed!r}")
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"--rate must be finite and > 0 Hz; got {rate!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be finite and > 0 s; got {duration!r}")
    span = planned_duration(params, road, speed, duration)
    n = span * rate + 1
    require(n * BYTES_PER_SAMPLE,
            f"{what}: {span:.4g} s at {rate:g} Hz ({n:.3g} samples"
            + (f", the time to cross the road at {speed:g} m/s" if duration is None else "")
            + ")")
    return span


def parse_overrides(items):
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects NAME=VALUE; got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {name}: {value!r} is not a number") from None
    return out


def run(args):
    from halfcar.common.outputs import claim_for_run

    params = VehicleParams().replace(**parse_overrides(args.set))
    road = road_from_dict({"type": args.road})
    check_request(params, road, args.speed, args.duration, args.rate)
    out = claim_for_run([args.csv], (), args.force) if args.csv else None
    r = simulate(params, road, args.speed, duration=args.duration, rate=args.rate)
    s = r.summary()
    print(f"speed {args.speed:.4f} m/s ({3.6 * args.speed:.2f} km/h), road {args.road}")
    print(f"peak pitch        {math.degrees(s['peak_pitch'][0]):.4f} deg")
    print(f"peak vertical acc {s['peak_acceleration'][0]:.4f} m/s^2")
    print(params.static_equilibrium().describe())
    if args.csv:
        with out.stage(args.csv) as tmp:
            write_csv(r, tmp)
        print(f"wrote {args.csv}")
    return 0


def write_csv(r, path: Path):
    import pandas as pd

    tr = r.travel[0]
    df = pd.DataFrame({
        "t_s": r.t, "u_front_m": r.u[0, :, 0], "u_rear_m": r.u[0, :, 1],
        "x1_m": r.x1[0], "x2_m": r.x2[0], "x3_m": r.heave[0], "pitch_rad": r.pitch[0],
        "pitch_rate_rad_s": r.pitch_rate[0], "heave_acc_m_s2": r.heave_acceleration[0],
        "travel_front_m": tr[:, 0], "travel_rear_m": tr[:, 1],
        "tyre_force_front_N": r.tyre_force[0, :, 0], "tyre_force_rear_N": r.tyre_force[0, :, 1],
    })
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(path, index=False)

"""``halfcar simulate``: one drive over a road, peaks printed, series written as CSV."""

from __future__ import annotations

import math
from pathlib import Path

from ..params import VehicleParams
from ..road import road_from_dict
from ..solver import DEFAULT_SPEED, simulate


def register(sub):
    p = sub.add_parser("simulate", help="simulate the half-car over a road and print peaks")
    p.add_argument("--speed", type=float, default=DEFAULT_SPEED, help="speed (m/s)")
    p.add_argument("--road", default="bump", choices=["bump", "step", "sine", "iso8608"])
    p.add_argument("--rate", type=float, default=1000.0, help="output rate (Hz)")
    p.add_argument("--duration", type=float, default=None, help="time span (s)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a vehicle parameter, e.g. --set kfs=80000")
    p.add_argument("--csv", type=Path, help="write time series to this CSV file")
    p.set_defaults(func=run)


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
    params = VehicleParams().replace(**parse_overrides(args.set))
    road = road_from_dict({"type": args.road})
    r = simulate(params, road, args.speed, duration=args.duration, rate=args.rate)
    s = r.summary()
    print(f"speed {args.speed:.4f} m/s ({3.6 * args.speed:.2f} km/h), road {args.road}")
    print(f"peak pitch        {math.degrees(s['peak_pitch'][0]):.4f} deg")
    print(f"peak vertical acc {s['peak_acceleration'][0]:.4f} m/s^2")
    print(params.static_equilibrium().describe())
    if args.csv:
        write_csv(r, args.csv)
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

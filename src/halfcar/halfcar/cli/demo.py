"""``halfcar demo``: the paper's SUV over the paper's bump, end to end on bundled data."""

from __future__ import annotations

import math
from pathlib import Path

from ..solver import DEFAULT_SPEED


def register(sub):
    p = sub.add_parser("demo", help="run the end-to-end demo and write its report")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    p.add_argument("--speed", type=float, default=DEFAULT_SPEED, help="speed (m/s)")
    p.set_defaults(func=run)


def step(msg):
    print(f"[demo] {msg}", flush=True)


def run(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..bagio import truth_from_response, write_imu_bag
    from ..imu import PHONE_NOISE, synthesize_imu
    from ..params import VehicleParams
    from ..solver import simulate

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    params = VehicleParams()
    step(f"simulating the Table 3 SUV over the 4 cm x 40 cm bump at {args.speed:.3f} m/s "
         f"({3.6 * args.speed:.2f} km/h)")
    r = simulate(params, speed=args.speed)
    s = r.summary()
    print(f"  peak pitch             {math.degrees(s['peak_pitch'][0]):.4f} deg   "
          f"(paper, Table 4: 1.108 deg)")
    print(f"  peak vertical accel.   {s['peak_acceleration'][0]:.4f} m/s^2 "
          f"(paper, Table 4: 4.2628 m/s^2)")
    print(f"  {params.static_equilibrium().describe()}")

    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    ax[0].plot(r.t, [math.degrees(v) for v in r.pitch[0]])
    ax[0].set_ylabel("pitch (deg, + nose-up)")
    ax[1].plot(r.t, r.heave_acceleration[0])
    ax[1].set_ylabel("vertical acc. (m/s$^2$)")
    ax[1].set_xlabel("time (s)")
    ax[0].set_title("Table 3 SUV over the paper's bump")
    fig.tight_layout()
    png = out / "bump_response.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    step(f"wrote {png}")

    imu, _ = synthesize_imu(r, 10.0, noise=PHONE_NOISE, seed=1)
    step(f"synthesised a 10 Hz phone IMU stream ({len(imu)} samples)")
    bag = write_imu_bag(out / "suv_bump_phone.bag", imu, truth=truth_from_response(r, imu.t),
                        overwrite=True)
    step(f"wrote {bag} (rosbag2: /imu and /truth/*; try `halfcar bag info {bag}`)")
    return 0

"""``halfcar estimate BAG``: the estimator offline on a bag's IMU topic.

Runs the model-aided filter (``--filter model``, the vehicle of ``--scenario`` or the
Table 3 SUV) or the kinematic EKF (``--filter kinematic``, no vehicle) over every
sample, optionally with the RTS smoother (``--smooth``), and writes the estimates as
CSV (SI units, labelled columns, one row per IMU sample). When the bag carries the
simulator's ground truth (``/truth/*``), it prints the errors and writes a plot of
estimate against truth beside the CSV. Existing outputs are refused without ``--force``;
each output is written whole or not at all.
"""

from __future__ import annotations

import sys
from pathlib import Path


def register(sub):
    p = sub.add_parser("estimate", help="run the estimator offline on a bag (CSV + plot)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="rosbag2 folder with a sensor_msgs/Imu topic")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output CSV (default: BAG.estimate.csv beside the bag); the plot "
                        "goes to the same name with .png")
    p.add_argument("--filter", choices=("model", "kinematic"), default="model",
                   help="model: Kalman filter over the half car (default); kinematic: "
                        "rigid-body EKF, no vehicle needed")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario YAML: the vehicle, speed, IMU mount and road kind (an ISO "
                        "8608 road: the rough-road setting) "
                        "(default: Table 3 SUV, 4.57 km/h, IMU level at the CoG)")
    p.add_argument("--topic", default=None, help="Imu topic (default: the bag's only one)")
    p.add_argument("--smooth", action="store_true",
                   help="add the Rauch-Tung-Striebel backward pass (offline, not causal)")
    p.add_argument("--no-plot", action="store_true", help="do not write the plot")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[estimate] {msg}", file=sys.stderr, flush=True)


def run(args) -> int:
    import numpy as np

    from halfcar.cli import UserError
    from halfcar.common.outputs import claim_for_run
    from halfcar.estimation import EstimatorConfig, ModelFilterConfig, make_estimator
    from halfcar.io.bag_format import BagError
    from halfcar.io.bag_read import bag_info, read_imu, read_truth

    if not args.bag.exists():
        raise FileNotFoundError(f"bag {args.bag} does not exist")
    out = args.out or args.bag.parent / f"{args.bag.name.rstrip('/')}.estimate.csv"
    if out.suffix.lower() != ".csv":
        raise UserError(f"-o {out}: the output is a CSV file; give a name ending in .csv")
    plot = out.with_suffix(".png")
    # the project's one rule for outputs: checked first, never over or inside an input,
    # staged and renamed into place, locked against a concurrent run
    claim = claim_for_run([out, None if args.no_plot else plot], [args.bag, args.scenario],
                          args.force)

    vehicle, speed, mount, position, rough = None, None, None, None, False
    if args.scenario is not None:
        from halfcar.io.scenario import load_scenario
        from halfcar.roads.profiles import ISO8608Road

        sc = load_scenario(args.scenario)
        vehicle, speed = sc.vehicle, sc.speed
        rough = isinstance(sc.road, ISO8608Road)  # rough throughout: learn its roughness
        if sc.imu.mount_known:
            mount, position = sc.imu.mount, sc.imu.mount.position
        for note in sc.notes():
            _say(note)
    imu = read_imu(args.bag, args.topic)
    if len(imu) < 2:
        raise UserError(f"{args.bag}: the Imu topic has {len(imu)} message(s); need at least 2")
    missing = [n for n in ("gyro", "accel") if getattr(imu, n) is None]
    if missing:
        # REP-145: covariance[0] = -1, the channel is absent; both filters integrate the gyro
        raise UserError(f"{args.bag}: {imu.meta.get('topic')} carries no {' and no '.join(missing)}"
                        " (REP-145 covariance -1); both filters need the gyro and the "
                        "accelerometer (compare/fit/diagnose work without a gyro)")
    rate = imu.rate
    phone = rate < 50
    if args.filter == "model":
        from halfcar.estimation.model_filter import ROUGH_ROAD

        base = ModelFilterConfig() if phone else ModelFilterConfig.for_imu()
        cfg = ModelFilterConfig(**{**base.__dict__, **(ROUGH_ROAD if rough else {}),
                                   **({} if speed is None else {"speed": float(speed)})})
    else:
        cfg = EstimatorConfig() if phone else EstimatorConfig.for_imu()
    est = make_estimator(args.filter, vehicle=vehicle, config=cfg, mount=mount,
                         position=position)
    _say(f"{len(imu)} samples of {imu.meta.get('topic')} at {rate:.4g} Hz through the "
         f"{args.filter} filter" + (" + RTS smoother" if args.smooth else ""))
    res = est.run(imu, smooth=args.smooth)
    frame = _frame(res, args.filter)
    frame.insert(0, "t_s", imu.t)

    truth = None
    names = {t.name for t in bag_info(args.bag).topics}
    if any(n.startswith("/truth/") for n in names):
        try:
            truth = read_truth(args.bag)
        except BagError as exc:
            _say(f"ground truth not usable: {exc}")
    if truth is not None:
        # Truth stamps share the bag's clock; the offsets are removed separately.
        shift = (truth.meta["time_offset_ns"] - imu.meta["time_offset_ns"]) / 1e9
        tt = truth.t + shift
        ok = (imu.t >= tt[0]) & (imu.t <= tt[-1])
        if not ok.any():
            _say(f"ground truth ({tt[0]:.3f} .. {tt[-1]:.3f} s) does not overlap the IMU "
                 f"({imu.t[0]:.3f} .. {imu.t[-1]:.3f} s): not compared")
            truth = None
    if truth is not None:
        e_p = np.degrees(frame["pitch_rep103_rad"].to_numpy() - np.interp(
            imu.t, tt, truth.pitch_rep103))[ok]
        e_a = (frame["vertical_acc_m_s2"].to_numpy()
               - np.interp(imu.t, tt, truth.vertical_acceleration))[ok]
        _say(f"against the bag's truth over {int(ok.sum())} samples: pitch RMS "
             f"{np.sqrt(np.mean(e_p ** 2)):.4f} deg (max {np.max(np.abs(e_p)):.4f}), vertical "
             f"acceleration RMS {np.sqrt(np.mean(e_a ** 2)):.4f} m/s^2")
    with claim.stage(out) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.9g")
    _say(f"wrote {out} ({len(frame)} rows, {len(frame.columns)} columns)")
    if truth is not None and not args.no_plot:
        with claim.stage(plot) as tmp:
            _plot(tmp, imu.t, frame, tt, truth, args)
        _say(f"wrote {plot}")
    return 0


def _frame(res, kind):
    import numpy as np
    import pandas as pd

    cols = {
        "pitch_rep103_rad": res.pitch, "pitch_var_rad2": res.pitch_var,
        "pitch_rate_rad_s": res.pitch_rate, "pitch_rate_var": res.pitch_rate_var,
        "vertical_acc_m_s2": res.vertical_acceleration,
        "vertical_acc_var": res.vertical_acceleration_var,
    }
    if kind == "model":
        cols.update({
            "heave_acc_cog_m_s2": res.heave_acceleration,
            "heave_acc_cog_var": res.heave_acceleration_var,
            "travel_front_m": res.travel[:, 0], "travel_rear_m": res.travel[:, 1],
            "travel_front_var": res.travel_var[:, 0], "travel_rear_var": res.travel_var[:, 1],
            "road_front_m": res.road[:, 0], "road_rear_m": res.road[:, 1],
            "road_front_var": res.road_var[:, 0], "road_rear_var": res.road_var[:, 1],
        })
    else:
        cols["roll_rad"], cols["roll_var_rad2"] = res.roll, res.roll_var
    cols["flags"] = np.asarray(res.flags, dtype=np.int64)
    return pd.DataFrame(cols)


def _plot(path, t, frame, tt, truth, args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = 3 if "travel_front_m" in frame else 2
    fig, ax = plt.subplots(rows, 1, figsize=(9, 2.6 * rows), sharex=True)
    sd = np.degrees(np.sqrt(frame["pitch_var_rad2"].to_numpy()))
    p = np.degrees(frame["pitch_rep103_rad"].to_numpy())
    ax[0].fill_between(t, p - 2 * sd, p + 2 * sd, alpha=0.25, label="estimate +- 2 sd")
    ax[0].plot(t, p, label="estimate")
    ax[0].plot(tt, np.degrees(truth.pitch_rep103), "k--", lw=1, label="truth")
    ax[0].set_ylabel("pitch REP-103 (deg)")
    ax[1].plot(t, frame["vertical_acc_m_s2"], label="estimate")
    ax[1].plot(tt, truth.vertical_acceleration, "k--", lw=1, label="truth")
    ax[1].set_ylabel("vertical acc. (m/s^2)")
    if rows == 3:
        ax[2].plot(t, 1e3 * frame["travel_front_m"], label="front")
        ax[2].plot(t, 1e3 * frame["travel_rear_m"], label="rear")
        ax[2].plot(tt, 1e3 * truth.travel[:, 0], "k--", lw=1, label="truth")
        ax[2].plot(tt, 1e3 * truth.travel[:, 1], "k:", lw=1)
        ax[2].set_ylabel("suspension travel (mm)")
    for a in ax:
        a.legend(loc="upper right", fontsize=8)
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("t (s)")
    fig.suptitle(f"{args.bag.name}: {args.filter} filter" + (" + RTS" if args.smooth else ""))
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)

"""``halfcar estimate BAG``: the estimator offline on a bag's IMU topic.

Runs the checked model-aided filter (``--filter checked``, default: the half car of
``--scenario`` or the Table 3 SUV, and the kinematic EKF's output wherever the model does
not explain the data, flagged and reported), the model filter alone (``--filter model``) or
the kinematic EKF (``--filter kinematic``, no vehicle) over every sample, the phone's
mount first levelled from gravity (unless the scenario or ``--mount-rpy`` gives it),
optionally with the RTS smoother (``--smooth``), and writes the estimates as
CSV (SI units, labelled columns, one row per IMU sample). When the bag carries the
simulator's ground truth (``/truth/*``), it prints the errors and writes a plot of
estimate against truth beside the CSV. Existing outputs are refused without ``--force``;
each output is written whole or not at all.

The speed: when the bag carries one (``/speed``, a phone's GPS speed as ``halfcar import``
writes it, or ``--speed-topic``; read by :func:`halfcar.calibration.speed_profile.
read_speed_profile`), every sample gets it, as the node's ``speed_topic`` does: the rear road
is keyed by the distance travelled and the braking (its smoothed derivative) is taken out of
the levelling and carried as the body's pitch. Otherwise the speed is the scenario's (or the
default) throughout, which a drive that brakes or speeds up gets wrong: said as a warning.
"""

from __future__ import annotations

import sys
from pathlib import Path


def register(sub):
    """Add ``halfcar estimate`` to the sub-parsers ``sub``."""
    p = sub.add_parser("estimate", help="run the estimator offline on a bag (CSV + plot)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="rosbag2 folder with a sensor_msgs/Imu topic")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="output CSV (default: BAG.estimate.csv beside the bag); the plot "
                        "goes to the same name with .png")
    p.add_argument("--filter", choices=("checked", "model", "kinematic"), default="checked",
                   help="checked: the half car's Kalman filter, the kinematic filter's output "
                        "where the model disagrees with the data (default); model: the half "
                        "car's filter alone; kinematic: rigid-body EKF, no vehicle needed")
    p.add_argument("--mount-rpy", nargs=3, type=float, metavar=("ROLL", "PITCH", "YAW"),
                   default=None, help="the phone's rotation in the car (deg, extrinsic xyz "
                   "as the scenario's imu.mount.rpy); default: the scenario's, else levelled "
                   "from gravity over the drive's still/steady samples")
    p.add_argument("--forward", default="x",
                   help="the phone axis pointing forward for the levelling (x, -y, ...; "
                        "default x)")
    p.add_argument("--no-calibrate", action="store_true",
                   help="do not level the mount from gravity (use the IMU's axes as given)")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario YAML: the vehicle, speed, IMU mount and road kind (an ISO "
                        "8608 road: the rough-road setting) "
                        "(default: Table 3 SUV, 4.57 km/h, IMU level at the CoG)")
    p.add_argument("--sensor-lowpass", type=float, default=None, metavar="HZ",
                   help="the phone's accelerometer/gyro low-pass cutoff (Hz, 2nd order, from "
                        "its data sheet): the model filter takes its samples as that much "
                        "delayed (its group delay; default: none)")
    p.add_argument("--measure-noise", action="store_true",
                   help="take the sensor's per-sample noise from the drive's still/steady "
                        "samples (needs a steady run-in before any road feature) instead of "
                        "the rate's defaults (a phone below 50 Hz, an IMU above)")
    p.add_argument("--position", nargs=3, type=float, metavar=("X", "Y", "Z"), default=None,
                   help="the IMU's lever arm from the CoG (m, vehicle frame; default: the "
                        "scenario's, else 0)")
    p.add_argument("--estimate-lever-arm", action="store_true",
                   help="estimate the lever arm's x and z from the drive's bump (the model "
                        "filter's innovations; reported with its doubt) when neither "
                        "--position nor the scenario gives it")
    p.add_argument("--topic", default=None, help="Imu topic (default: the bag's only one)")
    p.add_argument("--speed-topic", default=None,
                   help="speed topic (geometry_msgs/TwistStamped or nav_msgs/Odometry, speed = "
                        "|linear.x|; default: /speed, else the bag's only one)")
    p.add_argument("--constant-speed", action="store_true",
                   help="ignore the bag's speed topic: the scenario's (or the default) "
                        "constant speed throughout")
    p.add_argument("--cg-height", type=float, default=None, metavar="M",
                   help="the CoG's height above the ground (m): the pitch moment of braking "
                        "and speeding up (default: the model filter's, 0.6 m)")
    p.add_argument("--smooth", action="store_true",
                   help="add the Rauch-Tung-Striebel backward pass (offline, not causal)")
    p.add_argument("--no-plot", action="store_true", help="do not write the plot")
    p.add_argument("--mcap", type=Path, metavar="FILE",
                   help="also write an MCAP file for Foxglove (docs/foxglove.md): the raw IMU "
                        "(/imu), the estimate (/estimate) and the bag's truth (/truth) on the "
                        "bag's clock")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[estimate] {msg}", file=sys.stderr, flush=True)


def run(args) -> int:
    """``halfcar estimate``: the estimator offline on a bag's IMU topic; estimates written; exit
    0.
    """
    import numpy as np

    from halfcar.cli import UserError
    from halfcar.common.outputs import claim_for_run
    from halfcar.estimation import (
        EstimatorConfig,
        ModelEstimator,
        ModelFilterConfig,
        make_estimator,
    )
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
    claim = claim_for_run([out, None if args.no_plot else plot, args.mcap],
                          [args.bag, args.scenario], args.force)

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
    from halfcar.analysis.events import has_gyro
    from halfcar.cli._drives import warn_topic_overlap

    warn_topic_overlap(args.bag, imu, _say)
    from halfcar.calibration.measured_drive import check_imu_values

    check_imu_values(imu, str(args.bag))  # all NaN or 1e30: refused, naming channel and value
    # absent (REP-145 covariance -1), all NaN or zero-filled: no angular velocity to integrate
    missing = [n for n, ok in (("gyro", has_gyro(imu)), ("accel", imu.accel is not None))
               if not ok]
    if missing:
        raise UserError(f"{args.bag}: {imu.meta.get('topic')} carries no {' and no '.join(missing)}"
                        " (absent: REP-145 covariance -1, or all NaN or zero); both filters "
                        "integrate the gyro and there is no accelerometer-only estimator "
                        "(events, compare, fit, diagnose and lab work without a gyro)")
    prof = _bag_speed(args, imu, speed)
    la = None if prof is None else prof.acceleration(imu.t)
    cg = {}
    if args.cg_height is not None:
        if not (np.isfinite(args.cg_height) and args.cg_height >= 0):
            raise UserError(f"--cg-height must be a height >= 0 m; got {args.cg_height}")
        cg = {"cg_height": float(args.cg_height)}
    cal = None
    if args.sensor_lowpass is not None and not (np.isfinite(args.sensor_lowpass)
                                                and args.sensor_lowpass > 0):
        raise UserError(f"--sensor-lowpass must be a cutoff > 0 Hz; got {args.sensor_lowpass}")
    if args.mount_rpy is not None:
        from scipy.spatial.transform import Rotation

        if not all(np.isfinite(args.mount_rpy)):
            raise UserError(f"--mount-rpy must be 3 finite angles (deg); got {args.mount_rpy}")
        mount = Rotation.from_euler("xyz", np.radians(args.mount_rpy))
        _say(f"mount from --mount-rpy: {' '.join(f'{a:g}' for a in args.mount_rpy)} deg")
    elif mount is None and not args.no_calibrate:
        from halfcar.estimation import calibrate_mount

        try:
            if la is None:
                cal = calibrate_mount(imu, forward=args.forward)
            else:  # the known braking taken out, the body's steady pitch under it too
                body = ModelEstimator(vehicle, ModelFilterConfig(**cg)).steady_pitch(la)
                cal = calibrate_mount(imu, forward=args.forward, longitudinal_acceleration=la,
                                      body_pitch=body)
        except ValueError as exc:
            raise UserError(f"{args.bag}: {exc}") from None
        # with the speed, the calibration also carries the acceleration it levelled under
        mount = cal.rotation if la is None else cal
        _say(f"{cal.describe()} (override: --mount-rpy, or --no-calibrate)")
    rate = imu.rate
    phone = rate < 50
    noise = {}
    if args.measure_noise:
        from halfcar.estimation import calibrate_mount

        try:  # the phone's own per-sample noise, on the still/steady samples
            noise = (cal or calibrate_mount(imu, forward=args.forward)).measured_noise()
        except ValueError:
            noise = {}
        if noise:
            _say("sensor noise measured on the steady samples: " + ", ".join(
                f"{k} {v:.3g}" for k, v in noise.items()))
    if args.filter in ("model", "checked"):
        from halfcar.estimation import lowpass_delay
        from halfcar.estimation.model_filter import ROUGH_ROAD

        base = ModelFilterConfig() if phone else ModelFilterConfig.for_imu()
        cfg = ModelFilterConfig(**{**base.__dict__, **(ROUGH_ROAD if rough else {}),
                                   **({} if speed is None else {"speed": float(speed)}),
                                   **noise, **cg,
                                   "sensor_delay": lowpass_delay(args.sensor_lowpass)})
    else:
        base = EstimatorConfig() if phone else EstimatorConfig.for_imu()
        cfg = EstimatorConfig(**{**base.__dict__, **noise})
    kin = EstimatorConfig() if phone else EstimatorConfig.for_imu()
    if args.position is not None:
        if not all(np.isfinite(args.position)):
            raise UserError(f"--position must be 3 finite numbers (m); got {args.position}")
        position = tuple(args.position)
        _say(f"lever arm from --position: {' '.join(f'{a:g}' for a in position)} m")
    elif args.estimate_lever_arm and args.filter in ("model", "checked"):
        if position is not None and any(position):
            _say("lever arm from the scenario (override: --position)")
        else:
            from halfcar.estimation.lever_arm import estimate_lever_arm

            _say("estimating the lever arm from the drive (19 filter runs) ...")
            lever = estimate_lever_arm(imu, vehicle, cfg, mount=mount)
            _say(lever.describe() + (" (override: --position)" if lever.observable else ""))
            if lever.observable:
                position = lever.position
    est = make_estimator(args.filter, vehicle=vehicle, config=cfg, mount=mount,
                         position=position,
                         kinematic_config=EstimatorConfig(**{**kin.__dict__, **noise}))
    _say(f"{len(imu)} samples of {imu.meta.get('topic')} at {rate:.4g} Hz through the "
         f"{args.filter} filter" + (" + RTS smoother" if args.smooth else ""))
    sp = None if prof is None else prof.speed_at(imu.t)
    if args.filter == "checked":
        res = _run_checked(est, imu, args.smooth, vehicle, cfg, mount, position, sp, la)
        _report_check(res, imu.t)
    else:
        res = est.run(imu, speed=sp, smooth=args.smooth, longitudinal_acceleration=la)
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
    if args.mcap is not None:
        from halfcar.reports.mcapview import Topic, estimate_topic, imu_topic, write_mcap

        topics = [imu_topic(imu), estimate_topic(imu.t, frame.drop(columns=["t_s"]))]
        if truth is not None:
            topics.append(Topic("/truth", tt, {
                "pitch_rep103_rad": truth.pitch_rep103,
                "vertical_acc_m_s2": truth.vertical_acceleration,
                "travel_front_m": truth.travel[:, 0], "travel_rear_m": truth.travel[:, 1]},
                "the simulator's ground truth", {"pitch_rep103_rad": "rad",
                                                "vertical_acc_m_s2": "m/s^2",
                                                "travel_front_m": "m", "travel_rear_m": "m"}))
        with claim.stage(args.mcap) as tmp:
            write_mcap(tmp, topics, offset_ns=int(imu.meta["time_offset_ns"]),
                       metadata={"source": str(args.bag), "filter": args.filter})
        _say(f"wrote {args.mcap} ({', '.join(t.name for t in topics)}; the bag's clock)")
    if truth is not None and not args.no_plot:
        with claim.stage(plot) as tmp:
            _plot(tmp, imu.t, frame, tt, truth, args)
        _say(f"wrote {plot}")
    return 0


def _bag_speed(args, imu, scenario_speed):
    """The bag's speed (a :class:`~halfcar.calibration.speed_profile.SpeedProfile`) when it
    has one covering the drive and ``--constant-speed`` is not given, else None; says which
    speed the filters follow (a constant one with a warning)."""
    import numpy as np

    from halfcar.cli import UserError

    prof, why = None, "--constant-speed"
    if not args.constant_speed:
        from halfcar.calibration.measured_drive import covering_speed

        try:
            prof, why = covering_speed(args.bag, imu, imu.t[0], imu.t[-1], args.speed_topic)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        if prof is not None and len(prof) >= 3:
            import dataclasses

            from halfcar.calibration.speed_profile import AUTO_SMOOTHING_RANGE, auto_smoothing

            # a_x from a clean speed over as little as its own sample interval: the 1 s
            # floor (for fits) blurred the stop's step in a_x, and the check fell back on
            # 40-60 % of a 1 m/s^2 braking (0.3 s: 0.029 deg at 100 Hz, 0.1 s: 0.015)
            span = auto_smoothing(prof.t, prof.speed, span_range=(
                float(np.median(np.diff(prof.t))), AUTO_SMOOTHING_RANGE[1]))
            prof = dataclasses.replace(prof, smoothing=span)
    if prof is not None:
        _say(f"speed: per sample from {prof.source} ({prof.speed.min():.2f} .. "
             f"{prof.speed.max():.2f} m/s): the rear road keyed by the distance travelled, "
             f"the braking (its derivative over {prof.smoothing:.2g} s) taken out of the "
             "levelling and carried as the body's pitch (--constant-speed to ignore it)")
        return prof
    from halfcar.estimation import ModelFilterConfig

    whose = "the default" if scenario_speed is None else "the scenario's"
    v = ModelFilterConfig().speed if scenario_speed is None else float(scenario_speed)
    _say(f"speed: constant {v:.3g} m/s ({whose}; {why}). WARNING: a drive that brakes or "
         "speeds up is estimated wrong (the rear tyre's road delay, the braking pitch taken "
         "for the mount's); record the speed (/speed, a GPS) with the IMU")
    return None


def _run_checked(est, imu, smooth, vehicle, cfg, mount, position, speed=None, la=None):
    """The checked filter online; with ``smooth``, the model's smoothed rows where the
    model was trusted and the kinematic filter's smoothed rows where it was not. ``speed``,
    ``la``: per-sample speed and longitudinal acceleration (or None)."""
    from halfcar.estimation import ModelEstimator, PitchEstimator

    chk = est.run(imu, speed=speed, longitudinal_acceleration=la)
    res = ModelEstimator(vehicle, cfg, mount=mount, position=position).run(
        imu, speed=speed, smooth=smooth, longitudinal_acceleration=la)
    fb = chk.fallback
    names = ("pitch", "pitch_var", "pitch_rate", "pitch_rate_var", "vertical_acceleration",
             "vertical_acceleration_var")
    if not smooth:
        for name in names:  # the published (online) rows, spread-widened variance included
            setattr(res, name, getattr(chk, name))
    else:
        kin = PitchEstimator(est.kinematic.config, mount=mount).run(
            imu, speed=speed, smooth=True, longitudinal_acceleration=la)
        for name in names:
            col = getattr(res, name).copy()
            col[fb] = getattr(kin, name)[fb]
            setattr(res, name, col)
    res.flags = chk.flags
    res.stats = chk.stats
    return res


def _report_check(res, t):
    """Say how often and where the model did not explain the data."""
    import numpy as np

    st = res.stats
    flags = np.asarray(res.flags)
    tilted = (flags & 8192) != 0  # Flags.TILTED
    if tilted.any():
        _say(f"check: a static pitch of {np.degrees(st['static_pitch_rad']):.1f} deg at the end "
             f"({100 * tilted.mean():.0f} % of the samples beyond 1 deg, flag TILTED): a road "
             "grade or a mount that was not levelled -- ambiguous from the accelerometer; "
             "low trust in the pitch's level (give --mount-rpy or level the mount at rest)")
    fb = (flags & 4096) != 0  # Flags.FALLBACK
    if not fb.any():
        _say(f"check: the model explained the data throughout (windowed NIS / expected "
             f"<= {st['model_consistency']:.2f} at the end)")
        return
    edges = np.flatnonzero(np.diff(np.r_[0, fb.astype(int), 0]))
    spans = ", ".join(f"{t[a]:.1f}-{t[min(b, len(t)) - 1]:.1f} s"
                      for a, b in zip(edges[::2][:5], edges[1::2][:5], strict=True))
    _say(f"check: THE MODEL DISAGREES WITH THE DATA on {100 * fb.mean():.0f} % of the samples "
         f"({spans}{', ...' if len(edges) > 10 else ''}): those rows are the kinematic "
         "filter's (flag FALLBACK). Likely: another car than the scenario's, a mount that "
         "moved, braking or a road the model was not told of; low trust in the model's "
         "travel and road columns there")


def _frame(res, kind):
    import numpy as np
    import pandas as pd

    cols = {
        "pitch_rep103_rad": res.pitch, "pitch_var_rad2": res.pitch_var,
        "pitch_rate_rad_s": res.pitch_rate, "pitch_rate_var": res.pitch_rate_var,
        "vertical_acc_m_s2": res.vertical_acceleration,
        "vertical_acc_var": res.vertical_acceleration_var,
    }
    if kind in ("model", "checked"):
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

"""Shared by ``halfcar fit`` and ``halfcar compare``: measured drives and safe outputs."""

from __future__ import annotations

from pathlib import Path

from halfcar.cli import UserError


def add_drive_arguments(p, *, many: bool):
    """Add the drive options (bags, ``--scenario``, ``--sim``, event choice, ...) to parser ``p``.

    ``many`` lets the command take several bags (fitted jointly).
    """
    p.add_argument("bags", nargs="*" if many else "?", type=Path, metavar="BAG",
                   help="rosbag2 folder(s) with a sensor_msgs/Imu topic"
                   + (" (several drives are fitted jointly)" if many else ""))
    p.add_argument("--scenario", type=Path, required=True, help="scenario YAML (docs/scenario.md)")
    p.add_argument("--topic", help="IMU topic (overrides imu.topic of the scenario)")
    p.add_argument("--allow-effect-files", action="store_true",
                   help="run the Python files the scenario names in effect_files (they are "
                   "code: only for scenarios you trust; also HALFCAR_ALLOW_EFFECT_FILES=1)")
    p.add_argument("--sim", action="store_true",
                   help="instead of a bag, simulate a 10 Hz phone drive from the scenario")
    p.add_argument("--sim-set", action="append", default=[], metavar="NAME=VALUE",
                   help="with --sim: true vehicle parameter differing from the scenario")
    p.add_argument("--sim-t-bump", type=float, default=2.0,
                   help="with --sim: time the front tyre meets the bump (s)")
    p.add_argument("--sim-duration", type=float, default=10.0, help="with --sim: length (s)")
    p.add_argument("--seed", type=int, default=0, help="with --sim: noise seed")
    p.add_argument("--estimator", action="store_true",
                   help="fit the estimator's pitch and vertical acceleration (halfcar.estimation)"
                   " instead of the raw IMU channels")
    p.add_argument("--event", dest="events", metavar="N",
                   help="a long recording: analyse road event N (0-based; `halfcar events BAG` "
                        "lists them); several as N,M")
    p.add_argument("--events", dest="events", metavar="all|N,M",
                   help="a long recording: analyse these road events (all: every event; "
                        "fit calibrates one vehicle on them jointly)")
    p.add_argument("--constant-speed", action="store_true",
                   help="ignore the bag's speed topic (/speed): simulate at the scenario's "
                        "constant speed")
    p.add_argument("--force", action="store_true", help="replace existing output files")


def event_drives(args, imu, bag, scenario):
    """The drives of the events chosen by ``--event``/``--events`` in one long recording.

    The speed of each event comes from the bag's speed topic, else from its axle delay, else
    from the scenario (halfcar.analysis.events); each event window is decimated to the analysis
    rate.
    """
    from halfcar.analysis.events import event_drive, find_events, select_events
    from halfcar.calibration.speed_profile import read_speed_profile

    speed = read_speed_profile(bag, offset_ns=imu.meta.get("time_offset_ns", 0))
    events = find_events(imu, speed=speed, vehicle=scenario.vehicle,
                         scenario_speed=scenario.speed)
    if not events:
        raise UserError(f"{bag}: no road event found (halfcar events {bag} shows the search)")
    try:
        chosen = select_events(events, args.events)
    except (ValueError, IndexError) as exc:
        raise UserError(f"--events: {exc}") from None
    drives = []
    for e in chosen:
        print(f"[events] event {e.index}: t = {e.time:.2f} s, {e.kind or 'event'}, speed "
              f"{e.speed:.2f} m/s ({e.speed_source}), confidence {e.confidence:.2f}", flush=True)
        drives.append(event_drive(imu, e, vehicle=scenario.vehicle,
                                  name=f"{bag.name} event {e.index}",
                                  speed_profile=None if getattr(args, "constant_speed", False)
                                  else speed))
    return drives


def load_drives(args, scenario, effects):
    """Drives from bags or a simulation, as :class:`halfcar.calibration.measured_drive.Drive`
    objects."""
    from halfcar.calibration.alignment import simulate_drive
    from halfcar.sim.imu import PHONE_NOISE

    bags = args.bags if isinstance(args.bags, list) else ([args.bags] if args.bags else [])
    if args.sim and bags:
        raise UserError("give either BAG or --sim, not both")
    if args.sim:
        from halfcar.cli.simulate import parse_overrides

        truth = scenario.vehicle.replace(**parse_overrides(args.sim_set))
        imu = simulate_drive(truth, scenario.road, scenario.speed, effects,
                             mount=scenario.imu.mount, rate=scenario.imu.rate or 10.0,
                             noise=PHONE_NOISE, t_bump=args.sim_t_bump,
                             duration=args.sim_duration, seed=args.seed)
        return [_to_drive(args, imu, scenario, "simulated")], ["--sim"]
    if not bags:
        raise UserError("give a BAG to read, or --sim to simulate a drive")
    for bag in bags:
        if not bag.exists():
            raise UserError(f"bag not found: {bag}")
    try:
        from halfcar.io.bag_read import read_imu
    except ImportError:
        raise UserError("reading bags needs halfcar.io.bag_read, which this build does not have; "
                        "use --sim") from None
    topic = args.topic or scenario.imu.topic
    drives = []
    for bag in bags:
        if not bag.exists():
            raise UserError(f"bag not found: {bag}")
        try:
            imu = read_imu(bag, topic=topic)
        except (KeyError, LookupError) as exc:
            raise UserError(f"{bag}: no IMU topic {topic or '(any sensor_msgs/Imu)'}: {exc}") \
                from None
        if len(imu) == 0:
            raise UserError(f"{bag}: IMU topic {topic or '(auto)'} has no messages")
        _require_finite(bag, imu)
        warn_topic_overlap(bag, imu, lambda m: print(f"[bag] {m}", flush=True))
        if getattr(args, "events", None) is not None:
            if getattr(args, "estimator", False):
                raise UserError("--events works on the raw IMU channels; drop --estimator")
            drives.extend(event_drives(args, imu, bag, scenario))
        else:
            drives.append(_with_measured_speed(args, _to_drive(args, imu, scenario, bag.name),
                                               bag, imu))
    return drives, [str(b) for b in bags]


def topic_overlap_warnings(bag, imu) -> list[str]:
    """One line for every topic of ``bag`` whose time range does not overlap the IMU's
    (a stream on another clock: a speed hours away, a GPS in local time).

    Header stamps where the message has a header (``header.stamp`` leads the CDR of every
    stamped message), else bag time. ``/truth/*`` is left out: it is stamped with the IMU's
    samples by construction (``estimate`` checks it where it uses it), and reading it
    would double the cost of a long bag.
    """
    import numpy as np

    from halfcar.io.bag_format import typestore
    from halfcar.io.bag_read import bag_info, read_raw

    info = bag_info(bag)
    imu_topic = imu.meta.get("topic")
    off = int(imu.meta.get("time_offset_ns", 0))
    a, b = float(np.nanmin(imu.t)), float(np.nanmax(imu.t))
    out = []
    for tp in info.topics:
        if tp.name == imu_topic or tp.count == 0 or tp.name.startswith("/truth/"):
            continue
        try:  # the Jazzy typestore (~0.2 s to build) only when a topic is to be checked
            fields = typestore().fielddefs[tp.msgtype][1]
            stamped = bool(fields) and fields[0][0] == "header"
        except KeyError:
            stamped = False
        bag_t, raw = read_raw(info.path, tp.name)
        if stamped and all(len(r) >= 12 for r in raw):
            buf = np.frombuffer(b"".join(bytes(r[4:12]) for r in raw), dtype="<i4")
            ns = buf[0::2].astype(np.int64) * 10**9 + buf[1::2].astype(np.uint32)
        else:
            ns = np.asarray(bag_t, np.int64)
        t = (ns - off) / 1e9
        lo, hi = float(t.min()), float(t.max())
        if hi < a or lo > b:
            out.append(f"{bag}: topic {tp.name} spans {lo:.1f} .. {hi:.1f} s, the IMU "
                       f"{imu_topic} {a:.1f} .. {b:.1f} s: they do not overlap "
                       f"({lo - a:+.0f} s apart; another clock?) and {tp.name} is not used")
    return out


def warn_topic_overlap(bag, imu, say) -> None:
    """Say :func:`topic_overlap_warnings` through ``say`` (every command reading a bag)."""
    for line in topic_overlap_warnings(bag, imu):
        say(f"warning: {line}")


def _with_measured_speed(args, drive, bag, imu):
    """The drive with the bag's measured speed as an input of the model, when the bag has a
    speed topic covering the drive and --constant-speed is not given; says which it used
    (halfcar.calibration.measured_drive.with_bag_speed)."""
    if getattr(args, "constant_speed", False) or getattr(args, "estimator", False):
        return drive
    from halfcar.calibration.measured_drive import with_bag_speed

    try:
        return with_bag_speed(drive, bag, imu, say=lambda m: print(f"[speed] {m}", flush=True))
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _require_finite(bag, imu):
    """Refuse a drive with no finite sample (all NaN/inf) with one line, not an IndexError."""
    from halfcar.calibration.measured_drive import require_finite

    try:
        require_finite(bag, imu)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _to_drive(args, imu, scenario, name):
    from halfcar.calibration.measured_drive import drive_from_estimate_series, drive_from_imu

    if not getattr(args, "estimator", False):
        return drive_from_imu(imu, scenario.speed, name=name)
    try:
        from halfcar.estimation import PitchEstimator
    except ImportError:
        raise UserError("--estimator needs halfcar.estimation, which this build does not have") \
            from None
    est = PitchEstimator(mount=scenario.imu.mount).run(imu, speed=scenario.speed)
    return drive_from_estimate_series(est, scenario.speed, name=name)


def check_outputs(outputs, inputs, force: bool):
    """Claim the outputs before any work (halfcar.common.outputs): never an input, around or inside
    one; an existing one only with ``--force``; locked against a concurrent run. Returns the
    claim: write each output with ``with claim.stage(path) as tmp:``."""
    from halfcar.common.outputs import claim_for_run

    return claim_for_run(outputs, [p for p in inputs if p and str(p) != "--sim"], force)


def add_roadfit_arguments(p):
    """Options of the road and noise model (halfcar.calibration.road_shape,
    halfcar.calibration.noise_model; docs/roads.md)."""
    p.add_argument("--fit-road", action="store_true",
                   help="the bump's shape is unknown: fit its height, length and family "
                        "(bump, hump, cushion, pothole, step, ramp; chosen by BIC), the "
                        "scenario's road being the first guess (as road: {type: unknown})")
    p.add_argument("--noise", choices=("white", "coloured"), default="white",
                   help="residual weights: white (one noise std per channel) or coloured (an "
                        "AR model of the background, e.g. a rough road, learned on the quiet "
                        "stretches; default white)")


def roadfit_options(args, scenario):
    """``(scenario, calibrate keyword arguments)`` as ``--fit-road`` / ``--noise`` ask: a new
    scenario whose road is unknown (the given one is not altered) and ``noise``."""
    import dataclasses

    from halfcar.roads.profiles import UnknownRoad

    if getattr(args, "fit_road", False) and not isinstance(scenario.road, UnknownRoad):
        r = scenario.road
        feats = r.features if r is not None else []
        start = float(feats[0][0]) if feats else 5.0
        length = float(feats[-1][1] - feats[0][0]) if feats else 0.5
        height = float(max(abs(getattr(r, "height_m", getattr(r, "depth", 0.05))), 0.005))
        scenario = dataclasses.replace(scenario, road=UnknownRoad(
            height_m=height, length=length if length > 0 else 0.5, start=start))
    return scenario, {"noise": getattr(args, "noise", "white")}


def add_mcap_argument(p):
    """``--mcap FILE``: the measured, model, residual and estimator channels for Foxglove."""
    p.add_argument("--mcap", type=Path, metavar="FILE",
                   help="also write an MCAP file (open it in Foxglove; docs/foxglove.md): the "
                        "measured channels, the model's, the residuals and the estimator's "
                        "output as topics on the bag's clock")


def write_mcap_view(args, claim, views, bag, scenario, say):
    """Write ``args.mcap`` (when given): ``views`` is ``[(prefix, CompareResult)]``, the
    first one's measured channels as ``/measured``, each one's model and residual under its
    prefix (``""``: ``/model``, ``/residual``); the bag's raw IMU as ``/imu`` and the
    estimator's output as ``/estimate`` (when the recording has a gyro), all on the bag's
    clock (its IMU ``time_offset_ns``)."""
    if getattr(args, "mcap", None) is None:
        return
    from halfcar.reports.mcapview import compare_topics, estimator_topic, imu_topic, write_mcap

    offset, topics, notes = 0, [], []
    for i, (prefix, r) in enumerate(views):
        tps = compare_topics(r, prefix)
        topics.extend(tps if i == 0 else [t for t in tps if not t.name.endswith("/measured")])
    if bag is not None:
        from halfcar.io.bag_read import read_imu

        imu = read_imu(bag, topic=getattr(args, "topic", None) or scenario.imu.topic)
        offset = int(imu.meta.get("time_offset_ns", 0))
        topics.append(imu_topic(imu))
        est, why = estimator_topic(imu, scenario)
        notes.append(why)
        if est is not None:
            topics.append(est)
    with claim.stage(args.mcap) as tmp:
        write_mcap(tmp, topics, offset_ns=offset,
                   metadata={"source": str(bag or "--sim"), "time_offset_ns": offset,
                             "topics": ", ".join(t.name for t in topics)})
    say(f"wrote {args.mcap} ({', '.join(t.name for t in topics)}; one clock: the bag's"
        f"{'' if bag is not None else ' (simulated: t = 0 at the start)'})"
        + (f"; {notes[0]}" if notes and notes[0].startswith("no ") else ""))

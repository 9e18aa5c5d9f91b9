"""``halfcar events BAG``: the road events (bumps, humps, potholes) in a long recording."""

from __future__ import annotations

import json
from pathlib import Path

from halfcar.cli import UserError


def register(sub):
    p = sub.add_parser("events", help="find the road events (bumps, potholes...) in a recording")
    p.add_argument("bag", type=Path, metavar="BAG",
                   help="rosbag2 folder with a sensor_msgs/Imu topic")
    p.add_argument("--topic", help="IMU topic (default: the scenario's, else the bag's only one)")
    p.add_argument("--speed-topic",
                   help="speed topic (geometry_msgs/TwistStamped or nav_msgs/Odometry; "
                        "default /speed when present)")
    p.add_argument("--no-speed-topic", action="store_true",
                   help="ignore the bag's speed: speed from the axle delay, else the scenario")
    p.add_argument("--scenario", type=Path,
                   help="scenario YAML: vehicle (wheelbase, modes), IMU topic, fallback speed")
    p.add_argument("--speed", type=float, metavar="M/S",
                   help="fallback speed when neither a speed topic nor the axle delay gives one")
    p.add_argument("--threshold", type=float, default=None,
                   help="envelope/background ratio of an axle crossing (default: "
                        "halfcar.analysis.events.THRESHOLD)")
    p.add_argument("--min-confidence", type=float, default=None,
                   help="drop events below this confidence (default "
                        "halfcar.analysis.events.MIN_CONFIDENCE)")
    p.add_argument("--no-gyro", action="store_true", help="use the accelerometer only")
    p.add_argument("--json", type=Path, metavar="PATH", help="also write the events as JSON")
    p.add_argument("--force", action="store_true", help="replace an existing --json file")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[events] {msg}", flush=True)


def run(args):
    from halfcar.analysis import events as ev
    from halfcar.calibration.speed_profile import read_speed_profile
    from halfcar.io.bag_read import read_imu

    if not args.bag.exists():
        raise UserError(f"bag not found: {args.bag}")
    from halfcar.common.outputs import claim_for_run

    claim = claim_for_run([args.json], [args.bag, args.scenario], args.force)
    vehicle, topic, fallback = None, args.topic, args.speed
    if args.scenario is not None:
        from halfcar.io.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        vehicle = scenario.vehicle
        topic = topic or scenario.imu.topic
        fallback = fallback if fallback is not None else scenario.speed
    if fallback is not None and not (fallback > 0):
        raise UserError(f"--speed must be > 0 m/s; got {fallback!r}")
    _say(f"reading {args.bag}")
    imu = read_imu(args.bag, topic=topic)
    if len(imu) == 0:
        raise UserError(f"{args.bag}: IMU topic {imu.meta.get('topic')} has no messages")
    profile = None
    if not args.no_speed_topic:
        profile = read_speed_profile(args.bag, args.speed_topic,
                                     offset_ns=int(imu.meta.get("time_offset_ns", 0)))
    span = float(imu.t.max() - imu.t.min()) if len(imu) > 1 else 0.0
    _say(f"{len(imu)} IMU samples on {imu.meta.get('topic')} over {span:.1f} s; speed: "
         + (profile.source if profile is not None else
            "none in the bag (axle delay, else " + (f"{fallback:g} m/s)" if fallback else
                                                    "unknown)")))
    kw = {}
    if args.threshold is not None:
        kw["threshold"] = args.threshold
    if args.min_confidence is not None:
        kw["min_confidence"] = args.min_confidence
    scan = ev.scan_events(imu, speed=profile, vehicle=vehicle, scenario_speed=fallback,
                          use_gyro=False if args.no_gyro else None, **kw)
    for note in scan.notes:
        _say(note)
    _say(f"{len(scan.events)} event(s) from {scan.n_candidates} candidate crossing(s)")
    print(f"{'#':>3} {'time_s':>9} {'rear_s':>9} {'kind':<8} {'sign':>4} {'conf':>5} "
          f"{'speed_m/s':>9}  {'speed_from':<12} window_s")
    for e in scan.events:
        rear = f"{e.rear_time:9.2f}" if e.rear_time is not None else f"{'-':>9}"
        speed = f"{e.speed:9.2f}" if e.speed is not None else f"{'-':>9}"
        a, b = e.window()
        print(f"{e.index:>3} {e.time:9.2f} {rear} {e.kind or '?':<8} {e.sign:>+4d} "
              f"{e.confidence:5.2f} {speed}  {e.speed_source or '-':<12} {a:.2f}..{b:.2f}")
    if args.json is not None:
        d = scan.to_dict()
        d["bag"] = str(args.bag)
        d["speed_profile"] = profile.to_dict() if profile is not None else None
        with claim.stage(args.json) as tmp:
            tmp.write_text(json.dumps(d, indent=1, default=_json_default) + "\n")
        _say(f"wrote {args.json}")
    return 0


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)

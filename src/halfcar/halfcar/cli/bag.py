"""``halfcar bag``: info, record, play and convert rosbag2 files (docs/bags.md).

``info``, ``convert`` and ``record --from-sim`` run without ROS. ``play`` and
DDS ``record`` import the ROS adapter :mod:`halfcar_sim.bag_tools` lazily, so
the core never imports rclpy.
"""

from __future__ import annotations

import json
import math
from datetime import UTC
from pathlib import Path

from halfcar.cli.simulate import speed_arg
from halfcar.io.bag_format import STORAGES
from halfcar.sim.solver import DEFAULT_SPEED


def _bag_tools(what):
    """The ROS adapter, an optional runtime dependency (halfcar_sim depends on halfcar)."""
    import importlib

    try:
        return importlib.import_module("halfcar_sim.bag_tools")
    except ImportError as exc:
        raise ValueError(f"{what} needs ROS 2 (rclpy) and the halfcar_sim package ({exc})"
                         ) from None


def register(sub):
    p = sub.add_parser("bag", help="inspect, record, play and convert rosbag2 files")
    bag = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)

    i = bag.add_parser("info", help="topics, types, counts, duration and storage of a bag")
    i.add_argument("bag", type=Path)
    i.add_argument("--json", action="store_true", help="print JSON instead of a table")
    i.set_defaults(func=run_info)

    x = bag.add_parser("reindex", help="rebuild the metadata of a bag whose recorder died "
                       "(like ros2 bag reindex)")
    x.add_argument("bag", type=Path)
    x.set_defaults(func=run_reindex)

    c = bag.add_parser("convert", help="copy a bag into another storage (sqlite3 <-> mcap)")
    c.add_argument("src", type=Path)
    c.add_argument("dst", type=Path)
    c.add_argument("--storage", choices=STORAGES, required=True, help="storage of DST")
    c.add_argument("--force", action="store_true",
                   help="replace DST if it is a bag (never SRC, or a folder around or in it)")
    c.set_defaults(func=run_convert)

    r = bag.add_parser("record", help="record the simulator's output (directly or over DDS)")
    r.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create")
    r.add_argument("--storage", choices=STORAGES, default="sqlite3")
    r.add_argument("--force", action="store_true",
                   help="replace OUTPUT if it is a bag (also a dead recording's folder)")
    r.add_argument("--from-sim", action="store_true",
                   help="run the simulation in-process and write its IMU and truth (no DDS)")
    s = r.add_argument_group("--from-sim drive")
    s.add_argument("--speed", type=speed_arg, default=DEFAULT_SPEED, metavar="SPEED",
                   help="speed: m/s, or with a unit (10km/h, 3mph)")
    s.add_argument("--road", default='{"type": "bump"}',
                   help='road as JSON, e.g. \'{"type": "bump", "height": 0.04}\' or a name')
    s.add_argument("--imu-rate", type=float, default=10.0, help="IMU rate (Hz)")
    s.add_argument("--noise", default="phone", help="noise preset: phone, imu, none")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--sim-duration", type=float, default=None, help="simulated time (s)")
    s.add_argument("--mount-position", type=_triple, default=(0.0, 0.0, 0.0),
                   metavar="X,Y,Z", help="phone lever arm from the CoG (m)")
    s.add_argument("--mount-rpy-deg", "--mount-rpy", dest="mount_rpy", type=_triple,
                   default=(0.0, 0.0, 0.0), metavar="R,P,Y",
                   help="phone roll,pitch,yaw in the body frame, in DEGREES (the ROS "
                   "parameters imu.roll/pitch/yaw are radians)")
    s.add_argument("--orientation", action="store_true", help="fill Imu.orientation")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a vehicle parameter, e.g. --set kfs=80000")
    s.add_argument("--topic", default="/imu", help="IMU topic")
    s.add_argument("--no-truth", action="store_true", help="leave the /truth/* topics out")
    d = r.add_argument_group("DDS recording")
    d.add_argument("--topics", nargs="+", default=None,
                   help="topics to record (default /imu and every /truth/* found)")
    d.add_argument("--duration", type=float, default=None,
                   help="stop this many seconds after the first message")
    d.add_argument("--count", type=int, default=None, help="stop after N messages in all")
    d.add_argument("--idle", type=float, default=None,
                   help="stop after this many seconds without a message")
    d.add_argument("--wait-timeout", type=float, default=30.0,
                   help="seconds to wait for the topics to appear")
    d.add_argument("--qos-reliability", choices=["reliable", "best_effort"], default="reliable")
    d.add_argument("--qos-depth", type=int, default=1000)
    r.set_defaults(func=run_record)

    y = bag.add_parser("play", help="publish a bag into the ROS graph, like ros2 bag play")
    y.add_argument("bag", type=Path)
    y.add_argument("-r", "--rate", type=float, default=1.0,
                   help="speed factor (inf = as fast as possible)")
    y.add_argument("-l", "--loop", action="store_true", help="start again at the end")
    y.add_argument("--loops", type=int, default=None, help="with --loop: stop after N passes")
    y.add_argument("--start-offset", type=float, default=0.0,
                   help="skip this many seconds from the start")
    y.add_argument("--duration", type=float, default=None, help="play this many bag seconds")
    y.add_argument("--topics", nargs="+", default=None, help="play only these topics")
    y.add_argument("--remap", "-m", action="append", default=[], metavar="OLD:=NEW",
                   help="publish topic OLD as NEW (repeatable)")
    y.add_argument("--clock", type=float, nargs="?", const=40.0, default=None, metavar="HZ",
                   help="publish /clock (default 40 Hz, and with every message)")
    y.add_argument("--start-paused", action="store_true",
                   help="wait for the ~/resume service (std_srvs/Trigger) or Enter")
    y.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="wait until every topic has N subscribers before playing")
    y.add_argument("--wait-timeout", type=float, default=30.0,
                   help="seconds to wait for subscribers")
    y.add_argument("--qos-reliability", choices=["reliable", "best_effort"], default="reliable")
    y.add_argument("--qos-depth", type=int, default=1000)
    y.add_argument("--node-name", default="halfcar_bag_player")
    y.set_defaults(func=run_play)


def _triple(text):
    parts = text.split(",")
    try:
        vals = tuple(float(v) for v in parts)
    except ValueError:
        raise ValueError(f"expected three numbers X,Y,Z; got {text!r}") from None
    if len(vals) != 3:
        raise ValueError(f"expected three numbers X,Y,Z; got {text!r}")
    return vals


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"  # pragma: no cover


def _stamp(ns: int) -> str:
    """``Dec 17 2026 16:00:00.123456789 (1797...)``, as ros2 bag info writes it (UTC here)."""
    from datetime import datetime

    sec, frac = divmod(int(ns), 1_000_000_000)
    d = datetime.fromtimestamp(sec, tz=UTC)
    return f"{d:%b %d %Y %H:%M:%S}.{frac:09d} UTC ({sec}.{frac:09d})"


def format_info(info) -> str:
    """``halfcar bag info`` laid out like ``ros2 bag info``."""
    p = Path(info.path)
    files = sorted(f for f in (p.iterdir() if p.is_dir() else [p])
                   if f.suffix in (".db3", ".mcap"))
    size = sum(f.stat().st_size for f in (p.iterdir() if p.is_dir() else [p]) if f.is_file())
    pad = " " * 19
    dur_ns = info.end_ns - info.start_ns if info.message_count else 0
    lines = [f"Files:             {files[0].name if files else '(none)'}",
             *[pad + f.name for f in files[1:]],
             f"Bag size:          {_size(size)}",
             f"Storage id:        {info.storage}",
             f"Duration:          {dur_ns // 1_000_000_000}.{dur_ns % 1_000_000_000:09d}s",
             f"Start:             {_stamp(info.start_ns)}",
             f"End:               {_stamp(info.end_ns)}",
             f"Messages:          {info.message_count}"]
    topics = info.topics
    if not topics:
        lines.append("Topic information: ")
    w_name = max((len(t.name) for t in topics), default=0)
    w_type = max((len(t.msgtype) for t in topics), default=0)
    w_count = max((len(str(t.count)) for t in topics), default=0)
    for k, t in enumerate(topics):
        head = "Topic information: " if k == 0 else pad
        lines.append(f"{head}Topic: {t.name:<{w_name}} | Type: {t.msgtype:<{w_type}} | "
                     f"Count: {t.count:<{w_count}} | Serialization Format: "
                     f"{t.serialization_format}")
    return "\n".join(lines)


def run_info(args):
    from halfcar.io.bag_read import bag_info

    info = bag_info(args.bag)
    print(json.dumps(info.to_dict(), indent=2) if args.json else format_info(info))
    return 0


def run_reindex(args):
    from halfcar.io.bag_repair import reindex_bag

    info = reindex_bag(args.bag)
    print(f"reindexed {args.bag}: {info.message_count} messages on {len(info.topics)} "
          f"topic(s), {info.duration:.3f} s")
    return 0


def run_convert(args):
    from halfcar.io.bag_read import bag_info
    from halfcar.io.bag_repair import convert_bag

    out = convert_bag(args.src, args.dst, args.storage, overwrite=args.force)
    info = bag_info(out)
    print(f"wrote {out} ({info.storage}, {info.message_count} messages)")
    return 0


def _parse_road(text):
    text = text.strip()
    if text.startswith("{"):
        try:
            road = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--road: not valid JSON ({exc}): {text!r}") from None
        if not isinstance(road, dict):
            raise ValueError(f"--road must be a JSON object; got {text!r}")
        return road
    return {"type": text}


def run_record(args):
    if args.from_sim:
        return _record_from_sim(args)
    from halfcar.common.outputs import check_output

    check_output(args.output, (), args.force)  # before waiting for topics
    if args.topics:
        from halfcar.io.bag_play import check_topic_name

        args.topics = [check_topic_name(t, "--topics") for t in args.topics]
    bag_tools = _bag_tools("recording over DDS (or use --from-sim, which needs no ROS)")
    for name in ("duration", "idle", "wait_timeout"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be > 0 s; got {v!r}")
    if args.count is not None and args.count < 1:
        raise ValueError(f"--count must be >= 1; got {args.count!r}")
    counts = bag_tools.record(args.output, args.topics, storage=args.storage,
                              duration=args.duration, count=args.count, idle=args.idle,
                              wait_timeout=args.wait_timeout,
                              reliability=args.qos_reliability, depth=args.qos_depth,
                              overwrite=args.force)
    print(f"wrote {args.output}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _record_from_sim(args):
    from halfcar.cli.simulate import check_request, parse_overrides
    from halfcar.common.outputs import claim_for_run
    from halfcar.io.bag_write import write_imu_bag
    from halfcar.roads.profiles import road_from_dict
    from halfcar.sim.drive_recipe import DriveRecipe
    from halfcar.vehicle.params import VehicleParams

    # sized before simulating: the solver runs at 1000 Hz over the crossing time
    check_request(VehicleParams().replace(**parse_overrides(args.set)),
                  road_from_dict(_parse_road(args.road)), args.speed, args.sim_duration, 1000.0,
                  what="bag record --from-sim")
    c = claim_for_run([args.output], (), args.force)  # checked before simulating
    recipe = DriveRecipe(vehicle=parse_overrides(args.set), road=_parse_road(args.road),
                         speed=args.speed, rate=args.imu_rate, noise=args.noise,
                         mount_position=args.mount_position, mount_rpy_deg=args.mount_rpy,
                         seed=args.seed, duration=args.sim_duration,
                         with_orientation=args.orientation)
    imu, truth = recipe.simulate()
    with c.stage(args.output) as tmp:
        write_imu_bag(tmp, imu, topic=args.topic, storage=args.storage,
                      truth=None if args.no_truth else truth)
    out = args.output
    print(f"wrote {out}: {len(imu)} Imu samples on {args.topic} at {args.imu_rate:g} Hz"
          + ("" if args.no_truth else " + ground truth on /truth/*"))
    return 0


def run_play(args):
    import sys

    from halfcar.io.bag_play import PlayOptions, PlayReport, parse_remaps

    options = PlayOptions(rate=args.rate, loop=args.loop, loops=args.loops,
                          start_offset=args.start_offset, duration=args.duration,
                          remap=parse_remaps(args.remap), topics=args.topics, clock=args.clock,
                          start_paused=args.start_paused,
                          wait_for_subscribers=args.wait_for_subscribers,
                          wait_timeout=args.wait_timeout, reliability=args.qos_reliability,
                          depth=args.qos_depth, node_name=args.node_name)
    bag_tools = _bag_tools("playing into the ROS graph")
    report = PlayReport(options.rate)
    try:
        n = bag_tools.play(args.bag, options, report)
    except TimeoutError as exc:
        raise ValueError(str(exc)) from None
    print(f"played {n} messages from {args.bag}: {report.summary()}")
    for line in report.problems:
        print(f"warning: {line}", file=sys.stderr)
    return 0

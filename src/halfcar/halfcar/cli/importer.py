"""``halfcar import FORMAT FILE -o BAG``: a phone log to a rosbag2 (Imu, speed, GPS).

Formats: ``phyphox`` (zip, folder or CSV), ``sensor-logger`` (zip or folder of
CSVs), ``sensorlog`` (iOS SensorLog CSV), ``androsensor`` (CSV),
``matlab-mobile`` (CSV export or struct .mat). Output in the REP-103 vehicle
frame: ``sensor_msgs/msg/Imu`` on ``--topic`` (gyro absent: covariance[0] = -1),
and when the recording has them ``geometry_msgs/msg/TwistStamped`` speed on
``--speed-topic`` and ``sensor_msgs/msg/NavSatFix`` on ``--fix-topic``. Units,
axes and signs per app in docs/bags.md.
"""

from __future__ import annotations

from pathlib import Path

from halfcar.io.bag_format import FIX_TOPIC, SPEED_TOPIC, STORAGES

FORMATS = ("phyphox", "sensor-logger", "sensorlog", "androsensor", "matlab-mobile")
_GYRO_FILE = ("matlab-mobile", "phyphox")


def register(sub):
    from halfcar.io.importers import DEFAULT_MOUNT, MOUNT_PRESETS

    p = sub.add_parser("import", help="convert a phone IMU log to a rosbag2 (vehicle frame)")
    p.add_argument("format", choices=FORMATS)
    p.add_argument("file", type=Path, help="the app's export (CSV, zip, folder or .mat)")
    p.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create")
    p.add_argument("--gyro", type=Path, default=None,
                   help="separate gyroscope file (matlab-mobile CSV, phyphox export)")
    p.add_argument("--mount", "--mount-rpy-deg", dest="mount", default=DEFAULT_MOUNT,
                   help=f"phone attitude in the vehicle: {', '.join(MOUNT_PRESETS)} or "
                        "'ROLL,PITCH,YAW' in degrees (default %(default)s)")
    p.add_argument("--platform", choices=["auto", "android", "ios"], default="auto",
                   help="sensor-logger: phone platform (default: from Metadata.csv)")
    std = p.add_mutually_exclusive_group()
    std.add_argument("--standardised", dest="standardised", action="store_const", const=True,
                     default=None, help="sensor-logger: 'Standardise Units & Frames' was on "
                                        "(default: Metadata.csv's standardisation column)")
    std.add_argument("--not-standardised", dest="standardised", action="store_const",
                     const=False, help="sensor-logger: it was off")
    p.add_argument("--linear", choices=["refuse", "add-gravity"], default="refuse",
                   help="phyphox 'Acceleration without g': refuse (default) or add +g on the "
                        "vehicle z (exact only for a level phone)")
    p.add_argument("--base", choices=["accel", "gyro"], default="accel",
                   help="stream whose timestamps are kept (default accel)")
    p.add_argument("--method", choices=["linear", "nearest"], default="linear",
                   help="interpolation of the other stream (default linear)")
    p.add_argument("--accel-scale", type=float, default=1.0,
                   help="extra factor on the acceleration, e.g. -9.80665 for raw iOS g values")
    p.add_argument("--topic", default="/imu")
    p.add_argument("--speed-topic", default=SPEED_TOPIC,
                   help="geometry_msgs/TwistStamped speed topic (default %(default)s)")
    p.add_argument("--fix-topic", default=FIX_TOPIC,
                   help="sensor_msgs/NavSatFix topic (default %(default)s)")
    p.add_argument("--frame-id", default="base_link", help="header.frame_id of the messages")
    p.add_argument("--storage", choices=STORAGES, default="sqlite3")
    p.add_argument("--force", action="store_true", help="replace OUTPUT if it is a bag")
    p.set_defaults(func=run)


def load(args):
    from halfcar.io.importers import importers

    kwargs = {"mount": args.mount, "base": args.base, "method": args.method,
              "accel_scale": args.accel_scale}
    fmt = args.format
    if args.gyro is not None and fmt not in _GYRO_FILE:
        raise ValueError(f"--gyro is for {' and '.join(_GYRO_FILE)} only ({fmt} keeps the "
                         "gyroscope in the same export)")
    if fmt != "sensor-logger" and (args.platform != "auto" or args.standardised is not None):
        raise ValueError("--platform/--standardised apply to sensor-logger only")
    if fmt != "phyphox" and args.linear != "refuse":
        raise ValueError("--linear applies to phyphox only")
    if fmt == "sensor-logger":
        kwargs.update(platform=args.platform, standardised=args.standardised)
    if fmt in _GYRO_FILE:
        kwargs["gyro"] = args.gyro
    if fmt == "phyphox":
        kwargs["linear"] = args.linear
    return importers()[fmt](args.file, **kwargs)


def run(args):
    from halfcar.common.outputs import claim_for_run
    from halfcar.io.bag_write import write_imu_bag

    # checked before reading: never over (or around) the phone log, existing only with --force
    out = claim_for_run([args.output], [args.file, args.gyro], args.force)
    imu = load(args)
    imu.frame_id = args.frame_id
    print(imu.meta["import_report"])
    extra = {}
    if "speed" in imu.meta:
        extra[args.speed_topic] = imu.meta["speed"]
    if "fix" in imu.meta:
        extra[args.fix_topic] = imu.meta["fix"]
    with out.stage(args.output) as tmp:
        write_imu_bag(tmp, imu, topic=args.topic, storage=args.storage, extra=extra)
    what = [f"{len(imu)} sensor_msgs/Imu on {args.topic} (frame {args.frame_id}"
            + (", no gyroscope: angular_velocity_covariance[0] = -1)" if imu.gyro is None
               else ")")]
    if args.speed_topic in extra:
        what.append(f"{len(extra[args.speed_topic])} geometry_msgs/TwistStamped speed on "
                    f"{args.speed_topic}")
    if args.fix_topic in extra:
        what.append(f"{len(extra[args.fix_topic])} sensor_msgs/NavSatFix on {args.fix_topic}")
    print(f"wrote {args.output}: " + "; ".join(what))
    return 0

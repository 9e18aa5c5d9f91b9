"""``halfcar import FORMAT FILE -o BAG``: a phone log to a rosbag2 of sensor_msgs/Imu.

Formats: ``matlab-mobile`` (CSV export or struct .mat), ``sensor-logger`` (zip
of CSVs), ``phyphox`` (CSV or zip). Output in the REP-103 vehicle frame; units,
axes and signs per app in docs/bags.md.
"""

from __future__ import annotations

from pathlib import Path

from ..bagio import STORAGES

FORMATS = ("matlab-mobile", "sensor-logger", "phyphox")


def register(sub):
    from ..importers import DEFAULT_MOUNT, MOUNT_PRESETS

    p = sub.add_parser("import", help="convert a phone IMU log to a rosbag2 (vehicle frame)")
    p.add_argument("format", choices=FORMATS)
    p.add_argument("file", type=Path, help="the app's export (CSV, zip or .mat)")
    p.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create")
    p.add_argument("--gyro", type=Path, default=None,
                   help="separate gyroscope file (matlab-mobile CSV, phyphox)")
    p.add_argument("--mount", default=DEFAULT_MOUNT,
                   help=f"phone attitude in the vehicle: {', '.join(MOUNT_PRESETS)} or "
                        "'ROLL,PITCH,YAW' in degrees (default %(default)s)")
    p.add_argument("--platform", choices=["auto", "android", "ios"], default="auto",
                   help="sensor-logger: phone platform (default: from Metadata.csv)")
    p.add_argument("--standardised", action="store_true",
                   help="sensor-logger: 'Standardise Units & Frames' was on")
    p.add_argument("--base", choices=["accel", "gyro"], default="accel",
                   help="stream whose timestamps are kept (default accel)")
    p.add_argument("--method", choices=["linear", "nearest"], default="linear",
                   help="interpolation of the other stream (default linear)")
    p.add_argument("--accel-scale", type=float, default=1.0,
                   help="extra factor on the acceleration, e.g. -9.80665 for raw iOS g values")
    p.add_argument("--topic", default="/imu")
    p.add_argument("--frame-id", default="base_link", help="header.frame_id of the messages")
    p.add_argument("--storage", choices=STORAGES, default="sqlite3")
    p.add_argument("--force", action="store_true", help="replace OUTPUT if it is a bag")
    p.set_defaults(func=run)


def load(args):
    from ..importers import importers

    kwargs = {"mount": args.mount, "base": args.base, "method": args.method,
              "accel_scale": args.accel_scale}
    if args.format == "sensor-logger":
        if args.gyro is not None:
            raise ValueError("--gyro is not used by sensor-logger (the zip holds Gyroscope.csv)")
        kwargs.update(platform=args.platform, standardised=args.standardised)
    else:
        if args.platform != "auto" or args.standardised:
            raise ValueError("--platform/--standardised apply to sensor-logger only")
        kwargs["gyro"] = args.gyro
    return importers()[args.format](args.file, **kwargs)


def run(args):
    from ..bagio import write_imu_bag
    from ..outputs import claim_for_run

    # checked before reading: never over (or around) the phone log, existing only with --force
    out = claim_for_run([args.output], [args.file, args.gyro], args.force)
    imu = load(args)
    imu.frame_id = args.frame_id
    print(imu.meta["import_report"])
    with out.stage(args.output) as tmp:
        write_imu_bag(tmp, imu, topic=args.topic, storage=args.storage)
    print(f"wrote {args.output}: {len(imu)} sensor_msgs/Imu on {args.topic} "
          f"(frame {args.frame_id})")
    return 0

"""``halfcar batch``: calibrate and diagnose a fleet of drives; one Parquet table.

Each drive (a bag given on the command line with ``--scenario``, or a line of a
``--manifest`` that names its car, date and scenario) is calibrated and
diagnosed as ``halfcar diagnose`` does, in this process or on a Dask cluster
(``--workers N``: N local processes; ``--scheduler ADDRESS``: a running
cluster, docs/scale.md), with the same numbers either way. The table (one row
per drive: calibration with standard errors, fit %, verdict, effect
magnitudes) goes to ``--out``; the fleet summary (outliers, coefficients
drifting per car over time) is printed and written beside it.
"""

from __future__ import annotations

from pathlib import Path

from halfcar.cli import UserError

from ._executor import add_executor_arguments, executor_from_args


def register(sub):
    """Add ``halfcar batch`` to the sub-parsers ``sub``."""
    p = sub.add_parser("batch", help="calibrate and diagnose a fleet of drives (Parquet table)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("bags", nargs="*", type=Path, metavar="BAG",
                   help="rosbag2 folders (one drive each), with --scenario")
    p.add_argument("--scenario", type=Path,
                   help="scenario YAML of the BAGs (and of manifest drives that name none)")
    p.add_argument("--manifest", type=Path, metavar="FLEET.yaml|csv",
                   help="the drives with their car, date and scenario (docs/scale.md)")
    p.add_argument("--car", default="", help="car name of the BAGs given on the command line")
    p.add_argument("--out", type=Path, default=Path("out/batch.parquet"),
                   help="result table (Parquet; default out/batch.parquet); the summary is "
                        "written beside it as .summary.md")
    p.add_argument("--candidates",
                   help="comma-separated effects to try (default: the library; 'none': "
                        "calibrate only)")
    p.add_argument("--topic", help="IMU topic (overrides imu.topic of the scenarios)")
    p.add_argument("--constant-speed", action="store_true",
                   help="ignore the bags' speed topic: simulate at the scenario's speed")
    add_executor_arguments(p)
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=run)


def _say(msg):
    print(f"[batch] {msg}", flush=True)


def tasks_from_args(args) -> list:
    """The drives the command line names, as :class:`halfcar.loop.batch.DriveTask`."""
    from halfcar.loop.batch import DriveTask, read_manifest

    if args.candidates is not None and args.candidates.strip().lower() == "none":
        cands = ()
    else:
        from halfcar.loop.lab import candidate_names

        cands = candidate_names(args.candidates)
        cands = None if cands is None else tuple(cands)
    opts = {"candidates": cands, "topic": args.topic, "constant_speed": args.constant_speed}
    tasks = []
    if args.bags:
        if args.scenario is None:
            raise UserError("BAGs need --scenario (or list them in a --manifest)")
        tasks += [DriveTask(bag=str(b), scenario=str(args.scenario), car=args.car, **opts)
                  for b in args.bags]
    if args.manifest is not None:
        try:
            tasks += read_manifest(args.manifest, scenario=args.scenario, **opts)
        except ValueError as exc:
            raise UserError(f"--manifest: {exc}") from None
    if not tasks:
        raise UserError("give BAGs with --scenario, or --manifest FLEET.yaml|csv")
    for t in tasks:
        if not Path(t.scenario).is_file():
            raise UserError(f"scenario not found: {t.scenario} (drive {t.bag})")
    return tasks


def run(args):
    """``halfcar batch``: write the fleet's Parquet table and its summary; exit 1 if a drive
    failed.
    """
    from halfcar.common import outputs
    from halfcar.loop.batch import fleet_summary, run_batch, write_table

    tasks = tasks_from_args(args)
    if args.out.suffix.lower() != ".parquet":
        raise UserError(f"--out: the table is Parquet; give a .parquet file, got {args.out}")
    summary_path = args.out.with_suffix(".summary.md")
    inputs = [*(Path(t.bag) for t in tasks), *{Path(t.scenario) for t in tasks},
              *([args.manifest] if args.manifest else [])]
    claim = outputs.claim_for_run([args.out, summary_path], inputs, args.force)

    def progress(done, total, row):
        what = (f"error: {row['error']}" if row["status"] != "ok" else
                f"{row['verdict']} (fit {row['fit_percent_mean']:.1f} %)")
        _say(f"{done}/{total} ({100 * done / total:.0f} %) {row['drive']}: {what}")

    with executor_from_args(args) as ex:
        _say(f"{len(tasks)} drive(s) on {ex.describe()}")
        table = run_batch(tasks, ex, progress)
    summary = fleet_summary(table)
    with claim.stage(args.out) as tmp:
        write_table(table, tmp)
    with claim.stage(summary_path) as tmp:
        tmp.write_text(summary.to_markdown())
    print()
    for line in summary.lines:
        print(f"  {line}")
    _say(f"wrote {args.out} ({len(table)} rows) and {summary_path}")
    return 1 if summary.errors else 0

#!/usr/bin/env python3
"""Events in the 10-minute drive: hit rate, false events, time and peak memory (issue 10 targets).

For the bundled long drive (bags/make_long_drive.py: 600 s, ISO 8608 class B road,
8-12 bumps/humps/potholes, braking and acceleration, cup-holder phone) at 100 Hz and
at 400 Hz, each in a fresh subprocess (so ``resource.getrusage`` gives that run's own
peak RSS):

* ``import``: read the bag's ``/imu`` and ``/speed`` (halfcar.io.bag_read,
  halfcar.calibration.speed_profile)
  -- the **baseline**: the least any tool must do with the recording;
* ``events``: :func:`halfcar.analysis.events.scan_events` on the raw series;
* ``compare``: :func:`halfcar.analysis.compare.compare` on every event's sub-drive
  (:func:`compare_event`, the one adapter to change if compare's API changes), with the
  event's true shape as the road (shape fitting is another item) and the scenario's mount.

Targets: found >= 95 % with <= 1 false event per 10 min; import + events + compare
<= 60 s and <= 1 GB peak RSS at 100 Hz, <= 2 GB at 400 Hz. Times are wall-clock on
this (shared) machine; ratios are against the import baseline of the same run.

Usage: ``python bench/bench_events.py [--rates 100,400] [--road-class B] [--seed 7]
[--no-compare]``. The drives are built once into out/cache (gitignored).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 60.0
TARGET_RSS = {100: 1e9, 400: 2e9}


def _generator():
    spec = importlib.util.spec_from_file_location("make_long_drive",
                                                  ROOT / "bags" / "make_long_drive.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def compare_event(imu, event, vehicle, road, mount):
    """Model vs measurement on one event's sub-drive (the single adapter to
    halfcar.analysis.compare)."""
    from halfcar.analysis.compare import compare
    from halfcar.analysis.events import event_drive

    return compare(event_drive(imu, event, vehicle=vehicle), vehicle, road, mount=mount)


def child(paths: dict, do_compare: bool) -> dict:
    """One measured run (called in a fresh interpreter)."""
    import resource

    import numpy as np

    t0 = time.perf_counter()
    c0 = time.process_time()
    from halfcar.analysis.events import match_truth, scan_events
    from halfcar.calibration.speed_profile import read_speed_profile
    from halfcar.io.bag_read import read_imu
    from halfcar.sim.imu import ImuMount
    from halfcar.vehicle.params import VehicleParams

    imu = read_imu(paths["bag"])
    profile = read_speed_profile(paths["bag"], offset_ns=imu.meta["time_offset_ns"])
    t1 = time.perf_counter()
    rss_import = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    scan = scan_events(imu, speed=profile)
    t2 = time.perf_counter()
    truth = json.loads(Path(paths["truth"]).read_text())
    tev = truth["events"]
    m = match_truth(scan.events, [e["t_front_s"] for e in tev],
                    truth_ends=[e["t_front_end_s"] for e in tev])
    n_cmp, n_cmp_fail, fits, dt_bump = 0, 0, [], []
    if do_compare:
        ld = _generator()
        vehicle = VehicleParams()
        mount = ImuMount(tuple(truth["mount_position_m"]),
                         tuple(np.radians(truth["mount_rpy_deg"]).tolist()))
        for e in scan.events:
            te = min(tev, key=lambda x: abs(x["t_front_s"] - e.time))
            road = ld.event_road(ld.EventShape(te["kind"], te["height_m"], te["width_m"], 5.0))
            n_cmp += 1
            try:
                r = compare_event(imu, e, vehicle, road, mount)
            except ValueError as exc:
                n_cmp_fail += 1
                print(f"  compare on event {e.index} failed: {exc}", file=sys.stderr)
                continue
            fits.append(r.channels["accel_z"]["fit_percent"])
            dt_bump.append(abs(r.nuisance["t_bump"] - te["t_front_s"]))
    t3 = time.perf_counter()
    cpu = time.process_time() - c0
    kinds_ok = sum(1 for e in scan.events
                   for te in tev if te["t_front_s"] - 0.3 <= e.time <= te["t_front_end_s"] + 0.3
                   and e.kind == te["kind"])
    return {"samples": len(imu), "rate_hz": imu.rate, "n_true": m["n_true"],
            "n_found": m["n_found"], "recall": m["recall"], "n_false": m["n_false"],
            "max_abs_time_error_s": m["max_abs_time_error"], "kinds_right": kinds_ok,
            "speed_source": scan.speed_source,
            "t_import_s": t1 - t0, "t_events_s": t2 - t1, "t_compare_s": t3 - t2,
            "t_total_s": t3 - t0, "cpu_total_s": cpu, "n_compare": n_cmp,
            "n_compare_failed": n_cmp_fail,
            "median_fit_accel_z": float(np.median(fits)) if fits else None,
            "max_t_bump_error_s": float(max(dt_bump)) if dt_bump else None,
            "rss_import_bytes": rss_import,
            "rss_peak_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="100,400")
    ap.add_argument("--road-class", default="B")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--no-compare", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        spec = json.loads(a.child)
        print(json.dumps(child(spec["paths"], spec["compare"])))
        return 0
    ld = _generator()
    ok = True
    rows = []
    for rate in [int(r) for r in a.rates.split(",")]:
        t0 = time.perf_counter()
        paths = ld.ensure_long_drive(a.duration, float(rate), seed=a.seed,
                                     road_class=a.road_class)
        t_gen = time.perf_counter() - t0
        spec = {"paths": {k: str(v) for k, v in paths.items()}, "compare": not a.no_compare}
        out = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)],
                             capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            return 1
        if out.stderr.strip():
            print(out.stderr.strip(), file=sys.stderr)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r["rate"] = rate
        rows.append(r)
        target_rss = TARGET_RSS.get(rate, 2e9)
        hit = r["recall"] >= 0.95 and r["n_false"] <= a.duration / 600.0
        fast = r["t_total_s"] <= TARGET_S
        small = r["rss_peak_bytes"] <= target_rss
        ok &= hit and fast and small
        base = r["t_import_s"]
        print(f"== {a.duration:g} s drive at {rate} Hz, ISO 8608 class {a.road_class}, seed "
              f"{a.seed} ({r['samples']} samples; built/cached in {t_gen:.1f} s)")
        print(f"  events: found {r['n_found']}/{r['n_true']} ({100 * r['recall']:.0f} %), "
              f"{r['n_false']} false, max time error {r['max_abs_time_error_s']:.3f} s, "
              f"kind right {r['kinds_right']}/{r['n_found']}, speed from {r['speed_source']}"
              f"  [{'ok' if hit else 'MISSED'}: >= 95 %, <= 1 false / 10 min]")
        print(f"  time: import (baseline) {base:.2f} s, events {r['t_events_s']:.2f} s "
              f"({r['t_events_s'] / base:.2f} x import), compare x{r['n_compare']} "
              f"{r['t_compare_s']:.1f} s ({r['n_compare_failed']} failed), total "
              f"{r['t_total_s']:.1f} s wall, {r['cpu_total_s']:.1f} s CPU "
              f"[{'ok' if fast else 'OVER'}: <= {TARGET_S:.0f} s wall]")
        if r["median_fit_accel_z"] is not None:
            print(f"  compare: median accel z fit {r['median_fit_accel_z']:.1f} %, worst bump "
                  f"arrival error {r['max_t_bump_error_s']:.3f} s")
        print(f"  peak RSS {r['rss_peak_bytes'] / 1e6:.0f} MB (after import "
              f"{r['rss_import_bytes'] / 1e6:.0f} MB) [{'ok' if small else 'OVER'}: <= "
              f"{target_rss / 1e9:.0f} GB]")
    print("all targets met" if ok else "some targets missed (see above)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

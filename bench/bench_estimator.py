"""Accuracy and cost of the pitch estimator against the ``ahrs`` package's filters.

Every filter sees the same simulated drives (same samples, same run), in the
vehicle frame given by the same mount calibration, and starts from the same
accelerometer tilt. The ``ahrs`` filters' gains are chosen on a separate tuning
drive (other speed, other noise seed) from a small grid, then frozen for the test
drives. Errors are over the bump window: 1 s before the front tyre reaches the
bump to the end of the 5 s settle.

Run: ``.venv/bin/python bench/bench_estimator.py [--quick] [--write docs/performance.md]``.
"""

from __future__ import annotations

import argparse
import itertools
import re
import time
import tracemalloc
from pathlib import Path

import numpy as np
from ahrs.filters import EKF, Complementary, Madgwick, Mahony
from scipy.spatial.transform import Rotation

from halfcar import DEFAULT_SPEED, GRAVITY, simulate, synthesize_imu
from halfcar.estimation import (
    EstimatorConfig,
    PitchEstimator,
    calibrate_mount,
    compare_to_truth,
    still_mask,
    tilt_from_gravity,
    vertical_acceleration,
)
from halfcar.imu import IMU_NOISE, PHONE_NOISE, ImuMount, ImuNoise, ImuSeries

LEAD = 20.0
SMOOTH = "ours, smoothed (offline)"
SETTLE = 5.0
ROOT = Path(__file__).resolve().parents[1]


# -- drives ------------------------------------------------------------------------------

def make_drive(speed=DEFAULT_SPEED, rate=10, noise=PHONE_NOISE, seed=0, mount=None,
               braking=None, accel_event=False):
    """A bump drive with LEAD s of level road; returns imu, truth, longitudinal accel at imu.t."""
    r = simulate(speed=speed, x0=5.0 - LEAD * speed, duration=LEAD + SETTLE, rate=1000)
    ax = np.zeros_like(r.t)
    if braking is not None:
        ax += np.where((r.t > LEAD - 0.5) & (r.t < LEAD + 2.5), braking, 0.0)
    if accel_event:  # speeding up then braking in the lead-in: shows the mount's forward axis
        ax += np.where((r.t > 3) & (r.t < 5), 2.0, 0.0) + np.where((r.t > 8) & (r.t < 9), -2.5, 0.0)
    imu, truth = synthesize_imu(r, rate, mount=mount, noise=noise, seed=seed,
                                longitudinal_acceleration=ax)
    return imu, truth, np.interp(imu.t, r.t, ax)


def calibrated(imu, ax):
    """The lead-in (before the bump) calibrates the mount; returns R_vehicle_imu."""
    lead = imu.t < LEAD - 2
    cal = calibrate_mount(imu.slice(lead), longitudinal_acceleration=ax[lead])
    return cal.rotation


def to_vehicle(imu, R):
    return ImuSeries(imu.t, R.apply(imu.accel), R.apply(imu.gyro), None, "base_link")


def debias(imu):
    """The gyro minus its mean over the still lead-in (what a user would do for ahrs)."""
    lead = imu.t < LEAD - 2
    still = still_mask(imu.accel, imu.gyro) & lead
    b = imu.gyro[still].mean(axis=0)
    return ImuSeries(imu.t, imu.accel, imu.gyro - b, None, imu.frame_id)


def db(k):
    return f"{k} (debiased)"


# -- the ahrs filters, stepped sample by sample ------------------------------------------

def _wxyz(rot: Rotation):
    x, y, z, w = rot.as_quat()
    return np.array([w, x, y, z])


def _up_from_q(q, convention):
    """World-up in the sensor frame from an ahrs quaternion (w, x, y, z)."""
    R = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    transpose, sign = convention
    return sign * (R.T[:, 2] if transpose else R[:, 2])


def _initial_q(acc0, convention):
    roll, pitch = tilt_from_gravity(acc0)
    rot = Rotation.from_euler("ZYX", [0.0, pitch, roll])  # vehicle -> world
    transpose, sign = convention
    if sign < 0:
        rot = Rotation.from_rotvec([np.pi, 0, 0]) * rot  # the filter's world z points down
    return _wxyz(rot if transpose else rot.inv())


def step_ahrs(kind, params, imu, convention=(True, 1.0), level_start=False):
    """Run one ahrs filter over a vehicle-frame series; returns roll, pitch (REP-103) arrays."""
    n = len(imu)
    rate = imu.rate
    if kind == "Complementary":
        f = Complementary(gyr=imu.gyro, acc=imu.accel, Dt=1.0 / rate, gain=params["gain"])
        return f.W[:, 0], f.W[:, 1]
    if kind == "Madgwick":
        f = Madgwick(Dt=1.0 / rate, gain=params["gain"])
        step = f.updateIMU
    elif kind == "Mahony":
        f = Mahony(Dt=1.0 / rate, k_P=params["k_P"], k_I=params["k_I"])
        step = f.updateIMU
    elif kind == "EKF":
        f = EKF(Dt=1.0 / rate, frame=params["frame"], var_acc=params["var_acc"],
                var_gyr=params["var_gyr"])
        step = f.update
    else:
        raise ValueError(kind)
    q = np.array([1.0, 0, 0, 0]) if level_start else _initial_q(imu.accel[0], convention)
    roll, pitch = np.empty(n), np.empty(n)
    for i in range(n):
        if i:
            dt = imu.t[i] - imu.t[i - 1]
            q = step(q, imu.gyro[i], imu.accel[i], dt=dt)
        roll[i], pitch[i] = tilt_from_gravity(_up_from_q(q, convention))
    return roll, pitch


def probe_convention(kind, params):
    """Which reading of the ahrs quaternion gives world-up in the sensor frame (found once)."""
    t = np.arange(3000) / 100.0
    tilt = Rotation.from_euler("ZYX", [0.0, 0.2, -0.1])
    acc = np.tile(tilt.inv().apply([0, 0, GRAVITY]), (len(t), 1))
    imu = ImuSeries(t, acc, np.zeros((len(t), 3)))
    best = None
    for conv in itertools.product((True, False), (1.0, -1.0)):
        try:
            r, p = step_ahrs(kind, params, imu, conv, level_start=True)
        except Exception as exc:  # noqa: BLE001 - a wrong convention may make the filter fail
            print(f"  probe {kind} {params} {conv}: {exc}")
            continue
        err = abs(r[-1] + 0.1) + abs(p[-1] - 0.2)
        if np.isfinite(err) and (best is None or err < best[0]):
            best = (err, conv)
    return best[1]


GRIDS = {
    "Madgwick": [{"gain": g} for g in (0.001, 0.003, 0.01, 0.03, 0.1, 0.3)],
    "Mahony": [{"k_P": p, "k_I": i} for p in (0.01, 0.03, 0.1, 0.3, 1.0)
               for i in (1e-4, 0.01, 0.1)],
    "EKF": [{"frame": fr, "var_acc": va, "var_gyr": vg} for fr in ("NED", "ENU")
            for va in (1e-4, 1e-3, 1e-2, 1e-1) for vg in (1e-6, 1e-5, 1e-4)],
    "Complementary": [{"gain": g} for g in (0.9, 0.95, 0.98, 0.99, 0.995, 0.999)],
}


def window(truth):
    return (LEAD - 1.0, truth.t[-1])


def score(t, roll, pitch, accel_vehicle, truth):
    az = vertical_acceleration(accel_vehicle, roll, pitch)
    return compare_to_truth(t, pitch, az, truth, window(truth))


def tune(kind, drives, conventions):
    best = None
    for params in GRIDS[kind]:
        key = (kind, params.get("frame"))
        if key not in conventions:
            conventions[key] = probe_convention(kind, params)
        conv = conventions[key]
        rms = []
        for imu, truth in drives:
            r, p = step_ahrs(kind, params, imu, conv)
            rms.append(score(imu.t, r, p, imu.accel, truth).pitch_rms_deg)
        m = float(np.mean(rms)) if np.all(np.isfinite(rms)) else np.inf
        if best is None or m < best[0]:
            best = (m, params)
    return best[1]


# -- main --------------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer seeds and a shorter replay")
    ap.add_argument("--write", type=Path, default=None,
                    help="update the '## Estimator' section of this markdown file")
    args = ap.parse_args()
    seeds = (0, 1) if args.quick else (0, 1, 2, 3, 4)

    tilted = ImuMount(rpy=(0.35, -0.25, 0.6))
    cases = [
        ("phone 10 Hz, 4.6 km/h (paper)", dict(speed=DEFAULT_SPEED)),
        ("phone 10 Hz, 9 km/h", dict(speed=2.5)),
        ("phone 10 Hz, 18 km/h", dict(speed=5.0)),
        ("phone 10 Hz, 36 km/h", dict(speed=10.0)),
        ("IMU 100 Hz, 4.6 km/h", dict(rate=100, noise=IMU_NOISE)),
        ("phone 10 Hz, braking -3 m/s^2 over the bump", dict(braking=-3.0)),
        ("phone 10 Hz, tilted mount (20, -14, 34 deg)", dict(mount=tilted, accel_event=True)),
    ]
    t0 = time.perf_counter()
    # Tuning drives: other speed, other seeds; one per rate class.
    tuning = {}
    for rate, noise in ((10, PHONE_NOISE), (100, IMU_NOISE)):
        ds = []
        for seed in (100, 101):
            imu, truth, _ = make_drive(speed=3.5, rate=rate, noise=noise, seed=seed,
                                       braking=-2.0 if seed == 101 else None)
            ds.append((imu, truth))
        tuning[rate] = ds
    conventions = {}
    tuned = {(k, rate): tune(k, tuning[rate], conventions) for k in GRIDS for rate in tuning}
    tuned.update({(db(k), rate): tune(k, [(debias(i), t) for i, t in tuning[rate]], conventions)
                  for k in GRIDS for rate in tuning})
    print(f"tuned on the tuning drives in {time.perf_counter() - t0:.0f} s:")
    for (k, rate), p in tuned.items():
        print(f"  {k:13s} @{rate:3d} Hz: {p}")

    names = ["ours", "ours + speed", SMOOTH] + list(GRIDS) + [db(k) for k in GRIDS]
    rows = []
    for label, kw in cases:
        rate = kw.get("rate", 10)
        acc = {n: [] for n in names}
        for seed in seeds:
            imu, truth, ax = make_drive(seed=seed, **kw)
            R = calibrated(imu, ax) if "mount" in kw else Rotation.identity()
            veh = to_vehicle(imu, R)
            cfg = EstimatorConfig() if rate < 50 else EstimatorConfig.for_imu()
            out = PitchEstimator(cfg).run(veh)
            acc["ours"].append(compare_to_truth(out.t, out.pitch, out.vertical_acceleration,
                                                truth, window(truth)))
            speed = kw.get("speed", DEFAULT_SPEED) + np.concatenate(
                [[0.0], np.cumsum(np.diff(imu.t) * ax[1:])])
            out = PitchEstimator(cfg).run(veh, speed=speed)
            acc["ours + speed"].append(compare_to_truth(
                out.t, out.pitch, out.vertical_acceleration, truth, window(truth)))
            out = PitchEstimator(cfg).run(veh, smooth=True)
            acc[SMOOTH].append(compare_to_truth(out.t, out.pitch, out.vertical_acceleration,
                                                truth, window(truth)))
            vdb = debias(veh)
            for k in GRIDS:
                p = tuned[(k, 10 if rate < 50 else 100)]
                r, pt = step_ahrs(k, p, veh, conventions[(k, p.get("frame"))])
                acc[k].append(score(veh.t, r, pt, veh.accel, truth))
                p = tuned[(db(k), 10 if rate < 50 else 100)]
                r, pt = step_ahrs(k, p, vdb, conventions[(k, p.get("frame"))])
                acc[db(k)].append(score(vdb.t, r, pt, vdb.accel, truth))
        summary = {n: (np.mean([e.pitch_rms_deg for e in v]), np.max([e.pitch_max_deg for e in v]),
                       np.mean([e.vertical_acceleration_rms for e in v])) for n, v in acc.items()}
        rows.append((label, summary))
        best_ref = min(summary[k][0] for k in GRIDS)
        best_db = min(summary[db(k)][0] for k in GRIDS)
        print(f"{label}: ours {summary['ours'][0]:.4f} deg RMS, best ahrs {best_ref:.4f} "
              f"-> {best_ref / summary['ours'][0]:.1f}x; debiased {best_db:.4f} "
              f"-> {best_db / summary['ours'][0]:.1f}x")

    # The same filter on the paper drive with noiseless sensors (jitter kept): the model error.
    noiseless = []
    for seed in seeds:
        imu, truth, _ = make_drive(seed=seed, noise=ImuNoise(jitter_std=PHONE_NOISE.jitter_std))
        out = PitchEstimator().run(imu)
        noiseless.append(compare_to_truth(out.t, out.pitch, out.vertical_acceleration, truth,
                                          window(truth)).pitch_rms_deg)
    noiseless = float(np.mean(noiseless))
    print(f"paper drive, noiseless sensors: ours {noiseless:.4f} deg RMS")

    # -- cost per update and memory over a long replay ------------------------------------
    r = simulate(duration=60.0, rate=400)
    imu, _ = synthesize_imu(r, 400, noise=IMU_NOISE, seed=0)
    minutes = 3.0 if args.quick else 30.0
    est = PitchEstimator(EstimatorConfig.for_imu())
    mem = []  # resident set size after each replayed minute (KiB)
    n_total = 0
    t_start, c_start = time.perf_counter(), time.thread_time()
    for k in range(int(minutes)):
        off = k * (60.0 + 1.0 / 400)
        for i in range(len(imu)):
            est.update(imu.t[i] + off, imu.accel[i], imu.gyro[i])
        n_total += len(imu)
        mem.append(rss_kib())
    elapsed = time.perf_counter() - t_start
    costs = {"ours": (time.thread_time() - c_start) / n_total * 1e6}
    # Python-heap allocations that survive a minute of updates (should be ~0).
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for i in range(len(imu)):
        est.update(imu.t[i] + int(minutes) * (60.0 + 1.0 / 400), imu.accel[i], imu.gyro[i])
    heap_growth = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    veh = imu.slice(slice(0, 4000))
    for k in GRIDS:
        p = tuned[(k, 100)]
        ts = time.thread_time()
        step_ahrs(k, p, veh, conventions[(k, p.get("frame"))])
        costs[k] = (time.thread_time() - ts) / len(veh) * 1e6
    print(f"replay: {n_total} samples ({minutes:.0f} min at 400 Hz) in {elapsed:.1f} s; "
          f"RSS after first/last minute {mem[0]} / {mem[-1]} KiB; heap growth over one more "
          f"minute {heap_growth} B")
    print("cost per update (us/sample): " + ", ".join(f"{k} {v:.1f}" for k, v in costs.items()))
    node = node_cost(imu)
    if node:
        print(f"node callback (us/message, 400 Hz input): cpu {node['cpu']:.0f}, "
              f"wall mean {node['mean']:.0f}, "
              f"p99 {node['p99']:.0f}, max {node['max']:.0f}")
    growth = (mem[-1] - mem[0], heap_growth)
    dds = None
    try:
        import bench_estimator_node

        dds = bench_estimator_node.run(10.0, 400.0)
        print(f"over DDS: {dds}")
    except ImportError as exc:
        print(f"over DDS: not measured ({exc})")

    text = render(rows, tuned, costs, mem, minutes, seeds, heap_growth, node, noiseless, dds)
    print(text)
    if args.write:
        write_section(args.write, text)
        print(f"wrote {args.write}")
    return rows, growth


def render(rows, tuned, costs, mem, minutes, seeds, heap_growth, node, noiseless, dds):
    names = ["ours", "ours + speed", SMOOTH] + list(GRIDS)
    lines = ["## Estimator", "",
             "Produced by `bench/bench_estimator.py` (all filters on the same samples in one run; "
             f"mean over {len(seeds)} noise seeds, max over seeds for the max error). Errors over "
             "the bump window (1 s before the bump to 5 s after the rear axle leaves it), after "
             f"a {LEAD:.0f} s level lead-in used for the mount calibration and bias convergence. "
             "`ours` uses the IMU only (default `EstimatorConfig()` at 10 Hz, `for_imu()` at "
             "100 Hz); `ours + speed` also gets the vehicle speed (its derivative removes the "
             "longitudinal acceleration); `ours, smoothed (offline)` is `run(smooth=True)`, the "
             "same filter plus a Rauch-Tung-Striebel backward pass (not causal: for analysis "
             "and model fitting, not for the node). The `ahrs` 0.4.0 filters get the same "
             "vehicle-frame "
             "data (same mount calibration) and the same initial tilt; their gains were chosen "
             "from a grid on separate tuning drives (3.5 m/s, other seeds, one with braking), "
             "per rate:", ""]
    for (k, rate), p in tuned.items():
        lines.append(f"- {k} @ {rate} Hz: `{p}`")
    lines += ["", "Pitch RMS error (deg) / pitch max error (deg) / vertical-acceleration RMS "
              "error (m/s^2):", "",
              "| drive | " + " | ".join(names) + " | best ahrs / ours |",
              "|---" * (len(names) + 2) + "|"]
    for label, s in rows:
        best = min(s[k][0] for k in GRIDS)
        cells = [f"{s[n][0]:.4f} / {s[n][1]:.3f} / {s[n][2]:.3f}" for n in names]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {best / s['ours'][0]:.1f}x |")
    dbn = [db(k) for k in GRIDS]
    lines += ["", "The Madgwick and complementary filters estimate no gyro bias, and Mahony's "
              "integral term is slow, so the phone's 0.003 rad/s bias dominates their error. "
              "A user of those filters would subtract the gyro's mean over a still period; the "
              "same filters with the lead-in's mean gyro removed (re-tuned the same way):", "",
              "| drive | " + " | ".join(GRIDS) + " | best debiased ahrs / ours |",
              "|---" * (len(dbn) + 2) + "|"]
    for label, s in rows:
        best = min(s[n][0] for n in dbn)
        cells = [f"{s[n][0]:.4f} / {s[n][1]:.3f}" for n in dbn]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {best / s['ours'][0]:.1f}x |")
    paper = rows[0][1]
    best = min(paper[k][0] for k in GRIDS)
    best_db = min(paper[n][0] for n in dbn)
    ratios = [min(s[k][0] for k in GRIDS) / s["ours"][0] for _, s in rows]
    ratios_db = [min(s[n][0] for n in dbn) / s["ours"][0] for _, s in rows]
    lines += ["", "Targets: pitch RMS <= 0.05 deg on the paper drive: "
              f"**{paper['ours'][0]:.4f} deg** "
              + ("(met)." if paper["ours"][0] <= 0.05 else
                 f"(missed by {100 * (paper['ours'][0] / 0.05 - 1):.0f} %: at 10 Hz the phone's "
                 "gyro and accelerometer noise put the floor near 0.055 deg for a filter "
                 "without a vehicle-dynamics prior; with noiseless sensors the same filter "
                 f"gives {noiseless:.4f} deg). The offline smoother reaches "
                 f"{paper[SMOOTH][0]:.4f} deg, but it is not causal, so it does not count."),
              f"At least 3x lower than the best ahrs filter: {best / paper['ours'][0]:.1f}x on the "
              f"paper drive ({min(ratios):.1f}x to {max(ratios):.1f}x over all drives); "
              f"against the debiased ahrs filters {best_db / paper['ours'][0]:.1f}x "
              f"({min(ratios_db):.1f}x to {max(ratios_db):.1f}x).", "",
              "CPU time per update (thread time, so the shared machine's load does not count; "
              "the ahrs figures include our quaternion-to-tilt conversion), us/sample: "
              + ", ".join(f"{k} {v:.0f}" for k, v in costs.items()) + ".",
              ("Estimator node callback (message to arrays, update, three output messages "
               f"filled and published; 400 Hz input, no subscribers): CPU time "
               f"{node['cpu']:.0f} us per message; wall clock mean {node['mean']:.0f} us, p99 "
               f"{node['p99']:.0f} us, max {node['max']:.0f} us with the machine's load average "
               f"at {node['load']:.1f} on 2 cores (budget 200 us; 400 Hz leaves 2500 us)."
               if node else
               "Estimator node callback: not measured (rclpy unavailable)."),
              (f"Over DDS (`bench/bench_estimator_node.py`: the node as a process, "
               f"{dds['sent']} IMU messages published at 400 Hz in real time): "
               f"{dds['received']} pitch outputs received "
               f"({100 * dds['received'] / dds['sent']:.1f} %), latency median "
               f"{dds['latency_ms_median']:.1f} ms, p99 {dds['latency_ms_p99']:.0f} ms "
               f"(load average {dds['load']:.1f} on 2 cores)." if dds else
               "Over DDS: not measured."),
              f"Memory over a {minutes:.0f} min replay at 400 Hz ({int(minutes) * 24000} "
              f"updates): resident set {mem[0]} KiB after the first minute, {mem[-1]} KiB after "
              f"the last; Python heap growth over one further minute: {heap_growth} bytes "
              "(the filter holds 8 states and an 8x8 covariance; nothing accumulates).", ""]
    return "\n".join(lines)


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def node_cost(imu, n=4000):
    """Per-message cost of the estimator node's subscription callback (no DDS traffic)."""
    import os

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    try:
        import rclpy

        from halfcar_estimator.estimator_node import EstimatorNode
        from halfcar_estimator.messages import imu_series_messages
    except ImportError:
        return None
    msgs = imu_series_messages(imu.slice(slice(0, n)))
    rclpy.init(args=[])
    try:
        node = EstimatorNode()
        dts = np.empty(len(msgs))
        cpu = np.empty(len(msgs))
        for i, m in enumerate(msgs):
            ts, cs = time.perf_counter(), time.thread_time()
            node._on_imu(m)
            dts[i] = time.perf_counter() - ts
            cpu[i] = time.thread_time() - cs
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    us = dts[100:] * 1e6  # skip the first calls (lazy imports, allocations)
    return {"mean": float(us.mean()), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "cpu": float(cpu[100:].mean() * 1e6), "load": os.getloadavg()[0]}


def write_section(path: Path, text: str):
    old = path.read_text() if path.exists() else "# Performance\n"
    pat = re.compile(r"^## Estimator\n.*?(?=^## |\Z)", re.S | re.M)
    new = pat.sub(text + "\n", old) if pat.search(old) else old.rstrip("\n") + "\n\n" + text + "\n"
    path.write_text(new)


if __name__ == "__main__":
    main()

"""Accuracy and cost of the estimators against the ``ahrs`` package's filters, side by side.

Every filter sees the same simulated drives in one run: a 10 Hz phone without orientation
(PHONE_NOISE: 0.03 m/s^2, 0.003 rad/s, gyro bias, 4 ms stamp jitter) on the Table 3 SUV at
2-40 km/h over the paper's bump and over ISO 8608 class B and C roads, mean over seeds.
Filters:

* ``model`` -- :class:`halfcar.estimation.ModelEstimator` (the half car, speed known);
  ``model RTS`` -- the same plus filterpy's RTS smoother (offline);
  ``model 20% off`` -- the same filter with kfs, bf +20 % and krs, br -20 % off the truth;
* ``kinematic`` -- :class:`halfcar.estimation.PitchEstimator` (no vehicle);
* ``ahrs`` Madgwick, Mahony, EKF and complementary, each with its gains chosen from a grid on
  separate tuning drives (other speeds, other roads, other seeds), raw and with the gyro's
  mean over the still lead-in removed; the best of the eight per drive is "best ahrs".

Errors are over the scored window (bump: 1 s before the bump to the end; ISO: the rough
road after the level lead-in). The ratio columns are best ahrs / ours.

Run: ``.venv/bin/python bench/bench_estimator.py [--quick] [--write docs/estimator.md]``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import re
import time
from pathlib import Path

import numpy as np
from ahrs.filters import EKF, Complementary, Madgwick, Mahony
from scipy.spatial.transform import Rotation

from halfcar import GRAVITY, simulate, synthesize_imu
from halfcar.estimation import (
    EstimatorConfig,
    ModelEstimator,
    ModelFilterConfig,
    PitchEstimator,
    still_mask,
    tilt_from_gravity,
)
from halfcar.estimation.model_filter import ROUGH_ROAD
from halfcar.roads.profiles import FlatRoad, ISO8608Road, ParabolicBump, Road
from halfcar.sim.imu import IMU_NOISE, PHONE_NOISE, ImuSeries
from halfcar.vehicle.params import VehicleParams

LEAD = 20.0  # s of level road first (bias convergence; the ahrs debias window)
SETTLE = 5.0
ISO_SPAN = 15.0  # s of rough road scored
SIM_RATE = 500.0
TRUTH = VehicleParams()
OFF = TRUTH.replace(kfs=1.2 * TRUTH.kfs, krs=0.8 * TRUTH.krs, bf=1.2 * TRUTH.bf,
                    br=0.8 * TRUTH.br)


class TabulatedRoad(Road):
    """An ISO road evaluated once on a 1 cm grid, then interpolated (fast for many drives)."""

    def __init__(self, road: Road, x0: float, x1: float):
        self.x = np.arange(x0, x1 + 0.01, 0.01)
        self.z = road.height(self.x)

    def height(self, x):
        return np.interp(x, self.x, self.z)

    @property
    def features(self):
        return []

    def to_dict(self):
        return {"type": "tabulated"}


_ROADS: dict = {}


def iso_road(cls: str, seed: int, span: float) -> TabulatedRoad:
    key = (cls, seed)
    if key not in _ROADS or _ROADS[key].x[-1] < span:
        _ROADS[key] = TabulatedRoad(ISO8608Road(road_class=cls, seed=seed, start=0.0),
                                    -5.0, max(span, 50.0))
    return _ROADS[key]


def make_drive(road: str, kmh: float, seed: int):
    """(imu, truth, window) of one drive; ``road`` is "bump", "B" or "C"."""
    v = kmh / 3.6
    if road == "bump":
        r = simulate(TRUTH, ParabolicBump(), speed=v, x0=5.0 - LEAD * v,
                     duration=LEAD + float(TRUTH.wheelbase) / v + SETTLE, rate=SIM_RATE)
        window = (LEAD - 1.0, np.inf)
    else:
        rd = iso_road(road, 1000 + seed, (ISO_SPAN + 2) * v + 10)
        r = simulate(TRUTH, rd, speed=v, x0=-LEAD * v, duration=LEAD + ISO_SPAN, rate=SIM_RATE)
        window = (LEAD + 3.0, np.inf)  # once both axles are on the rough road
    imu, truth = synthesize_imu(r, 10.0, noise=PHONE_NOISE, seed=seed)
    return imu, truth, window


def rms_deg(est, truth, window):
    m = (truth.t >= window[0]) & (truth.t <= window[1])
    return float(np.degrees(np.sqrt(np.mean((est[m] - truth.pitch_rep103[m]) ** 2))))


def rms_acc(est, truth, window):
    m = (truth.t >= window[0]) & (truth.t <= window[1])
    return float(np.sqrt(np.mean((est[m] - truth.heave_acceleration[m]) ** 2)))


# -- the ahrs filters, stepped sample by sample ------------------------------------------

def _up_from_q(q, convention):
    R = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    transpose, sign = convention
    return sign * (R.T[:, 2] if transpose else R[:, 2])


def _initial_q(acc0, convention):
    roll, pitch = tilt_from_gravity(acc0)
    rot = Rotation.from_euler("ZYX", [0.0, pitch, roll])
    transpose, sign = convention
    if sign < 0:
        rot = Rotation.from_rotvec([np.pi, 0, 0]) * rot
    x, y, z, w = (rot if transpose else rot.inv()).as_quat()
    return np.array([w, x, y, z])


def step_ahrs(kind, params, imu, convention=(True, 1.0), level_start=False):
    """One ahrs filter over a vehicle-frame series; REP-103 pitch array."""
    n = len(imu)
    dt0 = 1.0 / imu.rate
    if kind == "Complementary":
        f = Complementary(gyr=imu.gyro, acc=imu.accel, Dt=dt0, gain=params["gain"])
        return f.W[:, 1]
    if kind == "Madgwick":
        f = Madgwick(Dt=dt0, gain=params["gain"])
        step = f.updateIMU
    elif kind == "Mahony":
        f = Mahony(Dt=dt0, k_P=params["k_P"], k_I=params["k_I"])
        step = f.updateIMU
    else:
        f = EKF(Dt=dt0, frame=params["frame"], var_acc=params["var_acc"],
                var_gyr=params["var_gyr"])
        step = f.update
    q = np.array([1.0, 0, 0, 0]) if level_start else _initial_q(imu.accel[0], convention)
    pitch = np.empty(n)
    for i in range(n):
        if i:
            q = step(q, imu.gyro[i], imu.accel[i], dt=imu.t[i] - imu.t[i - 1])
        pitch[i] = tilt_from_gravity(_up_from_q(q, convention))[1]
    return pitch


def probe_convention(kind, params):
    """Which reading of the ahrs quaternion gives world-up in the sensor frame."""
    t = np.arange(3000) / 100.0
    tilt = Rotation.from_euler("ZYX", [0.0, 0.2, -0.1])
    acc = np.tile(tilt.inv().apply([0, 0, GRAVITY]), (len(t), 1))
    imu = ImuSeries(t, acc, np.zeros((len(t), 3)))
    best = None
    for conv in itertools.product((True, False), (1.0, -1.0)):
        try:
            p = step_ahrs(kind, params, imu, conv, level_start=True)
        except Exception:  # noqa: BLE001 - a wrong convention may make the filter fail
            continue
        err = abs(p[-1] - 0.2)
        if np.isfinite(err) and (best is None or err < best[0]):
            best = (err, conv)
    return best[1]


GRIDS = {
    "Madgwick": [{"gain": g} for g in (0.001, 0.003, 0.01, 0.03, 0.1)],
    "Mahony": [{"k_P": p, "k_I": i} for p in (0.03, 0.1, 0.3, 1.0) for i in (1e-3, 0.01, 0.1)],
    "EKF": [{"frame": "NED", "var_acc": va, "var_gyr": vg}
            for va in (1e-3, 1e-2, 1e-1) for vg in (1e-5, 1e-4)],
    "Complementary": [{"gain": g} for g in (0.95, 0.98, 0.99, 0.995)],
}


def debias(imu):
    still = still_mask(imu.accel, imu.gyro) & (imu.t < LEAD - 1)
    b = imu.gyro[still].mean(axis=0) if still.any() else np.zeros(3)
    return ImuSeries(imu.t, imu.accel, imu.gyro - b, None, imu.frame_id)


def tune_ahrs(drives, conventions, quick=False):
    tuned = {}
    for kind, grid in GRIDS.items():
        grid = grid[::2] if quick else grid  # --quick: every other grid point
        for raw in (True, False):
            best = None
            for params in grid:
                key = (kind, params.get("frame"))
                if key not in conventions:
                    conventions[key] = probe_convention(kind, params)
                errs = []
                for imu, truth, window in drives:
                    d = imu if raw else debias(imu)
                    errs.append(rms_deg(step_ahrs(kind, params, d, conventions[key]), truth,
                                        window))
                m = float(np.mean(errs)) if np.all(np.isfinite(errs)) else np.inf
                if best is None or m < best[0]:
                    best = (m, params)
            tuned[(kind, raw)] = best[1]
    return tuned


# -- main --------------------------------------------------------------------------------

def run_case(road, kmh, seeds, tuned, conventions):
    v = kmh / 3.6
    acc = {k: [] for k in ("model", "model RTS", "model 20% off", "kinematic", "best ahrs",
                           "acc model", "acc kinematic")}
    which = []
    for seed in seeds:
        imu, truth, window = make_drive(road, kmh, seed)
        # The road's kind is stated like the speed: rough roads learn their roughness.
        cfg = ModelFilterConfig(speed=v, **({} if road == "bump" else ROUGH_ROAD))
        on = ModelEstimator(TRUTH, cfg).run(imu)
        sm = ModelEstimator(TRUTH, cfg).run(imu, smooth=True)
        off = ModelEstimator(OFF, cfg).run(imu)
        kin = PitchEstimator(EstimatorConfig()).run(imu)
        acc["model"].append(rms_deg(on.pitch, truth, window))
        acc["model RTS"].append(rms_deg(sm.pitch, truth, window))
        acc["model 20% off"].append(rms_deg(off.pitch, truth, window))
        acc["kinematic"].append(rms_deg(kin.pitch, truth, window))
        acc["acc model"].append(rms_acc(on.heave_acceleration, truth, window))
        acc["acc kinematic"].append(rms_acc(kin.vertical_acceleration, truth, window))
        best = (np.inf, None)
        for (kind, raw), params in tuned.items():
            d = imu if raw else debias(imu)
            e = rms_deg(step_ahrs(kind, params, d, conventions[(kind, params.get("frame"))]),
                        truth, window)
            best = min(best, (e, f"{kind}{'' if raw else ' (debiased)'}"), key=lambda b: b[0])
        acc["best ahrs"].append(best[0])
        which.append(best[1])
    out = {k: float(np.mean(v)) for k, v in acc.items()}
    out["which"] = max(set(which), key=which.count)
    return out


def cost(n=2000):
    """CPU time per update (thread time), us, of each filter on a 400 Hz IMU, same run.

    The model filter three ways, on the same samples after the same warm-up: filterpy's
    update every step (``fast=False``), the hand-written step (``steady_tol=0``) and the
    default (steady-state gain where it holds; on a level road, gate 5 sigma, after 30 s).
    """
    warm = 12000  # 30 s at 400 Hz: the gain is within 1 % of its steady state by then
    r = simulate(road=FlatRoad(), duration=(warm + n) / 400 + 1, rate=400)
    imu, _ = synthesize_imu(r, 400, noise=IMU_NOISE, seed=0)

    def per(f, start=0):
        c = time.thread_time()
        for i in range(start, start + n):
            f(i)
        return (time.thread_time() - c) / n * 1e6

    k = PitchEstimator(EstimatorConfig.for_imu())
    out = {"kinematic": per(lambda i: k.update(imu.t[i], imu.accel[i], imu.gyro[i]))}
    paths = {}
    for name, kw in (("model, filterpy every step", dict(fast=False)),
                     ("model, hand-written step", dict(steady_tol=0.0)),
                     ("model, default", {})):
        m = ModelEstimator(config=ModelFilterConfig.for_imu(gate=5.0, **kw))
        for i in range(warm):
            m.update(imu.t[i], imu.accel[i], imu.gyro[i])
        before = dict(m.update_paths)
        out[name] = per(lambda i, m=m: m.update(imu.t[i], imu.accel[i], imu.gyro[i]), warm)
        paths[name] = {p: m.update_paths[p] - before[p] for p in before if
                       m.update_paths[p] > before[p]}
    mg = Madgwick(Dt=1 / 400, gain=0.01)
    state = {"q": np.array([1.0, 0, 0, 0])}

    def madg(i):
        state["q"] = mg.updateIMU(state["q"], imu.gyro[i], imu.accel[i], dt=1 / 400)

    out["ahrs Madgwick"] = per(madg)
    out["paths"] = paths
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="1 seed, 2 speeds, bump and class C; ahrs tuned on one drive over "
                         "half the grid (< 1 min on an idle machine)")
    ap.add_argument("--write", type=Path, default=None,
                    help="replace the '## Benchmark' section of this markdown file")
    ap.add_argument("--cost", action="store_true",
                    help="only the CPU time per update (seconds, not minutes)")
    args = ap.parse_args()
    if args.cost:
        costs = cost(4000)
        print("cost per update (us, thread time, 400 Hz input, level road): "
              + ", ".join(f"{k} {v:.0f}" for k, v in costs.items() if k != "paths")
              + f"; model paths {costs['paths']}")
        return
    seeds = (0,) if args.quick else (0, 1, 2, 3, 4)
    speeds = (4.57, 40.0) if args.quick else (2.0, 4.57, 10.0, 20.0, 40.0)
    roads = ("bump", "C") if args.quick else ("bump", "B", "C")
    t0 = time.perf_counter()
    conventions = {}
    tuning = [make_drive("bump", 12.6, 100)]
    if not args.quick:
        tuning += [make_drive("C", 30.0, 101), make_drive("B", 7.0, 102)]
    tuned = tune_ahrs(tuning, conventions, args.quick)
    print(f"ahrs gains tuned on separate drives in {time.perf_counter() - t0:.0f} s: "
          + "; ".join(f"{k}{'' if raw else ' debiased'} {p}" for (k, raw), p in tuned.items()),
          flush=True)
    rows = []
    for road in roads:
        for kmh in speeds:
            res = run_case(road, kmh, seeds, tuned, conventions)
            rows.append((road, kmh, res))
            print(f"{road:4s} {kmh:5.1f} km/h: model {res['model']:.4f} RTS "
                  f"{res['model RTS']:.4f} off {res['model 20% off']:.4f} kinematic "
                  f"{res['kinematic']:.4f} best ahrs {res['best ahrs']:.4f} ({res['which']}) "
                  f"-> {res['best ahrs'] / res['model']:.1f}x; acc {res['acc model']:.4f}",
                  flush=True)
    costs = cost(1000 if args.quick else 4000)
    print("cost per update (us, thread time, 400 Hz input): "
          + ", ".join(f"{k} {v:.0f}" for k, v in costs.items() if k != "paths")
          + f"; model paths {costs['paths']}")
    elapsed = time.perf_counter() - t0
    text = render(rows, tuned, costs, seeds, elapsed)
    print(text)
    if args.write:
        old = args.write.read_text()
        pat = re.compile(r"^## Benchmark\n.*?(?=^## |\Z)", re.S | re.M)
        new = pat.sub(text + "\n", old) if pat.search(old) else old.rstrip("\n") + "\n\n" + text
        args.write.write_text(new)
        print(f"wrote {args.write}")


def render(rows, tuned, costs, seeds, elapsed):
    load = os.getloadavg()[0]
    lines = ["## Benchmark", "",
             f"`bench/bench_estimator.py` ({elapsed:.0f} s; mean over {len(seeds)} noise seeds; "
             f"load average {load:.1f} on {os.cpu_count()} cores). 10 Hz phone "
             "(PHONE_NOISE), no orientation, Table 3 SUV, speed known to the model filter. "
             "Pitch RMS error in degrees; `best ahrs` is the best of Madgwick, Mahony, EKF "
             "and complementary, raw or with the lead-in's mean gyro removed, gains tuned "
             "on separate drives; `ratio` = best ahrs / model (online). `acc` is the RMS "
             "error of the heave acceleration at the CoG (m/s^2).", "",
             "| road | km/h | model | model RTS | model, vehicle 20 % off | kinematic | "
             "best ahrs (which) | ratio | ratio 20 % off | acc model | acc kinematic |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for road, kmh, r in rows:
        name = {"bump": "bump 4 cm x 40 cm", "B": "ISO 8608 B", "C": "ISO 8608 C"}[road]
        lines.append(
            f"| {name} | {kmh:g} | {r['model']:.4f} | {r['model RTS']:.4f} | "
            f"{r['model 20% off']:.4f} | {r['kinematic']:.4f} | {r['best ahrs']:.4f} "
            f"({r['which']}) | {r['best ahrs'] / r['model']:.1f}x | "
            f"{r['best ahrs'] / r['model 20% off']:.1f}x | {r['acc model']:.4f} | "
            f"{r['acc kinematic']:.4f} |")
    met = [r for *_, r in rows if r["model"] <= 0.03]
    lines += ["", f"Online pitch <= 0.03 deg on {len(met)} of {len(rows)} drives; smoothed "
              f"<= 0.02 deg on {sum(r['model RTS'] <= 0.02 for *_, r in rows)}; >= 4x the best "
              f"ahrs on {sum(r['best ahrs'] >= 4 * r['model'] for *_, r in rows)}; 20 % off "
              f">= 3x on {sum(r['best ahrs'] >= 3 * r['model 20% off'] for *_, r in rows)}; "
              f"CoG acceleration <= 0.05 m/s^2 on "
              f"{sum(r['acc model'] <= 0.05 for *_, r in rows)}.", "",
              "CPU time per update (thread time, 400 Hz IMU input on a level road, same run, "
              "after 30 s of warm-up), us: "
              + ", ".join(f"{k} {v:.0f}" for k, v in costs.items() if k != "paths")
              + f" (the model filter's arithmetic per run: {costs['paths']}).", "",
              "ahrs gains: " + "; ".join(f"{k}{'' if raw else ' (debiased)'} `{p}`"
                                         for (k, raw), p in tuned.items()) + ".", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()

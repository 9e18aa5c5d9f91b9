"""The estimators on the unusual drive, per drive and per peer, at 10, 100 and 400 Hz.

Drives from the independent generator (tests/indep: its own car, integrator and phone
chain; truth = the body's pitch, whatever the mount), written apart from the project:
nominal (Table 3 SUV, 4.57 km/h, the bump), a phone tilted 2/3 deg in its holder, one lying
sideways and pitched 5 deg, braking at 1 m/s^2 to a stop (speed known, as from GPS), the IMU
0.6 m ahead of and 0.3 m above the CoG (position given), a car the filter was not told of
(springs x2: the filter assumes the Table 3 SUV), and a holder that turns 3 deg mid-drive.
Plus an ISO 8608 class C road from the project's own simulator (labelled: not independent;
the filter given the rough-road setting, as ``halfcar estimate`` gives it for an ISO scenario).

Every filter gets the same levelled samples: the mount from gravity over the run-in
(:func:`halfcar.estimation.calibrate_mount`, the known braking taken out), and the ahrs
filters the run-in's mean gyro removed. Ours: ``checked`` (what ``halfcar estimate``
publishes), ``model`` and ``kinematic``; peers: ``ahrs`` Madgwick, Mahony, complementary and
EKF with gains tuned per rate on a separate nominal drive (seed 100). Pitch RMS (deg) online,
after the filters' first 2 s. Then the CPU time per update (thread time) of each on the same
400 Hz samples in the same run; absolute times are noisy on a loaded machine, the ratio to
Madgwick is the figure.

Run: ``.venv/bin/python bench/bench_estimator_unusual.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

from bench_estimator import GRIDS, iso_road, probe_convention, step_ahrs  # noqa: E402
from estimator_drives import chain_at, make_drive, vehicle_of  # noqa: E402
from indep.car import Car  # noqa: E402
from indep.effects import Effects  # noqa: E402

from halfcar import simulate, synthesize_imu  # noqa: E402
from halfcar.estimation import (  # noqa: E402
    CheckedEstimator,
    EstimatorConfig,
    ModelEstimator,
    ModelFilterConfig,
    PitchEstimator,
    calibrate_mount,
    lowpass_delay,
)
from halfcar.estimation.model_filter import ROUGH_ROAD  # noqa: E402
from halfcar.sim.imu import IMU_NOISE, PHONE_NOISE, ImuSeries  # noqa: E402
from halfcar.vehicle.params import VehicleParams  # noqa: E402

D = np.radians
DRIVES = {
    "nominal": {},
    "tilted 2/3 deg": {"mount_rpy": (D(2), D(3), 0.0)},
    "sideways, pitched 5": {"mount_rpy": (D(90), D(5), 0.0)},
    "braking 1 m/s^2": {"effects": Effects(decel=1.0)},
    "lever 0.6/0.3 m": {"effects": Effects(sensor_x=0.6, sensor_z=0.3)},
    "unknown car": {"car": Car().with_(kfs=2e5, krs=4e5)},
    "mount turns 3 deg": {"shift_at": 6.0, "shift_rpy": (0.0, D(3), 0.0)},
    "ISO C (own sim)": None,
}
OURS = ("checked", "model", "kinematic")
PEERS = ("Madgwick", "Mahony", "Complementary", "EKF")


class Case:
    """One drive ready for every filter: IMU-frame samples, the truth, what a user knows."""

    def __init__(self, name, rate, seed):
        self.name, self.rate = name, rate
        kw = DRIVES[name]
        if kw is None:
            self._iso(seed)
            return
        d = make_drive(name, rate=rate, seed=seed, **kw)
        self.imu, self.pitch, self.speed = d.imu(), d.pitch, d.speed
        self.vehicle = None if name == "unknown car" else vehicle_of(d.car)
        self.position = (d.effects.sensor_x, 0.0, d.effects.sensor_z)
        self.cg_height = d.effects.cg_height
        self.run_in = d.t < d.t_bump - 0.3
        self.rough = False
        # The phone's low-pass as its data sheet gives it (the nominal cutoff; each drive's
        # own is drawn within +-15 % of it): its group delay.
        self.delay = lowpass_delay(chain_at(rate).cutoff)

    def _iso(self, seed):
        v = 4.57 / 3.6 * 6  # 27 km/h over class C
        lead, span = 5.0, 12.0
        rd = iso_road("C", 1000 + seed, (span + 2) * v + 10)
        r = simulate(VehicleParams(), rd, speed=v, x0=-lead * v, duration=lead + span, rate=1000)
        noise = PHONE_NOISE if self.rate <= 10 else IMU_NOISE
        imu, truth = synthesize_imu(r, self.rate, noise=noise, seed=seed)
        self.imu, self.pitch = imu, truth.pitch_rep103
        self.speed = np.full(len(imu), v)
        self.vehicle, self.position, self.cg_height = VehicleParams(), (0.0, 0.0, 0.0), 0.6
        self.run_in = imu.t < lead - 0.5
        self.rough = True
        self.delay = 0.0  # the project's own sensor model has no low-pass

    @property
    def scored(self):
        return self.imu.t > 2.0

    def calibrate(self):
        la = np.gradient(self.speed, self.imu.t)
        sel = self.run_in
        # The body's braking pitch with the CoG height the filters are given (the default
        # 0.6 m here against the drive's 0.7 m left 0.02 deg of it in the mount).
        bp = ModelEstimator(self.vehicle, ModelFilterConfig(cg_height=self.cg_height)
                            ).steady_pitch(la[sel])
        self.la = la
        self.cal = calibrate_mount(self.imu.slice(sel), forward="x",
                                   longitudinal_acceleration=la[sel], body_pitch=bp)
        R = self.cal.rotation
        # The levelled, debiased vehicle-frame samples the ahrs filters get.
        g = R.apply(self.imu.gyro)
        g = g - g[sel].mean(axis=0)
        self.levelled = ImuSeries(self.imu.t, R.apply(self.imu.accel), g)
        return self

    def configs(self, measured_noise=True, delay=True):
        """The filters' configs: the rate's defaults, or (default) the sensor noise measured
        on the run-in by the mount calibration (what ``halfcar estimate`` does), and the
        sensor's low-pass delay."""
        phone = self.rate <= 10
        m = ModelFilterConfig() if phone else ModelFilterConfig.for_imu()
        noise = self.cal.measured_noise() if measured_noise else {}
        m = ModelFilterConfig(**{**m.__dict__, "speed": float(np.mean(self.speed)),
                                 "cg_height": self.cg_height, **(ROUGH_ROAD if self.rough
                                                                 else {}), **noise,
                                 "sensor_delay": self.delay if delay else 0.0})
        k = EstimatorConfig() if phone else EstimatorConfig.for_imu()
        return m, EstimatorConfig(**{**k.__dict__, **noise})


#: The model filters get the speed (a GPS's: it keys the rear road to the distance travelled).
GIVE_SPEED = True


def ours(case, kind):
    mcfg, kcfg = case.configs()
    R = case.cal  # the mount, and the acceleration it was levelled under
    sp = case.speed if GIVE_SPEED else None
    if kind == "checked":
        est = CheckedEstimator(case.vehicle, mcfg, kcfg, mount=R, position=case.position)
        res = est.run(case.imu, speed=sp, longitudinal_acceleration=case.la)
        return res.pitch, res.pitch_var, res.fallback
    if kind == "model":
        res = ModelEstimator(case.vehicle, mcfg, mount=R, position=case.position).run(
            case.imu, speed=sp, longitudinal_acceleration=case.la)
        return res.pitch, res.pitch_var, None
    res = PitchEstimator(kcfg, mount=R).run(case.imu, longitudinal_acceleration=case.la)
    return res.pitch, res.pitch_var, None


def rms(est, case):
    m = case.scored
    return float(np.degrees(np.sqrt(np.mean((est[m] - case.pitch[m]) ** 2))))


def tune(rate, quick, conventions):
    """ahrs gains per rate on a separate nominal drive (seed 100)."""
    case = Case("nominal", rate, 100).calibrate()
    tuned = {}
    for kind in PEERS:
        grid = GRIDS[kind][::2] if quick else GRIDS[kind]
        best = None
        for params in grid:
            key = (kind, params.get("frame"))
            if key not in conventions:
                conventions[key] = probe_convention(kind, params)
            e = rms(step_ahrs(kind, params, case.levelled, conventions[key]), case)
            if np.isfinite(e) and (best is None or e < best[0]):
                best = (e, params)
        tuned[kind] = best[1]
    return tuned


def cost(n, tuned, conventions):
    """Thread time per update (us) on the same 400 Hz samples, after the same warm-up."""
    case = Case("nominal", 400.0, 0).calibrate()
    imu, lv = case.imu, case.levelled
    mcfg, kcfg = case.configs()
    n = min(n, len(imu) - 1)

    def per(step):
        c = time.thread_time()
        for i in range(n):
            step(i)
        return (time.thread_time() - c) / n * 1e6

    out = {}
    R = case.cal.rotation
    chk = CheckedEstimator(case.vehicle, mcfg, kcfg, mount=R)
    out["checked"] = per(lambda i: chk.update(imu.t[i], imu.accel[i], imu.gyro[i]))
    mod = ModelEstimator(case.vehicle, mcfg, mount=R)
    out["model"] = per(lambda i: mod.update(imu.t[i], imu.accel[i], imu.gyro[i]))
    kin = PitchEstimator(kcfg, mount=R)
    out["kinematic"] = per(lambda i: kin.update(imu.t[i], imu.accel[i], imu.gyro[i]))
    from ahrs.filters import Madgwick

    mg = Madgwick(Dt=1 / 400, gain=tuned[400.0]["Madgwick"]["gain"])
    st = {"q": np.array([1.0, 0.0, 0.0, 0.0])}

    def madg(i):
        st["q"] = mg.updateIMU(st["q"], lv.gyro[i], lv.accel[i], dt=1 / 400)

    out["ahrs Madgwick"] = per(madg)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="one seed, half the ahrs grids (a few minutes on a loaded machine)")
    args = ap.parse_args()
    seeds = (0,) if args.quick else (0, 1, 2)
    rates = (10.0, 100.0, 400.0)
    t0 = time.perf_counter()
    conventions: dict = {}
    tuned = {r: tune(r, args.quick, conventions) for r in rates}
    print(f"ahrs gains tuned per rate in {time.perf_counter() - t0:.0f} s: "
          + "; ".join(f"{r:g} Hz " + ", ".join(f"{k} {v}" for k, v in tuned[r].items())
                      for r in rates), flush=True)
    cols = OURS + PEERS
    table = {}
    cover = []
    for rate in rates:
        for name in DRIVES:
            errs = {c: [] for c in cols}
            fbs, cov = [], []
            for seed in seeds:
                case = Case(name, rate, seed).calibrate()
                for kind in OURS:
                    p, var, fb = ours(case, kind)
                    errs[kind].append(rms(p, case))
                    if kind == "checked":
                        fbs.append(float(fb[case.scored].mean()))
                        m = case.scored
                        cov.append(float(np.mean(np.abs(p[m] - case.pitch[m])
                                                 < 1.96 * np.sqrt(var[m]))))
                        cover.append(cov[-1])
                for kind in PEERS:
                    params = tuned[rate][kind]
                    conv = conventions[(kind, params.get("frame"))]
                    errs[kind].append(rms(step_ahrs(kind, params, case.levelled, conv), case))
            table[(rate, name)] = ({c: float(np.mean(v)) for c, v in errs.items()},
                                   float(np.mean(fbs)), float(np.mean(cov)))
            row = table[(rate, name)][0]
            print(f"{rate:5g} Hz  {name:20s} " + "  ".join(f"{c} {row[c]:.3f}" for c in cols)
                  + f"  (checked fell back on {100 * table[(rate, name)][1]:.0f} %, "
                  f"95 % band held {100 * table[(rate, name)][2]:.0f} %)", flush=True)
    render(table, cols, rates, cover, seeds)
    costs = cost(4000, tuned, conventions)
    mg = costs["ahrs Madgwick"]
    print("\nCPU per update, 400 Hz, same samples (us; x Madgwick): "
          + ", ".join(f"{k} {v:.0f} ({v / mg:.2f}x)" for k, v in costs.items()))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")


def render(table, cols, rates, cover, seeds):
    print(f"\n| rate | drive | {' | '.join(cols)} | best peer / checked | checked fell back "
          f"| 95 % band held |")
    print("|---" * (len(cols) + 5) + "|")
    for (rate, name), (row, fb, cv) in table.items():
        peer = min(row[c] for c in PEERS)
        print(f"| {rate:g} Hz | {name} | " + " | ".join(f"{row[c]:.3f}" for c in cols)
              + f" | {peer / row['checked']:.1f} | {100 * fb:.0f} % | {100 * cv:.0f} % |")
    chk = np.array([row["checked"] for row, _, _ in table.values()])
    kin = np.array([row["kinematic"] for row, _, _ in table.values()])
    peers = np.array([min(row[c] for c in PEERS) for row, _, _ in table.values()])
    print(f"\nchecked: median {np.median(chk):.3f} deg, worst {chk.max():.3f} deg over "
          f"{len(chk)} drive x rate cells ({len(seeds)} seed(s) each); best peer median "
          f"{np.median(peers):.3f} ({np.median(peers) / np.median(chk):.1f}x); worst "
          f"checked / kinematic {np.max(chk / kin):.2f}")
    print(f"95 % band coverage of the checked filter: median {100 * np.median(cover):.0f} %, "
          f"range {100 * np.min(cover):.0f}-{100 * np.max(cover):.0f} %")
    for rate in rates:
        c = [row["checked"] for (r, _), (row, _, _) in table.items() if r == rate]
        print(f"  {rate:g} Hz: checked median {np.median(c):.3f}, worst {np.max(c):.3f}")


if __name__ == "__main__":
    main()

"""The paper's Table 4 as a worked example.

The paper (Otkur et al., Section 4) never states the speed of its bump
manoeuvre. We find it: the speed at which the Table 3 SUV's peak vertical
acceleration over the 4 cm x 40 cm bump equals the paper's 4.2628 m/s^2.
The peak is not monotonic in speed, so we scan a bracket first, report every
crossing and refine the one nearest the independent estimate (4.57 km/h)
with Brent's method. Then the paper's procedure runs at that speed and our
numbers sit beside the paper's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.optimize

from halfcar.doe.design import PAPER_FACTORS
from halfcar.doe.desirability import Desirability
from halfcar.doe.responses import Manoeuvre
from halfcar.doe.study import DoeConfig, StudyResult, run_study
from halfcar.roads.profiles import ParabolicBump, constant_speed_positions
from halfcar.sim.solver import LEAD_TIME, TAIL_TIME, simulate, simulate_road, time_grid
from halfcar.vehicle.params import VehicleParams

#: Table 4 of the paper: original and "optimized" coefficients and responses.
PAPER_TABLE4 = {
    "Original": {"kfs": 100000.0, "krs": 200000.0, "bf": 5000.0, "br": 5000.0,
                 "peak_acceleration": 4.2628, "peak_pitch_deg": 1.108},
    "Optimized": {"kfs": 80000.0, "krs": 160000.0, "bf": 5246.65, "br": 6000.0,
                  "peak_acceleration": 3.8602, "peak_pitch_deg": 1.070},
}
PAPER_CHANGE_PCT = {"peak_acceleration": -9.4, "peak_pitch_deg": -3.4}
PAPER_PEAK_ACCELERATION = 4.2628
#: Sample rate of the worked example (Hz).
PAPER_RATE = 1000.0


def peak_acceleration_vs_speed(speeds: np.ndarray, params: VehicleParams | None = None,
                               road: ParabolicBump | None = None,
                               rate: float = PAPER_RATE) -> np.ndarray:
    """Peak |body vertical acceleration| at each speed (m/s), one batched simulation.

    Every speed gets its own road input on a common time grid, with the front
    tyre reaching the bump at the same time as :func:`halfcar.sim.solver.simulate`
    puts it, so each value equals a separate ``simulate`` call.
    """
    params = VehicleParams() if params is None else params
    road = ParabolicBump() if road is None else road
    v = np.asarray(speeds, dtype=float)
    L = float(params.wheelbase)
    duration = float(np.max(LEAD_TIME + (road.width + L) / v + TAIL_TIME))
    t = time_grid(duration, rate)
    xf = np.stack([constant_speed_positions(t, s, road.start - LEAD_TIME * s) for s in v])
    batch = VehicleParams(**{k: np.full(v.size, a[0]) for k, a in params.arrays().items()})
    from halfcar.vehicle.model import state_space

    # exact for the polynomial bump, as halfcar.simulate (a hold would be ~1e-5 off the root)
    states, u = simulate_road(batch, road, t, xf)
    A, Bm = state_space(batch)
    acc = np.einsum("bnj,bj->bn", states, A[:, 6, :]) + np.einsum("bnj,bj->bn", u, Bm[:, 6, :])
    return np.max(np.abs(acc), axis=1)


@dataclass
class SpeedSearch:
    """Result of :func:`find_paper_speed` (speeds in m/s)."""

    speed: float
    bracket: tuple[float, float]
    crossings: list[tuple[float, float]]  # every bracket with a sign change
    scan_speeds: np.ndarray
    scan_peaks: np.ndarray
    peak_at_speed: float
    target: float

    def describe(self) -> str:
        br = ", ".join(f"[{3.6 * a:.3f}, {3.6 * b:.3f}]" for a, b in self.crossings)
        return (f"peak acceleration = {self.target} m/s^2 at {3.6 * self.speed:.4f} km/h "
                f"({self.speed:.5f} m/s; refined in [{3.6 * self.bracket[0]:.3f}, "
                f"{3.6 * self.bracket[1]:.3f}] km/h); crossings in the scan of "
                f"{3.6 * self.scan_speeds[0]:.2f}-{3.6 * self.scan_speeds[-1]:.2f} km/h: {br}")


def find_paper_speed(target: float = PAPER_PEAK_ACCELERATION, lo_kmh: float = 4.0,
                     hi_kmh: float = 5.0, step_kmh: float = 0.02, near_kmh: float = 4.57,
                     params: VehicleParams | None = None,
                     rate: float = PAPER_RATE) -> SpeedSearch:
    """Root-find the speed at which ``params`` (Table 3) peak at ``target`` m/s^2 over the bump."""
    if not (0 < lo_kmh < hi_kmh) or step_kmh <= 0:
        raise ValueError(f"need 0 < lo < hi and step > 0 km/h; got {lo_kmh}, {hi_kmh}, "
                         f"{step_kmh}")
    params = VehicleParams() if params is None else params
    v = np.arange(lo_kmh, hi_kmh + 0.5 * step_kmh, step_kmh) / 3.6
    peaks = peak_acceleration_vs_speed(v, params, rate=rate)
    g = peaks - target
    idx = np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) <= 0)[0]
    if idx.size == 0:
        raise ValueError(f"peak acceleration never crosses {target} m/s^2 between {lo_kmh} and "
                         f"{hi_kmh} km/h (range {peaks.min():.4f}-{peaks.max():.4f})")
    crossings = [(float(v[i]), float(v[i + 1])) for i in idx]
    a, b = min(crossings, key=lambda ab: abs(3.6 * 0.5 * (ab[0] + ab[1]) - near_kmh))

    def f(s):
        return float(simulate(params, ParabolicBump(), s, rate=rate).summary()
                     ["peak_acceleration"][0]) - target

    speed = a if f(a) == 0 else scipy.optimize.brentq(f, a, b, xtol=1e-7)
    return SpeedSearch(float(speed), (a, b), crossings, v, peaks, f(speed) + target, target)


def paper_config(speed: float, **overrides) -> DoeConfig:
    """The paper's procedure at ``speed``: 3-level full factorial on kfs, krs, bf, br +-20 %,
    full quadratic model, minimise peak acceleration and peak pitch (Minitab defaults)."""
    kw = dict(factors=PAPER_FACTORS, pct=20.0, design="full", levels=3, model="quadratic",
              scenarios=[Manoeuvre(ParabolicBump(), speed)], rate=PAPER_RATE,
              goals=[Desirability("peak_acceleration", "minimize"),
                     Desirability("peak_pitch", "minimize")])
    kw.update(overrides)
    return DoeConfig(**kw)


@dataclass
class PaperExample:
    search: SpeedSearch
    study: StudyResult
    variant: StudyResult  # 2-level + centre points, interaction model
    paper_vehicle: dict[str, float]  # our simulation of the paper's optimised vehicle

    def comparison(self) -> pd.DataFrame:
        """Our Table 4 beside the paper's (pitch in degrees)."""
        conf = self.study.confirmation[0]
        v2 = self.variant.confirmation[0]
        acc, pit = "peak_acceleration (m/s^2)", "peak_pitch (deg)"
        cols = ["kfs", "krs", "bf", "br"]
        rows = {}
        for label, src in (("Paper: original", PAPER_TABLE4["Original"]),
                           ("Paper: optimized", PAPER_TABLE4["Optimized"])):
            rows[label] = [src[c] for c in cols] + [src["peak_acceleration"],
                                                    src["peak_pitch_deg"]]
        rows["Paper: % change"] = [100 * (PAPER_TABLE4["Optimized"][c] /
                                          PAPER_TABLE4["Original"][c] - 1) for c in cols] + [
            PAPER_CHANGE_PCT["peak_acceleration"], PAPER_CHANGE_PCT["peak_pitch_deg"]]
        pv = self.paper_vehicle
        rows["Ours: paper's optimized vehicle, simulated"] = [
            PAPER_TABLE4["Optimized"][c] for c in cols] + [pv["peak_acceleration"],
                                                            pv["peak_pitch_deg"]]
        rows["Ours: paper's optimized vehicle, % change"] = [
            100 * (PAPER_TABLE4["Optimized"][c] / PAPER_TABLE4["Original"][c] - 1)
            for c in cols] + [100 * (pv["peak_acceleration"] / conf.loc["Original", acc] - 1),
                              100 * (pv["peak_pitch_deg"] / conf.loc["Original", pit] - 1)]
        for name, df, tag in (("3^4 quadratic", conf, ""), ("2^4+4cp interaction", v2, "")):
            for idx in df.index:
                rows[f"Ours ({name}{tag}): {idx}"] = [df.loc[idx, c] for c in cols] + [
                    df.loc[idx, acc], df.loc[idx, pit]]
        return pd.DataFrame.from_dict(rows, orient="index",
                                      columns=cols + ["Acceleration (m/s^2)", "Pitch (deg)"])


def run_paper_example(progress=None, direct: bool = True) -> PaperExample:
    """Find the speed, run the paper's procedure there and a 2-level variant."""
    search = find_paper_speed()
    study = run_study(paper_config(search.speed, direct=direct), progress)
    variant = run_study(paper_config(search.speed, levels=2, centre_points=4,
                                     model="interaction", direct=False), progress)
    opt = VehicleParams().replace(**{k: PAPER_TABLE4["Optimized"][k] for k in PAPER_FACTORS})
    s = simulate(opt, ParabolicBump(), search.speed, rate=PAPER_RATE).summary()
    pv = {"peak_acceleration": float(s["peak_acceleration"][0]),
          "peak_pitch_deg": math.degrees(float(s["peak_pitch"][0]))}
    return PaperExample(search, study, variant, pv)

"""Unknown road events: fit the height, the length and the shape family of a bump.

A user often knows that the car went over *something* -- a speed hump, a cushion, a
pothole, a kerb -- but not its size or profile. Here the road is part of the fit:

* a :class:`RoadModel` is one shape family (:data:`FAMILIES`) with continuous
  parameters (``road.height``, ``road.length`` and, for the flat-topped hump, the
  ramp share ``road.ramp``) that :class:`halfcar.calibration.problem.FitProblem` fits with the
  vehicle; every evaluation builds the piecewise-polynomial road from them, which the
  exact solver integrates without sampling error;
* the family is discrete: :func:`fit_road_shape` fits each family and chooses the one
  of least BIC (:meth:`halfcar.calibration.fit.FitResult.bic`), reporting every family's
  chi-square and BIC (:class:`RoadShapeResult`).

``t_bump`` keeps its meaning: the time the front tyre reaches the event's start
(``road.start``, fixed), whatever its length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from halfcar.calibration.alignment import locate_bump
from halfcar.calibration.measured_drive import AlignmentError
from halfcar.calibration.problem import _bias_free_chi
from halfcar.roads.profiles import FAMILIES, RoadModel

#: Lengths (m) and ramp shares tried for each family's start (one bump location each).
START_LENGTHS = (0.2, 0.35, 0.6, 1.0, 1.8, 3.2)
START_RAMPS = (0.15, 0.3, 0.5)


@dataclass
class RoadShapeResult:
    """Outcome of :func:`fit_road_shape`: the chosen family's fit and every family's line."""

    best: object  # FitResult of the chosen family
    family: str
    table: list  # per family: {"family", "chi2", "reduced_chi2", "bic", "delta_bic", ...}

    @property
    def road(self):
        return self.best.road

    def summary(self) -> list[str]:
        out = [f"road shape: {self.family} chosen by BIC ({self.road.to_dict()})"]
        for row in self.table:
            if row.get("error"):
                out.append(f"  {row['family']:8s} not fitted: {row['error']}")
                continue
            vals = ", ".join(f"{k} {v:.4g} m" if k != "ramp" else f"ramp {v:.3g}"
                             for k, v in row["values"].items())
            out.append(f"  {row['family']:8s} chi2 {row['chi2']:10.1f}  BIC {row['bic']:10.1f}"
                       f"  dBIC {row['delta_bic']:+8.1f}  ({vals})"
                       + ("" if row.get("converged", True) else " not converged"))
        return out

    def to_dict(self) -> dict:
        return {"family": self.family, "road": self.road.to_dict(), "families": self.table}


def _start_for(family: str, drives, vehicle, start: float, height0: float, effects, mount,
               sim_rate, sensor, lengths=START_LENGTHS):
    """The family's start (length and ramp) of greatest bump-location statistic, and the
    arrival times found with it; None when no start aligns with the data."""

    fam = FAMILIES[family]
    ramps = START_RAMPS if "ramp" in fam.parameters else (None,)
    lens = lengths if "length" in fam.parameters else (None,)
    best, why = None, "no alignment"
    for L in lens:
        for f in ramps:
            x0 = {"height": height0}
            if L is not None:
                x0["length"] = L
            if f is not None:
                x0["ramp"] = f
            model = RoadModel(family, start, x0)
            try:
                locs = [locate_bump(d, vehicle, model.road, effects, mount, sim_rate=sim_rate,
                                    sensor=sensor) for d in drives]
            except AlignmentError as exc:
                why = str(exc)
                continue
            stat = sum(loc["statistic"] for loc in locs)
            if best is None or stat > best[0]:
                best = (stat, model, [loc["t_bump"] for loc in locs])
    return best, why


def _height_scan(prob, z, factors=(0.3, 0.5, 0.7, 1.0, 1.4, 2.0, 3.0), with_chi=False):
    """Start height of least chi-square (biases removed) over a few factors: one batch."""

    i = next(k for k, s in enumerate(prob.specs) if s.name == "road.height")
    sp = prob.specs[i]
    rows = []
    for f in factors:
        zz = np.array(z, float)
        zz[i] = sp.to_z(min(max(sp.x0 * f, sp.lower * 1.001), sp.upper / 1.001))
        rows.append(zz)
    chi = _bias_free_chi(prob, prob.residuals_batch(np.array(rows))).sum(axis=1)
    k = int(np.argmin(chi))
    return (rows[k], float(chi[k]), float(sp.to_x(rows[k][i]))) if with_chi else rows[k]


#: A family whose best start is this many times worse (chi-square) than the best family's
#: is fitted on :data:`PRUNED_EVALUATIONS` model evaluations only (reported not converged).
PRUNE_FACTOR = 10.0
PRUNED_EVALUATIONS = 150

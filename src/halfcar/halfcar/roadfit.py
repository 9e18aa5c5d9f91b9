"""Unknown road events: fit the height, the length and the shape family of a bump.

A user often knows that the car went over *something* -- a speed hump, a cushion, a
pothole, a kerb -- but not its size or profile. Here the road is part of the fit:

* a :class:`RoadModel` is one shape family (:data:`FAMILIES`) with continuous
  parameters (``road.height``, ``road.length`` and, for the flat-topped hump, the
  ramp share ``road.ramp``) that :class:`halfcar.problem.FitProblem` fits with the
  vehicle; every evaluation builds the piecewise-polynomial road from them, which the
  exact solver integrates without sampling error;
* the family is discrete: :func:`fit_road_shape` fits each family and chooses the one
  of least BIC (:meth:`halfcar.fit.FitResult.bic`), reporting every family's
  chi-square and BIC (:class:`RoadShapeResult`).

``t_bump`` keeps its meaning: the time the front tyre reaches the event's start
(``road.start``, fixed), whatever its length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .road import FAMILIES, ROAD_BOUNDS, RoadFamily, RoadModel, UnknownRoad
from .scenario import DEFAULT_NUISANCE

# the families and RoadModel live with the roads (the problem builds roads from them)
__all__ = ["FAMILIES", "ROAD_BOUNDS", "RoadFamily", "RoadModel", "RoadShapeResult",
           "UnknownRoad", "fit_road_shape"]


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
    from .alignment import locate_bump
    from .measured import AlignmentError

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
    from .problem import _bias_free_chi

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


def fit_road_shape(drives, vehicle, road=None, parameters=("kfs", "krs", "bf", "br"), *,
                   families=None, progress=None, **calibrate_options) -> RoadShapeResult:
    """Fit each shape family's height and length (with ``parameters``) and choose by BIC.

    Parameters
    ----------
    drives, vehicle, parameters, calibrate_options : as :func:`halfcar.fit.calibrate`.
    road : an :class:`~halfcar.road.UnknownRoad` (first guesses of height and length and
        where it starts) or None (a 5 cm event starting at 5 m).
    families : names from :data:`FAMILIES` to try (default: all).

    Each family starts from the length (and ramp share) whose model best locates the
    bump in the data (:func:`halfcar.alignment.locate_bump`), and the height of least
    chi-square on a few factors of the guess; a family that aligns with no drive (a
    pothole for a bump) is reported as not fitted. Returns the chosen family's
    :class:`~halfcar.fit.FitResult` (its ``road`` is the fitted road) and the table.
    """
    from .fit import FitError, calibrate
    from .measured import Drive

    say = progress or (lambda m: None)
    road = road or UnknownRoad()
    drives = [drives] if isinstance(drives, Drive) else list(drives)
    names = list(FAMILIES) if families is None else list(families)
    for n in names:
        if n not in FAMILIES:
            raise FitError(f"unknown road family {n!r}; known: {list(FAMILIES)}")
    opts = dict(calibrate_options)
    effects = list(opts.get("effects", ()))
    mount = opts.get("mount")
    sensor = opts.get("sensor")
    sim_rate = opts.get("sim_rate")
    from .alignment import SIM_RATE

    sim_rate = sim_rate or SIM_RATE
    from .problem import FitProblem

    table, fits, starts = [], {}, {}
    for fam in names:
        start, why = _start_for(fam, drives, vehicle, float(road.start), float(road.height_m),
                                effects, mount, sim_rate, sensor)
        if start is None:
            table.append({"family": fam, "error": why.split(":")[-1].strip()[:200],
                          "n_parameters": len(FAMILIES[fam].parameters)})
            say(f"road family {fam}: does not align with the data")
            continue
        _, model, t_bump0 = start
        # its best start (the height of least chi-square), to rank the families before fitting
        prob = FitProblem(drives, vehicle, model, list(parameters), effects,
                          opts.get("nuisance", DEFAULT_NUISANCE), mount, opts.get("bounds"),
                          t_bump0, sim_rate, sensor=sensor)
        _, chi, h = _height_scan(prob, prob.z0, with_chi=True)
        starts[fam] = (chi, model.with_start(height=h), t_bump0)
    best_start = min((c for c, _, _ in starts.values()), default=math.inf)
    budget = int(opts.get("max_evaluations", 2000))
    for fam, (chi, model, t_bump0) in sorted(starts.items(), key=lambda kv: kv[1][0]):
        pruned = chi > PRUNE_FACTOR * best_start
        fam_opts = {**opts, "t_bump0": t_bump0}
        if pruned:
            fam_opts["max_evaluations"] = min(budget, PRUNED_EVALUATIONS)
        try:
            res = calibrate(drives, vehicle, model, list(parameters), **fam_opts)
        except FitError as exc:
            table.append({"family": fam, "error": str(exc)[:200],
                          "n_parameters": len(FAMILIES[fam].parameters)})
            continue
        fits[fam] = res
        vals = {k.split(".", 1)[1]: float(v) for k, v in res.estimates.items()
                if k.startswith("road.")}
        table.append({"family": fam, "chi2": res.chi2, "reduced_chi2": res.s2,
                      "bic": res.bic(), "values": vals, "road": res.road.to_dict(),
                      "n_parameters": len(FAMILIES[fam].parameters),
                      "converged": res.converged, "start_chi2": chi,
                      **({"note": f"its best start was {chi / best_start:.0f} x worse than "
                                  f"the best family's: fitted on {PRUNED_EVALUATIONS} "
                                  "evaluations"} if pruned else {})})
        say(f"road family {fam}: chi-square {res.chi2:.1f}, BIC {res.bic():.1f}")
    if not fits:
        raise FitError("no road family aligns with the data: "
                       + "; ".join(f"{r['family']}: {r['error']}" for r in table))
    best = min(fits, key=lambda f: fits[f].bic())
    b0 = fits[best].bic()
    for row in table:
        if "bic" in row:
            row["delta_bic"] = float(row["bic"] - b0)
    table.sort(key=lambda r: r.get("bic", math.inf))
    out = RoadShapeResult(fits[best], best, table)
    fits[best].road_shape = out
    for line in out.summary():
        say(line)
    return out

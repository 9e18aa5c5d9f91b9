"""Comfort vs road holding vs suspension travel: the Pareto front of a sweep.

A vectorised sweep of the coded box on the simulator (a ``levels^k`` grid),
then non-dominated sorting: a run is on the front when no other run is at
least as good in every objective and strictly better in one. All objectives
are minimised (comfort: Wk-weighted RMS acceleration; road holding: peak
dynamic tyre load over static load; travel: peak suspension travel).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from halfcar.doe.design import FactorSpace
from halfcar.doe.optimize import grid
from halfcar.doe.responses import DOE_RATE, Manoeuvre, evaluate

PARETO_OBJECTIVES = ("wk_rms", "tyre_load_ratio", "peak_travel")


def non_dominated(F: np.ndarray, block: int = 512) -> np.ndarray:
    """Boolean mask of the non-dominated rows of ``F`` ``(n, m)`` (all minimised)."""
    F = np.asarray(F, dtype=float)
    n = F.shape[0]
    keep = np.ones(n, dtype=bool)
    for i in range(0, n, block):
        a = F[i:i + block, None, :]  # candidates
        le = np.all(F[None, :, :] <= a, axis=2)
        lt = np.any(F[None, :, :] < a, axis=2)
        keep[i:i + block] = ~np.any(le & lt, axis=1)
    return keep


@dataclass
class ParetoResult:
    coded: np.ndarray  # (n, k) every swept point
    objectives: np.ndarray  # (n, m)
    names: list[str]
    front: np.ndarray  # boolean mask (n,)
    original: np.ndarray  # (m,) objectives of the base vehicle
    space: FactorSpace
    scenario: Manoeuvre

    def front_table(self):
        import pandas as pd

        nat = self.space.to_natural(self.coded[self.front])
        df = pd.DataFrame(nat, columns=self.space.names)
        for j, name in enumerate(self.names):
            df[name] = self.objectives[self.front, j]
        return df.sort_values(self.names[0]).reset_index(drop=True)

    def dominating_original(self) -> np.ndarray:
        """Mask of front points that beat the original vehicle in every objective."""
        return self.front & np.all(self.objectives < self.original, axis=1)


def pareto_sweep(space: FactorSpace, scenario: Manoeuvre | None = None,
                 objectives: Sequence[str] = PARETO_OBJECTIVES, levels: int = 5,
                 rate: float = DOE_RATE, progress=None) -> ParetoResult:
    """Sweep a ``levels^k`` grid of the box on the simulator and sort it."""
    from halfcar.doe.design import check_runs

    scenario = Manoeuvre() if scenario is None else scenario
    check_runs(float(levels) ** space.k + 1, f"a {levels}^{space.k} Pareto sweep")
    pts = grid(space.k, levels, np.zeros(space.k), 1.0)
    pts = np.vstack([space.coded_base()[None, :], pts])
    vals = evaluate(space.vehicles(pts), [scenario], list(objectives), rate=rate,
                    progress=progress).values[:, 0, :]
    front = non_dominated(vals[1:])
    return ParetoResult(pts[1:], vals[1:], list(objectives), front, vals[0], space, scenario)

"""Maximise composite desirability over the coded box: on the fitted surfaces
(Minitab's response optimizer) and directly on the simulator.

Surrogate: multi-start bounded local optimisation (L-BFGS-B, then a
derivative-free Powell polish, because ``D`` has kinks where a response
crosses its target) from the best design points, as Minitab starts from
design points. Direct: vectorised grid refinement on the batched simulator:
evaluate a ``levels^k`` grid, re-centre a smaller box on the best point,
repeat.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.stats
import scipy.stats.qmc

from halfcar.doe.desirability import DesirabilitySet
from halfcar.doe.regression import Fit

BOUND_TOL = 1e-3  # coded units: a factor this close to +-1 is "on the bound"


@dataclass
class Optimum:
    """Best coded settings found, their desirability and the responses behind it."""

    coded: np.ndarray
    D: float
    d: dict[str, float]
    responses: dict[str, float]
    method: str
    evaluations: int = 0
    warnings: list[str] = field(default_factory=list)


def bound_warnings(coded: np.ndarray, names: Sequence[str], pct: Sequence[float] | None = None,
                   lo: float = -1.0, hi: float = 1.0) -> list[str]:
    """A warning per factor that sits on a bound of the coded box."""
    out = []
    for j, (x, name) in enumerate(zip(np.asarray(coded, dtype=float), names, strict=False)):
        side = "-" if x <= lo + BOUND_TOL else "+" if x >= hi - BOUND_TOL else None
        if side is None:
            continue
        rng = f" ({side}{pct[j]:g} %)" if pct is not None else ""
        out.append(f"{name} is on the {'lower' if side == '-' else 'upper'} bound of the box"
                   f"{rng}: the best setting may lie outside the studied range; "
                   f"widen the range to find out")
    return out


def surrogate_objective(fits: Mapping[str, Fit], des: DesirabilitySet) -> Callable:
    """``D(coded (m, k)) -> (m,)`` from the fitted surfaces."""
    def D(x):
        x = np.atleast_2d(x)
        return des({name: fits[name].predict(x) for name in des.responses})
    return D


def maximize(D: Callable[[np.ndarray], np.ndarray], k: int, starts: np.ndarray,
             n_starts: int = 8, lo: float = -1.0, hi: float = 1.0,
             n_sample: int = 2048, seed: int = 0) -> tuple[np.ndarray, float, int]:
    """Multi-start bounded maximisation of a vectorised ``D`` over ``[lo, hi]^k``.

    Candidates are ``starts`` (the design points), the centre and a scrambled
    Sobol sample of the box, all evaluated in one vectorised call; L-BFGS-B
    runs from the ``n_starts`` best distinct candidates and a derivative-free
    Powell step polishes the winner (``D`` has kinks where a response crosses
    its target or bound). Returns ``(x, D(x), evaluations)``.
    """
    sob = scipy.stats.qmc.Sobol(k, scramble=True, seed=seed)
    sample = lo + (hi - lo) * sob.random(n_sample)
    cand = np.clip(np.vstack([np.atleast_2d(starts), np.zeros((1, k)), sample]), lo, hi)
    d0 = D(cand)
    nfev = cand.shape[0]
    order = np.argsort(-d0, kind="stable")
    bounds = [(lo, hi)] * k
    best_x, best_d = cand[order[0]].copy(), float(d0[order[0]])

    def f(x):
        return -float(D(x[None, :])[0])

    def f_and_grad(x, h=1e-6):
        # One vectorised call per gradient: forward steps, backward at the upper bound.
        step = np.where(x + h > hi, -h, h)
        pts = np.vstack([x, x + np.diag(step)])
        v = -D(pts)
        return float(v[0]), (v[1:] - v[0]) / step

    chosen = []
    for i in order:
        if len(chosen) >= n_starts:
            break
        if any(np.max(np.abs(cand[i] - c)) < 0.05 for c in chosen):
            continue  # a near duplicate would converge to the same local optimum
        chosen.append(cand[i])
    for x0 in chosen:
        r = scipy.optimize.minimize(f_and_grad, x0, jac=True, method="L-BFGS-B",
                                    bounds=bounds)
        nfev += r.nfev
        x = np.clip(r.x, lo, hi)
        dx = -f(x)
        if dx > best_d + 1e-12:
            best_x, best_d = x, dx
    r = scipy.optimize.minimize(f, best_x, method="Powell", bounds=bounds,
                                options={"xtol": 1e-6, "ftol": 1e-12})
    nfev += r.nfev
    x = np.clip(r.x, lo, hi)
    if -f(x) > best_d:
        best_x, best_d = x, -f(x)
    return best_x, best_d, nfev


def maximize_worst(D_each: Callable[[np.ndarray], np.ndarray], k: int, starts: np.ndarray,
                   n_starts: int = 8, lo: float = -1.0, hi: float = 1.0,
                   n_sample: int = 2048, seed: int = 0) -> tuple[np.ndarray, float, int]:
    """Maximise ``min_s D_s(x)`` over ``[lo, hi]^k``; ``D_each(x (m, k)) -> (S, m)``.

    The minimum has kinks wherever two scenarios swap places, which stalls
    gradient methods; so each start is solved in epigraph form with SLSQP:
    maximise ``t`` subject to ``D_s(x) >= t`` for every scenario ``s``.
    Starts as in :func:`maximize`. Returns ``(x, min_s D_s(x), evaluations)``.
    """
    sob = scipy.stats.qmc.Sobol(k, scramble=True, seed=seed)
    cand = np.clip(np.vstack([np.atleast_2d(starts), np.zeros((1, k)),
                              lo + (hi - lo) * sob.random(n_sample)]), lo, hi)
    worst = np.min(D_each(cand), axis=0)
    nfev = cand.shape[0]
    order = np.argsort(-worst, kind="stable")
    best_x, best_d = cand[order[0]].copy(), float(worst[order[0]])
    chosen = []
    for i in order:
        if len(chosen) >= n_starts:
            break
        if not any(np.max(np.abs(cand[i] - c)) < 0.05 for c in chosen):
            chosen.append(cand[i])
    bounds = [(lo, hi)] * k + [(0.0, 1.0)]
    cons = {"type": "ineq", "fun": lambda z: D_each(z[None, :k])[:, 0] - z[k]}
    for x0 in chosen:
        z0 = np.r_[x0, float(np.min(D_each(x0[None, :])))]
        r = scipy.optimize.minimize(lambda z: -z[k], z0, jac=lambda z: -np.eye(k + 1)[k],
                                    method="SLSQP", bounds=bounds, constraints=[cons],
                                    options={"ftol": 1e-10, "maxiter": 200})
        nfev += r.nfev * (k + 2)
        x = np.clip(r.x[:k], lo, hi)
        dx = float(np.min(D_each(x[None, :])))
        if dx > best_d + 1e-12:
            best_x, best_d = x, dx
    return best_x, best_d, nfev


def optimize_surrogate(fits: Mapping[str, Fit], des: DesirabilitySet, design: np.ndarray,
                       n_starts: int = 8, pct: Sequence[float] | None = None) -> Optimum:
    """Minitab-style response optimisation on the fitted surfaces."""
    names = next(iter(fits.values())).factor_names
    D = surrogate_objective(fits, des)
    x, dval, nfev = maximize(D, design.shape[1], design, n_starts)
    pred = {n: float(fits[n].predict(x[None, :])[0]) for n in fits}
    ind = des.individual({n: np.array([pred[n]]) for n in des.responses})[0]
    d = dict(zip(des.responses, map(float, ind), strict=True))
    return Optimum(x, dval, d, pred, "surrogate", nfev, bound_warnings(x, names, pct))


def grid(k: int, levels: int, centre: np.ndarray, half: float, lo=-1.0, hi=1.0) -> np.ndarray:
    """``levels^k`` grid in the box ``centre +- half``, clipped to ``[lo, hi]``, no duplicates."""
    axes = [np.unique(np.clip(np.linspace(c - half, c + half, levels), lo, hi)) for c in centre]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


#: Largest grid of one direct-search iteration: levels^k is capped to it (5 levels for 4
#: factors, 3 for 6), so the search costs about one DOE per iteration, not 5^k.
MAX_GRID = 729


def direct_levels(k: int, levels: int) -> int:
    """Levels per factor of the direct search's grid: ``levels``, fewer if levels^k > MAX_GRID."""
    return int(max(2, min(levels, math.floor(MAX_GRID ** (1.0 / k) + 1e-9))))


def optimize_direct(evaluate_D: Callable[[np.ndarray], np.ndarray], k: int,
                    names: Sequence[str], levels: int = 5, iterations: int = 4,
                    shrink: float = 0.4, pct: Sequence[float] | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    start: np.ndarray | None = None) -> Optimum:
    """Grid refinement on the simulator itself (no surrogate).

    ``evaluate_D(coded (m, k))`` returns the composite desirability ``(m,)`` of
    simulated runs. The first grid spans the whole box (``levels`` per factor, fewer when
    the grid would exceed :data:`MAX_GRID` points), plus ``start`` (e.g. the surrogate's
    optimum: the warm start); each further grid is ``shrink`` times smaller around the best
    point so far.
    """
    if levels < 2 or iterations < 1:
        raise ValueError(f"direct search needs levels >= 2 and iterations >= 1; "
                         f"got {levels}, {iterations}")
    if not 0 < shrink < 1:
        raise ValueError(f"direct search shrink must be in (0, 1); got {shrink!r}")
    levels = direct_levels(k, levels)
    centre, half = np.zeros(k), 1.0
    best_x, best_d = None, -1.0
    nfev = 0
    for it in range(iterations):
        pts = grid(k, levels, centre, half)
        if it == 0 and start is not None:
            pts = np.vstack([np.clip(np.asarray(start, float), -1.0, 1.0)[None, :], pts])
        D = np.asarray(evaluate_D(pts), dtype=float)
        nfev += pts.shape[0]
        i = int(np.argmax(D))
        if D[i] > best_d:
            best_x, best_d = pts[i].copy(), float(D[i])
        centre = best_x
        half *= shrink
        if progress is not None:
            progress(it + 1, iterations)
    return Optimum(best_x, best_d, {}, {}, "direct", nfev, bound_warnings(best_x, names, pct))

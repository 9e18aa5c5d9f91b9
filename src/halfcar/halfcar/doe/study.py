"""The whole procedure: design -> simulate -> fit -> optimise -> confirm.

With one scenario this is the paper's procedure (Section 4, Table 4). With
several scenarios (speeds or roads) it is a robust optimisation: a surface is
fitted per scenario and response, each scenario gets its own desirability
(bounds from its own observed range), and the optimiser maximises the mean
(``aggregate="mean"``) or the worst (``"worst"``) composite desirability over
the scenarios.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from halfcar.doe.design import PAPER_FACTORS, PAPER_RANGE_PCT, FactorSpace, make_design
from halfcar.doe.desirability import AGGREGATES, Desirability, DesirabilitySet
from halfcar.doe.optimize import Optimum, bound_warnings, maximize, maximize_worst, optimize_direct
from halfcar.doe.regression import Fit, add_noise, fit, model_matrix
from halfcar.doe.responses import DOE_RATE, PAPER_RESPONSES, RESPONSES, Manoeuvre, evaluate
from halfcar.vehicle.params import VehicleParams

#: Responses shown in display units: name -> (unit, factor from SI).
DISPLAY = {"peak_pitch": ("deg", 180.0 / math.pi)}


def display(name: str, value):
    unit, f = DISPLAY.get(name, (RESPONSES[name][0], 1.0))
    return value * f, unit


@dataclass
class DoeConfig:
    """Every setting of a study (defaults: the paper's procedure; ours where it is silent)."""

    factors: Sequence[str] = PAPER_FACTORS
    pct: float | Sequence[float] = PAPER_RANGE_PCT
    base: VehicleParams = field(default_factory=VehicleParams)
    design: str = "full"
    levels: int = 3
    centre_points: int = 0
    ccd_kind: str = "face"
    scenarios: Sequence[Manoeuvre] = field(default_factory=lambda: [Manoeuvre()])
    responses: Sequence[str] = tuple(RESPONSES)
    model: str = "quadratic"
    goals: Sequence[Desirability] = field(
        default_factory=lambda: [Desirability(r, "minimize") for r in PAPER_RESPONSES])
    aggregate: str = "mean"
    rate: float = DOE_RATE
    chunk: int = 128
    noise: float = 0.0
    seed: int = 0
    n_starts: int = 8
    direct: bool = True
    direct_levels: int = 5
    direct_iterations: int = 3

    def validate(self) -> None:
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"aggregate must be one of {AGGREGATES}; got {self.aggregate!r}")
        if not self.scenarios:
            raise ValueError("a study needs at least one scenario")
        unknown = [r for r in self.responses if r not in RESPONSES]
        if unknown:
            raise ValueError(f"unknown response(s) {unknown}; known: {list(RESPONSES)}")
        for g in self.goals:
            if g.response not in self.responses:
                raise ValueError(f"goal on {g.response!r}, which is not among the responses "
                                 f"{list(self.responses)}")
        if not self.goals:
            raise ValueError("a study needs at least one response goal")

    def to_dict(self) -> dict:
        return {"factors": list(self.factors),
                "pct": self.pct if np.isscalar(self.pct) else list(self.pct),
                "base": self.base.to_dict(), "design": self.design, "levels": self.levels,
                "centre_points": self.centre_points, "ccd_kind": self.ccd_kind,
                "scenarios": [s.to_dict() for s in self.scenarios],
                "responses": list(self.responses), "model": self.model,
                "goals": [g.to_dict() for g in self.goals], "aggregate": self.aggregate,
                "rate": self.rate, "noise": self.noise, "seed": self.seed,
                "direct": self.direct, "direct_levels": self.direct_levels,
                "direct_iterations": self.direct_iterations}


@dataclass
class StudyResult:
    config: DoeConfig
    space: FactorSpace
    design: np.ndarray
    table: np.ndarray  # (n, S, R) responses used for the fits (noise added if asked)
    fits: list[dict[str, Fit]]  # per scenario
    desirability: list[DesirabilitySet]  # per scenario
    surrogate: Optimum
    direct: Optimum | None
    confirmation: list[pd.DataFrame]  # Table 4 layout, per scenario
    timings: dict[str, float]
    warnings: list[str]

    @property
    def recommended(self) -> dict[str, float]:
        """Recommended natural values of the factors (the surrogate optimum)."""
        nat = self.space.to_natural(self.surrogate.coded)[0]
        return dict(zip(self.space.names, map(float, nat), strict=False))

    def recommended_vehicle(self) -> VehicleParams:
        return self.space.vehicles(self.surrogate.coded[None, :]).unbatch(0)

    def summary(self) -> str:
        rec = ", ".join(f"{k}={v:.6g}" for k, v in self.recommended.items())
        sc = self.config.scenarios
        lines = [f"{len(self.design)} runs x {len(sc)} scenario(s); surrogate optimum D="
                 f"{self.surrogate.D:.4f}: {rec}"]
        for s, conf in enumerate(self.confirmation):
            for g in self.config.goals:
                ch = conf.loc["% change (simulated)", _col(g.response)]
                lines.append(f"{g.response} ({sc[s].name}): {ch:+.2f} % vs original "
                             f"(simulated)")
        if self.direct is not None:
            nat = self.space.to_natural(self.direct.coded)[0]
            lines.append("direct optimum D={:.4f}: {}".format(self.direct.D, ", ".join(
                f"{k}={v:.6g}" for k, v in zip(self.space.names, nat, strict=False))))
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        names = self.space.names
        return {
            "config": self.config.to_dict(),
            "space": self.space.to_dict(),
            "design_coded": self.design.tolist(),
            "design_natural": self.space.to_natural(self.design).tolist(),
            "responses": {sc.name: {r: self.table[:, s, j].tolist()
                                    for j, r in enumerate(self.config.responses)}
                          for s, sc in enumerate(self.config.scenarios)},
            "fits": {sc.name: {r: f.summary_dict() for r, f in fs.items()}
                     for sc, fs in zip(self.config.scenarios, self.fits, strict=False)},
            "desirability": {sc.name: [d.to_dict() for d in ds.items]
                             for sc, ds in zip(self.config.scenarios, self.desirability,
                                               strict=True)},
            "surrogate_optimum": _opt_dict(self.surrogate, self.space),
            "direct_optimum": None if self.direct is None else _opt_dict(self.direct,
                                                                          self.space),
            "recommended": self.recommended,
            "confirmation": {sc.name: _frame_dict(c)
                             for sc, c in zip(self.config.scenarios, self.confirmation,
                                              strict=True)},
            "timings_s": self.timings,
            "warnings": self.warnings,
            "factor_names": names,
        }


def _col(response: str) -> str:
    unit = display(response, 1.0)[1]
    return f"{response} ({unit})"


def _frame_dict(df: pd.DataFrame) -> dict:
    return {idx: {c: (None if not np.isfinite(v) else float(v)) for c, v in row.items()}
            for idx, row in df.iterrows()}


def _opt_dict(o: Optimum, space: FactorSpace) -> dict:
    return {"method": o.method, "coded": o.coded.tolist(),
            "natural": dict(zip(space.names, space.to_natural(o.coded)[0].tolist(), strict=False)),
            "D": o.D, "d": o.d, "predicted": o.responses, "evaluations": o.evaluations,
            "warnings": o.warnings}


def _pcts(space: FactorSpace) -> list[float]:
    return [100 * f.half_range / f.centre for f in space.factors]


class Cancelled(Exception):
    """A study stopped by :meth:`RunControl.cancel` (between two chunks of simulations)."""


class RunControl:
    """Progress and cancellation of a running study, shared with another thread.

    Pass ``control.progress`` (or the control itself) as ``run_study``'s ``progress``;
    ``cancel()`` from any thread stops the study at its next progress report (every chunk of
    simulations, a fraction of a second) by raising :class:`Cancelled`. ``report`` receives
    every update, ``state`` holds the last ``(stage, done, total)``.
    """

    def __init__(self, report: Callable[[str, int, int], None] | None = None):
        import threading

        self._event = threading.Event()
        self.report = report
        self.state: tuple[str, int, int] | None = None

    def cancel(self) -> None:
        self._event.set()

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.state = (stage, done, total)
        if self.report is not None:
            self.report(stage, done, total)
        if self._event.is_set():
            raise Cancelled(f"cancelled during {stage} at {done}/{total}")

    progress = __call__


def run_study(config: DoeConfig | None = None,
              progress: Callable[[str, int, int], None] | None = None) -> StudyResult:
    """Run the full procedure. ``progress(stage, done, total)`` reports long stages.

    BLAS runs on one thread meanwhile (the solver's hold, nestable): every matrix here is
    small, and extra BLAS threads only oversubscribe a shared machine.
    """
    try:
        from halfcar.common.blas import _single_threaded_blas as hold
    except ImportError:  # pragma: no cover - a solver without the hold
        hold = contextlib.nullcontext
    with hold():
        return _run_study(config, progress)


def _run_study(config, progress) -> StudyResult:
    cfg = DoeConfig() if config is None else config
    cfg.validate()
    tick = time.perf_counter()
    timings = {}
    space = FactorSpace.around(cfg.base, cfg.factors, cfg.pct)
    design = make_design(space.k, cfg.design, levels=cfg.levels,
                         centre_points=cfg.centre_points, ccd_kind=cfg.ccd_kind)
    names = list(cfg.responses)
    scenarios = list(cfg.scenarios)

    def prog(stage):
        return None if progress is None else (lambda d, t: progress(stage, d, t))

    rt = evaluate(space.vehicles(design), scenarios, names, rate=cfg.rate, chunk=cfg.chunk,
                  progress=prog("simulate DOE"))
    values = rt.values if cfg.noise == 0 else add_noise(rt.values, cfg.noise, cfg.seed)
    timings["simulate"] = time.perf_counter() - tick

    t0 = time.perf_counter()
    fits = [{r: fit(design, values[:, s, j], space.names, cfg.model, r)
             for j, r in enumerate(names)} for s in range(len(scenarios))]
    timings["regression"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    des = [DesirabilitySet.build(cfg.goals, {r: values[:, s, j] for j, r in enumerate(names)})
           for s in range(len(scenarios))]
    agg = np.mean if cfg.aggregate == "mean" else np.min

    # All surfaces share their terms: one model matrix, one product per evaluation.
    goal_names = des[0].responses
    terms = fits[0][goal_names[0]].terms
    coefs = [np.stack([fs[r].coef for r in goal_names], axis=1) for fs in fits]  # (p, R)

    def D_each(x):
        M = model_matrix(np.atleast_2d(x), terms)
        per = []
        for ds, C in zip(des, coefs, strict=True):
            pred = M @ C
            per.append(ds({r: pred[:, j] for j, r in enumerate(goal_names)}))
        return np.stack(per, axis=0)  # (S, m)

    if cfg.aggregate == "worst" and len(scenarios) > 1:
        x, dval, nfev = maximize_worst(D_each, space.k, design, cfg.n_starts)
    else:
        x, dval, nfev = maximize(lambda x: agg(D_each(x), axis=0), space.k, design,
                                 cfg.n_starts)
    pct = _pcts(space)
    pred = {r: float(fits[0][r].predict(x[None, :])[0]) for r in names}
    ind = des[0].individual({r: np.array([pred[r]]) for r in des[0].responses})[0]
    surrogate = Optimum(x, dval, dict(zip(des[0].responses, map(float, ind), strict=False)), pred,
                        "surrogate", nfev, bound_warnings(x, space.names, pct))
    timings["optimise"] = time.perf_counter() - t0

    direct = None
    if cfg.direct:
        t0 = time.perf_counter()

        def D_sim(pts):
            sim = evaluate(space.vehicles(pts), scenarios, names, rate=cfg.rate,
                           chunk=cfg.chunk).values
            per = [ds({r: sim[:, s, names.index(r)] for r in ds.responses})
                   for s, ds in enumerate(des)]
            return agg(np.stack(per, axis=0), axis=0)

        direct = optimize_direct(D_sim, space.k, space.names, cfg.direct_levels,
                                 cfg.direct_iterations, pct=pct, progress=prog("direct search"),
                                 start=surrogate.coded)
        timings["direct"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    confirmation = confirm(space, surrogate, direct, fits, scenarios, names, cfg.rate, des)
    timings["confirm"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - tick
    warn = [f"surrogate optimum: {w}" for w in surrogate.warnings]
    if direct is not None:
        warn += [f"direct optimum: {w}" for w in direct.warnings]
    goal_set = {g.response for g in cfg.goals}  # only the surfaces the optimum rests on
    for s, fs in enumerate(fits):
        for r, f in fs.items():
            if r in goal_set and f.r2_pred < 0.9:
                warn.append(f"{r} in {scenarios[s].name}: predicted R^2 = {f.r2_pred:.3f} "
                            f"< 0.9; the {cfg.model} surface is a poor surrogate here")
    return StudyResult(cfg, space, design, values, fits, des, surrogate, direct, confirmation,
                       timings, warn)


def confirm(space: FactorSpace, surrogate: Optimum, direct: Optimum | None,
            fits: list[dict[str, Fit]], scenarios: Sequence[Manoeuvre], names: Sequence[str],
            rate: float = DOE_RATE,
            des: Sequence[DesirabilitySet] | None = None) -> list[pd.DataFrame]:
    """Confirmation runs on the simulator, in the layout of the paper's Table 4 (per scenario).

    Rows: original (base vehicle), optimised predicted by the surface, optimised
    simulated, the % change of the simulated optimum vs the original, and the
    same for the direct (simulator) optimum when there is one. With ``des`` a
    last column holds each row's composite desirability in that scenario.
    """
    base = space.coded_base()
    pts = [base, surrogate.coded] + ([direct.coded] if direct is not None else [])
    coded = np.vstack(pts)
    sim = evaluate(space.vehicles(coded), scenarios, names, rate=rate).values
    nat = space.to_natural(coded)
    out = []
    for s in range(len(scenarios)):
        rows = {}
        pred = np.array([fits[s][r].predict(surrogate.coded[None, :])[0] for r in names])
        rows["Original"] = np.r_[nat[0], sim[0, s]]
        rows["Optimised (predicted)"] = np.r_[nat[1], pred]
        rows["Optimised (simulated)"] = np.r_[nat[1], sim[1, s]]
        rows["% change (simulated)"] = np.r_[100 * (nat[1] / nat[0] - 1),
                                            100 * (sim[1, s] / sim[0, s] - 1)]
        if direct is not None:
            rows["Direct optimum (simulated)"] = np.r_[nat[2], sim[2, s]]
            rows["% change (direct)"] = np.r_[100 * (nat[2] / nat[0] - 1),
                                             100 * (sim[2, s] / sim[0, s] - 1)]
        df = pd.DataFrame.from_dict(rows, orient="index",
                                    columns=list(space.names) + [_col(r) for r in names])
        if des is not None:
            vals = df[[_col(r) for r in names]].to_numpy()
            dcol = des[s]({r: vals[:, j] for j, r in enumerate(names)})
            df["D"] = np.where(df.index.str.startswith("%"), np.nan, dcol)
        for r in names:
            unit, f = DISPLAY.get(r, (None, 1.0))
            if unit is not None:
                mask = ~df.index.str.startswith("%")
                df.loc[mask, _col(r)] *= f
        out.append(df)
    return out


def compare_across(space: FactorSpace, candidates: dict[str, np.ndarray],
                   scenarios: Sequence[Manoeuvre], names: Sequence[str],
                   rate: float = DOE_RATE) -> pd.DataFrame:
    """Simulate coded ``candidates`` and the base vehicle in every scenario.

    Long table: candidate, scenario, speed_kmh, response, value, original,
    change_pct (SI values; % change vs the base vehicle in the same scenario).
    """
    labels = list(candidates)
    coded = np.vstack([space.coded_base()] + [np.asarray(candidates[c]) for c in labels])
    sim = evaluate(space.vehicles(coded), scenarios, list(names), rate=rate).values
    rows = []
    for i, lab in enumerate(labels, start=1):
        for s, sc in enumerate(scenarios):
            for j, r in enumerate(names):
                rows.append({"candidate": lab, "scenario": sc.name, "speed_kmh": 3.6 * sc.speed,
                             "response": r, "value": sim[i, s, j], "original": sim[0, s, j],
                             "change_pct": 100 * (sim[i, s, j] / sim[0, s, j] - 1)})
    return pd.DataFrame(rows)

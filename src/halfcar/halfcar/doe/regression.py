"""Response-surface regression in coded units, with Minitab-style statistics.

Models: ``linear`` (intercept + main effects), ``interaction`` (+ all two-way
interactions) and ``quadratic`` (+ pure squares: the full second-order
model). Fitted by ordinary least squares with statsmodels; the table holds
coded coefficients, standard errors, t and p-values; the summary R^2,
adjusted R^2 and predicted R^2 (from PRESS, the leave-one-out residuals
``e_i / (1 - h_ii)``). The ANOVA uses adjusted (extra) sums of squares, as
Minitab's default does.

Lack-of-fit needs pure error, i.e. replicated runs. A deterministic simulator
returns identical responses at replicated settings, so its pure error is
exactly zero and the lack-of-fit F test is undefined: we report it as "not
testable" (with the reason) instead of a number, unless noise was added to the
responses on purpose (:func:`add_noise`).
"""

from __future__ import annotations

import functools
import itertools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MODELS = ("linear", "interaction", "quadratic")


def model_terms(k: int, model: str = "quadratic") -> list[tuple[int, ...]]:
    """Terms as tuples of factor indices: ``()`` intercept, ``(i,)``, ``(i, j)``, ``(i, i)``."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}; got {model!r}")
    terms: list[tuple[int, ...]] = [()] + [(i,) for i in range(k)]
    if model == "quadratic":
        terms += [(i, i) for i in range(k)]
    if model in ("interaction", "quadratic"):
        terms += list(itertools.combinations(range(k), 2))
    return terms


def term_name(term: tuple[int, ...], names: Sequence[str]) -> str:
    """A term's display name: ``Constant``, ``a``, ``a^2`` or ``a*b``."""
    if not term:
        return "Constant"
    if len(term) == 2 and term[0] == term[1]:
        return f"{names[term[0]]}^2"
    return "*".join(names[i] for i in term)


def term_group(term: tuple[int, ...]) -> str:
    """A term's group: ``Constant``, ``Linear``, ``Square`` or ``2-Way Interaction``."""
    if not term:
        return "Constant"
    if len(term) == 1:
        return "Linear"
    return "Square" if term[0] == term[1] else "2-Way Interaction"


@functools.lru_cache(maxsize=64)
def _pair_index(terms: tuple, k: int) -> tuple[np.ndarray, np.ndarray]:
    # Every term is a product of at most two factors; index k is a column of ones.
    idx = [(tuple(t) + (k, k))[:2] for t in terms]
    return np.array([a for a, _ in idx]), np.array([b for _, b in idx])


def model_matrix(coded: np.ndarray, terms: Sequence[tuple[int, ...]]) -> np.ndarray:
    """``(n, p)`` regressors: the product of the coded factors of each term."""
    X = np.atleast_2d(np.asarray(coded, dtype=float))
    n, k = X.shape
    Xp = np.concatenate([X, np.ones((n, 1))], axis=1)
    a, b = _pair_index(tuple(map(tuple, terms)), k)
    return Xp[:, a] * Xp[:, b]


def add_noise(y: np.ndarray, rel_sd: float, seed: int | None = 0) -> np.ndarray:
    """``y * (1 + rel_sd * N(0, 1))``: simulated measurement noise, for lack-of-fit tests."""
    if not (np.isfinite(rel_sd) and rel_sd >= 0):
        raise ValueError(f"noise must be a relative standard deviation >= 0; got {rel_sd!r}")
    rng = np.random.default_rng(seed)
    y = np.asarray(y, dtype=float)
    return y * (1.0 + rel_sd * rng.standard_normal(y.shape))


@dataclass
class LackOfFit:
    """The lack-of-fit F test of a regression fit (testable only with replicated runs and noise).

    ``reason`` says why it could not be tested; ``df_lof``/``df_pe`` and ``ss_lof``/``ss_pe``
    are the
    degrees of freedom and sums of squares of lack of fit and pure error; ``f``, ``p`` the test.
    """
    testable: bool
    reason: str
    df_lof: int = 0
    df_pe: int = 0
    ss_lof: float = float("nan")
    ss_pe: float = float("nan")
    f: float = float("nan")
    p: float = float("nan")


@dataclass
class Fit:
    """A fitted response surface (coded units)."""

    response: str
    factor_names: list[str]
    model: str
    terms: list[tuple[int, ...]]
    coef: np.ndarray
    table: object  # pandas.DataFrame
    anova: object  # pandas.DataFrame
    r2: float
    r2_adj: float
    r2_pred: float
    press: float
    s: float
    n: int
    lack_of_fit: LackOfFit

    def predict(self, coded: np.ndarray) -> np.ndarray:
        """Predicted response at coded settings ``(m, k)`` -> ``(m,)``."""
        return model_matrix(coded, self.terms) @ self.coef

    def equation(self, digits: int = 5) -> str:
        """The fitted model as text: ``response = +c0 +c1 a ...`` with ``digits`` significant
        digits.
        """
        parts = []
        for t, c in zip(self.terms, self.coef, strict=False):
            name = term_name(t, self.factor_names)
            parts.append(f"{c:+.{digits}g}" + ("" if not t else f" {name}"))
        return f"{self.response} = " + " ".join(parts)

    def summary_dict(self) -> dict:
        """The fit's statistics, coefficients, p-values and lack of fit as plain data."""
        return {"response": self.response, "model": self.model, "n": self.n,
                "S": self.s, "R2": self.r2, "R2_adj": self.r2_adj, "R2_pred": self.r2_pred,
                "PRESS": self.press,
                "coefficients": {term_name(t, self.factor_names): float(c)
                                 for t, c in zip(self.terms, self.coef, strict=False)},
                "p_values": self.table["P"].to_dict(),
                "lack_of_fit": {"testable": self.lack_of_fit.testable,
                                "reason": self.lack_of_fit.reason,
                                "F": self.lack_of_fit.f, "P": self.lack_of_fit.p}}


def _lack_of_fit(X_coded, y, sse, df_e) -> LackOfFit:
    import scipy.stats

    keys = np.round(X_coded, 9)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    n_unique = int(inv.max()) + 1
    df_pe = y.size - n_unique
    df_lof = df_e - df_pe
    if df_pe == 0:
        return LackOfFit(False, "no replicated runs, so no pure error (add centre points)")
    means = np.bincount(inv, weights=y) / np.bincount(inv)
    ss_pe = float(np.sum((y - means[inv]) ** 2))
    sst = float(np.sum((y - y.mean()) ** 2))
    if df_lof <= 0:
        return LackOfFit(False, "no degrees of freedom left for lack of fit", df_lof, df_pe,
                         ss_pe=ss_pe)
    ss_lof = max(sse - ss_pe, 0.0)
    if ss_pe <= 1e-12 * max(sst, np.finfo(float).tiny):
        return LackOfFit(False, "pure error is zero: the simulator is deterministic, so "
                         "replicated runs are identical and the F test is undefined "
                         "(add noise to test it)", df_lof, df_pe, ss_lof, ss_pe)
    f = (ss_lof / df_lof) / (ss_pe / df_pe)
    return LackOfFit(True, "", df_lof, df_pe, ss_lof, ss_pe, f,
                     float(scipy.stats.f.sf(f, df_lof, df_pe)))


def fit(coded: np.ndarray, y: np.ndarray, factor_names: Sequence[str],
        model: str = "quadratic", response: str = "y") -> Fit:
    """Fit ``model`` to responses ``y`` at coded settings ``coded`` ``(n, k)``."""
    coded = np.atleast_2d(np.asarray(coded, dtype=float))
    y = np.asarray(y, dtype=float).ravel()
    n, k = coded.shape
    names = list(factor_names)
    if len(names) != k:
        raise ValueError(f"{k} factors in the design but {len(names)} names")
    if y.size != n:
        raise ValueError(f"{response}: {y.size} responses for {n} runs")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"{response}: responses contain NaN or inf")
    terms = model_terms(k, model)
    X = model_matrix(coded, terms)
    p = X.shape[1]
    q, rr = np.linalg.qr(X)
    diag = np.abs(np.diag(rr))
    rank = int(np.sum(diag > 1e-10 * max(diag.max(), 1.0)))
    if rank < p:
        hint = (" (a quadratic model needs at least 3 levels per factor)"
                if model == "quadratic" else "")
        raise ValueError(f"{response}: the design cannot estimate the {model} model: "
                         f"{p} terms but rank {rank}{hint}")
    if n <= p:
        raise ValueError(f"{response}: {n} runs for {p} terms leaves no error degrees of "
                         f"freedom; add runs or use a smaller model")
    # Deferred: heavy imports, only needed for a fit (the CLI's start-up stays light).
    import pandas as pd
    import scipy.stats
    from statsmodels.regression.linear_model import OLS  # not statsmodels.api: 2x the import

    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore")
        res = OLS(y, X).fit(method="qr")
        bse, tval, pval = res.bse, res.tvalues, res.pvalues
    coef = np.asarray(res.params)
    resid = y - X @ coef
    sse = float(resid @ resid)
    sst = float(np.sum((y - y.mean()) ** 2))
    df_e = n - p
    mse = sse / df_e
    r2 = 1 - sse / sst if sst > 0 else float("nan")
    r2_adj = 1 - mse / (sst / (n - 1)) if sst > 0 else float("nan")
    h = np.sum(q * q, axis=1)
    press = float(np.sum((resid / (1 - h)) ** 2)) if np.all(h < 1 - 1e-10) else float("nan")
    r2_pred = 1 - press / sst if sst > 0 else float("nan")
    labels = [term_name(t, names) for t in terms]
    table = pd.DataFrame({"Coef": coef, "SE Coef": bse, "T": tval, "P": pval}, index=labels)
    table.index.name = "Term"

    # ANOVA with adjusted sums of squares: the extra SSE of dropping a set g of
    # terms is b_g' [(X'X)^-1]_gg^-1 b_g (no refits needed).
    rinv = np.linalg.solve(rr, np.eye(p))
    cinv = rinv @ rinv.T

    def row(source, cols):
        bg = coef[cols]
        ss = max(float(bg @ np.linalg.solve(cinv[np.ix_(cols, cols)], bg)), 0.0)
        df = len(cols)
        ms = ss / df
        f = ms / mse if mse > 0 else float("inf")
        pv = float(scipy.stats.f.sf(f, df, df_e)) if mse > 0 else 0.0
        return (source, df, ss, ms, f, pv)

    rows = [("Model", p - 1, sst - sse, (sst - sse) / (p - 1),
             ((sst - sse) / (p - 1)) / mse if mse > 0 else float("inf"),
             float(scipy.stats.f.sf(((sst - sse) / (p - 1)) / mse, p - 1, df_e))
             if mse > 0 else 0.0)]
    for group in ("Linear", "Square", "2-Way Interaction"):
        cols = [c for c, t in enumerate(terms) if term_group(t) == group]
        if not cols:
            continue
        rows.append(row(group, cols))
        rows += [row("  " + labels[c], [c]) for c in cols]
    lof = _lack_of_fit(coded, y, sse, df_e)
    nan = float("nan")
    rows.append(("Error", df_e, sse, mse, nan, nan))
    if lof.df_pe > 0:
        rows.append(("  Lack-of-Fit", lof.df_lof, lof.ss_lof,
                     lof.ss_lof / lof.df_lof if lof.df_lof > 0 else nan, lof.f, lof.p))
        rows.append(("  Pure Error", lof.df_pe, lof.ss_pe, lof.ss_pe / lof.df_pe, nan, nan))
    rows.append(("Total", n - 1, sst, nan, nan, nan))
    anova = pd.DataFrame(rows, columns=["Source", "DF", "Adj SS", "Adj MS", "F", "P"])
    return Fit(response, names, model, terms, coef, table, anova, r2, r2_adj, r2_pred, press,
               float(np.sqrt(mse)), n, lof)

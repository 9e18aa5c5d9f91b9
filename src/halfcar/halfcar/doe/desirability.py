"""Derringer-Suich desirability functions, as in Minitab's response optimizer.

Each response ``y`` maps to ``d in [0, 1]``:

* minimise, target ``T`` and upper ``U``: ``d = 1`` for ``y <= T``,
  ``((U - y) / (U - T))^r`` for ``T < y < U``, ``0`` for ``y >= U``;
* maximise, lower ``L`` and target ``T``: ``0`` for ``y <= L``,
  ``((y - L) / (T - L))^r`` between, ``1`` for ``y >= T``;
* target ``T`` inside ``[L, U]``: ``((y - L) / (T - L))^r`` below ``T``,
  ``((U - y) / (U - T))^r_upper`` above it, ``0`` outside ``[L, U]``.

``r`` is the weight (shape: < 1 lenient, > 1 strict; Minitab allows 0.1-10),
and the composite desirability is the importance-weighted geometric mean
``D = (prod d_i^{I_i})^(1 / sum I_i)``. As in Minitab, unspecified bounds
default to the smallest and largest observed value of the response.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

GOALS = ("minimize", "maximize", "target")
#: How per-scenario composite desirabilities combine in a robust study.
AGGREGATES = ("mean", "worst")
_ALIASES = {"min": "minimize", "minimise": "minimize", "max": "maximize",
            "maximise": "maximize"}


@dataclass(frozen=True)
class Desirability:
    """The desirability of one response (see the module docstring for the formulas)."""

    response: str
    goal: str = "minimize"
    lower: float | None = None
    target: float | None = None
    upper: float | None = None
    weight: float = 1.0
    importance: float = 1.0
    weight_upper: float | None = None  # target goal only: shape above the target

    def __post_init__(self):
        goal = _ALIASES.get(self.goal, self.goal)
        if goal not in GOALS:
            raise ValueError(f"desirability of {self.response}: goal must be one of {GOALS}; "
                             f"got {self.goal!r}")
        object.__setattr__(self, "goal", goal)
        for name in ("weight", "importance", "weight_upper"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"desirability of {self.response}: {name} must be > 0; "
                                 f"got {v!r}")

    def resolved(self, observed: np.ndarray | None = None) -> Desirability:
        """Fill unset bounds from observed values (Minitab's defaults) and check order."""
        lo = hi = None
        if observed is not None:
            obs = np.asarray(observed, dtype=float)
            lo, hi = float(np.min(obs)), float(np.max(obs))
        d = self
        if self.goal == "minimize":
            d = replace(d, target=_pick(d.target, lo), upper=_pick(d.upper, hi))
        elif self.goal == "maximize":
            d = replace(d, lower=_pick(d.lower, lo), target=_pick(d.target, hi))
        else:
            if d.target is None:
                raise ValueError(f"desirability of {self.response}: goal 'target' needs "
                                 f"a target value")
            d = replace(d, lower=_pick(d.lower, lo), upper=_pick(d.upper, hi))
        d._check_order()
        return d

    def _check_order(self):
        if self.goal == "minimize":
            pts = [("target", self.target), ("upper", self.upper)]
        elif self.goal == "maximize":
            pts = [("lower", self.lower), ("target", self.target)]
        else:
            pts = [("lower", self.lower), ("target", self.target), ("upper", self.upper)]
        missing = [n for n, v in pts if v is None]
        if missing:
            raise ValueError(f"desirability of {self.response}: {', '.join(missing)} not set "
                             f"and no observed values to default from")
        vals = [v for _, v in pts]
        if not all(a < b for a, b in zip(vals, vals[1:], strict=False)):
            desc = ", ".join(f"{n}={v!r}" for n, v in pts)
            raise ValueError(f"desirability of {self.response}: need "
                             f"{' < '.join(n for n, _ in pts)}; got {desc}")

    def __call__(self, y) -> np.ndarray:
        """Individual desirability ``d(y)`` (vectorised)."""
        y = np.asarray(y, dtype=float)
        self._check_order()
        if self.goal == "minimize":
            return _falling(y, self.target, self.upper, self.weight)
        if self.goal == "maximize":
            return _rising(y, self.lower, self.target, self.weight)
        wu = self.weight if self.weight_upper is None else self.weight_upper
        return np.where(y <= self.target, _rising(y, self.lower, self.target, self.weight),
                        _falling(y, self.target, self.upper, wu))

    def to_dict(self) -> dict:
        """The goal's settings (response, goal, bounds, target, weights, importance) as a dict."""
        return {k: getattr(self, k) for k in ("response", "goal", "lower", "target", "upper",
                                              "weight", "importance", "weight_upper")}


def _pick(value, default):
    return default if value is None else float(value)


def _falling(y, t, u, r):
    frac = np.clip((u - y) / (u - t), 0.0, 1.0)
    return frac ** r


def _rising(y, lo, t, r):
    frac = np.clip((y - lo) / (t - lo), 0.0, 1.0)
    return frac ** r


def composite(d: np.ndarray, importance: Sequence[float] | None = None) -> np.ndarray:
    """Weighted geometric mean over the last axis of individual desirabilities ``d``."""
    d = np.asarray(d, dtype=float)
    w = np.ones(d.shape[-1]) if importance is None else np.asarray(importance, dtype=float)
    if w.shape != (d.shape[-1],) or np.any(~(w > 0)):
        raise ValueError(f"importance must be {d.shape[-1]} positive numbers; got {w!r}")
    with np.errstate(divide="ignore"):
        logd = np.where(d > 0, np.log(np.where(d > 0, d, 1.0)), -np.inf)
    return np.exp(logd @ w / w.sum())


@dataclass(frozen=True)
class DesirabilitySet:
    """Several resolved desirabilities and their composite."""

    items: tuple[Desirability, ...]

    @classmethod
    def build(cls, specs: Sequence[Desirability | Mapping],
              observed: Mapping[str, np.ndarray] | None = None) -> DesirabilitySet:
        """Desirabilities from ``specs``, their open bounds resolved from ``observed`` responses.

        Parameters
        ----------
        specs : sequence of Desirability or mapping
            One goal per response.
        observed : mapping, optional
            Response name -> observed values, for bounds left empty.

        Returns
        -------
        DesirabilitySet
        """
        items = []
        for s in specs:
            d = s if isinstance(s, Desirability) else Desirability(**dict(s))
            obs = None if observed is None else observed.get(d.response)
            items.append(d.resolved(obs))
        if not items:
            raise ValueError("the optimiser needs at least one response goal")
        return cls(tuple(items))

    @property
    def responses(self) -> list[str]:
        """The responses the goals are on, in order."""
        return [d.response for d in self.items]

    def individual(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """``(..., R)`` individual desirabilities from a mapping response -> values."""
        return np.stack([d(values[d.response]) for d in self.items], axis=-1)

    def __call__(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        return composite(self.individual(values), [d.importance for d in self.items])

"""Experimental designs in coded units and the map to vehicle parameters.

A design is an ``(n, k)`` array of coded factor settings: -1 is the low end of
a factor's range, +1 the high end, 0 the base vehicle. :class:`FactorSpace`
maps coded settings to natural values (``base * (1 + pct/100 * coded)``) and
back. The designs come from pyDOE3; this module only chooses, scales and
labels them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from halfcar.vehicle.params import PARAM_NAMES, PARAM_UNITS, VehicleParams

#: The paper's factors: front/rear spring rates and damper coefficients.
PAPER_FACTORS = ("kfs", "krs", "bf", "br")
#: The paper's range: +-20 % of the original values.
PAPER_RANGE_PCT = 20.0

DESIGN_KINDS = ("full", "ccd", "bbd")
CCD_TYPES = ("face", "inscribed", "circumscribed", "rotatable")


@dataclass(frozen=True)
class Factor:
    """One factor: a vehicle parameter varied between ``low`` and ``high`` (SI)."""

    name: str
    low: float
    high: float

    def __post_init__(self):
        if self.name not in PARAM_NAMES:
            raise ValueError(f"factor {self.name!r} is not a vehicle parameter; "
                             f"known: {list(PARAM_NAMES)}")
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.high > self.low):
            raise ValueError(f"factor {self.name}: need finite low < high; "
                             f"got low={self.low!r}, high={self.high!r}")

    @property
    def centre(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        return 0.5 * (self.high - self.low)

    @property
    def unit(self) -> str:
        return PARAM_UNITS[self.name]


@dataclass(frozen=True)
class FactorSpace:
    """The factors of a study around a base vehicle; coded <-> natural maps."""

    base: VehicleParams
    factors: tuple[Factor, ...]

    @classmethod
    def around(cls, base: VehicleParams | None = None,
               names: Sequence[str] = PAPER_FACTORS,
               pct: float | Sequence[float] = PAPER_RANGE_PCT) -> FactorSpace:
        """Factors at +-``pct`` % around ``base`` (default: Table 3, the paper's 4 factors)."""
        base = VehicleParams() if base is None else base
        if base.batch_size is not None:
            raise ValueError("the base vehicle of a DOE must be a single vehicle, not a batch")
        names = list(names)
        if not names:
            raise ValueError("a DOE needs at least one factor")
        if len(set(names)) != len(names):
            raise ValueError(f"factors must be distinct; got {names}")
        pcts = np.broadcast_to(np.asarray(pct, dtype=float), (len(names),))
        factors = []
        for name, p in zip(names, pcts, strict=False):
            if not (np.isfinite(p) and 0 < p < 100):
                raise ValueError(f"factor {name}: range must be in (0, 100) %; got {p!r}")
            if name not in PARAM_NAMES:
                raise ValueError(f"factor {name!r} is not a vehicle parameter; "
                                 f"known: {list(PARAM_NAMES)}")
            v = float(getattr(base, name))
            if v == 0:
                raise ValueError(f"factor {name}: base value is 0, a +-% range is empty")
            factors.append(Factor(name, v * (1 - p / 100), v * (1 + p / 100)))
        return cls(base, tuple(factors))

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.factors]

    @property
    def k(self) -> int:
        return len(self.factors)

    def to_natural(self, coded: np.ndarray) -> np.ndarray:
        """``(n, k)`` coded settings -> natural values (SI)."""
        coded = np.atleast_2d(np.asarray(coded, dtype=float))
        c = np.array([f.centre for f in self.factors])
        h = np.array([f.half_range for f in self.factors])
        return c + h * coded

    def to_coded(self, natural: np.ndarray) -> np.ndarray:
        natural = np.atleast_2d(np.asarray(natural, dtype=float))
        c = np.array([f.centre for f in self.factors])
        h = np.array([f.half_range for f in self.factors])
        return (natural - c) / h

    def coded_base(self) -> np.ndarray:
        """The base vehicle in coded units (zero for a symmetric +-% range)."""
        return self.to_coded([float(getattr(self.base, n)) for n in self.names])[0]

    def vehicles(self, coded: np.ndarray) -> VehicleParams:
        """A batch of vehicles, one per design row; other parameters from ``base``."""
        nat = self.to_natural(coded)
        arrays = self.base.arrays(nat.shape[0])
        for j, name in enumerate(self.names):
            arrays[name] = nat[:, j]
        return VehicleParams(**arrays)

    def to_dict(self) -> dict:
        return {"base": self.base.to_dict(),
                "factors": [{"name": f.name, "low": f.low, "high": f.high, "unit": f.unit}
                            for f in self.factors]}


#: Most simulations (design runs x scenarios) one request may ask for; ``HALFCAR_MAX_RUNS``
#: overrides it. The paper's study is 81; 20 000 take a few minutes on a laptop.
MAX_RUNS = 20_000


def max_runs() -> int:
    import os

    text = os.environ.get("HALFCAR_MAX_RUNS", "")
    try:
        return int(float(text)) if text.strip() else MAX_RUNS
    except ValueError:
        raise ValueError(f"HALFCAR_MAX_RUNS: expected a number of runs; got {text!r}") from None


def check_runs(n: float, what: str) -> None:
    """Refuse a request of ``n`` simulations over :func:`max_runs`, before any is built."""
    from halfcar.common.budget import BudgetError

    limit = max_runs()
    if not n <= limit:
        raise BudgetError(f"{what} would need {n:,.0f} simulations, over the limit of "
                          f"{limit:,}; ask for fewer levels, factors or speeds, or raise "
                          "HALFCAR_MAX_RUNS")


def _centre_rows(k: int, n: int) -> np.ndarray:
    if n < 0 or int(n) != n:
        raise ValueError(f"centre points must be a non-negative integer; got {n!r}")
    return np.zeros((int(n), k))


def full_factorial(k: int, levels: int = 3, centre_points: int = 0) -> np.ndarray:
    """All combinations of ``levels`` equally spaced coded levels in [-1, 1].

    ``levels=2`` gives the 2^k corner design; centre points are added at 0
    (for an odd number of levels the centre is already a design point once).
    """
    if k < 1:
        raise ValueError(f"need at least one factor; got k={k!r}")
    if levels < 2 or int(levels) != levels:
        raise ValueError(f"levels must be an integer >= 2; got {levels!r}")
    check_runs(float(levels) ** k + centre_points, f"a {levels}^{k} full factorial")
    import pyDOE3  # deferred: a 1 s import the CLI's start-up should not pay

    idx = pyDOE3.fullfact([int(levels)] * k)
    coded = -1.0 + 2.0 * idx / (levels - 1)
    return np.vstack([coded, _centre_rows(k, centre_points)])


def central_composite(k: int, kind: str = "face", centre_points: int = 1) -> np.ndarray:
    """Central composite design: 2^k cube, 2k axial points and centre points.

    ``kind``: ``"face"`` (axial points on the faces, alpha = 1, 3 levels; the
    default, every run inside the box), ``"rotatable"``/``"inscribed"`` (rotatable
    alpha = (2^k)^(1/4) scaled so the axial points sit on +-1 and the cube
    inside it), ``"circumscribed"`` (rotatable with the cube on +-1 and the
    axial points outside the box, beyond the +-% range).
    """
    if k < 2:
        raise ValueError(f"a central composite design needs k >= 2 factors; got {k}")
    if kind not in CCD_TYPES:
        raise ValueError(f"ccd kind must be one of {CCD_TYPES}; got {kind!r}")
    face = {"face": "ccf", "inscribed": "cci", "rotatable": "cci", "circumscribed": "ccc"}[kind]
    alpha = "orthogonal" if kind == "face" else "rotatable"
    import pyDOE3

    d = pyDOE3.ccdesign(k, center=(0, 0), alpha=alpha, face=face)
    return np.vstack([d, _centre_rows(k, centre_points)])


def box_behnken(k: int, centre_points: int = 1) -> np.ndarray:
    """Box-Behnken design (edge midpoints of the cube plus centre points), k >= 3."""
    if k < 3:
        raise ValueError(f"a Box-Behnken design needs k >= 3 factors; got {k}")
    import pyDOE3

    d = pyDOE3.bbdesign(k, center=0) if _bb_allows_zero() else _bb_no_centre(k)
    return np.vstack([d, _centre_rows(k, centre_points)])


def _bb_allows_zero() -> bool:
    import pyDOE3

    try:
        pyDOE3.bbdesign(3, center=0)
        return True
    except Exception:  # pragma: no cover - depends on the pyDOE3 version
        return False


def _bb_no_centre(k):  # pragma: no cover - fallback for pyDOE3 versions without center=0
    import pyDOE3

    d = pyDOE3.bbdesign(k, center=1)
    return d[np.any(d != 0, axis=1)]


def make_design(k: int, kind: str = "full", *, levels: int = 3, centre_points: int = 0,
                ccd_kind: str = "face") -> np.ndarray:
    """Dispatch on ``kind`` in :data:`DESIGN_KINDS` (``full``, ``ccd``, ``bbd``)."""
    if kind == "full":
        return full_factorial(k, levels, centre_points)
    if kind == "ccd":
        return central_composite(k, ccd_kind, max(centre_points, 0) or 1)
    if kind == "bbd":
        return box_behnken(k, max(centre_points, 0) or 1)
    raise ValueError(f"design kind must be one of {DESIGN_KINDS}; got {kind!r}")

"""Road profiles: height of the road surface against distance along the road.

A :class:`Road` maps a longitudinal position ``x`` (m) to a height (m). The
vehicle samples it under each tyre: the front tyre at ``x_f(t)``, the rear at
``x_f(t) - wheelbase``, so at constant speed the rear sees the front's road
delayed by ``wheelbase / speed`` (:func:`wheel_inputs`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np


class Road:
    """Base class: subclasses implement :meth:`height` (vectorised over ``x``)."""

    def height(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """Road height (m) at longitudinal positions ``x`` (m), vectorised over ``x``.

        Parameters
        ----------
        x : numpy.ndarray
            Positions along the road (m), any shape.

        Returns
        -------
        numpy.ndarray
            Heights (m), the shape of ``x``.
        """
        raise NotImplementedError

    def __call__(self, x):
        return self.height(np.asarray(x, dtype=float))

    @property
    def features(self) -> list[tuple[float, float]]:
        """``(start, end)`` positions of discrete obstacles, for event detection."""
        return []

    def to_dict(self) -> dict:
        """The road as a plain dict (``{"type": ..., ...}``) that :func:`road_from_dict`
        rebuilds.
        """
        raise NotImplementedError


def _number(name, value):
    try:
        ok = not isinstance(value, bool) and bool(np.isfinite(float(value)))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"road {name} must be a finite number; got {value!r}")


def _positive(name, value, unit):
    _number(name, value)
    if not value > 0:
        raise ValueError(f"road {name} must be finite and > 0 {unit}; got {value!r}")


@functools.lru_cache(maxsize=16)
def _binomials(deg: int):
    i = np.arange(deg + 1)
    e = i[:, None] - i[None, :]  # power of delta in the (i, j) term
    table = np.array([[math.comb(a, b) if a >= b else 0 for b in i] for a in i], dtype=float)
    return table, np.clip(e, 0, None)


def _shift_poly(c: np.ndarray, delta) -> np.ndarray:
    """Coefficients of ``sum_j c_j (y + delta)^j`` in powers of ``y`` (last axis = degree).

    ``delta`` broadcasts against ``c[..., 0]``.
    """
    c = np.asarray(c, dtype=float)
    table, e = _binomials(c.shape[-1] - 1)
    d = np.asarray(delta, dtype=float)[..., None, None]
    return (c[..., None, :] @ (table * d**e))[..., 0, :]


class FlatRoad(Road):
    """A level road: no input (a car at rest, or cruising; the estimator's steady state)."""

    def height(self, x):
        """Zero height (m) everywhere."""
        return np.zeros_like(np.asarray(x, dtype=float))

    def to_dict(self) -> dict:
        """``{"type": "flat"}``."""
        return {"type": "flat"}


class PiecewisePolynomialRoad(Road):
    """A road that is a polynomial of ``x`` between break points.

    Subclasses implement :meth:`pieces`. The exact solver
    (:func:`halfcar.sim.solver.simulate`) integrates such a road without any sampling
    error: at constant speed each tyre sees a polynomial of time between kinks.
    """

    def pieces(self) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        """``(breaks, coeffs)``: ``breaks`` ``(P,)`` increasing; ``coeffs`` ``(P+1, D+1)``.

        Piece ``i`` (``1 <= i < P``) covers ``breaks[i-1] <= x < breaks[i]`` and is
        ``sum_j coeffs[i, j] (x - breaks[i-1])^j``; piece 0 (``x < breaks[0]``, about
        ``breaks[0]``) and piece ``P`` (``x >= breaks[P-1]``) are constant.
        """
        raise NotImplementedError

    def _cached_pieces(self):
        # The geometry of a frozen road never changes: build its pieces once.
        got = self.__dict__.get("_pieces_cache")
        if got is None:
            got = self.pieces()
            object.__setattr__(self, "_pieces_cache", got)
        return got

    @property
    def degree(self) -> int:
        """Highest polynomial degree of any piece."""
        got = self.__dict__.get("_degree_cache")
        if got is None:  # asked on every simulation: found once, like the pieces
            c = self._cached_pieces()[1]
            nz = np.nonzero(np.any(c != 0, axis=0))[0]
            got = int(nz[-1]) if nz.size else 0
            object.__setattr__(self, "_degree_cache", got)
        return got

    def height(self, x):
        """Height (m) at ``x`` (m), evaluated from :meth:`pieces` by Horner's rule."""
        x = np.asarray(x, dtype=float)
        breaks, coeffs = self._cached_pieces()
        i = np.searchsorted(breaks, x, side="right")
        origin = np.concatenate([breaks[:1], breaks])[i]
        y = x - origin
        c = coeffs[i]
        out = c[..., -1]
        for j in range(coeffs.shape[1] - 2, -1, -1):  # Horner
            out = out * y + c[..., j]
        return out

    @property
    def features(self):
        """One feature spanning the first to the last break point (m)."""
        b = self.pieces()[0]
        return [(float(b[0]), float(b[-1]))]


def _pieces(breaks, polys, before=0.0, after=0.0, degree=None):
    """Pack break points and interior polynomials (each about its left break) as
    :meth:`PiecewisePolynomialRoad.pieces` returns them."""
    deg = max([len(p) - 1 for p in polys] + [0]) if degree is None else degree
    c = np.zeros((len(breaks) + 1, deg + 1))
    c[0, 0], c[-1, 0] = before, after
    for i, p in enumerate(polys):
        c[i + 1, :len(p)] = p
    b = np.asarray(breaks, dtype=float)
    if np.any(np.diff(b) <= 0):
        raise ValueError(f"road break points must increase; got {b.tolist()}")
    return b, c


#: The paper's bump (Fig. 5): 4 cm high and 40 cm long, the default road of every tool and node.
BUMP_HEIGHT = 0.04
BUMP_WIDTH = 0.40


@dataclass(frozen=True)
class ParabolicBump(PiecewisePolynomialRoad):
    """The paper's Fig. 5 bump: a parabolic arc ``height`` high and ``width`` long.

    ``h(x) = 4 H (x - s)(s + w - x) / w^2`` for ``s <= x <= s + w``, zero elsewhere,
    with ``s = start``. Defaults: 4 cm high, 40 cm wide, starting 5 m down the road.
    """

    height_m: float = BUMP_HEIGHT
    width: float = BUMP_WIDTH
    start: float = 5.0

    def __post_init__(self):
        _positive("bump height", self.height_m, "m")
        _positive("bump width", self.width, "m")
        _number("bump start", self.start)

    def pieces(self):
        """One parabola from ``start`` to ``start + width``, peak ``height_m`` at its middle."""
        w, H = self.width, self.height_m
        return _pieces([self.start, self.start + w], [[0.0, 4 * H / w, -4 * H / w**2]])

    def height(self, x):
        """Parabolic height ``4 H xi (1 - xi)`` (m) over the bump, zero elsewhere."""
        x = np.asarray(x, dtype=float)
        xi = (x - self.start) / self.width
        inside = (xi >= 0) & (xi <= 1)
        return np.where(inside, 4.0 * self.height_m * xi * (1.0 - xi), 0.0)

    @property
    def features(self):
        """The bump's span ``(start, start + width)`` (m)."""
        return [(self.start, self.start + self.width)]

    def to_dict(self):
        """``{"type": "bump", "height", "width", "start"}`` (m)."""
        return {"type": "bump", "height": self.height_m, "width": self.width, "start": self.start}


@dataclass(frozen=True)
class Step(PiecewisePolynomialRoad):
    """A sharp step of ``height_m`` at ``at``: up a kerb, or down one when negative
    (the paper's Fig. 4 validation uses 0.1 m). A chamfered kerb is a :class:`Ramp`."""

    height_m: float = 0.1
    at: float = 1.0

    def __post_init__(self):
        _number("step height", self.height_m)  # negative: a step down
        _number("step position", self.at)

    def pieces(self):
        """Zero before ``at``, ``height_m`` from ``at`` on."""
        return _pieces([self.at], [], after=self.height_m)

    def height(self, x):
        """``height_m`` (m) where ``x >= at``, zero before."""
        return np.where(np.asarray(x, dtype=float) >= self.at, self.height_m, 0.0)

    @property
    def features(self):
        """The step edge ``(at, at)`` (m)."""
        return [(self.at, self.at)]

    def to_dict(self):
        """``{"type": "step", "height", "at"}`` (m)."""
        return {"type": "step", "height": self.height_m, "at": self.at}


@dataclass(frozen=True)
class Ramp(PiecewisePolynomialRoad):
    """A straight ramp from 0 to ``height_m`` over ``length`` m from ``start``; the road
    stays at the new level. Negative ``height_m`` ramps down (a chamfered kerb, a
    driveway, a bridge joint)."""

    height_m: float = 0.1
    length: float = 0.5
    start: float = 5.0

    def __post_init__(self):
        _number("ramp height", self.height_m)
        if self.height_m == 0:
            raise ValueError("road ramp height must be nonzero (m); got 0")
        _positive("ramp length", self.length, "m")
        _number("ramp start", self.start)

    def pieces(self):
        """A linear rise of ``height_m`` over ``length`` from ``start``, then constant."""
        return _pieces([self.start, self.start + self.length],
                       [[0.0, self.height_m / self.length]], after=self.height_m)

    def to_dict(self):
        """``{"type": "ramp", "height", "length", "start"}`` (m)."""
        return {"type": "ramp", "height": self.height_m, "length": self.length,
                "start": self.start}


@dataclass(frozen=True)
class FlatHump(PiecewisePolynomialRoad):
    """A flat-topped hump (speed table): a ramp up over ``ramp`` m, a plateau of
    ``plateau`` m at ``height_m``, a ramp down over ``ramp`` m, from ``start``.

    Total length ``2 ramp + plateau``; typical tables are 75-100 mm high with 1:10
    to 1:15 ramps and a 2.5-6 m plateau.
    """

    height_m: float = 0.075
    ramp: float = 1.0
    plateau: float = 3.0
    start: float = 5.0

    def __post_init__(self):
        _positive("hump height", self.height_m, "m")
        _positive("hump ramp", self.ramp, "m")
        _number("hump plateau", self.plateau)
        if not self.plateau >= 0:
            raise ValueError(f"road hump plateau must be >= 0 m; got {self.plateau!r}")
        _number("hump start", self.start)

    @property
    def length(self) -> float:
        """Total length of the hump (m): two ramps and the plateau."""
        return 2 * self.ramp + self.plateau

    def pieces(self):
        """Up-ramp, plateau (omitted when ``plateau == 0``: a triangle) and down-ramp."""
        s, r, H = self.start, self.ramp, self.height_m
        if self.plateau == 0:  # a triangular hump
            return _pieces([s, s + r, s + 2 * r], [[0.0, H / r], [H, -H / r]])
        p = self.plateau
        return _pieces([s, s + r, s + r + p, s + 2 * r + p],
                       [[0.0, H / r], [H, 0.0], [H, -H / r]])

    def to_dict(self):
        """``{"type": "hump", "height", "ramp", "plateau", "start"}`` (m)."""
        return {"type": "hump", "height": self.height_m, "ramp": self.ramp,
                "plateau": self.plateau, "start": self.start}


@dataclass(frozen=True)
class RoundCushion(PiecewisePolynomialRoad):
    """A round speed cushion: ``h(x) = 16 H xi^2 (1 - xi)^2``, ``xi = (x - start)/width``.

    Unlike the parabolic bump it meets the road tangentially (zero slope at both
    edges, so the tyre's path has no kink), peaks at ``height_m`` mid-way and is
    ``8/15 H w`` in area.
    """

    height_m: float = 0.06
    width: float = 1.8
    start: float = 5.0

    def __post_init__(self):
        _positive("cushion height", self.height_m, "m")
        _positive("cushion width", self.width, "m")
        _number("cushion start", self.start)

    def pieces(self):
        """One quartic ``16 H y^2 (w - y)^2 / w^4`` over the cushion's width."""
        w, H = self.width, self.height_m
        # 16 H y^2 (w - y)^2 / w^4 = 16 H (y^2 w^2 - 2 w y^3 + y^4) / w^4
        k = 16 * H / w**4
        return _pieces([self.start, self.start + w], [[0.0, 0.0, k * w * w, -2 * k * w, k]])

    def to_dict(self):
        """``{"type": "cushion", "height", "width", "start"}`` (m)."""
        return {"type": "cushion", "height": self.height_m, "width": self.width,
                "start": self.start}


@dataclass(frozen=True)
class Pothole(PiecewisePolynomialRoad):
    """A pothole: the parabolic bump upside down, ``depth`` m deep and ``width`` m long
    (the tyre's path through it; a tyre bridges a sharp-edged hole much as this)."""

    depth: float = 0.03
    width: float = 0.5
    start: float = 5.0

    def __post_init__(self):
        _positive("pothole depth", self.depth, "m")
        _positive("pothole width", self.width, "m")
        _number("pothole start", self.start)

    def pieces(self):
        """One downward parabola of depth ``depth`` over the pothole's width."""
        w, D = self.width, self.depth
        return _pieces([self.start, self.start + w], [[0.0, -4 * D / w, 4 * D / w**2]])

    def to_dict(self):
        """``{"type": "pothole", "depth", "width", "start"}`` (m)."""
        return {"type": "pothole", "depth": self.depth, "width": self.width,
                "start": self.start}


@dataclass(frozen=True)
class CompositeRoad(PiecewisePolynomialRoad):
    """The sum of several piecewise-polynomial roads: a drive over a sequence of bumps,
    potholes, humps and kerbs (``parts``, any order; overlapping parts add up)."""

    parts: tuple = ()
    _cache: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        parts = tuple(self.parts)
        if not parts:
            raise ValueError("road composite needs at least one part; got none")
        for i, p in enumerate(parts):
            if not isinstance(p, PiecewisePolynomialRoad):
                raise ValueError(f"road composite part {i} must be a piecewise-polynomial road "
                                 f"(bump, step, ramp, hump, cushion, pothole); got {p!r}")
        object.__setattr__(self, "parts", parts)
        object.__setattr__(self, "_cache", self._merge())

    def _merge(self):
        each = [p.pieces() for p in self.parts]
        breaks = np.unique(np.concatenate([b for b, _ in each]))
        deg = max(c.shape[1] for _, c in each) - 1
        # One representative point inside every merged piece picks each part's piece.
        inner = 0.5 * (breaks[:-1] + breaks[1:])
        rep = np.concatenate([[breaks[0] - 1.0], inner, [breaks[-1] + 1.0]])
        origin = np.concatenate([breaks[:1], breaks])
        coeffs = np.zeros((breaks.size + 1, deg + 1))
        for b, c in each:
            i = np.searchsorted(b, rep, side="right")
            own = np.concatenate([b[:1], b])[i]
            cc = np.zeros((rep.size, deg + 1))
            cc[:, :c.shape[1]] = c[i]
            coeffs += _shift_poly(cc, origin - own)
        return breaks, coeffs

    def pieces(self):
        """The merged pieces of all parts (built once, at construction)."""
        return self._cache

    @property
    def features(self):
        """The features of all parts, sorted by start position."""
        return sorted(f for p in self.parts for f in p.features)

    def to_dict(self):
        """``{"type": "composite", "parts": [...]}`` with each part's own dict."""
        return {"type": "composite", "parts": [p.to_dict() for p in self.parts]}


@dataclass(frozen=True)
class Sine(Road):
    """``amplitude * sin(2 pi (x - start) / wavelength)`` for ``x >= start`` (zero before)."""

    amplitude: float = 0.01
    wavelength: float = 5.0
    start: float = 0.0

    def __post_init__(self):
        _number("sine amplitude", self.amplitude)
        _positive("sine wavelength", self.wavelength, "m")
        _number("sine start", self.start)

    def height(self, x):
        """Sinusoidal height (m) from ``start`` on, zero before."""
        x = np.asarray(x, dtype=float)
        return np.where(
            x >= self.start,
            self.amplitude * np.sin(2 * np.pi * (x - self.start) / self.wavelength),
            0.0,
        )

    def to_dict(self):
        """``{"type": "sine", "amplitude", "wavelength", "start"}`` (m)."""
        return {"type": "sine", "amplitude": self.amplitude, "wavelength": self.wavelength,
                "start": self.start}


# ISO 8608:2016 displacement PSD at n0 = 0.1 cycles/m, geometric mean of each class (m^3).
ISO8608_GD_N0 = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
ISO8608_N0 = 0.1  # cycles/m
ISO8608_WAVINESS = 2.0


@dataclass(frozen=True)
class ISO8608Road(Road):
    """Random road of an ISO 8608 class, as a seeded sum of cosines.

    ``Gd(n) = Gd(n0) (n / n0)^-w`` with ``w = 2``, over spatial frequencies
    ``n_min..n_max`` (cycles/m) split into ``n_waves`` bands; each band gets
    amplitude ``sqrt(2 Gd(n) dn)`` and a random phase. The profile's variance is
    therefore the PSD's integral over the band.
    """

    road_class: str = "C"
    seed: int = 0
    n_min: float = 0.011
    n_max: float = 2.83
    n_waves: int = 400
    start: float = 0.0  # road is flat before this position (smoothly faded in over 2 m)
    _waves: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        cls = str(self.road_class).upper()
        if cls not in ISO8608_GD_N0:
            raise ValueError(
                f"ISO 8608 road class must be one of A-H; got {self.road_class!r}"
            )
        _positive("ISO 8608 n_min", self.n_min, "cycles/m")
        _positive("ISO 8608 n_max", self.n_max, "cycles/m")
        _number("ISO 8608 start", self.start)
        if isinstance(self.n_waves, bool) or not isinstance(self.n_waves, (int, np.integer)) \
                or self.n_waves < 1:
            raise ValueError(f"ISO 8608 n_waves must be a positive integer; got {self.n_waves!r}")
        if not (0 < self.n_min < self.n_max):
            raise ValueError(f"ISO 8608 band must satisfy 0 < n_min < n_max; got "
                             f"{self.n_min!r}..{self.n_max!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise ValueError(f"ISO 8608 seed must be an integer >= 0 (the road must be "
                             f"reproducible); got {self.seed!r}")
        rng = np.random.default_rng(self.seed)
        edges = np.geomspace(self.n_min, self.n_max, self.n_waves + 1)
        n = np.sqrt(edges[:-1] * edges[1:])
        dn = np.diff(edges)
        gd = ISO8608_GD_N0[cls] * (n / ISO8608_N0) ** -ISO8608_WAVINESS
        amp = np.sqrt(2 * gd * dn)
        phase = rng.uniform(0, 2 * np.pi, n.shape)
        object.__setattr__(self, "_waves", (n, amp, phase))

    @property
    def psd_n0(self) -> float:
        """Displacement PSD ``Gd(n0)`` (m^3) of this road class at ``n0 = 0.1`` cycles/m."""
        return ISO8608_GD_N0[str(self.road_class).upper()]

    def height(self, x):
        """Sum of the random-phase cosine waves (m), faded in smoothly over 2 m after ``start``."""
        x = np.asarray(x, dtype=float)
        n, amp, phase = self._waves
        out = np.zeros(x.shape)
        flat = x.ravel()
        res = out.ravel()
        for i in range(0, flat.size, 4096):  # chunk to bound memory for long roads
            xs = flat[i:i + 4096] - self.start
            res[i:i + 4096] = np.cos(2 * np.pi * xs[:, None] * n + phase) @ amp
        out = res.reshape(x.shape)
        d = x - self.start
        fade = np.clip(d / 2.0, 0.0, 1.0)
        fade = fade * fade * (3 - 2 * fade)
        return out * fade

    def to_dict(self):
        """``{"type": "iso8608", "class", "seed", "start"}``: enough to rebuild the same road."""
        return {"type": "iso8608", "class": str(self.road_class).upper(), "seed": self.seed,
                "start": self.start}


@dataclass(frozen=True)
class UnknownRoad(ParabolicBump):
    """A road event whose shape the user does not know: fitted
    (:mod:`halfcar.calibration.road_shape`).

    ``height_m`` and ``length`` (m) are first guesses, ``start`` (m) where it begins (the
    reference ``t_bump`` refers to). Tools that take a road as given see the guess as the
    paper's parabolic bump; :func:`halfcar.calibration.fit.calibrate` fits the height, the length
    and
    the shape family (parabolic bump, flat-topped hump, round cushion, pothole, step, ramp)
    and chooses the family by BIC.
    """

    height_m: float = 0.05
    length: float = 0.5
    start: float = 5.0
    width: float = field(init=False, repr=False)

    def __post_init__(self):
        _positive("unknown road height (first guess)", self.height_m, "m")
        _positive("unknown road length (first guess)", self.length, "m")
        _number("unknown road start", self.start)
        object.__setattr__(self, "width", float(self.length))

    def to_dict(self):
        """``{"type": "unknown", "height", "length", "start"}`` (m)."""
        return {"type": "unknown", "height": self.height_m, "length": self.length,
                "start": self.start}


#: Road type (``type:`` in a scenario, ``road.type`` of the simulator node) -> the function
#: that builds that road from the rest of its mapping. A road type registers itself here
#: with :func:`register_road`; :func:`road_from_dict` only looks it up.
ROAD_BUILDERS: dict = {}


def register_road(name: str):
    """Decorator: ``build(fields) -> Road`` makes road type ``name`` known to
    :func:`road_from_dict` (``fields`` is the mapping without ``type``; a builder pops what it
    knows and passes the rest on, so an unknown key is an error naming it)."""
    def deco(build):
        if name in ROAD_BUILDERS:
            raise ValueError(f"road type {name!r} is registered already")
        ROAD_BUILDERS[name] = build
        return build
    return deco


def road_from_dict(d: dict) -> Road:
    """Build a road from a dict such as ``{"type": "bump", "height": 0.04, "width": 0.4}``.

    Parameters
    ----------
    d : ``type`` (default ``"bump"``, one of :data:`ROAD_TYPES`) and that road's fields.

    Returns
    -------
    Road
        The road; a bad type or field raises ``ValueError`` naming the road type.
    """
    d = dict(d)
    kind = d.pop("type", "bump")
    build = ROAD_BUILDERS.get(kind)
    if build is None:
        raise ValueError(f"unknown road type {kind!r}; known: {', '.join(ROAD_TYPES)}")
    try:
        return build(d)
    except TypeError as exc:
        raise ValueError(f"road of type {kind!r}: {exc}") from None


def _no_fields(d: dict) -> None:
    if d:
        raise TypeError(f"unexpected keys {sorted(d)}")


@register_road("bump")
def _bump(d):
    return ParabolicBump(height_m=d.pop("height", BUMP_HEIGHT), width=d.pop("width", BUMP_WIDTH),
                         start=d.pop("start", 5.0), **d)


@register_road("step")
def _step(d):
    return Step(height_m=d.pop("height", 0.1), at=d.pop("at", 1.0), **d)


@register_road("ramp")
def _ramp(d):
    return Ramp(height_m=d.pop("height", 0.1), **d)


@register_road("hump")
def _hump(d):
    return FlatHump(height_m=d.pop("height", 0.075), **d)


@register_road("cushion")
def _cushion(d):
    return RoundCushion(height_m=d.pop("height", 0.06), **d)


@register_road("pothole")
def _pothole(d):
    return Pothole(**d)


@register_road("composite")
def _composite(d):
    parts = d.pop("parts", None)
    if not isinstance(parts, (list, tuple)) or not parts:
        raise ValueError(f"road of type 'composite' needs a non-empty list 'parts'; "
                         f"got {parts!r}")
    _no_fields(d)
    built = []
    for i, p in enumerate(parts):
        if not isinstance(p, dict):
            raise ValueError(f"road composite part {i} must be a dict; got {p!r}")
        built.append(road_from_dict(p))
    return CompositeRoad(tuple(built))


@register_road("sine")
def _sine(d):
    return Sine(**d)


@register_road("iso8608")
def _iso8608(d):
    return ISO8608Road(road_class=d.pop("class", "C"), **d)


@register_road("unknown")
def _unknown(d):
    return UnknownRoad(height_m=d.pop("height", 0.05), **d)


@register_road("flat")
def _flat(d):
    _no_fields(d)
    return FlatRoad()


#: Every registered road type, in registration order.
ROAD_TYPES = tuple(ROAD_BUILDERS)


def wheel_inputs(road: Road, front_position: np.ndarray, wheelbase: float) -> np.ndarray:
    """Road height under the front and rear tyre, shape ``(N, 2)``.

    ``front_position`` is the front tyre's position along the road at each
    time; the rear tyre is ``wheelbase`` behind it.
    """
    _positive("wheelbase", wheelbase, "m")
    xf = np.asarray(front_position, dtype=float)
    return np.stack([road(xf), road(xf - wheelbase)], axis=-1)


def constant_speed_positions(t: np.ndarray, speed: float, x0: float = 0.0) -> np.ndarray:
    """Front-tyre position at constant ``speed`` (m/s) starting from ``x0``."""
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be finite and > 0 m/s; got {speed!r}")
    return x0 + speed * np.asarray(t, dtype=float)


# -- roads of unknown shape: a family with fitted parameters (halfcar.calibration.road_shape fits
# them) -----
@dataclass(frozen=True)
class RoadFamily:
    """One shape family: its fitted parameters and how a road is built from them."""

    name: str
    parameters: tuple  # of "height", "length", "ramp"
    doc: str

    def build(self, values: dict, start: float):
        """Build this family's road from fitted ``values``.

        Parameters
        ----------
        values : dict
            ``height`` (m) and, as the family needs, ``length`` (m) and ``ramp`` (fraction
            of the length on each ramp of a hump).
        start : float
            Where the obstacle starts (m).

        Returns
        -------
        Road
        """
        h = float(values["height"])
        if self.name == "bump":
            return ParabolicBump(height_m=h, width=float(values["length"]), start=start)
        if self.name == "hump":
            L, f = float(values["length"]), float(values["ramp"])
            return FlatHump(height_m=h, ramp=f * L, plateau=(1.0 - 2.0 * f) * L, start=start)
        if self.name == "cushion":
            return RoundCushion(height_m=h, width=float(values["length"]), start=start)
        if self.name == "pothole":
            return Pothole(depth=h, width=float(values["length"]), start=start)
        if self.name == "step":
            return Step(height_m=h, at=start)
        if self.name == "ramp":
            return Ramp(height_m=h, length=float(values["length"]), start=start)
        raise ValueError(f"unknown road family {self.name!r}")


#: The shape families, in the order they are tried.
FAMILIES = {
    "bump": RoadFamily("bump", ("height", "length"),
                       "parabolic arc (the paper's bump): 4 H xi (1 - xi)"),
    "hump": RoadFamily("hump", ("height", "length", "ramp"),
                       "flat-topped hump (speed table): ramp up, plateau, ramp down; "
                       "`ramp` = each ramp's share of the length (0.5: triangular)"),
    "cushion": RoadFamily("cushion", ("height", "length"),
                          "round cushion, tangent to the road: 16 H xi^2 (1 - xi)^2"),
    "pothole": RoadFamily("pothole", ("height", "length"),
                          "parabolic dip, `height` = its depth"),
    "step": RoadFamily("step", ("height",), "kerb: a sharp step up of `height`"),
    "ramp": RoadFamily("ramp", ("height", "length"),
                       "straight ramp up over `length`, the road staying up"),
}

#: Physical bounds of the road parameters (m; ``ramp`` a share of the length).
ROAD_BOUNDS = {"height": (0.003, 0.25), "length": (0.05, 8.0), "ramp": (0.05, 0.5)}


@dataclass(frozen=True)
class RoadModel:
    """A road family with unknown parameters: what :class:`~halfcar.calibration.problem.FitProblem`
    fits when given one as its road.

    ``x0`` holds the start values (``height``, ``length``, ``ramp`` as the family needs),
    ``bounds`` name -> (lower, upper) (default :data:`ROAD_BOUNDS`).
    """

    family: str
    start: float = 5.0
    x0: dict = field(default_factory=dict)
    bounds: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"road family must be one of {list(FAMILIES)}; got {self.family!r}")
        x0 = {"height": 0.05, "length": 0.5, "ramp": 0.25}
        x0.update(self.x0 or {})
        b = dict(ROAD_BOUNDS)
        b.update(self.bounds or {})
        for k in self.names:
            lo, hi = b[k]
            if not (0 < lo < hi):
                raise ValueError(f"road.{k} bounds must satisfy 0 < lower < upper; got "
                                 f"[{lo!r}, {hi!r}]")
            x0[k] = float(min(max(float(x0[k]), lo * 1.001), hi / 1.001))
        object.__setattr__(self, "x0", {k: x0[k] for k in self.names})
        object.__setattr__(self, "bounds", {k: tuple(b[k]) for k in self.names})

    @property
    def names(self) -> tuple:
        """The names of this family's fitted parameters, in order."""
        return FAMILIES[self.family].parameters

    def build(self, values: dict | None = None):
        """The road at ``values`` (name -> value; missing ones at their start)."""
        v = dict(self.x0)
        v.update(values or {})
        return FAMILIES[self.family].build(v, self.start)

    @property
    def road(self):
        """The road at the start values."""
        return self.build()

    @property
    def max_length(self) -> float:
        """The longest road the bounds allow (m): what the simulation horizon must cover."""
        return float(self.bounds["length"][1]) if "length" in self.bounds else 0.0

    def with_start(self, **x0) -> RoadModel:
        """A copy with some start values replaced (``name=value``)."""
        return RoadModel(self.family, self.start, {**self.x0, **x0}, self.bounds)

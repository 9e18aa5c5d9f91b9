"""Road profiles: height of the road surface against distance along the road.

A :class:`Road` maps a longitudinal position ``x`` (m) to a height (m). The
vehicle samples it under each tyre: the front tyre at ``x_f(t)``, the rear at
``x_f(t) - wheelbase``, so at constant speed the rear sees the front's road
delayed by ``wheelbase / speed`` (:func:`wheel_inputs`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


class Road:
    """Base class: subclasses implement :meth:`height` (vectorised over ``x``)."""

    def height(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, x):
        return self.height(np.asarray(x, dtype=float))

    @property
    def features(self) -> list[tuple[float, float]]:
        """``(start, end)`` positions of discrete obstacles, for event detection."""
        return []

    def to_dict(self) -> dict:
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


@dataclass(frozen=True)
class ParabolicBump(Road):
    """The paper's Fig. 5 bump: a parabolic arc ``height`` high and ``width`` long.

    ``h(x) = 4 H (x - s)(s + w - x) / w^2`` for ``s <= x <= s + w``, zero elsewhere,
    with ``s = start``. Defaults: 4 cm high, 40 cm wide, starting 5 m down the road.
    """

    height_m: float = 0.04
    width: float = 0.40
    start: float = 5.0

    def __post_init__(self):
        _positive("bump height", self.height_m, "m")
        _positive("bump width", self.width, "m")
        _number("bump start", self.start)

    def height(self, x):
        x = np.asarray(x, dtype=float)
        xi = (x - self.start) / self.width
        inside = (xi >= 0) & (xi <= 1)
        return np.where(inside, 4.0 * self.height_m * xi * (1.0 - xi), 0.0)

    @property
    def features(self):
        return [(self.start, self.start + self.width)]

    def to_dict(self):
        return {"type": "bump", "height": self.height_m, "width": self.width, "start": self.start}


@dataclass(frozen=True)
class Step(Road):
    """A step of ``height_m`` at ``at`` (the paper's Fig. 4 validation uses 0.1 m)."""

    height_m: float = 0.1
    at: float = 1.0

    def __post_init__(self):
        _number("step height", self.height_m)  # negative: a step down
        _number("step position", self.at)

    def height(self, x):
        return np.where(np.asarray(x, dtype=float) >= self.at, self.height_m, 0.0)

    @property
    def features(self):
        return [(self.at, self.at)]

    def to_dict(self):
        return {"type": "step", "height": self.height_m, "at": self.at}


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
        x = np.asarray(x, dtype=float)
        return np.where(
            x >= self.start,
            self.amplitude * np.sin(2 * np.pi * (x - self.start) / self.wavelength),
            0.0,
        )

    def to_dict(self):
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
        return ISO8608_GD_N0[str(self.road_class).upper()]

    def height(self, x):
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
        return {"type": "iso8608", "class": str(self.road_class).upper(), "seed": self.seed,
                "start": self.start}


def road_from_dict(d: dict) -> Road:
    """Build a road from a dict such as ``{"type": "bump", "height": 0.04, "width": 0.4}``."""
    d = dict(d)
    kind = d.pop("type", "bump")
    try:
        if kind == "bump":
            return ParabolicBump(height_m=d.pop("height", 0.04), width=d.pop("width", 0.40),
                                 start=d.pop("start", 5.0), **d)
        if kind == "step":
            return Step(height_m=d.pop("height", 0.1), at=d.pop("at", 1.0), **d)
        if kind == "sine":
            return Sine(**d)
        if kind == "iso8608":
            return ISO8608Road(road_class=d.pop("class", "C"), **d)
    except TypeError as exc:
        raise ValueError(f"road of type {kind!r}: {exc}") from None
    raise ValueError(f"unknown road type {kind!r}; known: bump, step, sine, iso8608")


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

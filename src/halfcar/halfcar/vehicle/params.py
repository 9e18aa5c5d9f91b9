"""Vehicle parameters of the 4-DOF half-car model.

Names follow the paper's Table 1/Table 3 (Otkur et al., "Optimization of
Suspension System Parameters for a SUV"); all values are SI.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields

import numpy as np

GRAVITY = 9.80665  # m/s^2, standard gravity
#: Default height of the CoG above the ground (m): where braking and driving forces act on
#: the body (the pitch moment m3 a_x h_cg; Table 3 does not give it).
CG_HEIGHT = 0.6


class ParameterError(ValueError):
    """A vehicle parameter is non-physical or unknown; the message names it."""


# Field -> (unit, rule). Rules: "pos" > 0, "nonneg" >= 0.
_RULES = {
    "m1": ("kg", "pos", "front unsprung mass (both wheels)"),
    "m2": ("kg", "pos", "rear unsprung mass (both wheels)"),
    "m3": ("kg", "pos", "sprung (body) mass"),
    "I3": ("kg m^2", "pos", "body pitch moment of inertia about the CoG"),
    "kfs": ("N/m", "pos", "front suspension spring stiffness"),
    "krs": ("N/m", "pos", "rear suspension spring stiffness"),
    "kft": ("N/m", "pos", "front tyre stiffness"),
    "krt": ("N/m", "pos", "rear tyre stiffness"),
    "bf": ("N s/m", "nonneg", "front damper coefficient"),
    "br": ("N s/m", "nonneg", "rear damper coefficient"),
    "lf": ("m", "pos", "CoG to front axle"),
    "lr": ("m", "pos", "CoG to rear axle"),
}


def _check(name: str, value) -> None:
    if type(value) is float and value < math.inf and (value > 0 or (value == 0 and
                                                                    name in _NONNEG)):
        return  # the common case, a finite valid float: no array made (fits build thousands)
    unit, rule, what = _RULES[name]
    need = "> 0" if rule == "pos" else ">= 0"
    try:
        if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
            raise TypeError
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            f"vehicle parameter {name} ({what}) must be a number {need} {unit}; got {value!r}"
        ) from None
    bad = ~np.isfinite(arr)
    if rule == "pos":
        bad |= ~(arr > 0)
    else:
        bad |= ~(arr >= 0)
    if np.any(bad):
        offending = float(arr[bad].ravel()[0]) if arr.ndim else value
        raise ParameterError(
            f"vehicle parameter {name} ({what}) must be finite and {need} {unit}; got {offending!r}"
        )


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of the paper's half-car model (Table 3 SUV by default).

    Every field may be a float or a 1-D array of equal length: an array makes a
    *batch* of vehicles that the solver simulates in one call.

    Parameters
    ----------
    m1, m2 : front/rear unsprung mass of the axle (kg).
    m3 : body (sprung) mass (kg). Table 1 calls it "vehicle mass / 2", but
        Section 3.3 computes it as the whole sprung mass, 1949 - 2*100 kg; we
        follow Section 3.3 (it reproduces the paper's numbers).
    I3 : pitch inertia about the CoG (kg m^2).
    kfs, krs : suspension spring rates (N/m).
    kft, krt : tyre vertical stiffness (N/m).
    bf, br : damper coefficients (N s/m).
    lf, lr : CoG to front/rear axle (m). Table 3 gives 1.4235 m each
        (half of the 2847 mm used in the model; Table 2 lists 2874 mm).
    """

    m1: float = 100.0
    m2: float = 100.0
    m3: float = 1749.0
    I3: float = 5000.0
    kfs: float = 100_000.0
    krs: float = 200_000.0
    kft: float = 1_000_000.0
    krt: float = 1_000_000.0
    bf: float = 5000.0
    br: float = 5000.0
    lf: float = 1.4235
    lr: float = 1.4235

    def __post_init__(self):
        sizes = set()
        for f in fields(self):
            value = getattr(self, f.name)
            _check(f.name, value)
            if type(value) is float:
                continue  # a scalar: nothing more to check (a fit builds thousands)
            arr = np.asarray(value, dtype=float)
            if arr.ndim > 1:
                raise ParameterError(
                    f"vehicle parameter {f.name} must be a scalar or 1-D array; "
                    f"got shape {arr.shape}"
                )
            if arr.ndim == 1:
                sizes.add(arr.shape[0])
        if len(sizes) > 1:
            raise ParameterError(
                f"batched vehicle parameters must have equal lengths; got lengths {sorted(sizes)}"
            )

    # -- batch helpers -------------------------------------------------------------
    @property
    def batch_size(self) -> int | None:
        """Length of the batch, or None for a single vehicle."""
        for name in _FIELD_NAMES:
            v = getattr(self, name)
            if not isinstance(v, float) and np.ndim(v) == 1:
                return int(np.shape(v)[0])
        return None

    @property
    def wheelbase(self):
        """Wheelbase ``lf + lr`` (m)."""
        return np.asarray(self.lf) + np.asarray(self.lr)

    def arrays(self, batch: int | None = None) -> dict[str, np.ndarray]:
        """Every field as a float array of shape ``(B,)`` (B = batch or 1)."""
        n = batch or self.batch_size or 1
        out = {}
        for name in _FIELD_NAMES:
            v = getattr(self, name)
            if isinstance(v, float) or np.ndim(v) == 0:
                out[name] = np.full(n, float(v))
            else:
                out[name] = np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
        return out

    def replace(self, **changes) -> VehicleParams:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - set(_RULES)
        if unknown:
            raise ParameterError(
                f"unknown vehicle parameter(s) {sorted(unknown)}; known: {list(_RULES)}"
            )
        return dataclasses.replace(self, **changes)

    def unbatch(self, i: int) -> VehicleParams:
        """The i-th vehicle of a batch."""
        n = self.batch_size or 1
        out = {}
        for k in _FIELD_NAMES:  # as arrays()[k][i], without copying every field's array
            v = getattr(self, k)
            if isinstance(v, float) or np.ndim(v) == 0:
                if not -n <= i < n:
                    raise IndexError(f"index {i} is out of bounds for a batch of {n}")
                out[k] = float(v)
            else:
                a = np.asarray(v, dtype=float)
                out[k] = float(a[i] if a.shape == (n,) else np.broadcast_to(a, (n,))[i])
        return VehicleParams(**out)

    def to_dict(self) -> dict[str, float | list[float]]:
        """Parameter name -> value (float, or a list for a batch), in field order."""
        out = {}
        for f in fields(self):
            v = np.asarray(getattr(self, f.name), dtype=float)
            out[f.name] = v.tolist() if v.ndim else float(v)
        return out

    @classmethod
    def from_dict(cls, data: Mapping, *, source: str = "vehicle") -> VehicleParams:
        """Build from a mapping, rejecting unknown keys with a clear message."""
        unknown = set(data) - set(_RULES)
        if unknown:
            raise ParameterError(
                f"{source}: unknown vehicle parameter(s) {sorted(unknown)}; known: {list(_RULES)}"
            )
        return cls(**{k: _as_number(k, v, source) for k, v in data.items()})

    @classmethod
    def stack(cls, vehicles: Iterable[VehicleParams]) -> VehicleParams:
        """Stack single vehicles into one batch."""
        vehicles = list(vehicles)
        return cls(**{f.name: np.array([float(getattr(v, f.name)) for v in vehicles])
                      for f in fields(cls)})

    # -- statics -----------------------------------------------------------------
    def static_equilibrium(self, g: float = GRAVITY) -> StaticSag:
        """Static deflections under gravity on a level road (see :class:`StaticSag`)."""
        return static_sag(self, g)


def _as_number(name, value, source):
    if isinstance(value, bool) or not isinstance(value, (int, float, list, tuple, np.ndarray)):
        raise ParameterError(f"{source}: vehicle parameter {name} must be a number; got {value!r}")
    return value


PARAM_NAMES = tuple(_RULES)
_NONNEG = frozenset(k for k, v in _RULES.items() if v[1] == "nonneg")
PARAM_UNITS = {k: v[0] for k, v in _RULES.items()}
PARAM_DESCRIPTIONS = {k: v[2] for k, v in _RULES.items()}


@dataclass(frozen=True)
class StaticSag:
    """Static equilibrium under gravity, reported separately from the dynamic response.

    Attributes are in SI units; ``pitch`` follows the paper's sign (positive
    nose-up), so the Table 3 SUV has a negative (nose-down) static pitch.
    """

    x1: float
    x2: float
    x3: float
    pitch: float
    front_suspension: float  # compression of the front suspension (m), positive = compressed
    rear_suspension: float
    front_tyre: float  # compression of the front tyre (m)
    rear_tyre: float

    def describe(self) -> str:
        """One line: static sag of suspensions and tyres (mm) and body pitch (deg, + nose-up)."""
        return (
            f"static sag: front suspension {1e3 * self.front_suspension:.1f} mm, "
            f"rear suspension {1e3 * self.rear_suspension:.1f} mm, "
            f"tyres {1e3 * self.front_tyre:.2f}/{1e3 * self.rear_tyre:.2f} mm, "
            f"body pitch {math.degrees(self.pitch):+.3f} deg (paper sign, + nose-up)"
        )


#: The field names in order (looked up once: dataclasses.fields is slow on a hot path).
_FIELD_NAMES = tuple(f.name for f in fields(VehicleParams))


# -- the second-order system the parameters define, and its static equilibrium ----------
@dataclass(frozen=True)
class SecondOrderSystem:
    """``M q'' + C q' + K q = Kt u`` for a batch of B vehicles.

    Arrays have a leading batch axis: ``M, C, K`` are ``(B, 4, 4)``, ``Kt`` is ``(B, 4, 2)``.
    """

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    Kt: np.ndarray

    @property
    def batch(self) -> int:
        """Number of vehicles ``B``."""
        return self.M.shape[0]


def second_order(params: VehicleParams) -> SecondOrderSystem:
    """Mass, damping, stiffness and road-input matrices of the corrected model."""
    p = params.arrays()
    B = p["m1"].shape[0]
    lf, lr = p["lf"], p["lr"]

    def coupling(kf, kr, tyre_f, tyre_r):
        # Symmetric matrix of a front element (kf) and a rear element (kr) between body and
        # axles, plus the tyre elements on the axle diagonal.
        K = np.zeros((B, 4, 4))
        K[:, 0, 0] = kf + tyre_f
        K[:, 1, 1] = kr + tyre_r
        K[:, 2, 2] = kf + kr
        K[:, 3, 3] = kf * lf**2 + kr * lr**2
        K[:, 0, 2] = K[:, 2, 0] = -kf
        K[:, 0, 3] = K[:, 3, 0] = -kf * lf
        K[:, 1, 2] = K[:, 2, 1] = -kr
        K[:, 1, 3] = K[:, 3, 1] = kr * lr
        K[:, 2, 3] = K[:, 3, 2] = kf * lf - kr * lr
        return K

    M = np.zeros((B, 4, 4))
    M[:, 0, 0], M[:, 1, 1], M[:, 2, 2], M[:, 3, 3] = p["m1"], p["m2"], p["m3"], p["I3"]
    zero = np.zeros(B)
    C = coupling(p["bf"], p["br"], zero, zero)
    K = coupling(p["kfs"], p["krs"], p["kft"], p["krt"])
    Kt = np.zeros((B, 4, 2))
    Kt[:, 0, 0] = p["kft"]
    Kt[:, 1, 1] = p["krt"]
    return SecondOrderSystem(M, C, K, Kt)


def static_sag(params: VehicleParams, g: float = GRAVITY) -> StaticSag:
    """Static deflection under gravity on a level road (single vehicle).

    The dynamic states of this package are measured from this equilibrium,
    as in the paper; the sag is reported here separately.
    """
    if params.batch_size is not None:
        raise ValueError("static_sag takes a single vehicle; unbatch it first")
    sys = second_order(params)
    weight = -g * np.diagonal(sys.M[0])[:, None]
    weight[3] = 0.0  # gravity exerts no moment about the CoG
    q = np.linalg.solve(sys.K[0], weight)[:, 0]
    x1, x2, x3, phi = q
    lf, lr = float(params.lf), float(params.lr)
    return StaticSag(
        x1=x1, x2=x2, x3=x3, pitch=phi,
        front_suspension=-(x3 + lf * phi - x1),
        rear_suspension=-(x3 - lr * phi - x2),
        front_tyre=-x1,
        rear_tyre=-x2,
    )

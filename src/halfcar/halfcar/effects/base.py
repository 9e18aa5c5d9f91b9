"""Base class of a physical effect: named, bounded parameters and optional hooks.

An effect is one small class. It declares its parameters (name -> bounds,
unit, doc, and the value that switches it off) and overrides only the hooks
its physics needs; :func:`halfcar.sim.effects_sim.simulate_effects` asks every
effect for each hook and combines them.

Array conventions inside the hooks (B = batch of vehicles / parameter sets,
N = time samples; a hook called inside the time loop gets N = 1):

* ``t`` is ``(N,)`` s;
* ``q``, ``qdot`` are ``(B, N, 4)``: ``[x1, x2, x3, phi]`` and their rates;
* ``u``, ``udot`` are ``(B, N, 2)``: road height (and its rate) under the front/rear tyre;
* ``ctx.p[name]`` (vehicle parameter) and ``ctx.v[name]`` (this effect's
  parameter) are ``(B, 1)`` arrays, so they broadcast against ``q[..., i]``.

Generalised forces are returned as ``(B, N, 4)`` arrays on ``[x1, x2, x3, phi]``
(N, N, N, N m), in the model's sign convention (``+`` up, ``+`` nose-up).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from halfcar.vehicle.params import GRAVITY


class EffectError(ValueError):
    """Bad effect name, parameter or value; the message names all three."""


@dataclass(frozen=True)
class EffectParameter:
    """One named parameter of an effect.

    Parameters
    ----------
    default : typical value, the start of a fit.
    lower, upper : bounds (inclusive); values outside are rejected.
    unit : SI unit, for messages and docs.
    doc : one line on what the parameter is.
    off : the value at which this parameter contributes nothing (the effect
        with every parameter at ``off`` is the linear model).
    fit : whether calibration should fit it by default (False for shape
        parameters such as a regularisation width that the data rarely pins down).
    """

    default: float
    lower: float
    upper: float
    unit: str
    doc: str
    off: float = 0.0
    fit: bool = True

    def __post_init__(self):
        if not (self.lower <= self.default <= self.upper):
            raise EffectError(f"parameter default {self.default!r} outside its bounds "
                              f"[{self.lower!r}, {self.upper!r}]")
        if not (self.lower <= self.off <= self.upper):
            raise EffectError(f"parameter off value {self.off!r} outside its bounds "
                              f"[{self.lower!r}, {self.upper!r}]")


@dataclass
class Context:
    """What a hook may read besides the state: vehicle and effect parameters.

    ``p`` holds the vehicle's parameters (``m1 ... lr``) and ``v`` the calling
    effect's parameters, each a ``(B, 1)`` array. ``speed`` is the nominal
    speed (m/s; a float, or ``(B, 1)`` when it varies over the batch), ``g``
    gravity. ``cache`` is a per-simulation dict an effect may keep precomputed
    arrays in (hooks run thousands of times). ``ref`` is the road's reference position
    (m: where the first road feature starts, the bump), ``x0`` the front tyre's position
    at the start of the simulation (m; a float or ``(B, 1)``): a speed profile states
    its ``speed`` where it is known (e.g. at the bump, from GPS) with them.
    """

    p: dict
    v: dict = field(default_factory=dict)
    batch: int = 1
    speed: float = 0.0
    ref: float = 0.0
    x0: float = 0.0
    g: float = GRAVITY
    cache: dict = field(default_factory=dict)
    #: Shared by every effect's context of one simulation (vehicle-derived arrays, memos).
    shared: dict = field(default_factory=dict)

    def pair(self, front: str, rear: str, source: str = "v") -> np.ndarray:
        """``(B, 1, 2)`` array of two parameters (effect ``v`` or vehicle ``p``), cached."""
        key = ("pair", front, rear)
        store = self.cache if source == "v" else self.shared
        if key not in store:
            d = self.v if source == "v" else self.p
            store[key] = np.stack([d[front], d[rear]], axis=-1)
        return store[key]

    @property
    def static_tyre_load(self) -> np.ndarray:
        """``(B, 1, 2)`` static tyre load front/rear (N) from statics."""
        if "static_tyre_load" not in self.shared:
            p = self.p
            L = p["lf"] + p["lr"]
            front = (p["m3"] * p["lr"] / L + p["m1"]) * self.g
            rear = (p["m3"] * p["lf"] / L + p["m2"]) * self.g
            self.shared["static_tyre_load"] = np.stack([front, rear], axis=-1)
        return self.shared["static_tyre_load"]

    @property
    def suspension_map(self) -> np.ndarray:
        """``(B, 4, 2)``: ``q @ suspension_map`` is the suspension compression front/rear."""
        if "suspension_map" not in self.shared:
            E = np.zeros((self.batch, 4, 2))
            E[:, 0, 0] = 1.0
            E[:, 2, 0] = -1.0
            E[:, 3, 0] = -self.p["lf"][:, 0]
            E[:, 1, 1] = 1.0
            E[:, 2, 1] = -1.0
            E[:, 3, 1] = self.p["lr"][:, 0]
            self.shared["suspension_map"] = E
            # Virtual work: a force pair F pushing axle and body apart does -F . d(delta).
            self.shared["suspension_gen"] = -np.swapaxes(E, 1, 2).copy()
        return self.shared["suspension_map"]


class Effect:
    """A physical effect the base half-car model lacks.

    Subclasses set the class attributes ``name`` (registry key, snake_case)
    and ``parameters`` (ordered mapping name -> :class:`EffectParameter`), give
    a docstring on the physics, and override the hooks they need:

    ``linear_terms(ctx)``
        ``(dC, dK)``, each ``(B, 4, 4)`` or None: parts of the effect that are
        linear in the state; added to the model's damping/stiffness matrices
        and integrated exactly.
    ``external_force(ctx, t, u, udot)``
        ``(B, N, 4)``: forces that do not depend on the state (e.g. a moment from
        a known deceleration); evaluated once, vectorised over the whole drive.
    ``force(ctx, t, q, qdot, u, udot, z)``
        ``(B, N, 4)``: state-dependent nonlinear forces; called inside the
        time loop (N = 1) and once over the whole drive for the response's
        accelerations, so write it with ``...`` indexing. ``z`` is this
        effect's extra states ``(B, N, n_states)`` (or None).
    ``n_states`` and ``state_derivative(ctx, t, q, qdot, u, udot, z)``
        extra states (initially ``initial_state(ctx)``, zero by default).
    ``road_height(ctx, road, x)``
        what the tyres see: heights ``(B, N, 2)`` at tyre positions ``x``
        ``(B, N, 2)``, or None to leave the road alone.
    ``front_position(ctx, t, x0, speed)`` and ``longitudinal_acceleration(ctx, t, x0, speed)``
        a speed profile: front-tyre position ``(B, N)`` and the body's
        longitudinal acceleration ``(B, N)`` (m/s^2, + forward).
    ``mount(mount, i)``
        measurement side: the IMU mount as this effect changes it (``i`` is the
        index in a batch of parameter sets).
    ``observe(obs, ctx)``
        measurement side: transform the observation dict in place / return it.
    ``tyre_force(ctx, t, q, qdot, u, udot)``
        ``(B, N, 2)``: what the effect adds to the reported tyre force (for
        ``Response.tyre_force``; the dynamics come from ``force``).
    ``max_step(ctx)``
        the longest internal step (s) at which the explicit part of the
        integration stays accurate; ``inf`` by default.

    Parameter values are floats or 1-D arrays (one per vehicle/parameter set
    in a batch), validated against the bounds on construction.
    """

    name: str = ""
    parameters: Mapping[str, EffectParameter] = {}
    n_states: int = 0
    #: True for effects that act only on what the sensor reports.
    measurement_only: bool = False
    #: True when the effect's ``external_force`` at the first sample has been acting
    #: for long before the drive (the simulation then starts from its static equilibrium).
    starts_in_equilibrium: bool = False
    #: True when ``external_force`` is driven by the road alone (zero on level road, e.g. a
    #: tyre dashpot fed the road's rate): it does not act before the bump, so a fit need not
    #: simulate the approach.
    external_force_from_road: bool = False

    def __init__(self, **values):
        cls = type(self)
        unknown = set(values) - set(cls.parameters)
        if unknown:
            raise EffectError(
                f"effect {cls.name!r}: unknown parameter(s) {sorted(unknown)}; "
                f"known: {list(cls.parameters)}")
        self.values: dict[str, float | np.ndarray] = {}
        for pname, spec in cls.parameters.items():
            self.values[pname] = _validate(cls.name, pname, spec,
                                           values.get(pname, spec.default))

    # -- construction helpers ----------------------------------------------------------
    @classmethod
    def off(cls, **values) -> Effect:
        """This effect with every parameter at its ``off`` value (unless given)."""
        base = {k: s.off for k, s in cls.parameters.items()}
        base.update(values)
        return cls(**base)

    def replace(self, **values) -> Effect:
        """A copy with some parameter values changed (validated again)."""
        merged = dict(self.values)
        merged.update(values)
        return type(self)(**merged)

    def to_dict(self) -> dict:
        out = {"name": self.name}
        for k, v in self.values.items():
            arr = np.asarray(v)
            out[k] = arr.tolist() if arr.ndim else float(arr)
        return out

    @property
    def batch_size(self) -> int | None:
        for v in self.values.values():
            arr = np.asarray(v)
            if arr.ndim == 1:
                return int(arr.shape[0])
        return None

    @property
    def is_off(self) -> bool:
        """True when every parameter sits at its ``off`` value (the effect does nothing)."""
        return all(np.all(np.asarray(v) == type(self).parameters[k].off)
                   for k, v in self.values.items())

    def bind(self, batch: int) -> dict:
        """Parameter values as ``(batch, 1)`` arrays (the ``ctx.v`` of the hooks)."""
        return {k: np.broadcast_to(np.asarray(v, dtype=float).reshape(-1, 1), (batch, 1))
                for k, v in self.values.items()}

    def __repr__(self):
        vals = ", ".join(f"{k}={_fmt(v)}" for k, v in self.values.items())
        return f"{type(self).__name__}({vals})"

    def __eq__(self, other):
        return (type(self) is type(other) and self.values.keys() == other.values.keys()
                and all(np.array_equal(self.values[k], other.values[k]) for k in self.values))

    __hash__ = None

    @classmethod
    def describe(cls) -> str:
        """One paragraph of physics plus the parameter table (plain text)."""
        doc = (cls.__doc__ or "").strip().split("\n\n")[0]
        lines = [f"{cls.name}: {' '.join(doc.split())}"]
        for k, s in cls.parameters.items():
            lines.append(f"  {k} [{s.unit}] in [{s.lower:g}, {s.upper:g}], default {s.default:g}, "
                         f"off {s.off:g}: {s.doc}")
        return "\n".join(lines)

    # -- hooks (all optional) ------------------------------------------------------------
    def linear_terms(self, ctx: Context):
        return None

    def external_force(self, ctx: Context, t, u, udot):
        return None

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        return None

    def tyre_force(self, ctx: Context, t, q, qdot, u, udot):
        return None

    def suspension_force(self, ctx: Context, d, v):
        """Force pair ``(B, N, 2)`` in the suspension (+ pushes axle and body apart) from its
        compression ``d`` and compression rate ``v`` (both ``(B, N, 2)``), for an effect
        that acts only there. An effect defining it has ``force`` =
        ``suspension_forces(ctx, suspension_force(ctx, d, v))``; the integrator then sums
        these pairs over effects and maps them once per step."""
        return None

    def state_derivative(self, ctx: Context, t, q, qdot, u, udot, z):
        raise NotImplementedError(f"effect {self.name!r} declares n_states = {self.n_states} "
                                  "but no state_derivative")

    def initial_state(self, ctx: Context) -> np.ndarray:
        return np.zeros((ctx.batch, self.n_states))

    def road_height(self, ctx: Context, road, x):
        return None

    def front_position(self, ctx: Context, t, x0, speed):
        return None

    def longitudinal_acceleration(self, ctx: Context, t, x0, speed):
        return None

    def mount(self, mount, i: int = 0):
        return mount

    def observe(self, obs: dict, ctx: Context) -> dict:
        return obs

    def max_step(self, ctx: Context) -> float:
        return float("inf")

    # -- which hooks a subclass actually provides ----------------------------------------
    @classmethod
    def overrides(cls, hook: str) -> bool:
        return getattr(cls, hook) is not getattr(Effect, hook)


def _fmt(v):
    arr = np.asarray(v)
    return f"{float(arr):g}" if arr.ndim == 0 else np.array2string(arr, precision=4)


def _validate(effect: str, pname: str, spec: EffectParameter, value):
    if isinstance(value, bool) or value is None or isinstance(value, str):
        raise EffectError(f"effect {effect!r}: parameter {pname} must be a number "
                          f"[{spec.unit}]; got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise EffectError(f"effect {effect!r}: parameter {pname} must be a number "
                          f"[{spec.unit}]; got {value!r}") from None
    if arr.ndim > 1:
        raise EffectError(f"effect {effect!r}: parameter {pname} must be a number or a 1-D "
                          f"array; got shape {arr.shape}")
    bad = ~np.isfinite(arr) | (arr < spec.lower) | (arr > spec.upper)
    if np.any(bad):
        offending = float(arr[bad].ravel()[0]) if arr.ndim else float(arr)
        raise EffectError(
            f"effect {effect!r}: parameter {pname} = {offending!r} {spec.unit} is outside its "
            f"bounds [{spec.lower!r}, {spec.upper!r}] {spec.unit} ({spec.doc})")
    return arr.copy() if arr.ndim else float(arr)


# -- helpers for effects acting through the suspension or the tyres ------------------------
_TYRE_GEN = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def suspension_compression(ctx: Context, q: np.ndarray) -> np.ndarray:
    """``(B, N, 2)`` front/rear suspension compression about static (m, + compressed).

    ``x_axle - x_body_at_axle``: ``x1 - x3 - lf phi`` and ``x2 - x3 + lr phi``.
    The same map applied to ``qdot`` gives the compression rate (the linear
    damper's force is ``b * rate``).
    """
    memo = ctx.shared.get("memo_compression")
    if memo is not None:  # several effects ask for the same state (q, then qdot)
        for obj, d in memo:
            if obj is q:
                return d
    d = q @ ctx.suspension_map
    ctx.shared["memo_compression"] = ((q, d), *(memo or ())[:1])
    return d


def suspension_forces(ctx: Context, F: np.ndarray) -> np.ndarray:
    """Generalised forces ``(B, N, 4)`` of a suspension force pair ``F`` ``(B, N, 2)``.

    ``F > 0`` pushes axle and body apart (as a compressed spring does): down
    on the axle, up on the body at the axle's position.
    """
    gen = ctx.shared.get("suspension_gen")
    if gen is None:
        ctx.suspension_map  # noqa: B018  (fills the cache)
        gen = ctx.shared["suspension_gen"]
    return F @ gen


def tyre_compression(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(B, N, 2)`` dynamic tyre compression ``u - x`` front/rear (m, + compressed)."""
    return u - q[..., :2]


def tyre_forces(F: np.ndarray) -> np.ndarray:
    """Generalised forces ``(B, N, 4)`` of extra tyre forces ``F`` ``(B, N, 2)`` (+ pushes up)."""
    return F @ _TYRE_GEN

"""Simulation with physical effects (the model-vs-measurement loop's model).

Contract used by calibration, comparison and diagnosis:

* :func:`simulate_effects` returns a :class:`halfcar.sim.response.Response` like
  :func:`halfcar.sim.solver.simulate`; with no effect it *is* the linear solver.
* :func:`observe` turns a response into what the measurement sees at times ``t``:
  body pitch, vertical acceleration at the sensor, and raw IMU channels.

Integration. The effects split the model into ``s' = A s + B u + Bf f(t, s)``
with ``Bf = [0; M^-1]``: linear parts of effects (tyre damping) go into
``A``; forces that do not depend on the state (a braking moment, the road-rate
term of tyre damping) are evaluated once over the whole drive; the rest
``f(t, s)`` is state-dependent. Over one step ``h`` the exact solution is::

    s[k+1] = Phi s[k] + (G1 - G2) u[k] + G2 u[k+1] + int_0^h e^{A(h-tau)} Bf f(tau) dtau

The first three terms are the linear solver's exact first-order-hold step;
the integral is approximated by holding ``f`` linear over the step (an
exponential trapezoid rule), with ``f[k+1]`` evaluated at the exponential-Euler
predicted state and kept for the next step (PEC: one force evaluation per
step, second order; measured as accurate as PECE here). With ``f = 0``
every step is the linear solver's step, so zero-valued effects reproduce it
to rounding; the stiff linear dynamics (tyres, wheel hop) are integrated
exactly whatever the step, and only the effect forces are explicit.

Road input. On a piecewise-polynomial road at constant speed the road's share of
each step is the linear solver's exact one (:func:`halfcar.sim.solver.discretize_poly`,
kinks included), read off the exact road-driven trajectory; elsewhere (sampled
roads, an enveloping patch, a speed profile) the road is held linear on a grid fine
enough that the hold stays within :data:`ROAD_HOLD_TOL` of the road, refined only on the
steps that need it (the bump, its kinks; :func:`_hold_corrections`): an effect next to
its off value then reproduces the exact solver (bench/bench_effect_off.py). Where a
unilateral tyre lifts (its cancelling force is held linear, so the lifted wheel must see
the road held the same way) the member is run again with the road held linear between
the samples like the effect forces (a lift shorter than an output step goes unseen).

Multirate. The linear part advances on the output grid exactly as the linear
solver does; the state-dependent forces are evaluated every force step
(:data:`FORCE_STEP`, or ``max_step``, or shorter when an effect's
``max_step()`` asks for it) and the output states in between follow in closed
form, vectorised. A force step shorter than the output step refines the grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from halfcar.common.blas import _single_threaded_blas
from halfcar.effects import Context, Effect, effects_from_specs
from halfcar.roads.profiles import ParabolicBump, PiecewisePolynomialRoad, Road
from halfcar.sim import compiled
from halfcar.sim.imu import ImuMount, specific_force
from halfcar.sim.response import Response
from halfcar.sim.solver import (
    DEFAULT_SPEED,
    LEAD_TIME,
    TAIL_TIME,
    _forcing,
    _oversampled_operators,
    _run_blocked,
    _run_lifted,
    _simulate_exact,
    discretize_foh,
    simulate,
    time_grid,
)
from halfcar.vehicle.model import N_STATE
from halfcar.vehicle.params import SecondOrderSystem, VehicleParams, second_order

#: Default longest step (s) between evaluations of the state-dependent effect forces.
FORCE_STEP = 0.002
#: Largest error (m) of the road held linear between samples off the exact path: the hold
#: runs on a sub-grid that fine (a 4 cm, 40 cm bump at 10 m/s held over 5 ms is 0.6 mm off,
#: 7 phone sigmas of body acceleration at 400 Hz; 1 um is far below a sigma).
ROAD_HOLD_TOL = 1e-6
#: Most sub-steps per step of the road's sub-grid hold.
ROAD_HOLD_MAX_SUB = 32


@dataclass
class EffectResponse(Response):
    """A :class:`Response` of the model with effects.

    Extra attributes: ``effects`` (the effects simulated), ``force`` ``(B, N, 4)``
    the effects' total generalised force on ``[x1, x2, x3, phi]``,
    ``longitudinal_acceleration`` ``(B, N)`` (m/s^2, + forward; nonzero under
    a speed profile), ``extra_states`` ``(B, N, n)`` (effects' own states),
    ``tyre_position`` ``(B, N, 2)`` (front/rear tyre position along the road, m),
    ``force_step`` (s) the step at which state-dependent forces were evaluated,
    ``tyre_force_extra`` ``(B, N, 2)`` the effects' additions to the tyre force
    (tyre damping; the lost tension of a lifted wheel), included in ``tyre_force``.
    Accelerations (``heave_acceleration``, ``pitch_acceleration``) include the
    effects' forces.
    """

    effects: tuple = ()
    force: np.ndarray | None = None
    longitudinal_acceleration: np.ndarray | None = None
    extra_states: np.ndarray | None = None
    tyre_position: np.ndarray | None = None
    force_step: float | None = None
    tyre_force_extra: np.ndarray | None = None

    @property
    def tyre_force(self) -> np.ndarray:
        """(B, N, 2) dynamic tyre force front/rear (N), including the effects' tyre terms."""
        linear = super().tyre_force
        return linear if self.tyre_force_extra is None else linear + self.tyre_force_extra

    def single(self, i: int = 0) -> EffectResponse:
        """The response of batch member ``i`` alone (a batch of one)."""
        p = self.params if self.params.batch_size is None else self.params.unbatch(i)
        sl = slice(i, i + 1)

        def pick(a):
            return None if a is None else a[sl]
        effects = tuple(_pick_effect(e, i) for e in self.effects)
        speed = self.speed if np.ndim(self.speed) == 0 else float(self.speed[i])
        return EffectResponse(self.t, self.states[sl], self.u[sl], p, speed,
                              self.front_position if self.front_position is None
                              or np.ndim(self.front_position) == 1 else self.front_position[i],
                              self.road, pick(self._sdot), effects, pick(self.force),
                              pick(self.longitudinal_acceleration), pick(self.extra_states),
                              pick(self.tyre_position), self.force_step,
                              pick(self.tyre_force_extra))


def reference_position(road: Road) -> float:
    """Road position (m) the tyres' timing refers to: the start of the first road feature
    (the bump), else the road's ``start`` (0 by default)."""
    feats = road.features
    if feats:
        return float(feats[0][0])
    return float(getattr(road, "start", 0.0))


def _pick_effect(e: Effect, i: int) -> Effect:
    if e.batch_size is None:
        return e
    return type(e)(**{k: (float(np.asarray(v)[i]) if np.ndim(v) else v)
                      for k, v in e.values.items()})


def _batch_size(params: VehicleParams, effects, speed=None, x0=None) -> int:
    sizes = {params.batch_size} | {e.batch_size for e in effects}
    for a in (speed, x0):
        if a is not None and a.ndim == 1:
            sizes.add(a.shape[0])
    sizes.discard(None)
    if len(sizes) > 1:
        raise ValueError(f"vehicle, effect parameter, speed and x0 batches must have one "
                         f"length; got lengths {sorted(sizes)}")
    return sizes.pop() if sizes else 1


def _only_one(effects, hook):
    having = [e for e in effects if e.overrides(hook)]
    if len(having) > 1:
        raise ValueError(f"effects {[e.name for e in having]} all define {hook}; "
                         "at most one effect may")
    return having[0] if having else None


def _first_order(sys: SecondOrderSystem):
    nb = sys.batch
    Minv = np.linalg.inv(sys.M)
    A = np.zeros((nb, N_STATE, N_STATE))
    A[:, :4, 4:] = np.eye(4)
    A[:, 4:, :4] = -Minv @ sys.K
    A[:, 4:, 4:] = -Minv @ sys.C
    Bin = np.zeros((nb, N_STATE, 6))  # inputs: road u (2), then generalised forces (4)
    Bin[:, 4:, :2] = Minv @ sys.Kt
    Bin[:, 4:, 2:] = Minv
    return A, Bin


def simulate_effects(
    params: VehicleParams | None,
    road: Road | None,
    speed: float = DEFAULT_SPEED,
    effects=(),
    *,
    duration: float | None = None,
    rate: float = 1000.0,
    x0: float | None = None,
    s0: np.ndarray | None = None,
    max_step: float | None = None,
) -> Response:
    """Drive the vehicle(s) over ``road`` with physical ``effects``.

    Parameters
    ----------
    params, road, duration, rate : as :func:`halfcar.sim.solver.simulate`.
    speed : m/s; a 1-D array gives each member of the batch its own speed.
    x0 : front-tyre start position (m), as :func:`halfcar.sim.solver.simulate`; a 1-D
        array gives each member its own (e.g. to align each on its bump arrival).
    effects : sequence of :class:`halfcar.effects.Effect` (or specs for
        :func:`halfcar.effects.effect_from_spec`). Parameter values may be
        1-D arrays: a batch of parameter sets, simulated at once (with a
        vehicle batch of the same length or a single vehicle).
        Measurement-only effects are carried along for :func:`observe`.
    s0 : (8,) or (B, 8) initial state about equilibrium (zero by default).
    max_step : longest step (s) between evaluations of the state-dependent effect
        forces; default :data:`FORCE_STEP` (2 ms), shortened to what the effects ask
        for (``Effect.max_step``).

    Returns
    -------
    :class:`EffectResponse` (a Response). With no effect, or only
    measurement-only ones, the linear solver's answer.
    """
    params = VehicleParams() if params is None else params
    road = ParabolicBump() if road is None else road
    effects = tuple(effects_from_specs(effects))
    dynamic = [e for e in effects if not e.measurement_only]
    speed_a = np.asarray(speed, dtype=float)
    if speed_a.ndim > 1 or not np.all(np.isfinite(speed_a) & (speed_a > 0)):
        raise ValueError(f"speed must be finite and > 0 m/s (a number or a 1-D array); "
                         f"got {speed!r}")
    x0_a = None if x0 is None else np.asarray(x0, dtype=float)
    if x0_a is not None and (x0_a.ndim > 1 or not np.all(np.isfinite(x0_a))):
        raise ValueError(f"x0 must be a finite number or 1-D array (m); got {x0!r}")
    per_vehicle = speed_a.ndim == 1 or (x0_a is not None and x0_a.ndim == 1)
    if not dynamic and s0 is None and not per_vehicle:
        r = simulate(params, road, float(speed_a), duration=duration, rate=rate, x0=x0)
        if not effects:
            return r
        return EffectResponse(r.t, r.states, r.u, r.params, r.speed, r.front_position, r.road,
                              effects=effects, force=np.zeros(r.states.shape[:2] + (4,)),
                              longitudinal_acceleration=np.zeros(r.states.shape[:2]))

    # Many small matrix products: extra BLAS threads only add synchronisation (and stalls
    # of milliseconds on a busy machine).
    with _single_threaded_blas():
        return _simulate(params, road, effects, dynamic, speed_a, x0_a, per_vehicle, duration,
                         rate, s0, max_step)


def _simulate(params, road, effects, dynamic, speed_a, x0_a, per_vehicle, duration, rate, s0,
              max_step):
    nb = _batch_size(params, effects, speed_a, x0_a)
    if nb > 1 and params.batch_size is None:
        params = VehicleParams(**params.arrays(nb))
    p = {k: v[:, None] for k, v in params.arrays(nb).items()}
    # Speed and start position as (B, 1) when they vary over the batch, else floats.
    sp = np.broadcast_to(speed_a.reshape(-1, 1), (nb, 1)) if speed_a.ndim else float(speed_a)
    feats = road.features
    if x0_a is None:
        x0 = feats[0][0] - LEAD_TIME * sp if feats else 0.0
    else:
        x0 = np.broadcast_to(x0_a.reshape(-1, 1), (nb, 1)) if x0_a.ndim else float(x0_a)
    shared: dict = {}
    ctxs = {id(e): Context(p=p, v=e.bind(nb), batch=nb, speed=sp, shared=shared,
                           ref=reference_position(road), x0=x0)
            for e in dynamic}
    wheelbase = p["lf"] + p["lr"]  # (B, 1)

    # -- time grid and tyre positions ------------------------------------------------------
    profile = _only_one(dynamic, "front_position")
    if duration is None:
        end = feats[-1][1] if feats else np.max(x0 + 10.0 * sp)
        duration = float(np.max((end - x0 + float(np.max(wheelbase))) / sp)) + TAIL_TIME
        if profile is not None:
            duration = _profile_duration(profile, ctxs[id(profile)], x0, sp,
                                         end + float(np.max(wheelbase)), duration)
    t = time_grid(duration, rate)
    if profile is None:
        xf = np.broadcast_to(x0 + sp * t, (nb, t.size))
        ax = np.zeros((nb, t.size))
    else:
        ctx = ctxs[id(profile)]
        xf = np.broadcast_to(profile.front_position(ctx, t, x0, sp), (nb, t.size))
        ax = np.broadcast_to(profile.longitudinal_acceleration(ctx, t, x0, sp), (nb, t.size))
    xt = np.stack([xf, xf - wheelbase], axis=-1)  # (B, N, 2)
    if profile is None and np.ptp(wheelbase) == 0 and not per_vehicle:
        xt = xt[:1]
    enveloper = _only_one(dynamic, "road_height")
    u = road(xt) if enveloper is None else enveloper.road_height(ctxs[id(enveloper)], road, xt)
    u = np.broadcast_to(u, (nb, t.size, 2))
    if not np.all(np.isfinite(u)):
        raise ValueError("road input contains NaN or inf")
    udot = np.gradient(u, t, axis=1, edge_order=2) if t.size > 2 else np.zeros_like(u)

    # -- linear part, with the effects' linear terms -------------------------------------
    sys = second_order(params)
    C, K = sys.C.copy(), sys.K.copy()
    for e in dynamic:
        terms = e.linear_terms(ctxs[id(e)])
        if terms is not None:
            dC, dK = terms
            C = C + (0 if dC is None else dC)
            K = K + (0 if dK is None else dK)
    A, Bin = _first_order(SecondOrderSystem(sys.M, C, K, sys.Kt))

    f_ext = np.zeros((nb, t.size, 4))
    for e in dynamic:
        f = e.external_force(ctxs[id(e)], t, u, udot)
        if f is not None:
            f_ext = f_ext + f
    nonlinear = [e for e in dynamic if e.overrides("force") or e.n_states]

    h_out = 1.0 / rate if t.size < 2 else float(t[1] - t[0])
    h_force = min([FORCE_STEP if max_step is None else max_step]
                  + [e.max_step(ctxs[id(e)]) for e in nonlinear])
    if not (h_force > 0):
        raise ValueError(f"max_step must be > 0 s; got {max_step!r}")
    h_step = None
    if s0 is None:
        s0 = np.zeros((nb, N_STATE))
        # A load already acting when the drive starts (braking under way) has settled:
        # start from the static equilibrium K q = f(0) instead of a step at t = 0.
        f0 = np.zeros((nb, 4))
        for e in dynamic:
            if e.starts_in_equilibrium:
                fe = e.external_force(ctxs[id(e)], t[:1], u[:, :1], udot[:, :1])
                if fe is not None:
                    f0 = f0 + np.broadcast_to(fe, (nb, 1, 4))[:, 0]
        if np.any(f0):
            Kt_u = (sys.Kt @ u[:, 0, :, None])[..., 0]
            s0[:, :4] = np.linalg.solve(K, (f0 + Kt_u)[..., None])[..., 0]
    else:
        s0 = np.broadcast_to(np.asarray(s0, dtype=float), (nb, N_STATE)).copy()
    inputs = np.concatenate([u, f_ext], axis=-1)  # (B, N, 6)
    # A piecewise-polynomial road at constant speed: its input is integrated exactly, as
    # the linear solver does (the effect forces stay held linear over their step).
    # An effect switched off (an enveloping patch of zero length, no braking) leaves the
    # road and the speed as they are: checked on the data, not on the effect's name.
    # Decided per member of the batch; the others keep the first-order hold.
    exact = None
    unilateral = np.zeros(nb, dtype=bool)
    for e in dynamic:
        if e.overrides("tyre_force") and e.overrides("force"):
            unilateral |= ~_members_off(e, nb)
    if isinstance(road, PiecewisePolynomialRoad):
        ok = np.ones(nb, dtype=bool)
        if profile is not None:
            ok &= np.all(np.abs(xf - (x0 + sp * t)) <= 1e-12, axis=1)
        if enveloper is not None:
            ok &= np.all(u == np.broadcast_to(road(xt), u.shape), axis=(1, 2))
        # A unilateral tyre cancels the road's pull through a force held linear between
        # samples; it must see the road held the same way (else an airborne wheel would
        # feel the kinks passing under it), so members where it acts keep the hold.
        ok &= ~unilateral
        if ok.any():
            exact = (road, x0, sp, np.broadcast_to(wheelbase[:, 0], (nb,)), ok)

    def road_at(tt):
        """The road under the tyres at times ``tt`` (B, n, 2), as ``u`` was made."""
        if profile is None:
            xf_ = np.broadcast_to(x0 + sp * tt, (nb, tt.size))
        else:
            xf_ = np.broadcast_to(profile.front_position(ctxs[id(profile)], tt, x0, sp),
                                  (nb, tt.size))
        xt_ = np.stack([xf_, xf_ - wheelbase], axis=-1)
        uu = (road(xt_) if enveloper is None
              else enveloper.road_height(ctxs[id(enveloper)], road, xt_))
        return np.broadcast_to(uu, (nb, tt.size, 2))

    def run(held):
        """States, nonlinear forces, effect states and force step with the road held on a
        sub-grid for the members in ``held`` (bool (B,), or None for none)."""
        if not nonlinear:
            corr = (None if held is None or (exact is not None and exact[-1].all())
                    else _hold_corrections(A, Bin, t, u, road_at,
                                           held if exact is None else held & ~exact[-1]))
            if exact is None:
                Phi, G1, G2 = discretize_foh(A, Bin, h_out)
                states = _run_lifted(Phi, G1 - G2, G2, inputs, s0, corrections=corr)
            else:
                states = _exact_road_states(A, Bin, exact, t, s0)
                if np.any(f_ext):
                    Phi, G1, G2 = discretize_foh(A, Bin[:, :, 2:], h_out)
                    states = states + _run_blocked(Phi, G1, G2, f_ext, np.zeros_like(s0))
                if not exact[-1].all():
                    Phi, G1, G2 = discretize_foh(A, Bin, h_out)
                    states = np.where(exact[-1][:, None, None], states,
                                      _run_lifted(Phi, G1 - G2, G2, inputs, s0,
                                                  corrections=corr))
            return states, np.zeros((nb, t.size, 4)), None, None
        return _integrate(A, Bin, t, inputs, udot, s0, nonlinear, ctxs, h_force, exact,
                          road_at, held)

    states, f_nl, z, h_step = run(np.ones(nb, dtype=bool))
    # A unilateral tyre's cancelling force is held linear between force steps: a lifted
    # wheel must see the road held the same way (else it would feel the road's curvature
    # and kinks passing under it). Members where a wheel lifted are run again on the plain
    # hold; where none lifted (next to off) the refined run is consistent and kept.
    lifted = np.zeros(nb, dtype=bool)
    for e in dynamic:
        if e.overrides("tyre_force") and e.overrides("force") and unilateral.any():
            te = e.tyre_force(ctxs[id(e)], t, states[..., :4], states[..., 4:], u, udot)
            lifted |= unilateral & np.any(np.broadcast_to(te, (nb, t.size, 2)) != 0,
                                          axis=(1, 2))
    if lifted.any():
        states, f_nl, z, h_step = run(None if lifted.all() else ~lifted)
    force = f_ext + f_nl
    tyre_extra = None
    for e in dynamic:
        if e.overrides("tyre_force"):
            te = e.tyre_force(ctxs[id(e)], t, states[..., :4], states[..., 4:], u, udot)
            tyre_extra = te if tyre_extra is None else tyre_extra + te
    # one product per term, batched matmul (einsum's loops cost ~8 % of a diagnosis)
    sdot = states @ np.swapaxes(A, 1, 2)
    sdot += u @ np.swapaxes(Bin[:, :, :2], 1, 2)
    sdot += force @ np.swapaxes(Bin[:, :, 2:], 1, 2)
    return EffectResponse(t=t, states=states, u=u, params=params,
                          speed=sp if np.ndim(sp) == 0 else np.asarray(sp)[:, 0].copy(),
                          front_position=xf[0] if nb == 1 else xf, road=road, _sdot=sdot,
                          effects=effects, force=force, longitudinal_acceleration=ax,
                          extra_states=z, tyre_position=np.broadcast_to(xt, (nb, t.size, 2)),
                          force_step=h_step, tyre_force_extra=tyre_extra)


def simulate_many(vehicles, road: Road | None, speeds, effect_sets, *, x0s=None,
                  duration: float | None = None, rate: float = 1000.0,
                  max_step: float | None = None) -> list[EffectResponse]:
    """Simulate several (vehicle, speed, effects, x0) cases in one batched call.

    A finite-difference Jacobian or a set of candidate fits produces cases that
    share the *kinds* of effects but differ in values, vehicle, speed or start:
    stacking them into one batch costs little more than one case.

    Parameters
    ----------
    vehicles : list of single :class:`VehicleParams` (one per case).
    speeds : one speed per case (m/s).
    effect_sets : one sequence of effects per case; every case must list the same
        effect names in the same order (values may differ).
    x0s : one front-tyre start position per case (m), or None for the default.

    Returns
    -------
    One single-vehicle :class:`EffectResponse` per case, in order.
    """
    vehicles = list(vehicles)
    n = len(vehicles)
    sets = [tuple(effects_from_specs(es)) for es in effect_sets]
    speeds = np.broadcast_to(np.asarray(speeds, dtype=float), (n,))
    if len(sets) != n:
        raise ValueError(f"simulate_many: {n} vehicles but {len(sets)} effect sets")
    if n == 0:
        return []
    names = [tuple(e.name for e in es) for es in sets]
    if any(nm != names[0] for nm in names):
        raise ValueError(f"simulate_many: every case needs the same effects in the same order; "
                         f"got {sorted(set(names))}")
    stacked = []
    for j, e0 in enumerate(sets[0]):
        cls = type(e0)
        vals = {k: np.array([float(np.asarray(es[j].values[k])) for es in sets])
                for k in cls.parameters}
        stacked.append(cls(**vals))
    x0 = None if x0s is None else np.broadcast_to(np.asarray(x0s, dtype=float), (n,))
    batch = VehicleParams.stack(vehicles) if n > 1 else vehicles[0]
    r = simulate_effects(batch, road, speeds if n > 1 else float(speeds[0]), stacked,
                         duration=duration, rate=rate,
                         x0=None if x0 is None else (x0 if n > 1 else float(x0[0])),
                         max_step=max_step)
    if not isinstance(r, EffectResponse):
        r = EffectResponse(r.t, r.states, r.u, r.params, r.speed, r.front_position, r.road)
    return [r.single(i) for i in range(n)]


def _profile_duration(profile, ctx, x0, speed, rear_end, default):
    """Time for the (slowest) rear tyre to clear ``rear_end`` under a speed profile, + settle."""
    t_const = float(np.max((rear_end - x0) / speed))
    if np.all(profile.front_position(ctx, np.array([t_const]), x0, speed) >= rear_end - 1e-9):
        return default  # no slower than constant speed: the plain horizon covers the road
    tt = np.linspace(0.0, 20.0 * default, 20_001)
    xf = np.atleast_2d(profile.front_position(ctx, tt, x0, speed))
    passed = np.all(xf >= rear_end, axis=0)
    if not passed.any():
        return default  # the vehicle stops before clearing the road: keep the plain horizon
    return float(tt[np.argmax(passed)]) + TAIL_TIME


def _members_off(e: Effect, nb: int) -> np.ndarray:
    """(nb,) True where every parameter of ``e`` sits at its ``off`` value."""
    v = e.bind(nb)
    return np.all([v[k][:, 0] == spec.off for k, spec in type(e).parameters.items()], axis=0)


def _exact_road_states(A, Bin, exact, t, s0):
    """States driven by the road alone (no effect force), exact for a polynomial road."""
    road, x0, sp, wheelbase, _ = exact
    xf = x0 + sp * t  # (N,) or (B, N) when speed or start vary over the batch
    h = float(t[1] - t[0])
    return _simulate_exact(A, Bin[:, :, :2], road, xf, wheelbase, h, s0)[0]


def _hold_corrections(A, Bin, t, u, road_at, held):
    """Sparse forcing ``(b, k, e)`` (the ``corrections`` of the solver's lifted recursion)
    that turns the road held linear between the samples ``u`` on the grid ``t`` into the
    road held linear on a grid ``M`` times finer
    (:func:`halfcar.sim.solver._oversampled_operators`), for the members in ``held``
    (bool (B,)) and the steps whose hold is off the road by more than
    :data:`ROAD_HOLD_TOL` at the midpoint. Each member's ``M`` makes its worst such
    step's error (falling as ``M^-2`` on a smooth road) that small, at most
    :data:`ROAD_HOLD_MAX_SUB`: a member's run does not depend on the batch it is in.
    None when no step needs it."""
    nb = A.shape[0]
    h = float(t[1] - t[0])
    u = np.broadcast_to(u, (nb,) + u.shape[-2:])
    # The hold's error at a step's midpoint from the second differences at its ends (an
    # eighth of them: exact on a parabola; a kink inside the step shows at both ends):
    # no evaluation of the road.
    d2 = np.zeros(u.shape[:2])
    dd = np.abs(u[:, 2:] - 2.0 * u[:, 1:-1] + u[:, :-2])
    np.maximum(dd[..., 0], dd[..., 1], out=d2[:, 1:-1])  # (a max over an axis of 2: slow)
    err = 0.125 * np.maximum(d2[:, :-1], d2[:, 1:])  # (B, N-1)
    err[~held] = 0.0
    subs = np.minimum(ROAD_HOLD_MAX_SUB,
                      np.ceil(np.sqrt(err.max(axis=1) / ROAD_HOLD_TOL))).astype(int)
    out = []
    for M in np.unique(subs[subs >= 2]):
        members = np.nonzero(subs == M)[0]
        bi, ki = np.nonzero(err[members] > ROAD_HOLD_TOL)
        _, _, _, Gv = _oversampled_operators(A[members], Bin[members, :, :2], h, int(M))
        frac = np.arange(1, M) / M
        steps = np.unique(ki)
        road = road_at((t[steps, None] + frac * h).ravel())[members]
        road = road.reshape(members.size, steps.size, M - 1, 2)
        b = members[bi]
        lin = u[b, ki, None] * (1 - frac)[:, None] + u[b, ki + 1, None] * frac[:, None]
        dv = (road[bi, np.searchsorted(steps, ki)] - lin).reshape(bi.size, -1)
        out.append((b, ki, (Gv[bi] @ dv[..., None])[..., 0]))
    if not out:
        return None
    return tuple(np.concatenate(x) for x in zip(*out, strict=True))


def _integrate(A, Bin, t, inputs, udot, s0, effects, ctxs, h_force, exact=None, road_at=None,
               held=None):
    """Multirate exponential-trapezoid PEC; returns output states, forces, extra states, H.

    The linear part advances on the fine grid (the output grid, refined when
    ``h_force`` is shorter than the output step) exactly as the linear solver
    does; the effect forces are evaluated every ``m`` fine steps (the coarse
    step ``H``, at most ``h_force``) and held linear in between, so the fine
    states between coarse points follow in closed form, vectorised. The steps:
    :func:`_fine_grid`, :func:`_step_operators`, :func:`_pec_coarse` (the only loop over
    time, compiled for the library's force laws), :func:`_check_finite`,
    :func:`_dense_output` and :func:`_output_forces`.
    """
    grid = _fine_grid(t, inputs, udot, h_force, exact, road_at)
    ops = _step_operators(A, Bin, grid, exact, s0, road_at, held)
    sc, fc, zc = _pec_coarse(grid, ops, s0, effects, ctxs)
    _check_finite(sc, grid, effects)
    states, zs = _dense_output(grid, ops, sc, fc, zc)
    forces = _output_forces(effects, ctxs, t, states, zs, grid)
    return states, forces, zs, grid.H


@dataclass
class _Grid:
    """The integrator's time grids: ``tf`` the fine times (output grid refined ``sub``
    times, padded to whole coarse steps of ``m`` fine steps ``h``); ``H = m h``."""

    tf: np.ndarray
    inputs: np.ndarray  # (B, n_coarse m + 1, 6): road u then external forces, on tf
    udot: np.ndarray
    sub: int
    m: int
    h: float
    n_fine: int  # fine points before the padding
    n_coarse: int

    @property
    def H(self) -> float:
        return self.m * self.h

    @property
    def u(self) -> np.ndarray:
        return self.inputs[..., :2]


def _fine_grid(t, inputs, udot, h_force, exact, road_at) -> _Grid:
    """Refine the output grid to the force step when that is shorter, choose the coarse
    step (``m`` fine steps, at most ``h_force``) and pad the inputs to whole coarse steps."""
    nb = inputs.shape[0]
    h_out = float(t[1] - t[0])
    sub = max(1, math.ceil(h_out / h_force - 1e-9))
    m = 1 if sub > 1 else max(1, int(math.floor(h_force / h_out + 1e-9)))
    h = h_out / sub
    if sub > 1:
        # Inputs are linear between output samples (the linear solver's hold): refine them so.
        frac = np.arange(sub) / sub

        def refine(a):
            mid = a[:, :-1, None, :] * (1 - frac)[:, None] + a[:, 1:, None, :] * frac[:, None]
            return np.concatenate([mid.reshape(nb, -1, a.shape[-1]), a[:, -1:]], axis=1)
        inputs, udot = refine(inputs), refine(udot)
        tf = np.concatenate([(t[:-1, None] + frac * h_out).ravel(), t[-1:]])
        if road_at is not None and (exact is None or not exact[-1].all()):
            # Members on the first-order hold see the road sampled at the fine steps, not
            # interpolated from the output grid: a 40 cm bump at 5 m/s spans 16 output
            # steps of 5 ms, where the interpolated parabola is 0.4 % off (visible at 100 Hz).
            inputs = inputs.copy()
            inputs[..., :2] = road_at(tf)
    else:
        tf = t
    n_fine = tf.size
    n_coarse = -(-(n_fine - 1) // m)  # coarse steps
    pad = n_coarse * m + 1 - n_fine
    if pad:  # hold the last input beyond the end; the padded tail is dropped
        inputs = np.concatenate([inputs, np.repeat(inputs[:, -1:], pad, axis=1)], axis=1)
        udot = np.concatenate([udot, np.repeat(udot[:, -1:], pad, axis=1)], axis=1)
        tf = np.concatenate([tf, tf[-1] + h * np.arange(1, pad + 1)])
    return _Grid(tf, inputs, udot, sub, m, h, n_fine, n_coarse)


@dataclass
class _Operators:
    """Step matrices (transposed, row-vector convention) of one grid.

    ``wp[:, K, j]`` the state at fine point ``K m + j`` driven by the road alone from zero
    at ``K m``; ``powT[j]`` ``(Phi^j)^T``; ``Wa[j], Wb[j]`` the weights of the coarse
    step's start and end forces at fine fraction ``j``; ``G1fT`` the exponential-Euler
    predictor's force weight over ``H``.
    """

    wp: np.ndarray
    powT: list
    Wa: list
    Wb: list
    G1fT: np.ndarray

    @property
    def PhiHT(self) -> np.ndarray:
        return self.powT[-1]


def _step_operators(A, Bin, grid: _Grid, exact, s0, road_at=None, held=None) -> _Operators:
    """The fine step's exact discretisation, the road's forcing of every fine step, and the
    force weights at each fine fraction of a coarse step."""
    nb = A.shape[0]
    m, h, H, n_coarse, inputs = grid.m, grid.h, grid.H, grid.n_coarse, grid.inputs
    Phi, G1, G2 = discretize_foh(A, Bin, h)
    PhiT = np.swapaxes(Phi, 1, 2)
    if exact is None:
        w = _forcing(G1, G2, inputs)
    else:
        # The road's part of each fine step's forcing, read off the exact road-driven
        # trajectory (w[k] = s[k+1] - Phi s[k]); the external forces' part is held linear.
        s_road = _exact_road_states(A, Bin, exact, grid.tf, np.zeros_like(s0))
        w = s_road[:, 1:] - s_road[:, :-1] @ PhiT
        w += _forcing(G1[:, :, 2:], G2[:, :, 2:], inputs[..., 2:])
        if not exact[-1].all():
            w = np.where(exact[-1][:, None, None], w, _forcing(G1, G2, inputs))
    if held is not None and road_at is not None:
        # the road held on a finer sub-grid where the plain hold is off the road
        corr = _hold_corrections(A, Bin, grid.tf, grid.u, road_at,
                                 held if exact is None else held & ~exact[-1])
        if corr is not None:
            np.add.at(w, corr[:2], corr[2])
    w = w.reshape(nb, n_coarse, m, N_STATE)
    wp = np.zeros((nb, n_coarse, m + 1, N_STATE))
    powT = [np.broadcast_to(np.eye(N_STATE), (nb, N_STATE, N_STATE))]
    for j in range(1, m + 1):
        wp[:, :, j] = wp[:, :, j - 1] @ PhiT + w[:, :, j - 1]
        powT.append(powT[-1] @ PhiT)
    # Force weights at each fine fraction T = j h of a coarse step: G1(T) f_K + T/H G2(T) df.
    Wa, Wb = [None], [None]
    for j in range(1, m + 1):
        if j == 1:  # the fine step's own exponential, already computed
            g1, g2 = G1[:, :, 2:], G2[:, :, 2:]
        else:
            _, g1, g2 = discretize_foh(A, Bin[:, :, 2:], j * h)
        r = j * h / H
        Wa.append(np.swapaxes(g1 - r * g2, 1, 2))
        Wb.append(np.swapaxes(r * g2, 1, 2))
    return _Operators(wp, powT, Wa, Wb, Wa[m] + Wb[m])


def _pec_coarse(grid: _Grid, ops: _Operators, s0, effects, ctxs):
    """The coarse steps: predict with exponential Euler, correct with the exponential
    trapezoid, keep the predicted force for the next step (PEC: one force evaluation a
    step). Returns coarse states, generalised forces and effect states (or None).

    The library's force laws run in the compiled loop (:func:`halfcar.sim.compiled.pec_loop`);
    other effects in the numpy loops, which are the reference."""
    nb = s0.shape[0]
    m, H, n_coarse = grid.m, grid.H, grid.n_coarse
    u, udot, tf = grid.u, grid.udot, grid.tf
    PhiHT, G1fT, WaH, WbH = ops.PhiHT, ops.G1fT, ops.Wa[m], ops.Wb[m]
    wc = ops.wp[:, :, m]
    with_states = [e for e in effects if e.n_states]
    nz = sum(e.n_states for e in with_states)
    pairs = [(e, ctxs[id(e)]) for e in effects]
    s = s0[:, None, :].copy()
    z = (np.concatenate([e.initial_state(ctxs[id(e)]) for e in with_states], axis=1)[:, None]
         if nz else np.zeros((nb, 1, 0)))
    _check_hooks(pairs, tf[:1], s, u[:, :1], udot[:, :1], z, nb)
    laws = None if nz else compiled.force_laws(pairs, nb)
    if laws is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            sc, fc = compiled.pec_loop(s0, PhiHT, G1fT, WaH, WbH, wc, u[:, ::m], laws)
        return sc, fc, None

    zero_f = np.zeros((nb, 1, 4))
    no_zdot = np.zeros((nb, 1, 0))
    # Effects acting only in the suspension: their force pairs are summed and mapped to
    # generalised forces once per step, from one product giving compression and its rate.
    susp = [(e, ctxs[id(e)]) for e in effects
            if e.overrides("suspension_force") and not e.n_states]
    rest = [(e, c) for e, c in pairs if not any(e is x for x, _ in susp)]
    if susp:
        smap = susp[0][1].suspension_map  # (B, 4, 2)
        gen = susp[0][1].shared["suspension_gen"]  # (B, 2, 4)
        both = np.zeros((nb, N_STATE, 4))  # s @ both = [compression, compression rate]
        both[:, :4, :2] = smap
        both[:, 4:, 2:] = smap

    def evaluate(i, s, z):
        # The hot path: called once per coarse step, so no allocation it can avoid.
        q, qd = s[..., :4], s[..., 4:]
        uk, udk, tk = u[:, i:i + 1], udot[:, i:i + 1], tf[i:i + 1]
        f = zero_f
        if not nz:
            if susp:
                dv = s @ both
                d, v = dv[..., :2], dv[..., 2:]
                F = None
                for e, ctx in susp:
                    Fe = e.suspension_force(ctx, d, v)
                    F = Fe if F is None else F + Fe
                f = F @ gen
            for e, ctx in rest:
                fe = e.force(ctx, tk, q, qd, uk, udk, None)
                if fe is not None:
                    f = f + fe
            return f, no_zdot
        zdot = np.zeros((nb, 1, nz))
        j = 0
        for e, ctx in pairs:
            ze = None if not e.n_states else z[..., j:j + e.n_states]
            fe = e.force(ctx, tk, q, qd, uk, udk, ze)
            if fe is not None:
                f = f + fe
            if e.n_states:
                zdot[..., j:j + e.n_states] = e.state_derivative(ctx, tk, q, qd, uk, udk, ze)
                j += e.n_states
        return f, zdot

    with np.errstate(over="ignore", invalid="ignore"):  # divergence is reported after
        if not nz and susp and not rest:
            # only suspension forces: the loop carries the force pair, not its generalised
            # force, and one product per step gives the predictor's compression and rate
            sc, fc = _pec_loop_suspension(s, PhiHT, G1fT, WaH, WbH, wc, n_coarse, m, both,
                                          gen, susp, u, udot, tf)
            return sc, fc, None
        f, zd = evaluate(0, s, z)
        if not nz:
            sc, fc = _pec_loop(s, f, PhiHT, G1fT, WaH, WbH, wc, n_coarse, m, evaluate, z)
            return sc, fc, None
        GaT = np.concatenate([G1fT, WaH], axis=2)  # one product gives both f-terms
        s_list, f_list, z_list = [s], [f], [z]
        for k in range(n_coarse):
            base = s @ PhiHT + wc[:, k:k + 1]
            fg = f @ GaT
            f_pred, zd_pred = evaluate((k + 1) * m, base + fg[..., :N_STATE], z + H * zd)
            z = z + 0.5 * H * (zd + zd_pred)
            zd = zd_pred
            z_list.append(z)
            s = base + fg[..., N_STATE:] + f_pred @ WbH
            f = f_pred
            s_list.append(s)
            f_list.append(f)
    return (np.concatenate(s_list, axis=1), np.concatenate(f_list, axis=1),
            np.concatenate(z_list, axis=1))


def _check_finite(sc, grid: _Grid, effects) -> None:
    """Raise ``FloatingPointError`` naming the time and the effects where the coarse states
    stop being finite (a force too stiff for the force step)."""
    bad = ~np.all(np.isfinite(sc), axis=(0, 2))
    if bad.any():
        k = int(np.argmax(bad))
        raise FloatingPointError(
            f"simulate_effects: the integration diverged at t = {grid.tf[k * grid.m]:.3f} s "
            f"(non-finite state) with effects {[e.name for e in effects]}; an effect force is "
            f"too stiff for the {1e3 * grid.H:.2f} ms force step: pass a smaller max_step, or "
            "give the effect a max_step() method")


def _dense_output(grid: _Grid, ops: _Operators, sc, fc, zc):
    """Fine states between the coarse points in closed form (forces held linear), cut to
    the output grid; effect states interpolated linearly. Returns ``(states, zs)``."""
    nb, m, n_coarse = sc.shape[0], grid.m, grid.n_coarse
    fine = np.empty((nb, n_coarse * m + 1, N_STATE))
    fine[:, 0:-1:m] = sc[:, :-1]
    fine[:, -1] = sc[:, -1]
    for j in range(1, m):
        fine[:, j::m] = (sc[:, :-1] @ ops.powT[j] + ops.wp[:, :, j] + fc[:, :-1] @ ops.Wa[j]
                         + fc[:, 1:] @ ops.Wb[j])
    states = fine[:, :grid.n_fine:grid.sub]
    if zc is None:
        return states, None
    nz = zc.shape[2]
    zfine = np.empty((nb, n_coarse * m + 1, nz))
    for j in range(m):
        zfine[:, j:n_coarse * m:m] = zc[:, :-1] + (j / m) * (zc[:, 1:] - zc[:, :-1])
    zfine[:, -1] = zc[:, -1]
    return states, zfine[:, :grid.n_fine:grid.sub]


def _output_forces(effects, ctxs, t, states, zs, grid: _Grid):
    """The effects' generalised forces on the output grid, vectorised over time (for the
    accelerations)."""
    nb = states.shape[0]
    forces = np.zeros((nb, t.size, 4))
    uo = grid.u[:, :grid.n_fine:grid.sub]
    udo = grid.udot[:, :grid.n_fine:grid.sub]
    j = 0
    for e in effects:
        ze = None if not e.n_states else zs[..., j:j + e.n_states]
        j += e.n_states
        fe = e.force(ctxs[id(e)], t, states[..., :4], states[..., 4:], uo, udo, ze)
        if fe is not None:
            forces = forces + fe
    return forces


def _pec_loop(s, f, PhiHT, G1fT, WaH, WbH, wc, n_coarse, m, evaluate, z):
    """The PEC steps without effect states: one product per step gives both the
    predictor and the corrector's known part; states and forces go straight into one
    preallocated buffer (no per-step lists). Returns coarse states and forces."""
    nb = s.shape[0]
    M = np.concatenate([np.concatenate([PhiHT, PhiHT], axis=2),
                        np.concatenate([G1fT, WaH], axis=2)], axis=1)  # (B, 12, 16)
    wc2 = np.concatenate([wc, wc], axis=2)
    SF = np.empty((nb, n_coarse + 1, N_STATE + 4))
    SF[:, :1, :N_STATE] = s
    SF[:, :1, N_STATE:] = f
    for k in range(n_coarse):
        r = SF[:, k:k + 1] @ M
        r += wc2[:, k:k + 1]
        f_pred = evaluate((k + 1) * m, r[..., :N_STATE], z)[0]
        nxt = SF[:, k + 1:k + 2]
        nxt[..., :N_STATE] = f_pred @ WbH
        nxt[..., :N_STATE] += r[..., N_STATE:]
        nxt[..., N_STATE:] = f_pred
    return SF[..., :N_STATE], SF[..., N_STATE:]


def _pec_loop_suspension(s, PhiHT, G1fT, WaH, WbH, wc, n_coarse, m, both, gen, susp, u, udot,
                         tf):
    """:func:`_pec_loop` for effects acting only through suspension force pairs ``F``
    (generalised force ``F @ gen``): the step's matrices are folded with ``gen`` (and the
    predictor's with the compression map ``both``), so each step is two small products
    and the effects' force laws. Returns coarse states and generalised forces."""
    nb = s.shape[0]
    n = N_STATE
    pred_dv = PhiHT @ both  # (B, 8, 4): predictor's [compression, rate] from the state
    M = np.concatenate([
        np.concatenate([PhiHT, PhiHT, pred_dv], axis=2),
        np.concatenate([gen @ G1fT, gen @ WaH, gen @ G1fT @ both], axis=2)],
        axis=1)  # (B, 10, 20)
    wc3 = np.concatenate([wc, wc, wc @ both], axis=2)
    GW = gen @ WbH  # (B, 2, 8)
    SF = np.empty((nb, n_coarse + 1, n + 2))
    SF[:, :1, :n] = s
    dv0 = s @ both
    F = None
    for e, ctx in susp:
        Fe = e.suspension_force(ctx, dv0[..., :2], dv0[..., 2:])
        F = Fe if F is None else F + Fe
    SF[:, :1, n:] = F
    for k in range(n_coarse):
        r = SF[:, k:k + 1] @ M
        r += wc3[:, k:k + 1]
        d, v = r[..., 2 * n:2 * n + 2], r[..., 2 * n + 2:]
        F = None
        for e, ctx in susp:
            Fe = e.suspension_force(ctx, d, v)
            F = Fe if F is None else F + Fe
        nxt = SF[:, k + 1:k + 2]
        nxt[..., :n] = F @ GW
        nxt[..., :n] += r[..., n:2 * n]
        nxt[..., n:] = F
    return SF[..., :n], SF[..., n:] @ gen


def _fits(shape, target) -> bool:
    try:
        return np.broadcast_shapes(shape, target) == target
    except ValueError:
        return False


def _check_hooks(pairs, t, s, u, udot, z, nb):
    """Call every hook once at the start and name the effect whose output is malformed."""
    q, qd = s[..., :4], s[..., 4:]
    j = 0
    for e, ctx in pairs:
        ze = None
        if e.n_states:
            ze = z[..., j:j + e.n_states]
            zd = np.asarray(e.state_derivative(ctx, t, q, qd, u, udot, ze))
            # exactly three axes: a (B, N) array would broadcast over the states silently
            if zd.ndim != 3 or not _fits(zd.shape, (nb, 1, e.n_states)):
                raise ValueError(f"effect {e.name!r}: state_derivative must return shape "
                                 f"(B, N, {e.n_states}) = ({nb}, 1, {e.n_states}); got {zd.shape}")
            j += e.n_states
        fe = e.force(ctx, t, q, qd, u, udot, ze)
        if fe is None:
            continue
        fe = np.asarray(fe)
        if not _fits(fe.shape, (nb, 1, 4)):
            raise ValueError(f"effect {e.name!r}: force must return generalised forces of shape "
                             f"(B, N, 4) = ({nb}, 1, 4) on [x1, x2, x3, phi]; got {fe.shape}")
        if not np.all(np.isfinite(fe)):
            raise ValueError(f"effect {e.name!r}: force returned NaN or inf at the start state")


def observe(response: Response, t, effects=None, mount: ImuMount | None = None) -> dict:
    """What the sensor sees at times ``t`` (s, on the response's clock).

    Parameters
    ----------
    response : from :func:`simulate_effects` or :func:`halfcar.sim.solver.simulate`.
    t : (N,) sample times; times before the start see the initial state (the vehicle
        at rest before the drive), times past the end are refused.
    effects : measurement-side effects (``sensor_offset``, ``sensor_tilt``,
        or any effect overriding ``mount``/``observe``); by default those the
        response was simulated with. Effects without a measurement side are ignored.
    mount : the IMU mount before the effects (default: level, at the CoG).

    Returns
    -------
    dict of arrays, ``(N,)`` (``(N, 3)`` for ``accel``/``gyro``) for a single
    response, with a leading batch axis otherwise: ``pitch`` (rad, paper
    sign, body), ``pitch_rate``, ``heave_acceleration`` (at the CoG),
    ``vertical_acceleration`` (m/s^2, world vertical at the sensor, gravity
    excluded), ``accel`` and ``gyro`` in the IMU frame, ``sensor_pitch`` (the
    IMU frame's pitch, paper sign: body pitch minus mount pitch) and
    ``longitudinal_acceleration`` (m/s^2).
    """
    mount = mount or ImuMount()
    if effects is None:
        effects = getattr(response, "effects", ())
    effects = effects_from_specs(effects)
    meas = [e for e in effects if e.overrides("mount") or e.overrides("observe")]
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"observe: t must be 1-D; got shape {t.shape}")
    # Before the start the vehicle rests at its initial state (the fit samples there);
    # after the end nothing is known.
    step = (response.t[1] - response.t[0]) if response.t.size > 1 else 0.0
    if t.size and t.max() > response.t[-1] + step:
        raise ValueError(f"observe: sample times up to {t.max():.3f} s run past the simulated "
                         f"{response.t[-1]:.3f} s; simulate a longer drive (duration=...)")
    nb = response.batch
    for e in meas:
        if e.batch_size not in (None, nb):
            raise ValueError(f"effect {e.name!r} has a batch of {e.batch_size} parameter sets "
                             f"but the response a batch of {nb}")
    ax = getattr(response, "longitudinal_acceleration", None)
    ax = np.zeros((nb, response.t.size)) if ax is None else np.broadcast_to(ax, (nb,
                                                                               response.t.size))
    series = {"pitch": response.pitch, "pitch_rate": response.pitch_rate,
              "pitch_acceleration": response.pitch_acceleration,
              "heave_acceleration": response.heave_acceleration,
              "longitudinal_acceleration": ax}
    out = {k: [] for k in ("pitch", "pitch_rate", "heave_acceleration", "vertical_acceleration",
                           "accel", "gyro", "sensor_pitch", "longitudinal_acceleration")}
    # On the response's own grid (a prefix of it: the fit observes the fine grid before its
    # low-pass) interpolation returns the samples themselves, bit for bit: read them.
    on_grid = t.size <= response.t.size and np.array_equal(t, response.t[:t.size])
    for b in range(nb):
        kin = {k: (np.array(v[b][:t.size], dtype=float) if on_grid
                   else np.interp(t, response.t, v[b])) for k, v in series.items()}
        m = mount
        for e in meas:
            m = e.mount(m, b)
        accel, gyro, _, vertical = specific_force(kin, m, orientation=False)
        for k in ("pitch", "pitch_rate", "heave_acceleration", "longitudinal_acceleration"):
            out[k].append(kin[k])
        out["vertical_acceleration"].append(vertical)
        out["accel"].append(accel)
        out["gyro"].append(gyro)
        out["sensor_pitch"].append(kin["pitch"] - m.rpy[1])
    obs = {k: (v[0] if nb == 1 else np.stack(v)) for k, v in out.items()}
    if meas:
        p = {k: v[:, None] for k, v in response.params.arrays(nb).items()}
        for e in meas:
            obs = e.observe(obs, Context(p=p, v=e.bind(nb), batch=nb,
                                         speed=_speed_column(response.speed, nb)))
    return obs


def _speed_column(speed, nb):
    if speed is None:
        return 0.0
    return float(speed) if np.ndim(speed) == 0 else np.asarray(speed, float).reshape(nb, 1)


__all__ = ["EffectResponse", "observe", "reference_position", "simulate_effects",
           "simulate_many"]

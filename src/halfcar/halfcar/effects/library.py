"""The built-in effects: forces, road filtering, speed profile and sensor terms.

Each class docstring states the physics; ``docs/effects.md`` collects them.
Sign conventions are the model's: ``q = [x1, x2, x3, phi]`` (m, m, m, rad),
``+`` up and ``+`` nose-up; suspension compression ``delta`` is
``x_axle - x_body_at_axle`` (+ compressed), tyre compression is ``u - x_axle``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from halfcar.effects.base import (
    Context,
    Effect,
    EffectParameter,
    suspension_compression,
    suspension_forces,
    tyre_compression,
    tyre_forces,
)
from halfcar.effects.registry import register_effect
from halfcar.roads.profiles import ParabolicBump, Sine, Step


@register_effect
class TireDamping(Effect):
    """Tyre damping: a dashpot ``c_t`` in parallel with each tyre spring.

    The tyre force becomes ``k_t (u - x) + c_t (u' - x')``; ``c_t`` adds to the
    axle's diagonal of the damping matrix and feeds the road's rate ``u'`` in.
    It mostly damps the wheel-hop modes (about 15-17 Hz for the Table 3 SUV)
    and barely touches the body modes. Linear, so it is integrated exactly.
    The coefficients are per axle (both tyres together).
    """

    name = "tire_damping"
    external_force_from_road = True  # c_t u': nothing before the bump
    parameters = {
        "c_front": EffectParameter(500.0, 0.0, 10_000.0, "N s/m",
                                   "front tyre damping coefficient (axle)"),
        "c_rear": EffectParameter(500.0, 0.0, 10_000.0, "N s/m",
                                  "rear tyre damping coefficient (axle)"),
    }

    def linear_terms(self, ctx: Context):
        dC = np.zeros((ctx.batch, 4, 4))
        dC[:, 0, 0] = ctx.v["c_front"][:, 0]
        dC[:, 1, 1] = ctx.v["c_rear"][:, 0]
        return dC, None

    def external_force(self, ctx: Context, t, u, udot):
        return tyre_forces(ctx.pair("c_front", "c_rear") * udot)

    def tyre_force(self, ctx: Context, t, q, qdot, u, udot):
        return ctx.pair("c_front", "c_rear") * tyre_compression(qdot, udot)


@register_effect
class DamperAsymmetry(Effect):
    """Dampers stiffer in rebound than in compression (or the reverse).

    With compression rate ``v`` (+ compressing) and the model's coefficient
    ``b`` (``bf`` or ``br``), the damper force is ``b (1 - a) v`` in
    compression (``v > 0``) and ``b (1 + a) v`` in rebound (``v < 0``), i.e.
    ``b v - a b |v|``. ``a > 0`` makes rebound stiffer (the usual set-up): the
    rebound/compression ratio is ``(1 + a) / (1 - a)`` (3 at ``a = 0.5``). The
    mean of the two coefficients stays ``b``, so ``a`` does not trade off
    against ``b`` in a fit. One ``a`` for both axles.
    """

    name = "damper_asymmetry"
    parameters = {
        "asymmetry": EffectParameter(0.3, -0.8, 0.8, "1",
                                     "a: rebound coefficient b(1+a), compression b(1-a)"),
    }

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        return suspension_forces(ctx, self.suspension_force(ctx, None,
                                                            suspension_compression(ctx, qdot)))

    def suspension_force(self, ctx: Context, d, v):
        ab = ctx.cache.get("ab")
        if ab is None:
            ab = ctx.cache["ab"] = -ctx.v["asymmetry"][..., None] * ctx.pair("bf", "br", "p")
        return ab * np.abs(v)


@register_effect
class CoulombFriction(Effect):
    """Dry friction in the suspension (seals, bushings, leaf springs).

    A force ``F_c tanh(v / v_eps)`` opposing the suspension's compression rate
    ``v`` front and rear, added to the viscous damper. ``tanh`` regularises the
    sign function over ``v_eps``; below it the friction acts like a stiff
    damper ``F_c / v_eps``. Energy dissipated per unit time is
    ``F_c v tanh(v / v_eps)`` (about ``F_c |v|``).
    """

    name = "coulomb_friction"
    parameters = {
        "force_front": EffectParameter(100.0, 0.0, 2000.0, "N", "front friction force F_c"),
        "force_rear": EffectParameter(100.0, 0.0, 2000.0, "N", "rear friction force F_c"),
        "v_eps": EffectParameter(0.02, 0.002, 0.5, "m/s", "tanh regularisation velocity",
                                 off=0.02, fit=False),
    }

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        return suspension_forces(ctx, self.suspension_force(ctx, None,
                                                            suspension_compression(ctx, qdot)))

    def suspension_force(self, ctx: Context, d, v):
        c = ctx.cache.get("friction")
        if c is None:
            c = ctx.cache["friction"] = (ctx.pair("force_front", "force_rear"),
                                         1.0 / ctx.v["v_eps"][..., None])
        return c[0] * np.tanh(v * c[1])

    def max_step(self, ctx: Context) -> float:
        # Explicitly integrated slope F_c / v_eps on the axle mass: keep h well inside it.
        slope = np.maximum(ctx.v["force_front"] / ctx.p["m1"], ctx.v["force_rear"] / ctx.p["m2"])
        slope = float(np.max(slope / ctx.v["v_eps"]))
        return 0.5 / slope if slope > 0 else float("inf")


@register_effect
class ProgressiveSpring(Effect):
    """Progressive suspension springs and a bump stop.

    The spring force about static gains a cubic term ``k3 delta^3`` (front and
    rear), stiffening in both bump and rebound, and a bump stop of stiffness
    ``k_bs`` engages when the compression beyond static exceeds ``gap``:
    ``k_bs max(0, delta - gap)`` (compression only; both axles). The bump stop is
    off by default and not fitted unless asked for (``progressive_spring.bumpstop_k``):
    a drive pins it only if the suspension reaches the stop.
    """

    name = "progressive_spring"
    parameters = {
        "k3_front": EffectParameter(2e7, 0.0, 1e9, "N/m^3", "front cubic stiffness"),
        "k3_rear": EffectParameter(2e7, 0.0, 1e9, "N/m^3", "rear cubic stiffness"),
        "bumpstop_k": EffectParameter(0.0, 0.0, 5e6, "N/m", "bump stop stiffness",
                                      fit=False),
        "bumpstop_gap": EffectParameter(0.02, 0.0, 0.3, "m",
                                        "compression beyond static at which the bump stop "
                                        "engages", off=0.02, fit=False),
    }

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        return suspension_forces(ctx, self.suspension_force(ctx, suspension_compression(ctx, q),
                                                            None))

    def suspension_force(self, ctx: Context, d, v):
        c = ctx.cache.get("bumpstop")
        if c is None:
            kbs = ctx.v["bumpstop_k"][..., None]
            c = ctx.cache["bumpstop"] = (bool(np.any(kbs)), kbs, ctx.v["bumpstop_gap"][..., None],
                                         ctx.pair("k3_front", "k3_rear"))
        on, kbs, gap, k3 = c
        F = k3 * (d * d * d)
        if on:
            F = F + kbs * np.maximum(0.0, d - gap)
        return F

    #: Suspension compression (m) at which the cubic term's local stiffness sets the step.
    REFERENCE_TRAVEL = 0.05

    def max_step(self, ctx: Context) -> float:
        # The extra stiffness is integrated explicitly: keep ~0.1 rad of its frequency per step.
        k3 = np.maximum(ctx.v["k3_front"], ctx.v["k3_rear"])
        k = 3 * k3 * self.REFERENCE_TRAVEL**2 + ctx.v["bumpstop_k"]
        w2 = float(np.max(k / np.minimum(ctx.p["m1"], ctx.p["m2"])))
        return 0.1 / np.sqrt(w2) if w2 > 0 else float("inf")


def _antiderivative(road):
    """``P(x) = int_{-inf}^x h`` for the roads with a closed form, else None."""
    if isinstance(road, ParabolicBump):
        H, w, s = road.height_m, road.width, road.start

        def P(x):
            c = np.clip((x - s) / w, 0.0, 1.0)
            return 4.0 * H * w * (c**2 / 2 - c**3 / 3)
        return P
    if isinstance(road, Step):
        return lambda x: road.height_m * np.maximum(0.0, x - road.at)
    if isinstance(road, Sine):
        k = 2 * np.pi / road.wavelength

        def P(x):
            d = np.maximum(0.0, x - road.start)
            return road.amplitude / k * (1.0 - np.cos(k * d))
        return P
    return None


def patch_average(road, x: np.ndarray, length: float, step: float | None = None) -> np.ndarray:
    """Mean of the road profile over ``[x - length/2, x + length/2]``.

    Exact (from the profile's antiderivative) for the bump, step and sine.
    Other roads: the profile is sampled once on a uniform grid of ``step``
    (default ``min(length / 64, 5 mm)``) over the span of ``x``, integrated
    cumulatively (trapezoid) and differenced -- one road evaluation per grid
    point however many positions are asked for.
    """
    x = np.asarray(x, dtype=float)
    if length <= 0:
        return road(x)
    P = _antiderivative(road)
    if P is not None:
        return (P(x + length / 2) - P(x - length / 2)) / length
    step = min(length / 64, 0.005) if step is None else float(step)
    lo, hi = float(np.min(x)) - length / 2, float(np.max(x)) + length / 2
    grid = np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / step)) + 1))
    h = road(grid)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (h[1:] + h[:-1]) * np.diff(grid))])
    return (np.interp(x + length / 2, grid, cum) - np.interp(x - length / 2, grid, cum)) / length


@register_effect
class TireEnveloping(Effect):
    """A finite contact patch: the tyre sees the road averaged over its footprint.

    A tyre with a contact patch of length ``l`` does not follow a bump
    shorter than a few ``l``; to first order it responds to the mean of the
    profile over the patch, ``u_eff(x) = (1/l) int_{x-l/2}^{x+l/2} h(s) ds``.
    For the paper's parabolic bump the effective input is lower, longer and
    smooth at the edges (computed in closed form; a cumulative numerical
    integral of the profile for other roads).
    """

    name = "tire_enveloping"
    parameters = {
        "patch_length": EffectParameter(0.15, 0.0, 0.6, "m", "contact patch length l"),
    }

    def road_height(self, ctx: Context, road, x):
        lengths = ctx.v["patch_length"][:, 0]
        out = np.empty(np.broadcast_shapes(x.shape, (ctx.batch, 1, 1)))
        xb = np.broadcast_to(x, out.shape)
        for lval in np.unique(lengths):
            rows = lengths == lval
            out[rows] = patch_average(road, xb[rows], float(lval))
        return out


@register_effect
class WheelLiftoff(Effect):
    """Unilateral tyre contact: the tyre pushes but never pulls.

    The tyre carries a static preload ``P`` (the axle's share of the weight,
    from statics: ``P_f = (m3 lr / L + m1) g``). Its total force is
    ``max(0, P / c + k_t (u - x)) - P / c`` about static, so it drops to zero
    when the wheel leaves the road instead of pulling it back down.
    ``c`` (``unload_factor``) scales the preload to ``P / c``: ``1`` is the
    statics, ``> 1`` a lighter preload (lifts off sooner), ``0`` never lifts
    off (the linear tyre).
    """

    name = "wheel_liftoff"
    parameters = {
        "unload_factor": EffectParameter(1.0, 0.0, 5.0, "1",
                                         "c: the tyre preload is P/c (0 = never lifts off)"),
    }

    def force(self, ctx: Context, t, q, qdot, u, udot, z=None):
        return tyre_forces(self.tyre_force(ctx, t, q, qdot, u, udot))

    def tyre_force(self, ctx: Context, t, q, qdot, u, udot):
        # Total tyre force minus the linear one: nonzero only while the tyre is unloaded.
        c = ctx.cache.get("liftoff")
        if c is None:
            f = ctx.v["unload_factor"][..., None]  # (B, 1, 1)
            safe = np.where(f > 0, f, 1.0)
            c = ctx.cache["liftoff"] = (-ctx.pair("kft", "krt", "p"),
                                        np.where(f > 0, ctx.static_tyre_load / safe, np.inf))
        # max(0, -(kt (u - x) + P)) = max(0, -kt (u - x) - P)
        F = c[0] * tyre_compression(q, u)
        F -= c[1]
        return np.maximum(F, 0.0, out=F)

    def max_step(self, ctx: Context) -> float:
        if not np.any(ctx.v["unload_factor"]):
            return float("inf")
        w = float(np.max(np.sqrt(np.maximum(ctx.p["kft"] / ctx.p["m1"],
                                            ctx.p["krt"] / ctx.p["m2"]))))
        return 0.2 / w


@register_effect
class SensorOffset(Effect):
    """The IMU sits away from the CoG (measurement only).

    At a lever arm ``(x, z)`` from the CoG (x forward, z up) a rigid body's
    point sees, besides the CoG's acceleration, the tangential term
    ``alpha x r`` and the centripetal term ``omega x (omega x r)``: vertically
    ``x3'' + x phi''`` to first order (plus ``-z phi'^2``), and along x
    ``-z phi'' - x phi'^2``. Added to the mount's own position.
    """

    name = "sensor_offset"
    measurement_only = True
    parameters = {
        "x": EffectParameter(0.5, -3.0, 3.0, "m", "IMU ahead of the CoG"),
        "z": EffectParameter(0.0, -1.5, 1.5, "m", "IMU above the CoG"),
    }

    def mount(self, mount, i: int = 0):
        x = float(np.ravel(self.values["x"])[min(i, np.size(self.values["x"]) - 1)])
        z = float(np.ravel(self.values["z"])[min(i, np.size(self.values["z"]) - 1)])
        p = mount.position
        return dataclasses.replace(mount, position=(p[0] + x, p[1], p[2] + z))


@register_effect
class SensorTilt(Effect):
    """The IMU is mounted pitched relative to the body (measurement only).

    A mount pitched by ``theta`` (REP-103 sense: rotation about +y, positive
    tips the IMU's x axis down) rotates the specific force into the IMU's
    frame: at rest it reads ``(-g sin theta, 0, g cos theta)``, so gravity
    leaks into x and the z axis loses ``g (1 - cos theta)``. The body's pitch
    as seen by the IMU (``sensor_pitch``, paper sign) is ``phi - theta``.
    Added to the mount's own pitch.
    """

    name = "sensor_tilt"
    measurement_only = True
    parameters = {
        "pitch": EffectParameter(0.05, -0.5, 0.5, "rad",
                                 "IMU mount pitch about +y (REP-103; + tips x down)"),
    }

    def mount(self, mount, i: int = 0):
        th = float(np.ravel(self.values["pitch"])[min(i, np.size(self.values["pitch"]) - 1)])
        r = mount.rpy
        return dataclasses.replace(mount, rpy=(r[0], r[1] + th, r[2]))


@register_effect
class BrakingPitch(Effect):
    """Braking through the bump: the speed falls and the body pitches forward.

    ``speed`` (the drive's speed, as a scenario states it) is the speed when the front
    tyre meets the road's reference, the start of the bump (what a GPS reports there).
    From ``onset`` (s after the start of the simulated drive) the vehicle decelerates at
    ``a`` until it stops, so it started faster: with ``d`` the distance from the start to
    the bump, braked over the last ``d - v0 onset`` of it,
    ``v0^2 + 2 a onset v0 = v^2 + 2 a d`` (``v0 = v`` when braking starts at or after
    the bump). Then ``v(t) = v0 - a (t - onset)``, the front tyre's position integrates
    ``v`` and the rear follows a wheelbase behind. The brake forces act at the ground,
    ``h`` below the CoG, and pitch the body nose-down with the moment ``m3 a h`` (load
    transfer ``m3 a h / L`` from rear to front axle; anti-dive geometry ignored). The IMU
    sees ``-a`` along its x axis. Braking under way at the first sample (``onset = 0``)
    has been going on: the drive starts from the pitched static equilibrium.
    Statically, with front/rear suspension-and-tyre stiffnesses in series
    ``kf, kr`` and wheelbase ``L``, the body pitches by
    ``-m3 a h (kf + kr) / (kf kr L^2)``.
    """

    name = "braking_pitch"
    starts_in_equilibrium = True  # braking from the start: the body has already pitched
    parameters = {
        "decel": EffectParameter(0.2, 0.0, 8.0, "m/s^2", "deceleration a"),
        "h_cg": EffectParameter(0.6, 0.0, 1.5, "m", "CoG height above the ground h"),
        "onset": EffectParameter(0.0, 0.0, 100.0, "s", "time braking starts", fit=False),
    }

    def start_speed(self, ctx: Context, x0, speed):
        """Speed at the start of the drive (m/s, ``(B, 1)``) from ``speed`` at the bump."""
        a, t0 = ctx.v["decel"], ctx.v["onset"]  # (B, 1)
        d = ctx.ref - np.asarray(x0, float)  # from the start to the bump (m)
        vb = np.asarray(speed, float)
        braked_before = (a > 0) & (d > 0) & (vb * t0 < d)
        root = -a * t0 + np.sqrt(np.maximum((a * t0) ** 2 + vb * vb + 2.0 * a * d, 0.0))
        return np.where(braked_before, root, vb + 0.0 * a)

    def travel_before(self, ctx: Context, t_ref: float, speed):
        """Distance (m) the front tyre covers before meeting the bump at ``t_ref`` s with
        ``speed`` there: braked for ``Tb = max(t_ref - onset, 0)`` s, it started at
        ``v0 = speed + a Tb`` and covered ``v0 t_ref - a Tb^2 / 2``."""
        a, t0 = ctx.v["decel"], ctx.v["onset"]
        tb = np.clip(t_ref - t0, 0.0, None)
        v0 = speed + a * tb
        return v0 * t_ref - 0.5 * a * tb**2

    def _phase(self, ctx: Context, t, x0, speed):
        a, t0 = ctx.v["decel"], ctx.v["onset"]  # (B, 1)
        v0 = self.start_speed(ctx, x0, speed)
        with np.errstate(divide="ignore"):
            t_stop = np.where(a > 0, t0 + v0 / np.where(a > 0, a, 1.0), np.inf)
        moving = np.minimum(t[None, :], t_stop)  # time spent rolling (B, N)
        tau = np.clip(moving - t0, 0.0, None)  # of which braking
        braking = (t[None, :] >= t0) & (t[None, :] < t_stop) & (a > 0)
        return a, tau, braking, moving, v0

    def front_position(self, ctx: Context, t, x0, speed):
        a, tau, _, moving, v0 = self._phase(ctx, t, x0, speed)
        return x0 + v0 * moving - 0.5 * a * tau**2

    def longitudinal_acceleration(self, ctx: Context, t, x0, speed):
        a, _, braking, _, _ = self._phase(ctx, t, x0, speed)
        return np.where(braking, -a, 0.0)

    def external_force(self, ctx: Context, t, u, udot):
        a, _, braking, _, _ = self._phase(ctx, t, ctx.x0, ctx.speed)
        F = np.zeros(braking.shape + (4,))
        F[..., 3] = np.where(braking, -ctx.p["m3"] * a * ctx.v["h_cg"], 0.0)
        return F

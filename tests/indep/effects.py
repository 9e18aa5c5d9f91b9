"""The effects of the independent generator: their parameters and force laws.

Independent of ``halfcar.effects``: every law here is written from the physics, with its own
parameterisation (documented per field of :class:`Effects`). The laws use only arithmetic and
``abs`` so that the same function serves the integrator (Python floats, fast) and the
post-processing (numpy arrays over time): one law, one place.

Sign conventions (the paper's): heave up +, pitch ``phi`` + nose-up, suspension compression
``delta = x_axle - x_body_at_axle`` (+ compressed), tyre compression ``u - x_axle``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Effect names as the project's diagnosis spells its verdicts (the answer key of the set).
EFFECT_NAMES = ("tire_damping", "damper_asymmetry", "coulomb_friction", "progressive_spring",
                "tire_enveloping", "wheel_liftoff", "sensor_offset", "sensor_tilt",
                "braking_pitch")


@dataclass(frozen=True)
class Effects:
    """Which effects the generated car and drive have (all off by default).

    rebound_ratio : damper rebound / compression coefficient ratio ``R`` (1 = symmetric).
        The two coefficients are ``2 b / (1 + R)`` in compression and ``2 b R / (1 + R)`` in
        rebound, so their mean stays the datasheet's ``b``.
    cubic_front, cubic_rear : progressive spring, N/m^3: the spring force is
        ``k delta + k3 (delta - delta_ride)^3`` with ``delta_ride`` the static compression
        (ride height), so the static sag is unchanged and the spring stiffens both ways.
    patch_length : tyre contact length ``l`` (m): the tyre rides on the mean of the road over
        ``[x - l/2, x + l/2]`` (closed form for the parabolic bump, :func:`bump_patch_mean`).
    unilateral_tyre : the tyre pushes but cannot pull: its total force (preload from gravity
        included) is clipped at zero, so the wheel leaves the road when it unloads.
    friction_front, friction_rear : dry friction force ``F`` (N) per axle opposing the
        suspension's rate ``v``: ``F v / sqrt(v^2 + friction_eps^2)``.
    friction_eps : regularisation speed of the dry friction (m/s).
    tyre_damping_front, tyre_damping_rear : dashpot ``c_t`` (N s/m per axle) in parallel with
        the tyre spring (acts on the tyre compression rate).
    decel : braking deceleration ``a`` (m/s^2), under way from before the record starts (the
        drive starts in the braked equilibrium) until the car stops.
    cg_height : height ``h`` (m) of the CoG above the ground: the brake forces at the contact
        patches transfer ``m3 a h / L`` of load from rear to front axle (no anti-dive).
    sensor_x, sensor_z : true lever arm of the IMU from the CoG (m, x forward, z up).
    sensor_tilt : true mount pitch of the IMU about +y (rad, REP-103: + tips its x down).

    Outside the project's library (for the honesty of its "unexplained"):

    damper_knee, damper_knee_ratio : a digressive damper (blow-off valve): above the rate
        ``damper_knee`` (m/s, 0 = off) the damper's slope is ``damper_knee_ratio`` times its
        slope below (< 1: the damping falls at high rates).
    bump_stop_gap, bump_stop_k : a bump stop: a spring of ``bump_stop_k`` (N/m) engaging when
        the suspension compresses more than ``bump_stop_gap`` (m) beyond ride height.
    """

    rebound_ratio: float = 1.0
    cubic_front: float = 0.0
    cubic_rear: float = 0.0
    patch_length: float = 0.0
    unilateral_tyre: bool = False
    friction_front: float = 0.0
    friction_rear: float = 0.0
    friction_eps: float = 0.005
    tyre_damping_front: float = 0.0
    tyre_damping_rear: float = 0.0
    decel: float = 0.0
    cg_height: float = 0.7
    sensor_x: float = 0.0
    sensor_z: float = 0.0
    sensor_tilt: float = 0.0
    damper_knee: float = 0.0
    damper_knee_ratio: float = 1.0
    bump_stop_gap: float = 0.0
    bump_stop_k: float = 0.0

    def __post_init__(self):
        for name in ("rebound_ratio", "friction_eps", "damper_knee_ratio"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Effects.{name} must be > 0; got {getattr(self, name)!r}")
        for name in ("cubic_front", "cubic_rear", "patch_length", "friction_front",
                     "friction_rear", "tyre_damping_front", "tyre_damping_rear", "decel",
                     "cg_height", "damper_knee", "bump_stop_gap", "bump_stop_k"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"Effects.{name} must be >= 0; got {getattr(self, name)!r}")


# -- force laws (floats or arrays) -----------------------------------------------------------


def _pos(v):
    return 0.5 * (v + abs(v))


def _neg(v):
    return 0.5 * (v - abs(v))


def damper_force(b, ratio, rate, knee=0.0, knee_ratio=1.0):
    """Damper force on the body (up +) at compression rate ``rate``, mean coefficient ``b``;
    beyond ``|rate| > knee`` (when ``knee > 0``) the slope is ``knee_ratio`` times."""
    if knee > 0:
        # the rate the linear law sees: knee + knee_ratio (|rate| - knee) beyond the knee
        rate = rate - (1.0 - knee_ratio) * (_pos(rate - knee) + _neg(rate + knee))
    c_comp = 2.0 * b / (1.0 + ratio)
    return c_comp * _pos(rate) + ratio * c_comp * _neg(rate)


def spring_force(k, k3, delta, delta_ride, stop_gap=0.0, stop_k=0.0):
    """Spring force on the body (up +) at absolute compression ``delta`` (with a bump stop
    of ``stop_k`` beyond ``stop_gap`` of compression past ride height)."""
    d = delta - delta_ride
    return k * delta + k3 * d * d * d + (stop_k * _pos(d - stop_gap) if stop_k else 0.0)


def friction_force(force, eps, rate):
    """Dry friction on the body (up +): opposes the relative motion, saturates at ``force``."""
    return force * rate / (rate * rate + eps * eps) ** 0.5


def tyre_force(kt, ct, comp, comp_rate, unilateral):
    """Tyre force on the axle (up +) at absolute compression ``comp`` (preload included)."""
    f = kt * comp + ct * comp_rate
    return _pos(f) if unilateral else f


# -- the paper's bump and its patch mean -----------------------------------------------------


@dataclass(frozen=True)
class Bump:
    """The paper's parabolic bump: ``4 H s (1 - s)``, ``s = (x - start) / width`` on [0, 1]."""

    height: float = 0.04
    width: float = 0.40
    start: float = 5.0

    def kinks(self, patch_length: float = 0.0) -> list[float]:
        """Road positions (front tyre) where the input's slope or curvature jumps."""
        a, b, h = self.start, self.start + self.width, patch_length / 2
        return sorted({a, b} if h == 0 else {a - h, a + h, b - h, b + h})

    def _area(self, lo, hi):
        """``int_lo^hi h(x) dx`` over [lo, hi] clipped to the bump (arrays or floats)."""
        s0 = _clip01((lo - self.start) / self.width)
        s1 = _clip01((hi - self.start) / self.width)
        # int_s0^s1 4 H s (1 - s) ds * width
        return 4.0 * self.height * self.width * (
            (s1 * s1 - s0 * s0) / 2.0 - (s1 * s1 * s1 - s0 * s0 * s0) / 3.0)

    def height_slope(self, x, patch_length: float = 0.0):
        """Road height seen by the tyre at ``x`` and its slope d/dx (patch mean if ``l > 0``)."""
        if patch_length > 0:
            h = patch_length / 2
            return (bump_patch_mean(self, x, patch_length),
                    (self._point(x + h)[0] - self._point(x - h)[0]) / patch_length)
        return self._point(x)

    def _point(self, x):
        s = (x - self.start) / self.width
        if np.ndim(s) == 0:  # the integrator's path: plain floats
            if 0.0 <= s <= 1.0:
                return (4.0 * self.height * s * (1.0 - s),
                        4.0 * self.height * (1.0 - 2.0 * s) / self.width)
            return 0.0, 0.0
        inside = (s >= 0.0) & (s <= 1.0)
        hgt = np.where(inside, 4.0 * self.height * s * (1.0 - s), 0.0)
        slope = np.where(inside, 4.0 * self.height * (1.0 - 2.0 * s) / self.width, 0.0)
        return hgt, slope


def _clip01(s):
    return min(max(s, 0.0), 1.0) if np.ndim(s) == 0 else np.clip(s, 0.0, 1.0)


def bump_patch_mean(bump: Bump, x, length: float):
    """Mean of the bump's height over the contact patch ``[x - l/2, x + l/2]`` (closed form)."""
    return bump._area(x - length / 2, x + length / 2) / length

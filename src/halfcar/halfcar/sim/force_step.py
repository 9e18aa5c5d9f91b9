"""How well the effects integrator's force step resolves an effect's curvature.

A user's effect with a sharp knee (a digressive damper) can need a shorter step than the
integrator's default :data:`halfcar.sim.effects_sim.FORCE_STEP`; these checks estimate the
error on the drive at hand (one step against two half steps) and say how short to go.
"""

from __future__ import annotations

import math

import numpy as np

from halfcar import effects as lib

#: Estimated error of the body's accelerations (share of their peak) above which
#: :func:`force_step_warning` warns: a few tenths of a percent is below a phone's noise on a
#: bump's response; the 1.6 % of a sharp-kneed damper at 2 ms is not.
FORCE_STEP_TOLERANCE = 0.005


def force_step_error(effect, vehicle=None, road=None, speed=None, *, step=None,
                     duration: float | None = None) -> tuple[float, float]:
    """Estimated error of the force step on ``effect``'s response: one step vs two half steps.

    Simulates the drive (``vehicle`` over ``road`` at ``speed``, the effect at its values)
    with the force step ``h`` and ``h / 2``; the integration is second order, so the error at
    ``h`` is about ``4/3`` of their difference (Richardson). Measured on the body's heave and
    pitch accelerations, as a share of their peak.

    Parameters
    ----------
    effect : an :class:`halfcar.effects.Effect` instance (its values are used as given).
    vehicle, road, speed : the drive (defaults: Table 3, the default bump and speed).
    step : the force step to check (s; default the effect's ``max_step`` or
        :data:`halfcar.sim.effects_sim.FORCE_STEP`, whichever is shorter). A step longer than the
        effect's own ``max_step`` is capped by it in both simulations (the estimate is then 0).
    duration : simulated time (s; default the solver's).

    Returns
    -------
    (error, step) : the estimated relative error and the step (s) it applies to.
    """
    from halfcar.effects import Context
    from halfcar.sim.effects_sim import FORCE_STEP, simulate_effects

    if speed is None:
        from halfcar.sim.solver import DEFAULT_SPEED

        speed = DEFAULT_SPEED
    if step is None:
        own = effect.max_step(Context(p={}, v=effect.bind(1))) if type(effect).overrides(
            "max_step") else float("inf")
        step = min(FORCE_STEP, own)
    kw = {} if duration is None else {"duration": duration}

    def body(h):
        r = simulate_effects(vehicle, road, speed, [effect], max_step=h, rate=1.0 / step, **kw)
        return np.stack([np.ravel(r.heave_acceleration), np.ravel(r.pitch_acceleration)])

    coarse, fine = body(step), body(step / 2.0)
    scale = np.max(np.abs(fine), axis=1, keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)
    err = 4.0 / 3.0 * float(np.max(np.abs(coarse - fine) / scale))
    return err, step


def force_step_warning(effect, vehicle=None, road=None, speed=None, *,
                       tolerance: float = FORCE_STEP_TOLERANCE) -> str | None:
    """A one-line warning when the force step is too coarse for ``effect``'s curvature
    (:func:`force_step_error` above ``tolerance``), with the number and the fix; else None.

    Effects without state-dependent forces or states are integrated exactly (None).
    """
    cls = type(effect)
    if effect.measurement_only or not (cls.overrides("force") or effect.n_states
                                       or cls.overrides("suspension_force")):
        return None
    err, h = force_step_error(effect, vehicle, road, speed)
    if err <= tolerance:
        return None
    # second order: the error falls with the square of the step
    fix = h * math.sqrt(0.5 * tolerance / err)
    return (f"effect {effect.name!r}: the {1e3 * h:g} ms force step is about {100 * err:.2g} % "
            f"off on this drive (one step vs two half steps, body accelerations): give the "
            f"effect a max_step(self, ctx) method returning {fix:.2g} s or less")


def user_effect_warnings(scenario, names) -> list[str]:
    """:func:`force_step_warning` of each named user effect at its default values, on the
    scenario's vehicle, road and speed (what ``diagnose`` / ``lab`` will simulate)."""
    out = []
    for name in names:
        w = force_step_warning(lib.get_effect(name), scenario.vehicle, scenario.road,
                               scenario.speed)
        if w:
            out.append(w)
    return out

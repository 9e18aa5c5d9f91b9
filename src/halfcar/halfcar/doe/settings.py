"""Flat, user-facing DOE settings (CLI options, ROS parameters) -> a validated :class:`DoeConfig`.

The node and the CLI share this so that both accept and reject the same
values with the same messages.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from halfcar.doe.design import FactorSpace, make_design
from halfcar.doe.desirability import Desirability
from halfcar.doe.regression import MODELS, model_terms
from halfcar.doe.responses import DOE_RATE, PAPER_RESPONSES, RESPONSES, Manoeuvre
from halfcar.doe.vehicle import load_vehicle
from halfcar.roads.profiles import road_from_dict
from halfcar.vehicle.params import VehicleParams

#: Defaults of every setting (the paper's procedure at the default speed).
DEFAULTS = {
    "factors": ["kfs", "krs", "bf", "br"],
    "range_pct": 20.0,
    "design": "full",
    "levels": 3,
    "centre_points": 0,
    "ccd_kind": "face",
    "speeds_kmh": [4.57],
    "road": "bump",  # comma-separated for several roads (every road at every speed)
    "model": "quadratic",
    "goals": [f"{r}:minimize" for r in PAPER_RESPONSES],
    "aggregate": "mean",
    "rate": DOE_RATE,
    "direct": False,
    "vehicle_yaml": "",
}


def parse_goal(spec: str) -> Desirability:
    """``response:goal[:lower:target:upper[:weight[:importance]]]`` -> :class:`Desirability`.

    Empty bound fields default to the observed range (Minitab's defaults).
    """
    parts = str(spec).split(":")
    if len(parts) < 2 or not parts[0]:
        raise ValueError(f"goal expects response:goal[:lower:target:upper[:weight"
                         f"[:importance]]]; got {spec!r}")
    if parts[0] not in RESPONSES:
        raise ValueError(f"goal {spec!r}: unknown response {parts[0]!r}; known: "
                         f"{list(RESPONSES)}")

    def num(i, name):
        if len(parts) <= i or parts[i] == "":
            return None
        try:
            return float(parts[i])
        except ValueError:
            raise ValueError(f"goal {spec!r}: {name} {parts[i]!r} is not a number") from None

    w, imp = num(5, "weight"), num(6, "importance")
    return Desirability(parts[0], parts[1], lower=num(2, "lower"), target=num(3, "target"),
                        upper=num(4, "upper"), weight=1.0 if w is None else w,
                        importance=1.0 if imp is None else imp)


def config_from_settings(settings: Mapping, base: VehicleParams | None = None):
    """Validate flat settings (keys of :data:`DEFAULTS`) and build the :class:`DoeConfig`.

    Raises ``ValueError`` naming the setting and the value. ``base`` overrides
    ``vehicle_yaml`` when given.
    """
    from halfcar.doe.study import DoeConfig

    s = {**DEFAULTS, **dict(settings)}
    unknown = set(s) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown DOE setting(s) {sorted(unknown)}; known: {list(DEFAULTS)}")
    if base is None:
        base = load_vehicle(s["vehicle_yaml"])[0] if s["vehicle_yaml"] else VehicleParams()
    factors = [str(f) for f in s["factors"]]
    speeds = _floats("speeds_kmh", s["speeds_kmh"])
    if not speeds or any(not (math.isfinite(v) and v > 0) for v in speeds):
        raise ValueError(f"speeds_kmh must be speeds > 0 km/h; got {list(s['speeds_kmh'])}")
    if s["model"] not in MODELS:
        raise ValueError(f"model must be one of {MODELS}; got {s['model']!r}")
    for key in ("levels", "centre_points"):
        if int(s[key]) != s[key] or s[key] < 0:
            raise ValueError(f"{key} must be a non-negative integer; got {s[key]!r}")
    rate = float(s["rate"])
    if not (math.isfinite(rate) and rate >= 250):
        raise ValueError(f"rate must be >= 250 Hz (the Wk weighting needs it); got {rate!r}")
    roads = [road_from_dict({"type": r.strip()}) for r in str(s["road"]).split(",") if r.strip()]
    if not roads:
        raise ValueError(f"road must name at least one road type; got {s['road']!r}")
    goals = [parse_goal(g) for g in s["goals"]]
    scenarios = [Manoeuvre(r, v / 3.6) for r in roads for v in speeds]
    cfg = DoeConfig(factors=factors, pct=float(s["range_pct"]), base=base, design=s["design"],
                    levels=int(s["levels"]), centre_points=int(s["centre_points"]),
                    ccd_kind=s["ccd_kind"], scenarios=scenarios,
                    model=s["model"], goals=goals, aggregate=s["aggregate"], rate=rate,
                    direct=bool(s["direct"]), responses=tuple(RESPONSES))
    cfg.validate()
    # Count the runs before building anything: levels^k grows fast.
    from halfcar.doe.design import check_runs

    k = len(factors)
    per = {"full": float(cfg.levels) ** k + cfg.centre_points,
           "ccd": 2.0 ** k + 2 * k + max(cfg.centre_points, 1),
           "bbd": 2.0 * k * (k - 1) + max(cfg.centre_points, 1)}.get(cfg.design, 0.0)
    check_runs(per * len(scenarios), f"a {cfg.design} design on {k} factor(s) "
               + (f"at {cfg.levels} levels " if cfg.design == "full" else "")
               + f"over {len(scenarios)} scenario(s)")
    # Build the space and the design now so bad combinations fail before a run.
    space = FactorSpace.around(base, factors, cfg.pct)
    d = make_design(space.k, cfg.design, levels=cfg.levels, centre_points=cfg.centre_points,
                    ccd_kind=cfg.ccd_kind)
    p = len(model_terms(space.k, cfg.model))
    if len(d) <= p:
        raise ValueError(f"the {cfg.design} design has {len(d)} runs but the {cfg.model} model "
                         f"has {p} terms; add levels or centre points or use a smaller model")
    if cfg.model == "quadratic" and cfg.design == "full" and cfg.levels < 3:
        raise ValueError("a quadratic model needs at least 3 levels (levels >= 3)")
    return cfg


def _floats(name: str, values: Sequence) -> list[float]:
    try:
        return [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a list of numbers; got {values!r}") from None

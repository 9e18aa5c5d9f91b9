"""Parameter schema of the residual_monitor node, its validation and the core it builds, no ROS.

Every ROS parameter of ``halfcar_estimator/residual_monitor`` is one
:class:`~halfcar_estimator.config.Spec` in :data:`SPECS`. The node declares them
from this table and passes every proposed change (the command line's too) to
:func:`check_update`, which only validates (cheap: it loads the vehicle file and
looks the effect names up). :func:`build_monitor` then runs the model
(:func:`halfcar.analysis.residual_monitor.predict_channels` and the signatures; about a second)
and returns the :class:`halfcar.analysis.residual_monitor.ResidualMonitor`. :func:`status_values`
is the ``/diagnostics`` key-value content of a status.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields

from halfcar.common.node_parameters import RELIABILITIES, ConfigError, Schema, Spec
from halfcar.common.node_parameters import int_positive as _int_pos
from halfcar.common.node_parameters import positive as _pos
from halfcar.common.node_parameters import topic_name as _topic
from halfcar.sim.solver import DEFAULT_SPEED
from halfcar.vehicle.params import VehicleParams

#: Vehicle parameters fitted as a mismatch before any effect is blamed (default).
MISMATCH_DEFAULT = ("kfs", "krs", "bf", "br")


def _at_least_3(v):
    return None if v >= 3 else "must be >= 3"


def _probability(v):
    return None if 0 < v < 1 else "must be in (0, 1)"


def _step(v):
    return None if math.isfinite(v) and 0 < v < 1 else "must be in (0, 1)"


SPECS: list[Spec] = [
    Spec("input_topic", "imu", str, "", "sensor_msgs/Imu input topic (raw, gravity included)",
         _topic, read_only=True),
    Spec("qos.reliability", "reliable", str, "", "input and output QoS reliability",
         read_only=True, choices=RELIABILITIES),
    Spec("qos.depth", 1000, int, "", "QoS history depth (keep last); a replayed bag bursts",
         _int_pos, read_only=True),
    Spec("vehicle_yaml", "", str, "", "calibrated vehicle (YAML, top level or under "
         "'vehicle:'); empty: the paper's Table 3"),
    Spec("speed", DEFAULT_SPEED, float, "m/s", "speed over the bump", _pos),
    Spec("bump_height", 0.04, float, "m", "height of the parabolic bump", _pos),
    Spec("bump_width", 0.40, float, "m", "length of the parabolic bump", _pos),
    Spec("gyro_noise_std", 0.003, float, "rad/s", "gyro white noise per sample", _pos),
    Spec("accel_noise_std", 0.03, float, "m/s^2", "accelerometer noise per sample", _pos),
    Spec("window", 20, int, "", "samples in the sliding noise test", _at_least_3),
    Spec("alpha", 1e-3, float, "", "false-alarm probability of each test", _probability),
    Spec("candidate_effects", (), list, "", "library effects to match against the residual "
         "(names from halfcar.effects)"),
    Spec("mismatch_parameters", MISMATCH_DEFAULT, list, "", "vehicle parameters fitted as a "
         "mismatch first (a mismatch is for calibration, not an effect)"),
    Spec("parameter_step", 0.1, float, "", "relative step of a mismatch direction", _step),
    Spec("prediction_rate", 500.0, float, "Hz", "rate of the model prediction", _pos),
    Spec("diagnostics_period", 0.5, float, "s", "/diagnostics at most this often in message "
         "time, and at once when the level or the suspect changes", _pos, read_only=True),
]

SCHEMA = Schema("residual_monitor", SPECS)
SPEC_BY_NAME: dict[str, Spec] = SCHEMA.by_name
defaults = SCHEMA.defaults
coerce = SCHEMA.coerce
#: Parameters whose change rebuilds the model (and starts the drive afresh).
MODEL_PARAMS = tuple(s.name for s in SPECS if not s.read_only)


def load_vehicle(path: str) -> VehicleParams:
    """Vehicle from a YAML file (top level or under ``vehicle:``); Table 3 if ``path`` is empty."""
    if not path:
        return VehicleParams()
    from halfcar.doe.vehicle import load_vehicle as read_vehicle_yaml

    try:
        return read_vehicle_yaml(path)[0]
    except (OSError, ValueError) as exc:
        raise ConfigError(f"vehicle_yaml: {exc}") from None


def candidate_effects(names):
    """Effect instances at their default (reference) magnitudes."""
    from halfcar import effects

    out = []
    for n in names:
        try:
            out.append(effects.get_effect(n))
        except (KeyError, ValueError):
            raise ConfigError(f"candidate_effects: unknown effect {n!r}; known: "
                              f"{', '.join(sorted(effects.available_effects()))}") from None
    return out


def validate(values: Mapping[str, object]) -> dict[str, object]:
    """A full, checked set of values (missing ones take defaults)."""
    merged = defaults()
    unknown = set(values) - set(merged)
    if unknown:
        raise ConfigError(f"unknown residual_monitor parameter(s) {sorted(unknown)}")
    for name, value in values.items():
        merged[name] = coerce(name, value)
    vehicle = load_vehicle(merged["vehicle_yaml"])
    calibrated_effects(merged["vehicle_yaml"])
    candidate_effects(merged["candidate_effects"])
    known = {f.name for f in fields(VehicleParams)}
    for p in merged["mismatch_parameters"]:
        if p not in known:
            raise ConfigError(f"mismatch_parameters: {p!r} is not a vehicle parameter; "
                              f"known: {', '.join(sorted(known))}")
        if not float(getattr(vehicle, p)):
            raise ConfigError(f"mismatch_parameters: {p} is 0 in the vehicle; a relative "
                              "step of it is undefined")
    return merged


def check_update(current: Mapping[str, object], changes: Mapping[str, object]) -> str | None:
    """Reason to reject ``changes`` on top of ``current``, or None to accept."""
    try:
        validate({**current, **changes})
    except ConfigError as exc:
        return str(exc)
    return None


def calibrated_effects(path: str) -> list:
    """The effects a calibrated vehicle YAML carries (``effects:``, what ``halfcar lab`` and
    ``halfcar fit`` write) at their calibrated values: part of the model, not candidates."""
    if not path:
        return []
    from halfcar import effects
    from halfcar.io.scenario import load_calibrated_effects

    try:
        found = load_calibrated_effects(path)
        return [effects.get_effect(name).replace(**values) for name, values in found.items()]
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"vehicle_yaml: effects: {exc}") from None


def build_monitor(values: Mapping[str, object]):
    """The :class:`halfcar.analysis.residual_monitor.ResidualMonitor` for a set of values (runs the
    model).

    The vehicle YAML's calibrated effects are in the model (:func:`calibrated_effects`), so
    the monitor names only what the calibration did not already add.
    """
    from halfcar.analysis.residual_monitor import model_monitor
    from halfcar.roads.profiles import ParabolicBump

    v = validate(values)
    return model_monitor(
        load_vehicle(v["vehicle_yaml"]), ParabolicBump(height_m=v["bump_height"],
                                                       width=v["bump_width"]),
        v["speed"], {"gyro_y": v["gyro_noise_std"], "accel_z": v["accel_noise_std"]},
        effects=calibrated_effects(v["vehicle_yaml"]),
        candidates=candidate_effects(v["candidate_effects"]),
        mismatch_parameters=v["mismatch_parameters"], step=v["parameter_step"],
        rate=v["prediction_rate"], window=v["window"], alpha=v["alpha"])


def status_values(status, monitor, counters: Mapping[str, int],
                  parameter_step: float = 0.1) -> dict[str, str]:
    """``/diagnostics`` key-values of a :class:`halfcar.analysis.residual_monitor.MonitorStatus`.

    ``parameter_fit`` gives the fitted relative mismatch of each vehicle parameter
    (``bf=-46%``: the data look like 46 % less front damping than the model's).
    """
    out = {"suspected_effect": status.suspected_effect or "none",
           "window_mean_square": f"{status.window_chi2:.3f}",
           "bump_arrival_s": "" if status.arrival is None else f"{status.arrival:.3f}"}
    if status.effect_scores:
        ranked = sorted(status.effect_scores.items(), key=lambda kv: -kv[1])
        out["effect_reduction"] = " ".join(f"{k}={v:.1f}" for k, v in ranked)
    match = getattr(monitor, "last_match", None)
    # The verdict of the last WARN stays visible after the residual is quiet again.
    out["last_suspected_effect"] = (match["suspect"] or "none") if match else "none"
    if status.level != "OK" and match and match["parameters"]:
        out["parameter_fit"] = " ".join(f"{k}={100 * parameter_step * v:+.0f}%"
                                        for k, v in match["parameters"].items())
    out.update({k: str(v) for k, v in counters.items()})
    return out

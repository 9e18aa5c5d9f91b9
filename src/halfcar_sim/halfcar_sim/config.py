"""Parameter schema of the simulator node and its validation, without ROS.

Every ROS parameter of ``halfcar_sim/simulator`` is one :class:`Spec` in
:data:`SPECS` (name, default, kind, unit, description, rule). The node declares
them from this table and hands every proposed change to :func:`check_update`,
which answers with a reason string (rejected) or ``None`` (accepted); the same
functions are what the tests call without rclpy.

A complete, validated set of values becomes a :class:`SimConfig`
(:func:`build_config`), which holds the core's objects: the
:class:`halfcar.VehicleParams`, the road (:func:`halfcar.roads.profiles.road_from_dict`),
the :class:`halfcar.ImuMount` and :class:`halfcar.ImuNoise`.

Units are SI (m, s, rad, Hz); mount angles are radians, REP-103 (x forward,
y left, z up).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from halfcar.common.node_parameters import (
    RELIABILITIES,
    ConfigError,
    Schema,
    Spec,
    finite,
    int_nonnegative,
    int_positive,
    nonempty,
    nonnegative,
    positive,
    probability,
)
from halfcar.roads.profiles import ISO8608_GD_N0, Road, road_from_dict
from halfcar.sim.imu import ImuMount, ImuNoise
from halfcar.sim.solver import DEFAULT_SPEED
from halfcar.vehicle.params import PARAM_DESCRIPTIONS, PARAM_NAMES, PARAM_UNITS, VehicleParams

ROAD_TYPES = ("bump", "step", "sine", "iso8608")
STAMP_ORIGINS = ("wall", "zero")
_pos, _nonneg, _finite, _prob = positive, nonnegative, finite, probability
_int_nonneg, _int_pos, _nonempty = int_nonnegative, int_positive, nonempty


_DEFAULT_VEHICLE = VehicleParams()


def _vehicle_specs():
    out = []
    for name in PARAM_NAMES:
        rule = _nonneg if name in ("bf", "br") else _pos
        out.append(Spec(name, float(getattr(_DEFAULT_VEHICLE, name)), float, PARAM_UNITS[name],
                        f"vehicle: {PARAM_DESCRIPTIONS[name]} (Table 3 default)", rule))
    return out


#: Every parameter of the simulator node, in declaration order.
SPECS: tuple[Spec, ...] = tuple(_vehicle_specs() + [
    Spec("speed", DEFAULT_SPEED, float, "m/s", "constant forward speed", _pos),
    Spec("duration", 0.0, float, "s",
         "simulated time of one pass; 0 = automatic: 0.5 s before the road feature until 3 s "
         "after the rear axle has passed it (sine, iso8608: 10 s + wheelbase/speed + 3 s)",
         _nonneg),
    Spec("solver_rate", 1000.0, float, "Hz", "internal solver output rate (the IMU samples "
         "are interpolated from it)", _pos),
    Spec("road.type", "bump", str, "", "road profile", choices=ROAD_TYPES),
    Spec("road.bump.height", 0.04, float, "m", "parabolic bump height (paper: 4 cm)", _pos),
    Spec("road.bump.width", 0.40, float, "m", "parabolic bump length (paper: 40 cm)", _pos),
    Spec("road.bump.start", 5.0, float, "m", "bump position along the road", _finite),
    Spec("road.step.height", 0.1, float, "m", "step height (paper Fig. 4: 0.1 m)", _finite),
    Spec("road.step.at", 1.0, float, "m", "step position along the road", _finite),
    Spec("road.sine.amplitude", 0.01, float, "m", "sine road amplitude", _finite),
    Spec("road.sine.wavelength", 5.0, float, "m", "sine road wavelength", _pos),
    Spec("road.sine.start", 0.0, float, "m", "where the sine begins (flat before)", _finite),
    Spec("road.iso8608.class", "C", str, "", "ISO 8608 road class A-H",
         choices=tuple(ISO8608_GD_N0)),
    Spec("road.iso8608.seed", 0, int, "", "seed of the random road's phases"),
    Spec("imu.rate", 10.0, float, "Hz", "IMU sample rate (paper's phone: 10 Hz)", _pos),
    Spec("imu.frame_id", "imu_link", str, "", "header.frame_id of the Imu messages", _nonempty),
    Spec("imu.x", 0.0, float, "m", "IMU position ahead of the CoG (body frame)", _finite),
    Spec("imu.y", 0.0, float, "m", "IMU position left of the CoG", _finite),
    Spec("imu.z", 0.0, float, "m", "IMU position above the CoG", _finite),
    Spec("imu.roll", 0.0, float, "rad", "IMU mount roll relative to the body (REP-103)",
         _finite),
    Spec("imu.pitch", 0.0, float, "rad", "IMU mount pitch relative to the body", _finite),
    Spec("imu.yaw", 0.0, float, "rad", "IMU mount yaw relative to the body", _finite),
    Spec("imu.with_orientation", False, bool, "",
         "fill Imu.orientation (true attitude); otherwise orientation_covariance[0] = -1"),
    Spec("noise.accel_std", 0.0, float, "m/s^2", "accelerometer white noise per axis",
         _nonneg),
    Spec("noise.gyro_std", 0.0, float, "rad/s", "gyro white noise per axis", _nonneg),
    Spec("noise.accel_bias.x", 0.0, float, "m/s^2", "accelerometer bias, x", _finite),
    Spec("noise.accel_bias.y", 0.0, float, "m/s^2", "accelerometer bias, y", _finite),
    Spec("noise.accel_bias.z", 0.0, float, "m/s^2", "accelerometer bias, z", _finite),
    Spec("noise.gyro_bias.x", 0.0, float, "rad/s", "gyro bias, x", _finite),
    Spec("noise.gyro_bias.y", 0.0, float, "rad/s", "gyro bias, y", _finite),
    Spec("noise.gyro_bias.z", 0.0, float, "rad/s", "gyro bias, z", _finite),
    Spec("noise.jitter_std", 0.0, float, "s", "timestamp jitter (standard deviation)", _nonneg),
    Spec("noise.drop_probability", 0.0, float, "", "chance that a sample is lost", _prob),
    Spec("noise.seed", 0, int, "", "seed of the noise, jitter and drops"),
    Spec("rate_factor", 1.0, float, "",
         "pacing: 1 = real time, > 1 faster, 0 = as fast as possible", _nonneg),
    Spec("repeat", False, bool, "", "loop the drive (stamps keep increasing) instead of once"),
    Spec("exit_when_done", True, bool, "",
         "after a single pass (repeat false), wait for acknowledgements and exit"),
    Spec("publish_truth", True, bool, "", "publish truth/* with every IMU sample",
         read_only=True),
    Spec("publish_clock", False, bool, "", "publish the simulated time on /clock",
         read_only=True),
    Spec("stamp_origin", "wall", str, "",
         "header stamps = origin + simulated time; 'wall' = the wall clock when the first "
         "pass starts, 'zero' = 0", choices=STAMP_ORIGINS),
    Spec("wait_for_subscribers", 0, int, "",
         "start only when every topic published (imu, truth/* with publish_truth, /clock "
         "with publish_clock) has this many matched subscriptions", _int_nonneg),
    Spec("wait_timeout", 0.0, float, "s",
         "give up waiting for subscribers after this long and start anyway; 0 = wait forever",
         _nonneg),
    Spec("qos.reliability", "reliable", str, "", "QoS reliability of imu and truth/*",
         read_only=True, choices=RELIABILITIES),
    Spec("qos.depth", 100, int, "", "QoS history depth (keep last) of imu and truth/*",
         _int_pos, read_only=True),
])

SCHEMA = Schema("simulator", SPECS)
SPEC_BY_NAME: dict[str, Spec] = SCHEMA.by_name
defaults = SCHEMA.defaults
coerce = SCHEMA.coerce


@dataclass(frozen=True)
class SimConfig:
    """A validated simulator configuration: the core's objects plus the node's settings."""

    values: Mapping[str, object]
    params: VehicleParams
    road: Road
    mount: ImuMount
    noise: ImuNoise
    extra: dict = field(default_factory=dict)

    def __getitem__(self, name):
        return self.values[name]

    @property
    def duration(self) -> float | None:
        d = self.values["duration"]
        return None if d == 0 else float(d)


def road_dict(values: Mapping[str, object]) -> dict:
    """The ``road_from_dict`` mapping for the selected ``road.type``."""
    kind = values["road.type"]
    if kind == "bump":
        return {"type": "bump", "height": values["road.bump.height"],
                "width": values["road.bump.width"], "start": values["road.bump.start"]}
    if kind == "step":
        return {"type": "step", "height": values["road.step.height"],
                "at": values["road.step.at"]}
    if kind == "sine":
        return {"type": "sine", "amplitude": values["road.sine.amplitude"],
                "wavelength": values["road.sine.wavelength"], "start": values["road.sine.start"]}
    return {"type": "iso8608", "class": values["road.iso8608.class"],
            "seed": values["road.iso8608.seed"]}


def build_config(values: Mapping[str, object]) -> SimConfig:
    """Validate a full or partial set of values (missing ones take defaults).

    Raises
    ------
    ConfigError
        For the first bad value, naming it.
    """
    merged = defaults()
    unknown = set(values) - set(merged)
    if unknown:
        raise ConfigError(f"unknown simulator parameter(s) {sorted(unknown)}")
    for name, value in values.items():
        merged[name] = coerce(name, value)
    try:
        params = VehicleParams(**{n: merged[n] for n in PARAM_NAMES})
        road = road_from_dict(road_dict(merged))
        mount = ImuMount(position=(merged["imu.x"], merged["imu.y"], merged["imu.z"]),
                         rpy=(merged["imu.roll"], merged["imu.pitch"], merged["imu.yaw"]))
        noise = ImuNoise(
            accel_std=merged["noise.accel_std"], gyro_std=merged["noise.gyro_std"],
            accel_bias=tuple(merged[f"noise.accel_bias.{a}"] for a in "xyz"),
            gyro_bias=tuple(merged[f"noise.gyro_bias.{a}"] for a in "xyz"),
            jitter_std=merged["noise.jitter_std"],
            drop_probability=merged["noise.drop_probability"])
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    check_budget(merged, params, road)
    return SimConfig(merged, params, road, mount, noise)


def check_budget(values, params, road) -> None:
    """Refuse a drive whose simulation would not fit the memory budget, before simulating.

    Memory grows with the span (the speed's crossing time, or ``duration``) times the solver
    rate, so ``speed=1e-6`` or ``duration=1e5`` is refused here, in the parameter callback,
    with a reason, instead of dying in it (MemoryError) or blocking the node for seconds.
    """
    from halfcar.cli.simulate import check_request
    from halfcar.common.budget import BudgetError

    d = values["duration"]
    try:
        check_request(params, road, values["speed"], None if d == 0 else d,
                      values["solver_rate"], what="simulator: one pass")
    except BudgetError as exc:
        raise ConfigError(str(exc).replace("--", "")) from None
    except ValueError as exc:
        raise ConfigError(str(exc).replace("--", "")) from None


def check_update(current: Mapping[str, object], changes: Mapping[str, object]) -> str | None:
    """Reason to reject ``changes`` on top of ``current``, or None to accept.

    This is the node's ``add_on_set_parameters_callback`` logic.
    """
    try:
        build_config({**current, **changes})
    except ConfigError as exc:
        return str(exc)
    return None


def restart_needed(old: Mapping[str, object], new: Mapping[str, object]) -> bool:
    """Whether a change alters the simulated drive (so it must be recomputed).

    Pacing, waiting and exit settings apply without recomputing.
    """
    live = {"rate_factor", "repeat", "exit_when_done", "wait_for_subscribers", "wait_timeout"}
    return any(old[k] != new[k] for k in new if k not in live)

"""Drives with a hidden physical effect, for testing the diagnosis on known truth.

Each case simulates a 10 Hz phone drive over the paper's bump with *one*
effect the user's scenario does not mention, on a vehicle that also differs
a little from the scenario's (so calibration has work to do). Control cases
have no effect: pure noise, and a parameter mismatch that calibration fixes.
The diagnosis must name the hidden effect (or ``none`` for the controls).

Magnitudes are physical and chosen where the effect is visible at all: a
tyre that never unloads cannot reveal ``wheel_liftoff``, so that case drives
fast enough for the wheels to leave the road, and records at 100 Hz (a phone
at 10 Hz does not see a lift-off of a few tens of milliseconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from halfcar.roads.profiles import ParabolicBump
from halfcar.sim.imu import PHONE_NOISE, ImuMount
from halfcar.sim.sensor_chain import PHONE_SENSOR, SensorChain
from halfcar.vehicle.params import VehicleParams

KMH = 1 / 3.6


@dataclass(frozen=True)
class HiddenCase:
    """One generated drive: ``effect`` (None for a control) with ``values``."""

    name: str
    effect: str | None
    values: dict = field(default_factory=dict)
    speed: float = 4.57 * KMH
    truth: dict = field(default_factory=lambda: {"kfs": 110_000.0, "bf": 4600.0})
    rate: float = 10.0  # IMU rate (Hz): the phone's 10 Hz unless the effect needs more
    #: the diagnosis is told the phone's sensor chain (else its cutoff is a fitted nuisance)
    sensor_known: bool = False

    @property
    def expected(self) -> str:
        return self.effect or "none"


#: One case per library effect (the test set) ...
BASE_CASES = [
    # Tyre damping softens the (aliased) wheel hop like the phone's own low-pass does: at
    # 10 Hz it is separable from the sensor only when the chain is known (with the cutoff
    # fitted it is absorbed: verdict none); at 100 Hz it is named with the chain unknown
    # (tests/test_sensor.py).
    HiddenCase("tire_damping", "tire_damping", {"c_front": 3000.0, "c_rear": 3000.0},
               sensor_known=True),
    HiddenCase("damper_asymmetry", "damper_asymmetry", {"asymmetry": 0.5}),
    HiddenCase("coulomb_friction", "coulomb_friction", {"force_front": 200.0,
                                                        "force_rear": 200.0}),
    HiddenCase("progressive_spring", "progressive_spring", {"k3_front": 4e7, "k3_rear": 4e7}),
    HiddenCase("tire_enveloping", "tire_enveloping", {"patch_length": 0.18}),
    # A tyre off the road for a few tens of ms barely moves the body at 10 Hz: a 100 Hz IMU.
    HiddenCase("wheel_liftoff", "wheel_liftoff", {"unload_factor": 1.0}, speed=15 * KMH,
               rate=100.0),
    HiddenCase("sensor_offset", "sensor_offset", {"x": 0.8, "z": 0.3}),
    HiddenCase("sensor_tilt", "sensor_tilt", {"pitch": 0.04}),
    HiddenCase("braking_pitch", "braking_pitch", {"decel": 0.5, "h_cg": 0.7}, speed=12 * KMH),
]
#: ... and the controls, which must give ``none``.
CONTROL_CASES = [
    HiddenCase("noise_only", None, truth={}),
    HiddenCase("parameter_mismatch", None, truth={"kfs": 125_000.0, "krs": 170_000.0,
                                                  "bf": 4000.0, "br": 6000.0}),
]


def _variant(case: HiddenCase, factor: float, speed: float, tag: str) -> HiddenCase:
    # wheel_liftoff's parameter is a physical preload: vary only the speed.
    vals = (dict(case.values) if case.effect == "wheel_liftoff"
            else {k: v * factor for k, v in case.values.items()})
    return HiddenCase(f"{case.name}@{tag}", case.effect, vals, speed, case.truth, case.rate,
                      case.sensor_known)


def hidden_cases(full: bool = False) -> list[HiddenCase]:
    """The test set (one case per effect + controls) or, with ``full``, magnitudes x speeds."""
    if not full:
        return BASE_CASES + CONTROL_CASES
    out = []
    for c in BASE_CASES:
        fast = max(c.speed, 10 * KMH) if c.effect != "wheel_liftoff" else 18 * KMH
        out += [c, _variant(c, 0.6, c.speed, "0.6x"), _variant(c, 1.0, fast,
                                                             f"{3.6 * fast:.0f}kmh")]
    return out + CONTROL_CASES


def diagnosis_sensor(case: HiddenCase, sensor: SensorChain | None = PHONE_SENSOR):
    """The sensor chain the diagnosis is told for ``case``: ``sensor`` when the case says
    the chain is known, else None (unknown: the cutoff is fitted)."""
    return sensor if case.sensor_known else None


def make_drive(case: HiddenCase, *, seed: int = 0, t_bump: float = 1.5,
               duration: float = 8.0, noise=PHONE_NOISE, mount: ImuMount | None = None,
               sensor: SensorChain | None = PHONE_SENSOR):
    """The measured drive of ``case`` as a :class:`halfcar.calibration.measured_drive.Drive` at the
    stated speed.

    ``sensor`` is the phone's signal chain (default :data:`halfcar.sim.sensor_chain.PHONE_SENSOR`: a
    2nd-order 20 Hz low-pass, stamp latency); the diagnosis is not told it.
    """
    from halfcar import effects as lib
    from halfcar.calibration.alignment import simulate_drive
    from halfcar.calibration.measured_drive import drive_from_imu

    effs = [lib.get_effect(case.effect, **case.values)] if case.effect else []
    truth = VehicleParams().replace(**case.truth)
    imu = simulate_drive(truth, ParabolicBump(), case.speed, effs, mount=mount, noise=noise,
                         rate=case.rate, t_bump=t_bump, duration=duration, seed=seed,
                         sensor=sensor)
    return drive_from_imu(imu, case.speed, name=case.name)

"""A simulated phone drive from a recipe: the IMU samples a phone would log plus their truth.

:meth:`DriveRecipe.simulate`, shared by ``halfcar bag record --from-sim``, ``bags/make_bags.py``
and the demo, so a bundled bag can be regenerated exactly from its recipe. (A drive aligned
to a given bump time, with the fit's forward model, is
:func:`halfcar.calibration.alignment.simulate_drive`.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from halfcar.roads.profiles import road_from_dict
from halfcar.sim.imu import IMU_NOISE, PHONE_NOISE, ImuMount, ImuNoise, ImuSeries, synthesize_imu
from halfcar.sim.sensor_chain import PHONE_SENSOR, SensorChain
from halfcar.sim.solver import DEFAULT_SPEED
from halfcar.sim.truth import TruthSeries, truth_from_response
from halfcar.vehicle.params import VehicleParams

NOISE_PRESETS = {"phone": PHONE_NOISE, "imu": IMU_NOISE, "none": ImuNoise()}
#: Sensor chains by name (:mod:`halfcar.sim.sensor_chain`): a phone's (2nd-order 20 Hz low-pass, 5
#: ms
#: stamp latency, 50 ms fusion lag) or an ideal point-sampling sensor.
SENSOR_PRESETS = {"phone": PHONE_SENSOR, "none": SensorChain()}


@dataclass
class DriveRecipe:
    """Everything that determines a simulated drive (JSON-friendly, degrees at the edge).

    Attributes
    ----------
    vehicle : overrides of :class:`~halfcar.vehicle.params.VehicleParams` fields (SI units).
    road : dict for :func:`halfcar.roads.profiles.road_from_dict` (default: the paper's bump).
    speed : m/s.
    rate : IMU sample rate (Hz).
    noise : name in :data:`NOISE_PRESETS`.
    sensor : name in :data:`SENSOR_PRESETS`: the IMU's own signal chain.
    mount_position : lever arm of the phone from the CoG (m, body frame).
    mount_rpy_deg : roll, pitch, yaw of the phone frame in the body frame (deg).
    seed : noise/jitter seed.
    duration : s (default: the solver's, long enough to cross the road and settle).
    with_orientation : also fill ``orientation`` (a phone's fused attitude).
    effects : physical effects the base model lacks (``halfcar.effects``); needs
        :func:`halfcar.sim.effects_sim.simulate_effects`.
    """

    vehicle: dict = field(default_factory=dict)
    road: dict = field(default_factory=lambda: {"type": "bump"})
    speed: float = DEFAULT_SPEED
    rate: float = 10.0
    noise: str = "phone"
    sensor: str = "none"
    mount_position: tuple = (0.0, 0.0, 0.0)
    mount_rpy_deg: tuple = (0.0, 0.0, 0.0)
    seed: int = 0
    duration: float | None = None
    with_orientation: bool = False
    frame_id: str = "imu_link"
    effects: tuple = ()

    def __post_init__(self):
        if self.noise not in NOISE_PRESETS:
            raise ValueError(f"noise must be one of {', '.join(NOISE_PRESETS)}; "
                             f"got {self.noise!r}")
        if self.sensor not in SENSOR_PRESETS:
            raise ValueError(f"sensor must be one of {', '.join(SENSOR_PRESETS)}; "
                             f"got {self.sensor!r}")
        for name in ("speed", "rate"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"drive {name} must be finite and > 0; got {v!r}")
        for name in ("mount_position", "mount_rpy_deg"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(np.isfinite(v)):
                raise ValueError(f"drive {name} must be 3 finite numbers; got "
                                 f"{getattr(self, name)!r}")
            setattr(self, name, v)

    @property
    def mount(self) -> ImuMount:
        return ImuMount(position=self.mount_position,
                        rpy=tuple(np.radians(self.mount_rpy_deg).tolist()))

    def simulate(self) -> tuple[ImuSeries, TruthSeries]:
        """The noisy IMU samples of this drive and their ground truth."""
        return _simulate(self)

    def to_dict(self) -> dict:
        d = dict(vars(self))
        d["mount_position"] = list(self.mount_position)
        d["mount_rpy_deg"] = list(self.mount_rpy_deg)
        d["effects"] = [e.to_dict() if hasattr(e, "to_dict") else repr(e) for e in self.effects]
        return d


def _simulate(recipe: DriveRecipe) -> tuple[ImuSeries, TruthSeries]:
    params = VehicleParams().replace(**recipe.vehicle)
    road = road_from_dict(recipe.road)
    if recipe.effects:
        from halfcar.sim.effects_sim import simulate_effects

        response = simulate_effects(params, road, recipe.speed, tuple(recipe.effects),
                                    duration=recipe.duration)
    else:
        from halfcar.sim.solver import simulate

        response = simulate(params, road, recipe.speed, duration=recipe.duration)
    imu, _ = synthesize_imu(response, recipe.rate, mount=recipe.mount,
                            noise=NOISE_PRESETS[recipe.noise],
                            with_orientation=recipe.with_orientation, seed=recipe.seed,
                            frame_id=recipe.frame_id, sensor=SENSOR_PRESETS[recipe.sensor])
    truth = truth_from_response(response, imu.t, recipe.mount)
    imu.meta["recipe"] = recipe.to_dict()
    truth.meta["recipe"] = recipe.to_dict()
    return imu, truth

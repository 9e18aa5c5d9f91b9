"""One measurement model: the drive(s), the car, the road and the phone, as one immutable object.

An :class:`Experiment` holds everything needed to predict what was measured:
the drives, the vehicle, the road, the effects in the model, the IMU mount, the
sensor chain (:class:`halfcar.sim.sensor_chain.SensorChain`, None when unknown), the
alignment nuisances per drive and the noise per channel, plus what to fit.
Every tool takes one and gives new ones back; nothing is altered in place::

    exp = Experiment.from_scenario(drive, load_scenario("drive.yaml"))
    fitted = exp.fit()                 # a FitResult; fitted.experiment is the calibrated one
    exp2 = fitted.experiment
    exp2.predict(["accel_z"])          # model channels at the drive's stamps
    exp2.compare()                     # model vs measurement report
    exp.diagnose()                     # which effect is missing
    exp.with_values(kfs=120_000.0)     # a new experiment with another vehicle

The effective speed (GPS speed times the fitted ``speed_scale``) and the time
base (the simulation clock of each stamp) are defined here once.

The layers (docs/architecture.md): the engines below (the solver, the aligned simulation,
:func:`halfcar.calibration.fit.calibrate`, :func:`halfcar.analysis.compare.compare`,
:func:`halfcar.analysis.diagnose.diagnose`) take plain values; this object is how the tools
above it (the CLI, :mod:`halfcar.loop.lab`, :mod:`halfcar.reports.story`) reach them, and
nothing below imports it. The residual monitor (:mod:`halfcar.analysis.residual_monitor`)
and the ROS nodes call the engines directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from halfcar.analysis.compare import compare
from halfcar.analysis.diagnose import diagnose
from halfcar.calibration.alignment import (
    SIM_RATE,
    T_REF,
    full_lead_t_ref,
    locate_bump,
    needs_full_lead,
    predict_channels,
    simulate_aligned,
)
from halfcar.calibration.fit import calibrate
from halfcar.calibration.measured_drive import Drive, FitError, drive_effects, scenario_drives
from halfcar.io.scenario import DEFAULT_FIT_PARAMETERS, DEFAULT_NUISANCE
from halfcar.roads.profiles import Road
from halfcar.sim.imu import ImuMount
from halfcar.sim.sensor_chain import SensorChain
from halfcar.vehicle.model import REST_FRACTION, settle_time
from halfcar.vehicle.params import PARAM_NAMES, VehicleParams

#: Nuisance term that stands for an unknown sensor chain's low-pass cutoff.
SENSOR_CUTOFF = "sensor_cutoff"


@dataclass(frozen=True)
class Experiment:
    """A measurement and its model (immutable; see the module docstring).

    Attributes
    ----------
    drives : the measured drives (:class:`halfcar.calibration.measured_drive.Drive`).
    vehicle, road : the car and the road every drive crosses.
    effects : effects in the model (:mod:`halfcar.effects` instances).
    mount : the IMU mount as known.
    sensor : the IMU's signal chain when known; None: unknown (its cutoff is fitted).
    nuisance : per drive, nuisance values (``t_bump``, biases, ``speed_scale``,
        ``sensor_cutoff``); empty until aligned or fitted.
    noise : per drive, channel -> white-noise std (empty: estimated from the data).
    parameters : model parameters a fit calibrates.
    nuisance_terms : nuisance terms a fit estimates (``sensor_cutoff`` is added when
        the sensor is unknown, see :meth:`terms`).
    bounds : name -> (lower, upper) of fitted parameters.
    max_evaluations : budget of model evaluations of a fit.
    sim_rate : the solver's fine rate (Hz).
    used : plain statements of what was taken from the scenario (channels, window, bounds).
    """

    drives: tuple
    vehicle: VehicleParams
    road: Road
    effects: tuple = ()
    mount: ImuMount = field(default_factory=ImuMount)
    sensor: SensorChain | None = None
    nuisance: tuple = ()
    noise: tuple = ()
    parameters: tuple = DEFAULT_FIT_PARAMETERS
    nuisance_terms: tuple = DEFAULT_NUISANCE
    bounds: dict = field(default_factory=dict)
    max_evaluations: int = 2000
    sim_rate: float = SIM_RATE
    used: tuple = ()

    def __post_init__(self):
        drives = (self.drives,) if isinstance(self.drives, Drive) else tuple(self.drives)
        if not drives:
            raise ValueError("an Experiment needs at least one drive")
        object.__setattr__(self, "drives", drives)
        object.__setattr__(self, "effects", tuple(self.effects))
        object.__setattr__(self, "nuisance", tuple(dict(n) for n in self.nuisance))
        object.__setattr__(self, "noise", tuple(dict(n) if n else {} for n in self.noise))
        object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "nuisance_terms", tuple(self.nuisance_terms))
        object.__setattr__(self, "bounds", dict(self.bounds or {}))
        object.__setattr__(self, "used", tuple(self.used))
        for name, seq in (("nuisance", self.nuisance), ("noise", self.noise)):
            if seq and len(seq) != len(drives):
                raise ValueError(f"Experiment.{name} has {len(seq)} entries for "
                                 f"{len(drives)} drive(s)")

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_scenario(cls, drives, scenario, *, effects=None, **changes) -> Experiment:
        """The experiment a scenario describes for ``drives`` (its window, channels, noise,
        mount, sensor chain, bounds and fit settings applied; see ``used``).

        Parameters
        ----------
        drives : a :class:`halfcar.calibration.measured_drive.Drive`, a list of them, an
            :class:`halfcar.sim.imu.ImuSeries` (raw IMU at the scenario's ``speed``) or a bag
            path (read on ``imu.topic``).
        scenario : :class:`halfcar.io.scenario.Scenario` or the path of a scenario YAML.
        effects : effects in the model (default: the scenario's ``effects``).
        changes : fields to change (:meth:`with_values`), e.g. ``max_evaluations``.
        """
        from pathlib import Path

        from halfcar.calibration.measured_drive import drive_from_imu
        from halfcar.io.scenario import Scenario, load_scenario
        from halfcar.sim.imu import ImuSeries

        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        if isinstance(drives, (str, Path)):
            from halfcar.io.bag_read import read_imu

            drives = read_imu(Path(drives), topic=scenario.imu.topic)
        if isinstance(drives, ImuSeries):
            drives = drive_from_imu(drives, scenario.speed,
                                    name=str(drives.meta.get("name", "drive")))
        if effects is None:
            from halfcar.effects.loader import build_effects

            effects = build_effects(scenario)
        ds, used = scenario_drives(drives, scenario)
        for p in changes.get("parameters", scenario.fit.parameters):
            if p not in PARAM_NAMES and "." not in p:
                raise FitError(f"unknown fit parameter {p!r}; known: {list(PARAM_NAMES)} or "
                               "'effect.param'")
        exp = cls(drives=tuple(ds), vehicle=scenario.vehicle, road=scenario.road,
                  effects=tuple(effects), mount=scenario.imu.mount, sensor=scenario.imu.sensor,
                  parameters=scenario.fit.parameters, nuisance_terms=scenario.fit.nuisance,
                  bounds=scenario.fit.bounds, max_evaluations=scenario.fit.max_evaluations,
                  used=tuple(used))
        return exp.with_values(**changes) if changes else exp

    def with_values(self, **values) -> Experiment:
        """A new experiment with fields changed; Table 3 names change the vehicle
        (``with_values(kfs=1.2e5, speed_scale=...)`` is not allowed: nuisances per drive go
        through ``nuisance=``)."""
        veh = {k: values.pop(k) for k in list(values) if k in PARAM_NAMES}
        out = replace(self, **values) if values else self
        if veh:
            out = replace(out, vehicle=out.vehicle.replace(**veh))
        return out

    # -- the shared definitions -----------------------------------------------------------
    @property
    def terms(self) -> tuple:
        """The nuisance terms a fit or diagnosis estimates: ``nuisance_terms``, plus the
        sensor's cutoff when the chain is unknown."""
        t = self.nuisance_terms
        if self.sensor is None and SENSOR_CUTOFF not in t:
            t = t + (SENSOR_CUTOFF,)
        return t

    def nuisance_of(self, i: int = 0) -> dict:
        """The nuisance values (name -> value) of drive ``i`` ({} when none)."""
        return dict(self.nuisance[i]) if self.nuisance else {}

    def effective_speed(self, i: int = 0) -> float:
        """Speed over the bump (m/s): the drive's stated speed times the fitted scale."""
        return float(self.drives[i].speed * self.nuisance_of(i).get("speed_scale", 1.0))

    def effects_of(self, i: int = 0) -> list:
        """The model inputs of drive ``i``: the experiment's effects plus the drive's measured
        speed when it has one (:func:`halfcar.calibration.measured_drive.drive_effects`)."""
        return drive_effects(self.drives[i], self.effects)

    def t_ref(self, i: int = 0) -> float:
        """Simulation time at which the front tyre meets the bump."""
        nu = self.nuisance_of(i)
        if needs_full_lead(self.effects_of(i)):
            return full_lead_t_ref(float(nu["t_bump"] - self.drives[i].t[0]), self.sim_rate)
        return T_REF

    def time_base(self, i: int = 0) -> np.ndarray:
        """The simulation clock (s) of each of drive ``i``'s stamps (before the latency)."""
        nu = self._aligned_nuisance(i)
        return self.drives[i].t - nu["t_bump"] + self.t_ref(i)

    def _aligned_nuisance(self, i):
        nu = self.nuisance_of(i)
        if "t_bump" not in nu:
            raise ValueError(f"drive {self.drives[i].name!r} is not aligned yet (no t_bump); "
                             "use .aligned() or .fit() first")
        return nu

    def aligned(self) -> Experiment:
        """A new experiment whose drives have a bump arrival time (located where missing)."""
        nus = []
        for i, d in enumerate(self.drives):
            nu = self.nuisance_of(i)
            if "t_bump" not in nu:
                nu["t_bump"] = locate_bump(d, self.vehicle, self.road, list(self.effects),
                                           self.mount, sim_rate=self.sim_rate,
                                           sensor=self.sensor)["t_bump"]
            nus.append(nu)
        return replace(self, nuisance=tuple(nus))

    # -- the model ------------------------------------------------------------------------
    def duration(self, i: int = 0) -> float:
        """Simulated time (s) drive ``i``'s analysis needs: to its last stamp, or, with a road
        feature and no effect acting before it, only until the body is at rest
        (:data:`halfcar.vehicle.model.REST_FRACTION` of the slowest mode left) after the rear tyre
        has left the last feature; past that end the prediction holds the resting state."""
        t_ref = self.t_ref(i)
        record = float(self.time_base(i)[-1]) + 0.1
        feats = self.road.features
        if feats and not needs_full_lead(self.effects_of(i)):
            span = feats[-1][1] - feats[0][0] + float(np.max(np.asarray(self.vehicle.wheelbase)))
            record = min(record, t_ref + span / self.effective_speed(i)
                         + settle_time(self.vehicle, REST_FRACTION))
        return max(record, t_ref + 1.0)

    def simulate(self, i: int = 0):
        """The model's response for drive ``i`` (aligned: front tyre at the bump at ``t_ref``),
        over :meth:`duration` (None for a drive without samples)."""
        if not self.drives[i].t.size:
            return None
        self._aligned_nuisance(i)
        return simulate_aligned(self.vehicle, self.road, [self.effective_speed(i)],
                                self.duration(i), self.effects_of(i), rate=self.sim_rate,
                                t_ref=self.t_ref(i))[0]

    def predict(self, channels=None, i: int = 0) -> dict:
        """Model channels at drive ``i``'s stamps, through the sensor chain."""
        d = self.drives[i]
        chans = list(d.channels) if channels is None else list(channels)
        return predict_channels(self.simulate(i), d.t, self._aligned_nuisance(i), chans,
                                self.effects_of(i), self.mount, self.t_ref(i), self.sensor)

    # -- the tools ------------------------------------------------------------------------
    def noisy_drives(self) -> list:
        """The drives with this experiment's noise per channel (new drives when it has one)."""
        return [d.with_noise(n) if n else d for d, n in
                zip(self.drives, self.noise or [{}] * len(self.drives), strict=True)]

    def calibrated(self, result) -> Experiment:
        """A new experiment with a fit result's vehicle, effects, nuisances, noise and road (an
        unknown road's fitted shape), at the solver rate the fit used (so it predicts what
        the fit predicted)."""
        rate = getattr(getattr(result, "problem", None), "sim_rate", None)
        road = getattr(result, "road", None)
        return replace(self, vehicle=result.vehicle, effects=tuple(result.effects),
                       road=self.road if road is None else road,
                       nuisance=tuple(result.nuisance),
                       noise=tuple(dict(s) for s in result.noise),
                       sim_rate=float(rate) if rate else self.sim_rate)

    def fit(self, parameters=None, **options):
        """Calibrate (:func:`halfcar.calibration.fit.calibrate`); the result's ``experiment`` is the
        calibrated experiment (vehicle, effects, nuisances and noise). ``options`` go to
        :func:`~halfcar.calibration.fit.calibrate` and override the experiment's settings."""
        drives = self.noisy_drives()
        kw = dict(effects=list(self.effects), nuisance=self.terms, mount=self.mount,
                  bounds=self.bounds or None, max_evaluations=self.max_evaluations,
                  sim_rate=self.sim_rate, sensor=self.sensor)
        if self.nuisance and all("t_bump" in n for n in self.nuisance):
            kw["t_bump0"] = [n["t_bump"] for n in self.nuisance]
            kw["nuisance0"] = list(self.nuisance)
        kw.update(options)
        res = calibrate(drives, self.vehicle, self.road,
                        list(self.parameters if parameters is None else parameters), **kw)
        res.experiment = self.calibrated(res)
        return res

    def compare(self, i: int = 0, **options):
        """Model vs measurement for drive ``i`` (:func:`halfcar.analysis.compare.compare`); aligned
        first (nuisance-only fit) when the experiment is not."""
        nu = self.nuisance_of(i) if self.nuisance else None
        return compare(self.drives[i], self.vehicle, self.road, effects=list(self.effects),
                       mount=self.mount, nuisance=nu if nu and "t_bump" in nu else None,
                       nuisance_terms=self.terms, sensor=self.sensor, **options)

    def diagnose(self, **options):
        """Which effect is missing (:func:`halfcar.analysis.diagnose.diagnose`; ``options`` such as
        ``candidates``, ``threshold``, ``refit``, ``progress`` go to it).

        The effects of this experiment are in the model, not candidates; the bounds used are
        those of the Table 3 parameters and of those effects. The diagnosis's ``experiment``
        is the calibrated base model (a new experiment)."""
        params = [p for p in self.parameters if "." not in p] or list(DEFAULT_FIT_PARAMETERS)
        active = {e.name for e in self.effects}
        bounds = {k: v for k, v in self.bounds.items()
                  if "." not in k or k.split(".", 1)[0] in active}
        diag = diagnose(self.noisy_drives(), self.vehicle, self.road,
                        effects=list(self.effects), mount=self.mount, sensor=self.sensor,
                        parameters=params, bounds=bounds or None, **options)
        diag.used = list(self.used)
        diag.experiment = self.calibrated(diag.base)
        return diag


__all__ = ["SENSOR_CUTOFF", "Experiment"]

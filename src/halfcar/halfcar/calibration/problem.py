"""The least-squares problem of a fit: its parameters in scaled space, residuals, Jacobian.

Model parameters (Table 3 names, ``"effect.param"``) and per-drive nuisances (bump arrival,
biases, speed scale, mount pitch, sensor cutoff) in a space where each moves O(1) over its
plausible range; residuals whitened per channel; every finite-difference column that needs a
simulation in one batched call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from halfcar.calibration.alignment import (
    IDEAL_SENSOR,
    SIM_RATE,
    T_BUMP_HALF_WINDOW,
    T_REF,
    _vehicle_key,
    effect_parameters,
    effect_value,
    effect_with,
    full_lead_t_ref,
    locate_bump,
    needs_full_lead,
    predict_channels,
    require_simulation,
    simulate_aligned,
    simulate_effect_groups,
)
from halfcar.calibration.measured_drive import FitError, drive_effects
from halfcar.io.scenario import DEFAULT_NUISANCE, ESTIMATE_CHANNELS, IMU_CHANNELS, NUISANCE_NAMES
from halfcar.roads.profiles import Road
from halfcar.sim.imu import ImuMount
from halfcar.sim.sensor_chain import ACCEL_GAIN_BOUND, CUTOFF_BOUNDS, CUTOFF_START, SensorChain
from halfcar.vehicle.model import REST_FRACTION
from halfcar.vehicle.model import settle_time as mode_settle_time
from halfcar.vehicle.params import PARAM_NAMES, PARAM_UNITS, VehicleParams

# forward-difference step in scaled coordinates (1e-4 gave 0.7 % truncation error on the
# speed-scale column with the exact solver; the solver is exact to ~1e-12, so 1e-5 is safe)
_FD_STEP = 1e-5
_UNITS = dict(PARAM_UNITS)


# -- parameters -----------------------------------------------------------------------------

@dataclass
class ParamSpec:
    """One coordinate of the fit vector and its transform to physical units."""

    name: str  # "kfs", "tire_damping.c", or "t_bump" etc.
    kind: str  # "vehicle", "effect", "nuisance"
    x0: float
    lower: float
    upper: float
    transform: str  # "log" or "lin"
    scale: float = 1.0
    drive: int | None = None  # nuisance terms belong to one drive
    unit: str = ""

    @property
    def label(self) -> str:
        """The coordinate's name, with ``[drive]`` for a per-drive nuisance term."""
        return self.name if self.drive is None else f"{self.name}[{self.drive}]"

    def to_z(self, x):
        """The solver's scaled coordinate of the physical value ``x`` (log or linear)."""
        if self.transform == "log":
            return math.log(x / self.x0)
        return (x - self.x0) / self.scale

    def to_x(self, z):
        """Physical value of the fit coordinate ``z``; an effect's parameter inside its bounds.

        The optimiser keeps ``z`` within ``to_z(lower) .. to_z(upper)``, but the round trip
        ``x0 * exp(log(lower / x0))`` can land an ulp outside (``v_knee = 0.00999...`` for a
        bound of 0.01), which the effect then refuses: clipped here, the one place. Other
        coordinates are not clipped: scans move the bump arrival beyond its window.
        """
        x = self.x0 * np.exp(z) if self.transform == "log" else self.x0 + self.scale * z
        return np.clip(x, self.lower, self.upper) if self.kind == "effect" else x

    def dx_dz(self, z):
        """``dx/dz`` of the unclipped transform (the clip moves a value by ulps only)."""
        return self.x0 * np.exp(z) if self.transform == "log" else self.scale


def _locate(drive, vehicle, road, effects, mount, sim_rate, sigma, sensor) -> float:
    """Starting bump arrival of one drive (:func:`locate_bump`).

    A drive with a measured speed profile is located at constant speed, first the
    profile's median speed, then the speed it has at that arrival (the front-to-rear
    delay is what the shift search matches); the fit then refines it with the profile.
    """
    prof = getattr(drive, "speed_profile", None)
    if prof is None:
        return locate_bump(drive, vehicle, road, effects, mount, sim_rate=sim_rate,
                           sigma=sigma, sensor=sensor)["t_bump"]
    # located at constant speed: without the drive's own speed effect (when given in effects)
    effects = [e for e in effects if getattr(e, "profile", None) is not prof]
    scale = drive.speed / max(float(np.median(prof.speed)), 1e-9)
    v = float(np.median(prof.speed_at(drive.t)))
    tb = None
    for _ in range(2):
        flat = drive.with_speed_profile(None)
        flat.speed = max(v * scale, 0.1)
        tb = locate_bump(flat, vehicle, road, effects, mount, sim_rate=sim_rate, sigma=sigma,
                         sensor=sensor)["t_bump"]
        v = float(prof.speed_at(tb))
    return tb


def road_specs(model) -> list[ParamSpec]:
    """Coordinates of a road of unknown shape (:class:`halfcar.roads.profiles.RoadModel`), in log
    space: ``road.height`` and ``road.length`` (m), ``road.ramp`` (share of the length)."""
    out = []
    for k in model.names:
        lo, hi = model.bounds[k]
        out.append(ParamSpec(f"road.{k}", "road", float(model.x0[k]), float(lo), float(hi),
                             "log", unit="1" if k == "ramp" else "m"))
    return out


def _default_bounds(name, x0):
    """Default physical bounds of a vehicle parameter: a factor 4 either way."""
    return x0 / 4.0, x0 * 4.0


def build_specs(parameters, vehicle: VehicleParams, effects, n_drives, nuisance, *,
                bounds=None, drive_kinds=(), t_bump0=(), mount_pitch0=0.0,
                sim_rate: float = SIM_RATE, cutoff0=None, nuisance0=None,
                drive_channels=None) -> list[ParamSpec]:
    """The fit vector's coordinates: shared model parameters then per-drive nuisances.

    ``nuisance0`` (per drive: name -> value, e.g. an earlier fit's ``nuisance``) gives
    starting values of nuisance terms other than ``t_bump`` (clipped inside their bounds).
    """
    bounds = dict(bounds or {})
    specs: list[ParamSpec] = []
    by_name = {e.name: e for e in effects}
    for p in parameters:
        if p in PARAM_NAMES:
            x0 = float(np.asarray(getattr(vehicle, p)))
            lo, hi = bounds.get(p, _default_bounds(p, x0))
            if not lo < x0 < hi:
                raise FitError(f"starting value of {p} ({x0:g}) is not inside its bounds "
                               f"[{lo:g}, {hi:g}]")
            if lo <= 0:
                raise FitError(f"bounds of {p} must be > 0 (a physical {p} is positive); "
                               f"got [{lo:g}, {hi:g}]")
            specs.append(ParamSpec(p, "vehicle", x0, lo, hi, "log", unit=_UNITS[p]))
        elif "." in p:
            ename, pname = p.split(".", 1)
            if ename not in by_name:
                raise FitError(f"fit parameter {p!r}: effect {ename!r} is not active; active "
                               f"effects: {sorted(by_name)}")
            eff = by_name[ename]
            spec = effect_parameters(eff).get(pname)
            if spec is None:
                raise FitError(f"fit parameter {p!r}: effect {ename!r} has no parameter "
                               f"{pname!r}; it has {sorted(effect_parameters(eff))}")
            x0 = effect_value(eff, pname)
            lo, hi = bounds.get(p, (float(spec.lower), float(spec.upper)))
            x0 = min(max(x0, lo), hi)
            if lo > 0:
                if x0 <= lo or x0 >= hi:
                    x0 = math.sqrt(lo * hi) if not math.isinf(hi) else lo * 2
                specs.append(ParamSpec(p, "effect", x0, lo, hi, "log",
                                       unit=getattr(spec, "unit", "")))
            else:
                span = hi - lo if math.isfinite(hi - lo) else max(abs(x0), 1.0)
                scale = max(span / 10.0, abs(x0) * 0.1, 1e-12)
                # a start on a bound makes trf's first step degenerate; one strictly inside
                # is kept as given: next to the off value (``near_off``) the model must be
                # the base, and 1e-3 of the span was not (braking's 0.008 m/s^2 cost a
                # 400 Hz drive +140 chi-square before its first step)
                if not lo < x0 < hi:
                    x0 = min(max(x0, lo + 1e-3 * span), hi - 1e-3 * span)
                specs.append(ParamSpec(p, "effect", x0, lo, hi, "lin", scale,
                                       unit=getattr(spec, "unit", "")))
        else:
            raise FitError(f"unknown fit parameter {p!r}; known: {list(PARAM_NAMES)} or "
                           "'effect.param'")
    for d in range(n_drives):
        kind = drive_kinds[d] if drive_kinds else "imu"
        # a nuisance term of a channel the drive does not have is not determined: left out
        chans = set(drive_channels[d]) if drive_channels else set(IMU_CHANNELS) | set(
            ESTIMATE_CHANNELS)
        for n in nuisance:
            if n == "t_bump":
                tb = float(t_bump0[d])
                specs.append(ParamSpec("t_bump", "nuisance", tb, tb - T_BUMP_HALF_WINDOW,
                                       tb + T_BUMP_HALF_WINDOW, "lin", 0.05, d, "s"))
            elif n == "accel_bias":
                axes = ("x", "z") if kind == "imu" else ("z",)
                have = {"x": "accel_x" in chans,
                        "z": bool({"accel_z", "vertical_acceleration"} & chans)}
                for ax in (a for a in axes if have[a]):
                    specs.append(ParamSpec(f"accel_bias_{ax}", "nuisance", 0.0, -3.0, 3.0,
                                           "lin", 0.05, d, "m/s^2"))
            elif n == "accel_gain":
                # an accelerometer's scale error (a phone's is ~1 % per axis): the measured
                # specific force is model + gain x (model - at-rest reading) + bias
                # (alignment.rest_reading: the dynamic part, so gain and offset separate); bounded,
                # for a larger error is a miscalibrated sensor, not a nuisance
                if kind == "imu":
                    for ax in ("x", "z"):
                        if f"accel_{ax}" in chans:
                            specs.append(ParamSpec(f"accel_gain_{ax}", "nuisance", 0.0,
                                                   -ACCEL_GAIN_BOUND, ACCEL_GAIN_BOUND, "lin",
                                                   0.005, d, "1"))
            elif n == "gyro_bias":
                if kind == "imu" and "gyro_y" in chans:
                    specs.append(ParamSpec("gyro_bias_y", "nuisance", 0.0, -0.3, 0.3, "lin",
                                           0.005, d, "rad/s"))
                elif kind != "imu" and "pitch" in chans and "pitch_bias" not in nuisance:
                    # an estimator turns gyro bias into pitch bias
                    specs.append(ParamSpec("pitch_bias", "nuisance", 0.0, -0.3, 0.3, "lin",
                                           0.005, d, "rad"))
            elif n == "pitch_bias":
                if kind == "estimate" and "pitch" in chans:
                    specs.append(ParamSpec("pitch_bias", "nuisance", 0.0, -0.3, 0.3, "lin",
                                           0.005, d, "rad"))
            elif n == "speed_scale":
                specs.append(ParamSpec("speed_scale", "nuisance", 1.0, 0.8, 1.25, "log",
                                       drive=d, unit="1"))
            elif n == "sensor_cutoff":
                # the IMU's internal low-pass, unknown: bounded, in log space; above 0.45 x the
                # simulation rate the fine grid cannot show it (the filter is then transparent)
                hi = min(CUTOFF_BOUNDS[1], 0.45 * sim_rate)
                lo = CUTOFF_BOUNDS[0]
                c0 = cutoff0 if cutoff0 is not None else CUTOFF_START
                c0 = min(max(float(c0), lo * 1.01), hi / 1.01)
                specs.append(ParamSpec("sensor_cutoff", "nuisance", c0, lo, hi, "log",
                                       drive=d, unit="Hz"))
            elif n == "mount_pitch":
                if kind == "imu":
                    specs.append(ParamSpec("mount_pitch", "nuisance", mount_pitch0,
                                           mount_pitch0 - 0.35, mount_pitch0 + 0.35, "lin",
                                           0.01, d, "rad"))
            else:
                raise FitError(f"unknown nuisance term {n!r}; known: {list(NUISANCE_NAMES)}")
    if nuisance0:
        for sp in specs:
            if sp.kind != "nuisance" or sp.name == "t_bump" or sp.drive >= len(nuisance0):
                continue
            v = (nuisance0[sp.drive] or {}).get(sp.name)
            if v is None or not math.isfinite(float(v)):
                continue
            span = sp.upper - sp.lower
            lo = sp.lower * 1.001 if sp.transform == "log" else sp.lower + 1e-3 * span
            hi = sp.upper / 1.001 if sp.transform == "log" else sp.upper - 1e-3 * span
            sp.x0 = float(min(max(float(v), lo), hi))
    return specs


class FitProblem:
    """Residuals and batched Jacobian of a calibration (library entry point for tools).

    Parameters
    ----------
    drives : measured drives (same vehicle, road and IMU mount).
    vehicle : starting vehicle.
    road : the road of every drive.
    parameters : model parameters to fit (Table 3 names or ``"effect.param"``).
    effects : active effect instances.
    nuisance : nuisance terms, see :data:`halfcar.io.scenario.NUISANCE_NAMES`.
    mount : IMU mount (position and orientation) as known.
    bounds : name -> (lower, upper) physical bounds.
    t_bump0 : starting bump arrival time per drive (found by :func:`locate_bump` if None).
    sim_rate : internal simulation rate (Hz).
    settle_time : seconds simulated after the rear tyre leaves the last road feature;
        later samples see the body at rest (None: until the car's slowest mode has decayed
        to :data:`halfcar.vehicle.model.REST_FRACTION`, :func:`halfcar.vehicle.model.settle_time`;
        ``math.inf``: to the end of the record).
    """

    def __init__(self, drives, vehicle: VehicleParams, road: Road, parameters=(), effects=(),
                 nuisance=DEFAULT_NUISANCE, mount: ImuMount | None = None, bounds=None,
                 t_bump0=None, sim_rate: float = SIM_RATE, settle_time: float | None = None,
                 sensor: SensorChain | None = None, nuisance0=None):
        self.drives = list(drives)
        if not self.drives:
            raise FitError("no drive to fit")
        self.vehicle = vehicle
        from halfcar.roads.profiles import RoadModel

        # a road of unknown shape: its parameters are coordinates of the fit
        # (halfcar.calibration.road_shape)
        self.road_model = road if isinstance(road, RoadModel) else None
        road = self.road_model.road if self.road_model is not None else road
        self.road = road
        self.effects = list(effects)
        self.mount = mount or ImuMount()
        self.sensor = sensor or IDEAL_SENSOR
        self.sim_rate = sim_rate
        self.channels = [list(d.channels) for d in self.drives]
        self.sigma = [d.noise_std() for d in self.drives]
        # per drive: channel -> coloured-noise model whitening that channel
        # (halfcar.calibration.noise_model)
        self.noise_models = [dict(getattr(d, "noise_model", None) or {}) for d in self.drives]
        # per drive: the effects its own measurement adds (a measured speed profile)
        self.extra_effects = [drive_effects(d, self.effects)[len(self.effects):]
                              for d in self.drives]
        if t_bump0 is None:
            t_bump0 = [_locate(d, vehicle, road, self.effects, self.mount, sim_rate, s,
                               self.sensor)
                       for d, s in zip(self.drives, self.sigma, strict=True)]
        self.nuisance = tuple(nuisance)
        self.specs = build_specs(list(parameters), vehicle, self.effects, len(self.drives),
                                 self.nuisance, bounds=bounds,
                                 drive_kinds=[d.kind for d in self.drives],
                                 t_bump0=t_bump0, mount_pitch0=float(self.mount.rpy[1]),
                                 sim_rate=sim_rate, cutoff0=self.sensor.cutoff_hz,
                                 nuisance0=nuisance0, drive_channels=self.channels)
        if self.road_model is not None:
            at = next((i for i, s in enumerate(self.specs) if s.kind == "nuisance"),
                      len(self.specs))
            self.specs[at:at] = road_specs(self.road_model)
        self._fixed_tb = list(t_bump0)
        self.lower = np.array([s.to_z(s.lower) if s.transform == "lin" or s.lower > 0 else -np.inf
                               for s in self.specs])
        self.upper = np.array([s.to_z(s.upper) if math.isfinite(s.upper) else np.inf
                               for s in self.specs])
        # simulate long enough for the earliest allowed bump arrival
        self.durations, self.t_refs = [], []
        # with an effect acting before the bump the simulation starts with the recording
        self.full_lead = needs_full_lead(self.effects)
        self.full_leads = [needs_full_lead(self.effects + x) for x in self.extra_effects]
        feats = road.features
        bump_len = (feats[-1][1] - feats[0][0]) if feats else 0.0
        if self.road_model is not None:
            bump_len = max(bump_len, self.road_model.max_length)
        L = float(np.max(np.asarray(vehicle.wheelbase)))
        for d, tb, lead in zip(self.drives, t_bump0, self.full_leads, strict=True):
            span = d.t[-1] - (tb - T_BUMP_HALF_WINDOW) + T_REF
            if feats and settle_time != math.inf:
                # after the rear tyre has left the last feature and the body has settled the
                # response is at rest: hold it instead of simulating a long tail
                v_min = 0.8 * d.speed
                span = min(span, T_REF + T_BUMP_HALF_WINDOW + (L + bump_len) / v_min
                           + (mode_settle_time(vehicle, REST_FRACTION) if settle_time is None
                              else settle_time))
            self.t_refs.append(T_REF)
            self.durations.append((d.t[-1] - d.t[0] + 0.1) if lead
                                  else max(span, T_REF + 1.0) + 0.1)
            # a Jacobian simulates one parameter set per fitted coordinate at once
            require_simulation(self.durations[-1], sim_rate, len(self.specs) + 1,
                               f"fit of drive {d.name!r}")
        self.n_evaluations = 0
        self.n_simulations = 0

    @property
    def names(self) -> list[str]:
        """The labels of the fitted coordinates, in solver order."""
        return [s.label for s in self.specs]

    @property
    def z0(self) -> np.ndarray:
        """The start in scaled coordinates (zeros: every coordinate at its start value)."""
        return np.zeros(len(self.specs))

    def unpack(self, z):
        """Physical values: (vehicle, effects, list of per-drive nuisance dicts)."""
        x = [s.to_x(zi) for s, zi in zip(self.specs, z, strict=True)]
        vch, ech = {}, {}
        nuis = [{"t_bump": tb} for tb in self._fixed_tb]
        for s, xi in zip(self.specs, x, strict=True):
            if s.kind == "vehicle":
                vch[s.name] = float(xi)
            elif s.kind == "effect":
                en, pn = s.name.split(".", 1)
                ech.setdefault(en, {})[pn] = float(xi)
            elif s.kind == "road":
                continue  # see road_at
            else:
                nuis[s.drive][s.name] = float(xi)
        vehicle = self.vehicle.replace(**vch) if vch else self.vehicle
        effects = [effect_with(e, **ech.get(e.name, {})) for e in self.effects]
        return vehicle, effects, nuis

    def road_at(self, z):
        """The road at fit vector ``z`` (the given road unless its shape is fitted)."""
        if self.road_model is None:
            return self.road
        return self.road_model.build({s.name.split(".", 1)[1]: float(s.to_x(zi))
                                      for s, zi in zip(self.specs, z, strict=True)
                                      if s.kind == "road"})

    def _road_key(self, z):
        if self.road_model is None:
            return ()
        return tuple(float(zi) for s, zi in zip(self.specs, z, strict=True) if s.kind == "road")

    def _sim_key(self, vehicle, effects, speed):
        ev = tuple((e.name, tuple(sorted((k, effect_value(e, k))
                                         for k in effect_parameters(e)))) for e in effects)
        return (_vehicle_key(vehicle), ev, speed)

    def residuals_batch(self, Z) -> np.ndarray:
        """Whitened residuals ``(model - data) / sigma`` for each row of ``Z`` -> (K, n)."""
        Z = np.atleast_2d(Z)
        unpacked = [self.unpack(z) for z in Z]
        road_keys = [self._road_key(z) for z in Z]
        roads = {}
        for z, rk in zip(Z, road_keys, strict=True):
            if rk not in roads:
                roads[rk] = self.road_at(z)
        rows = [[] for _ in Z]
        for di, d in enumerate(self.drives):
            keys, groups = {}, {}
            extra = self.extra_effects[di]
            for (veh, effs, nuis), rk in zip(unpacked, road_keys, strict=True):
                effs = effs + extra if extra else effs
                speed = d.speed * nuis[di].get("speed_scale", 1.0)
                t_ref = self.t_ref(di, nuis[di])
                key = self._sim_key(veh, effs, speed) + (t_ref, rk)
                if key not in keys:
                    grp = groups.setdefault(rk, [])
                    keys[key] = (rk, len(grp))
                    grp.append((veh, effs, speed, t_ref))
            responses = {rk: self._simulate_groups(g, di, roads[rk]) for rk, g in groups.items()}
            cache = {}
            for k, ((veh, effs, nuis), rk) in enumerate(zip(unpacked, road_keys, strict=True)):
                effs = effs + extra if extra else effs
                speed = d.speed * nuis[di].get("speed_scale", 1.0)
                t_ref = self.t_ref(di, nuis[di])
                g_rk, g_i = keys[self._sim_key(veh, effs, speed) + (t_ref, rk)]
                resp = responses[g_rk][g_i]
                pred = predict_channels(resp, d.t, nuis[di], self.channels[di], effs,
                                        self.mount, t_ref, self.sensor, cache)
                rows[k].extend(self.whiten(di, c, pred[c] - d.channels[c])
                               for c in self.channels[di])
        self.n_evaluations += len(Z)
        return np.array([np.concatenate(r) for r in rows])

    def whiten(self, di: int, c: str, r) -> np.ndarray:
        """Whitened residual of channel ``c`` of drive ``di`` from the SI residual ``r``
        (model - data): by its coloured-noise model when the drive has one, else by the
        white-noise std ``sigma``. The one place the residual is weighted."""
        nm = self.noise_models[di].get(c)
        return r / self.sigma[di][c] if nm is None else nm.whiten(r)

    def unwhiten(self, r) -> list[dict]:
        """Per drive: channel -> SI residual (model - data) behind the whitened vector ``r``."""
        out, off = [], 0
        for di, d in enumerate(self.drives):
            seg = {}
            for c in self.channels[di]:
                e = np.asarray(r[off:off + d.t.size])
                off += d.t.size
                nm = self.noise_models[di].get(c)
                seg[c] = e * self.sigma[di][c] if nm is None else nm.colour(e)
            out.append(seg)
        return out

    def raw_residuals(self, z) -> list[dict]:
        """Per drive: channel -> SI residual (model - data) at fit vector ``z``."""
        return self.unwhiten(self.residuals(z))

    def t_ref(self, di: int, nuis: dict) -> float:
        """Simulation time of the bump arrival for drive ``di``.

        Normally a constant (the output is shifted for other arrival times); with
        an effect that acts before the bump the simulation starts with the recording (or up
        to one step before it: :func:`~halfcar.calibration.alignment.full_lead_t_ref`), so
        ``t_ref`` follows ``t_bump``.
        """
        if self.full_leads[di]:
            return full_lead_t_ref(float(nuis["t_bump"] - self.drives[di].t[0]), self.sim_rate)
        return self.t_refs[di]

    def _simulate_groups(self, groups, di, road=None):
        """One response per (vehicle, effects, speed) group, batched where possible."""
        road = self.road if road is None else road
        self.n_simulations += len(groups)
        if not groups[0][1]:
            batch = VehicleParams.stack([g[0] for g in groups]) if len(groups) > 1 else groups[0][0]
            return simulate_aligned(batch, road, [g[2] for g in groups],
                                    self.durations[di], (), rate=self.sim_rate,
                                    t_ref=self.t_refs[di])
        return simulate_effect_groups(groups, road, self.durations[di], rate=self.sim_rate,
                                      t_ref=self.t_refs[di])

    def residuals(self, z) -> np.ndarray:
        """Whitened residuals (measured minus model over the noise) at scaled ``z``."""
        return self.residuals_batch(np.asarray(z)[None])[0]

    def jacobian(self, z, f0=None) -> np.ndarray:
        """Forward-difference Jacobian in scaled space from one batched evaluation."""
        z = np.asarray(z, float)
        p = z.size
        steps = np.full(p, _FD_STEP)
        # step away from the upper bound when a forward step would cross it
        steps = np.where(z + steps > self.upper, -steps, steps)
        Z = np.vstack([z] + [z + steps[i] * np.eye(p)[i] for i in range(p)]) if f0 is None else \
            np.vstack([z + steps[i] * np.eye(p)[i] for i in range(p)])
        R = self.residuals_batch(Z)
        if f0 is None:
            f0, R = R[0], R[1:]
        return ((R - f0[None]) / steps[:, None]).T

    def set_sigma(self, sigma):
        """Use per-drive noise std ``sigma`` (channel -> value) to whiten the residuals."""
        self.sigma = [dict(s) for s in sigma]


def _bias_free_chi(prob: FitProblem, R) -> np.ndarray:
    """(rows, drives) chi-square with each channel's mean removed (what free biases do)."""
    out = np.zeros((R.shape[0], len(prob.drives)))
    off = 0
    for di, d in enumerate(prob.drives):
        for _ in prob.channels[di]:
            seg = R[:, off:off + d.t.size]
            out[:, di] += np.sum((seg - seg.mean(axis=1, keepdims=True)) ** 2, axis=1)
            off += d.t.size
    return out


#: Arrival-time offsets (s) tried by :func:`profile_scan` around the constant-speed alignment.
PROFILE_OFFSETS = tuple(np.round(np.arange(-1.0, 0.301, 0.05), 3))


def profile_scan(prob: FitProblem, z0, say=None, offsets=PROFILE_OFFSETS):
    """Re-align the bump jointly with a speed-profile effect's first parameter.

    A constant-speed fit of a decelerating drive misplaces the bump by up to a
    second, beyond the ±0.3 s the local fit refines. For each of a few values of
    the effect's first fitted parameter and each arrival-time offset, one
    evaluation (biases removed); the best pair becomes the start and each
    drive's ``t_bump`` window is re-centred on its best arrival time. Only runs
    when an effect acts before the bump (:func:`needs_full_lead`).
    """
    z0 = np.array(z0, float)
    offsets = np.asarray(offsets, float)
    eff = [i for i, s in enumerate(prob.specs) if s.kind == "effect"]
    tbi = {s.drive: i for i, s in enumerate(prob.specs) if s.name == "t_bump"}
    if not (prob.full_lead and eff and tbi):
        return z0
    first = prob.specs[eff[0]]
    base = first.x0
    vals = sorted({min(max(f * base, first.lower), first.upper)
                   for f in (0.25, 0.5, 1.0, 1.5, 2.5, 4.0, 6.0)} - {0.0})
    rows, keys = [], []
    for v in vals:
        for o in offsets:
            z = z0.copy()
            z[eff[0]] = first.to_z(v)
            for i in tbi.values():
                z[i] = o / prob.specs[i].scale
            rows.append(z)
            keys.append((v, o))
    chi = _bias_free_chi(prob, prob.residuals_batch(np.array(rows))).reshape(len(vals),
                                                                             len(offsets), -1)
    best_o = chi.argmin(axis=1)  # (values, drives)
    total = np.take_along_axis(chi, best_o[:, None, :], axis=1)[:, 0, :].sum(axis=1)
    k = int(np.argmin(total))
    z0[eff[0]] = first.to_z(vals[k])
    for d, i in tbi.items():
        sp = prob.specs[i]
        tb = sp.x0 + float(offsets[best_o[k, d]])
        sp.x0, sp.lower, sp.upper = tb, tb - T_BUMP_HALF_WINDOW, tb + T_BUMP_HALF_WINDOW
        prob._fixed_tb[d] = tb
        z0[i] = 0.0
    if say:
        say(f"speed-profile scan: {first.name} = {vals[k]:g} {first.unit}, bump arrival "
            + ", ".join(f"{prob.specs[i].x0:.2f}" for i in tbi.values()) + " s")
    return z0


def coarse_start(prob: FitProblem, z0, factors=(0.25, 0.5, 1.0, 1.6, 2.5), max_rows=64):
    """Best start on a grid of effect-parameter values (biases removed per channel).

    Each effect parameter takes ``off + f (start - off)`` for ``f`` in
    ``factors`` (clipped to its bounds); the grid is the Cartesian product when
    it has at most ``max_rows`` points, else one parameter at a time. All
    points go through one :meth:`FitProblem.residuals_batch` call (batched
    simulations); per-channel means are removed before the chi-square, which
    is what free biases would do.
    """
    import itertools

    idx = [i for i, s in enumerate(prob.specs) if s.kind == "effect"]
    cands = []
    for i in idx:
        sp = prob.specs[i]
        eff = next(e for e in prob.effects if e.name == sp.name.split(".", 1)[0])
        pspec = effect_parameters(eff)[sp.name.split(".", 1)[1]]
        off = float(getattr(pspec, "off", 0.0))
        base = sp.x0 if sp.x0 != off else (off + 0.25 * (sp.upper - off)
                                           if math.isfinite(sp.upper) else off + 1.0)
        xs = sorted({min(max(off + f * (base - off), sp.lower), sp.upper) for f in factors})
        xs = [x for x in xs if (sp.transform != "log" or x > 0)]
        cands.append([sp.to_z(x) for x in xs])
    rows = []
    if np.prod([len(c) for c in cands]) <= max_rows:
        for combo in itertools.product(*cands):
            z = np.array(z0, float)
            z[idx] = combo
            rows.append(z)
    else:
        for j, i in enumerate(idx):
            for v in cands[j]:
                z = np.array(z0, float)
                z[i] = v
                rows.append(z)
    rows = np.clip(np.array(rows), prob.lower, prob.upper)
    R = prob.residuals_batch(rows)
    chi = _bias_free_chi(prob, R).sum(axis=1)  # per-channel means removed: free biases
    best = int(np.argmin(chi))
    return rows[best], float(np.sum(R[best] ** 2))



def t_bump_scan(prob: FitProblem, z0, n: int = 241, half: float = T_BUMP_HALF_WINDOW,
                drives=None):
    """Each drive's bump arrival on a grid of ``n`` points over ``+-half`` s about its
    start (biases removed), the best kept.

    A residual whitened by a coloured-noise model weighs the fast part of the response
    most, so its chi-square is sharp in ``t_bump`` and has side minima a local fit from
    a white fit's alignment does not leave; so has a drive sampled below the wheel hop
    (10 Hz) under a measured speed, located first at constant speed. At constant speed a
    shift of the arrival re-uses one simulation (the output is shifted); under a speed
    profile each grid point is a simulation of its own. ``drives``: the indices to scan
    (default all).
    """
    z0 = np.array(z0, float)
    tbi = {s.drive: i for i, s in enumerate(prob.specs) if s.name == "t_bump"
           and (drives is None or s.drive in drives)}
    if not tbi:
        return z0
    offs = np.linspace(-half, half, n)
    rows = np.repeat(z0[None], n, axis=0)
    for i in tbi.values():
        sp = prob.specs[i]
        rows[:, i] = np.clip((sp.x0 + offs - sp.x0) / sp.scale, prob.lower[i], prob.upper[i])
    chi = _bias_free_chi(prob, prob.residuals_batch(rows))  # (n, drives)
    for d, i in tbi.items():
        z0[i] = rows[int(np.argmin(chi[:, d])), i]
    return z0

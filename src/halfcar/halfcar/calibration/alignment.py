"""The model side of a drive: simulate it aligned to the data and predict what the sensor reports.

The front tyre meets the road's reference point at ``T_REF`` s of the simulation; the drive is
matched by a time shift of the output (the model is time-invariant and starts at rest), located
first by FFT cross-correlation (:func:`locate_bump`, linear in the samples), then refined as a
continuous nuisance. Effects with a speed profile move the arrival and are simulated per group.
"""

from __future__ import annotations

import math

import numpy as np

from halfcar.calibration.measured_drive import AlignmentError, Drive, FitError
from halfcar.common.blas import _single_threaded_blas
from halfcar.roads.profiles import Road
from halfcar.sim import effects_sim as nonlinear
from halfcar.sim.imu import ImuMount, ImuSeries
from halfcar.sim.response import Response
from halfcar.sim.sensor_chain import SensorChain, filter_signals, grid_rate, sample
from halfcar.sim.solver import simulate_road, time_grid
from halfcar.vehicle.model import REST_FRACTION, settle_time, state_space
from halfcar.vehicle.params import GRAVITY, PARAM_NAMES, VehicleParams

IDEAL_SENSOR = SensorChain()


def _vehicle_key(vehicle) -> tuple:
    """The vehicle's parameters as a tuple of floats (a fit keys thousands of them)."""
    out = []
    for k in PARAM_NAMES:
        v = getattr(vehicle, k)
        out.append(v if type(v) is float else float(np.asarray(v)))
    return tuple(out)


class _ResponseCache:
    """Single-member responses kept by what determines them: the vehicle's parameters, the
    effects (class and values), speed, start time, duration, rate and road.

    A fit evaluates the same parameter set more than once (a Jacobian's base point is the
    residual of the step just accepted; a refit starts where a screening ended): measured
    on a 30 s drive's diagnosis, 106 of 1016 simulated members were repeats. Bounded in
    bytes, least recently used dropped first; the arrays of a kept response are read-only,
    so no caller can alter what another will be handed. ``HALFCAR_SIM_CACHE_MB=0``
    switches it off.
    """

    def __init__(self, max_mb: float | None = None):
        import os
        from collections import OrderedDict

        mb = float(os.environ.get("HALFCAR_SIM_CACHE_MB", 64)) if max_mb is None else max_mb
        self.max_bytes = int(mb * 2**20)
        self._items: OrderedDict = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(vehicle, effects, speed, t_ref, duration, rate, road):
        """The cache key, or None when a part cannot be keyed (an unhashable road)."""
        try:
            hash(road)
        except TypeError:
            return None
        veh = _vehicle_key(vehicle)
        eff = tuple((type(e), tuple(sorted((k, effect_value(e, k))
                                           for k in effect_parameters(e)))) for e in effects)
        return (veh, eff, float(speed), float(t_ref), float(duration), float(rate), road)

    def get(self, key):
        if key is None or not self.max_bytes:
            return None
        r = self._items.get(key)
        if r is None:
            self.misses += 1
            return None
        self._items.move_to_end(key)
        self.hits += 1
        return r[0]

    def put(self, key, response):
        if key is None or not self.max_bytes or key in self._items:
            return
        import copy

        arrays = {k: a for k, a in vars(response).items() if isinstance(a, np.ndarray)}
        size = sum(a.nbytes for a in arrays.values())
        if size > self.max_bytes // 4:
            return
        kept = copy.copy(response)
        for k, a in arrays.items():
            setattr(kept, k, _kept_array(a))
        self._items[key] = (kept, size)
        self._bytes += size
        while self._bytes > self.max_bytes:
            _, (_, sz) = self._items.popitem(last=False)
            self._bytes -= sz

    def clear(self):
        self._items.clear()
        self._bytes = 0


def _kept_array(a: np.ndarray) -> np.ndarray:
    """A read-only array of ``a``'s values for the cache: a copy when ``a`` is a slice of a
    larger buffer (a batch member's states would keep the whole batch alive), else a view
    (the time grid and the road input every member shares: copying them per member cost
    as much as the rest of the cache)."""
    base = a
    while isinstance(base.base, np.ndarray):
        base = base.base
    c = np.array(a) if base is not a and base.nbytes > a.nbytes else a.view()
    c.flags.writeable = False
    return c


#: The process's simulation cache (:class:`_ResponseCache`).
SIM_CACHE = _ResponseCache()


#: Simulation time before the front tyre reaches the road's reference position (s).
T_REF = 0.5
#: Internal simulation rate (Hz): FOH-exact for the linear model, far above the IMU rate.
SIM_RATE = 500.0
#: Half-width of the bump-arrival window refined by least squares around the grid optimum (s).
T_BUMP_HALF_WINDOW = 0.3
#: Whitened chi-square gain a drive must show at its best alignment to count as crossing the bump.
DETECTION_CHI2 = 40.0
#: Mean correlation (over channels) of model and data a drive must show at that alignment.
DETECTION_CORRELATION = 0.3


def effect_parameters(effect) -> dict:
    """``name -> EffectParameter`` (default, lower, upper, unit, doc) of an effect instance."""
    return dict(getattr(effect, "parameters", {}) or {})


def effect_value(effect, pname: str) -> float:
    """Current value of an effect parameter (attribute, ``values`` mapping, or default)."""
    vals = getattr(effect, "values", None)
    if isinstance(vals, dict) and pname in vals:
        return float(vals[pname])
    if hasattr(effect, pname):
        return float(getattr(effect, pname))
    spec = effect_parameters(effect).get(pname)
    if spec is None:
        raise FitError(f"effect {effect.name!r} has no parameter {pname!r}; it has "
                       f"{sorted(effect_parameters(effect))}")
    return float(spec.default)


def effect_fit_parameters(effect) -> list[str]:
    """``"effect.param"`` names an effect's calibration fits by default."""
    return [f"{effect.name}.{k}" for k, spec in effect_parameters(effect).items()
            if getattr(spec, "fit", True)]


def effect_with(effect, **values):
    """A copy of ``effect`` with some parameters changed."""
    if not values:
        return effect
    if hasattr(effect, "replace"):
        return effect.replace(**values)
    import copy

    e = copy.copy(effect)
    vals = getattr(e, "values", None)
    if isinstance(vals, dict):
        e.values = {**vals, **values}
    else:
        for k, v in values.items():
            setattr(e, k, v)
    return e


# -- the model ------------------------------------------------------------------------------

#: float64 values held per simulated time step and parameter set (states, inputs, outputs,
#: the observation and the sensor chain's filtered copies): the memory guard's estimate.
_SIM_FLOATS_PER_STEP = 64


def require_simulation(duration: float, rate: float, batch: int, what: str) -> None:
    """Refuse (:class:`halfcar.common.budget.BudgetError`) a simulation the memory budget cannot
    hold,
    before anything is allocated."""
    from halfcar.common.budget import array_bytes, require

    n = int(max(duration, 0.0) * rate) + 1
    require(array_bytes(n, max(int(batch), 1), _SIM_FLOATS_PER_STEP),
            f"{what}: simulating {duration:.4g} s at {rate:g} Hz for {batch} parameter set(s)")


def road_reference(road: Road) -> float:
    """Road position (m) whose arrival time under the front tyre is ``t_bump``
    (:func:`halfcar.sim.effects_sim.reference_position`)."""
    return nonlinear.reference_position(road)


def needs_full_lead(effects) -> bool:
    """True when an effect acts before the bump (a speed profile or an external force), so the
    simulation must start with the recording instead of ``T_REF`` before the bump."""
    hooks = ("front_position", "longitudinal_acceleration")

    def before(e):
        if not hasattr(e, "overrides"):
            return False
        return (any(e.overrides(h) for h in hooks)
                or (e.overrides("external_force")
                    and not getattr(e, "external_force_from_road", False)))
    return any(before(e) for e in effects)


def full_lead_t_ref(lead: float, rate: float = SIM_RATE) -> float:
    """Simulation time of the bump arrival when the simulation holds the whole lead (an effect
    acting before the bump, :func:`needs_full_lead`): ``lead`` (s from the first sample to the
    arrival) rounded up to the grid phase of :data:`T_REF`.

    The simulation then starts with the recording or up to one step (``1 / rate``) before it,
    and the bump meets the same grid point as in the base model's simulation: interpolated
    from its ``rate`` grid, the same response on another phase differs (on a 400 Hz drive
    simulated at 200 Hz by chi-square +72, enough to keep an effect at its off value from
    reproducing the base model).
    """
    steps = math.ceil((float(lead) - T_REF) * rate - 1e-9)
    t_ref = T_REF + steps / rate
    return t_ref + 1.0 / rate if t_ref < lead else t_ref


def simulate_aligned(params: VehicleParams, road: Road, speeds, duration: float, effects=(),
                     *, rate: float = SIM_RATE, t_ref: float = T_REF) -> list[Response]:
    """Responses with the front tyre at the road's reference at ``t_ref`` s (default T_REF).

    ``params`` is a batch (or single) and ``speeds`` one speed per vehicle. With
    no effects the whole batch is one call of the linear solver; with effects
    (the same for every vehicle) :func:`simulate_effect_groups`.
    Returns one single-vehicle response per batch member.
    """
    n = params.batch_size or 1
    speeds = np.broadcast_to(np.asarray(speeds, float), (n,))
    ref = road_reference(road)
    if effects:
        groups = [(params if params.batch_size is None else params.unbatch(i), list(effects),
                   float(speeds[i])) for i in range(n)]
        return simulate_effect_groups(groups, road, duration, rate=rate, t_ref=t_ref)
    t = time_grid(duration, rate)
    members = [params if params.batch_size is None else params.unbatch(i) for i in range(n)]
    keys = [SIM_CACHE.key(members[i], (), speeds[i], t_ref, duration, rate, road)
            for i in range(n)]
    out = [SIM_CACHE.get(k) for k in keys]
    # Members of equal speed share one road time base: one (N,) front track and one road
    # input for the whole group (the solver's stacked path); a (B, N) track would make it
    # build a track and its kinks per member (a finite-difference Jacobian has one odd
    # speed, the speed-scale column, among a dozen equal ones).
    todo = np.array([r is None for r in out])
    for v in np.unique(speeds[todo]):
        idx = np.nonzero((speeds == v) & todo)[0]
        xf = ref + float(v) * (t - t_ref)
        if params.batch_size is None or idx.size == n:
            group = params
        else:
            group = VehicleParams.stack([members[int(i)] for i in idx])
        # exact for a polynomial road (the bump), the linear hold for a sampled one
        states, u = simulate_road(group, road, t, xf)
        # the state derivative of the whole group at once (each member's would build its
        # own matrices): the same per-member products, so the same bits
        with _single_threaded_blas():
            A, Bm = state_space(group)
            sdot = (states @ np.swapaxes(A, 1, 2)
                    + (u[None] if u.ndim == 2 else u) @ np.swapaxes(Bm, 1, 2))
        for k, i in enumerate(idx):
            ui = u[None] if u.ndim == 2 else u[k:k + 1]
            out[i] = Response(t=t, states=states[k:k + 1], u=ui, params=members[int(i)],
                              speed=float(v), front_position=xf, road=road,
                              _sdot=sdot[k:k + 1])
            SIM_CACHE.put(keys[i], out[i])
    return out


def batch_effects(effect_lists):
    """Stack the parameter values of equal effect lists into one list of batched effects."""
    first = effect_lists[0]
    out = []
    for j, e in enumerate(first):
        vals = {k: np.array([effect_value(el[j], k) for el in effect_lists])
                for k in effect_parameters(e)}
        out.append(type(e)(**vals))
    return out


def start_position(vehicle: VehicleParams, effects, speed: float, t_ref: float,
                   ref: float) -> float:
    """Front-tyre start position that brings it to ``ref`` at ``t_ref`` s.

    ``ref - speed * t_ref`` at constant speed; under an effect's speed profile
    (e.g. braking) the profile's own travel, so that ``t_bump`` always means the
    time the front tyre meets the bump.
    """
    prof = [e for e in effects if hasattr(e, "overrides") and e.overrides("front_position")]
    if not prof:
        return float(ref - speed * t_ref)
    from halfcar.effects import Context

    p = {k: v[:, None] for k, v in vehicle.arrays(1).items()}
    e = prof[0]
    ctx = Context(p=p, v=e.bind(1), batch=1, speed=speed, ref=ref)
    lead = getattr(e, "travel_before", None)
    if lead is not None:  # the profile knows its speed at the reference (braking)
        return float(ref - np.ravel(lead(ctx, float(t_ref), speed))[0])
    ctx.x0 = 0.0
    travelled = np.asarray(e.front_position(ctx, np.array([float(t_ref)]), 0.0, speed))
    return float(ref - travelled.ravel()[0])


def simulate_effect_groups(groups, road: Road, duration: float, *, rate: float = SIM_RATE,
                           t_ref: float = T_REF) -> list[Response]:
    """Responses for ``(vehicle, effects, speed)`` groups with effects active.

    Groups of equal speed (and ``t_ref``) go through one batched
    :func:`halfcar.sim.effects_sim.simulate_effects` call (vehicle batch plus batched
    effect values); a different speed needs its own call.
    """
    out = [None] * len(groups)
    keys = [None] * len(groups)
    batches = {}
    ref = road_reference(road)
    for i, g in enumerate(groups):
        # an optional 4th entry overrides t_ref (the simulation then starts elsewhere)
        tr = float(g[3]) if len(g) > 3 else t_ref
        keys[i] = SIM_CACHE.key(g[0], g[1], g[2], tr, duration, rate, road)
        out[i] = SIM_CACHE.get(keys[i])
        if out[i] is not None:
            continue
        x0 = start_position(g[0], g[1], float(g[2]), tr, ref)
        key = () if _steps_forces(g[1]) else (float(g[2]), x0)
        batches.setdefault(key + (tuple(e.name for e in g[1]),), []).append((i, float(g[2]), x0))
    for members in batches.values():
        idx = [m[0] for m in members]
        speeds = np.array([m[1] for m in members])
        x0s = np.array([m[2] for m in members])
        if len(idx) == 1:
            veh, effs = groups[idx[0]][0], list(groups[idx[0]][1])
        else:
            veh = VehicleParams.stack([groups[i][0] for i in idx])
            effs = batch_effects([groups[i][1] for i in idx])
        # With a state-dependent force, one call for every member: members of other speeds
        # (a Jacobian's speed-scale column) ride along with their own speed and start
        # instead of a second pass of the integrator's per-step loop, which costs about as
        # much as the whole batch. Without one (no loop) a speed of its own is cheaper: the
        # road's exact solution is then shared by the members of that speed.
        same = np.all(speeds == speeds[0]) and np.all(x0s == x0s[0])
        r = nonlinear.simulate_effects(veh, road, float(speeds[0]) if same else speeds, effs,
                                       duration=duration, rate=rate,
                                       x0=float(x0s[0]) if same else x0s)
        for k, i in enumerate(idx):
            out[i] = r.single(k) if len(idx) > 1 else r
            SIM_CACHE.put(keys[i], out[i])
    return out


def _steps_forces(effects) -> bool:
    """True when the effects need the integrator's per-step loop (a state-dependent force)."""
    return any(not getattr(e, "measurement_only", False) and hasattr(e, "overrides")
               and (e.overrides("force") or getattr(e, "n_states", 0)) for e in effects)


def rest_reading(mount: ImuMount) -> np.ndarray:
    """The accelerometer's reading (m/s^2, IMU frame) of the car at rest: gravity through the
    mount's rotation (``(0, 0, g)`` for a level mount).

    The ``accel_gain`` nuisance scales the reading about this point, i.e. the dynamic part
    only: scaled with gravity, a gain of the z axis and its offset were one direction
    (correlation -0.998 on every drive, since gain x gravity is a constant), and the gain
    could run to its bound traded against the offset.
    """
    g = np.array([0.0, 0.0, GRAVITY])
    if tuple(mount.rpy) == (0.0, 0.0, 0.0):
        return g
    return g @ mount.rotation.as_matrix()


def predict_channels(response: Response, drive_t, nuis: dict, channels, effects=(),
                     mount: ImuMount | None = None, t_ref: float = T_REF,
                     sensor: SensorChain | None = None, cache: dict | None = None) -> dict:
    """Model channels at the drive's sample times for given nuisance values.

    The body signals go through the sensor chain (:mod:`halfcar.sim.sensor_chain`): low-passed on
    the response's fine grid at ``sensor.cutoff_hz`` (or the fitted ``sensor_cutoff``
    nuisance), sampled at the stamps minus the latency, scaled and biased. ``cache``
    (a dict owned by the caller) reuses the fine-grid observation of one response.
    """
    mount = mount or ImuMount()
    sensor = sensor or IDEAL_SENSOR
    if "mount_pitch" in nuis:
        r, _, y = mount.rpy
        mount = ImuMount(position=mount.position, rpy=(r, float(nuis["mount_pitch"]), y))
    tau = np.asarray(drive_t, float) - nuis["t_bump"] + t_ref - sensor.latency
    # FitProblem simulates only until the body has settled after the bump: past the end the
    # response is at rest, so hold its last state.
    tau = np.minimum(tau, response.t[-1])
    fc = nuis.get("sensor_cutoff", sensor.cutoff_hz)
    fs = grid_rate(response.t)
    if fc is None or fc >= 0.45 * fs:
        obs = nonlinear.observe(response, tau, effects, mount)
    else:
        # observe on the fine grid from the start (the filter's state) to the last sample,
        # low-pass only the components the channels use, then point-sample
        comps = sorted({_COMPONENT[c] for c in channels})
        # the fine grid up to this drive's last sample; a cached observation shorter than
        # that (a caller with a later bump arrival came first) is recomputed, never held
        n_used = max(int(min(np.searchsorted(response.t, tau.max()) + 2, response.t.size)), 2)
        key = (id(response), mount, float(fc), tuple(comps))
        obs_f = None if cache is None else cache.get(key)
        if obs_f is not None and obs_f[0].size < n_used:
            obs_f = None
        if obs_f is None:
            raw_key = (id(response), mount)
            raw = None if cache is None else cache.get(raw_key)
            if raw is not None and raw["pitch"].shape[0] < n_used:
                raw = None
            if raw is None:
                raw = nonlinear.observe(response, response.t[:n_used], effects, mount)
                if cache is not None:
                    cache[raw_key] = raw
            # the components as columns of one array: one filter call instead of one each
            cols = np.stack([raw[k[0]] if k[1] is None else raw[k[0]][:, k[1]] for k in comps],
                            axis=1)
            tf = response.t[:raw["pitch"].shape[0]]
            filt = filter_signals(tf, {"all": cols}, sensor, fc)["all"]
            obs_f = (tf, {k: filt[:, j] for j, k in enumerate(comps)})
            if cache is not None:
                cache[key] = obs_f
        tf, filt = obs_f
        obs = {k: sample(tf, v, tau, sensor, latency=0.0) for k, v in filt.items()}
        obs = _ObsView(obs)
    scale, ab, gb = sensor.accel_scale, sensor.accel_bias, sensor.gyro_bias

    def axis(name, j):
        # a filtered view holds each component: read it, not a rebuilt (N, 3) array
        if isinstance(obs, _ObsView):
            return dict.__getitem__(obs, (name, j))
        return obs[name][:, j]

    out = {}
    rest = rest_reading(mount)
    for c in channels:
        if c == "accel_x":
            a = axis("accel", 0)
            out[c] = (scale[0] * (a + nuis.get("accel_gain_x", 0.0) * (a - rest[0]))
                      + ab[0] + nuis.get("accel_bias_x", 0.0))
        elif c == "accel_z":
            a = axis("accel", 2)
            out[c] = (scale[2] * (a + nuis.get("accel_gain_z", 0.0) * (a - rest[2]))
                      + ab[2] + nuis.get("accel_bias_z", 0.0))
        elif c == "gyro_y":
            out[c] = axis("gyro", 1) + gb[1] + nuis.get("gyro_bias_y", 0.0)
        elif c == "pitch":
            out[c] = obs["pitch"] + nuis.get("pitch_bias", 0.0)
        elif c == "vertical_acceleration":
            out[c] = obs["vertical_acceleration"] + nuis.get("accel_bias_z", 0.0)
        else:
            raise FitError(f"unknown channel {c!r}")
    return out


#: Observed component (signal, axis) behind each channel (the low-pass acts on these).
_COMPONENT = {"accel_x": ("accel", 0), "accel_z": ("accel", 2), "gyro_y": ("gyro", 1),
              "pitch": ("pitch", None), "vertical_acceleration": ("vertical_acceleration", None)}


class _ObsView(dict):
    """Filtered components, read like :func:`nonlinear.observe` output (``obs["accel"]``)."""

    def __getitem__(self, name):
        if name in ("accel", "gyro"):
            n = next(iter(self.values())).shape[0]
            out = np.full((n, 3), np.nan)
            for j in range(3):
                if (name, j) in self:
                    out[:, j] = dict.__getitem__(self, (name, j))
            return out
        return dict.__getitem__(self, (name, None))


# -- bump location ------------------------------------------------------------------------

def locate_bump(drive: Drive, vehicle: VehicleParams, road: Road, effects=(), mount=None, *,
                sim_rate: float = SIM_RATE, sigma: dict | None = None, step=None,
                sensor: SensorChain | None = None) -> dict:
    """Find when the front tyre meets the bump by a shift search of the model against the data.

    For each candidate arrival time on a grid (a quarter of the sample period),
    the model prediction (from ``vehicle``) is regressed on each demeaned
    measured channel with a free gain and offset; the whitened chi-square gain
    over a constant-only model is the detection statistic, summed over
    channels. The best grid point is returned with the statistic.

    Time and memory are linear in the samples: the data are spread onto a uniform
    grid (the adjoint of linear interpolation, so each sum is exact for the model
    interpolated linearly) and the three sums the regression needs
    (``sum y m``, ``sum m``, ``sum m^2`` over the samples, for every shift) are FFT
    cross-correlations. The request is checked against the memory budget
    (:mod:`halfcar.common.budget`) before anything is allocated.

    Raises
    ------
    FitError
        When no alignment explains the data better than noise (the drive never
        crosses the bump, or the bump is not in the recording); the message names
        the criterion that failed and its value.
    BudgetError
        When the shift grid would need more memory than the budget.
    """
    import scipy.signal

    from halfcar.common.budget import array_bytes, require

    sigma = sigma or drive.noise_std()
    chans = list(drive.channels)
    t = drive.t
    dt = float(np.median(np.diff(t)))
    h = float(step or dt / 4.0)
    speed = drive.speed
    L = float(np.max(np.asarray(vehicle.wheelbase)))
    event = L / speed
    # the front event must be in the record (the rear may fall after its end)
    s0 = t[0] - 0.5 * dt
    s_end = t[-1] - min(event, 1.0)
    n_shift = int(math.floor((s_end - s0) / h))
    if n_shift < 2:
        raise FitError(f"drive {drive.name!r}: {t[-1] - t[0]:.2f} s of data is too short to "
                       "contain a crossing of the bump")
    n_data = int(math.floor((t[-1] - t[0]) / h)) + 2
    n_model = n_data + n_shift - 1
    # model series (4 observed signals x 3 axes at most), splatted data, FFT work arrays
    require(array_bytes(n_model, 16) + array_bytes(n_data, 2 * len(chans) + 2)
            + array_bytes(2 * n_model, 6),
            f"bump location over {t[-1] - t[0]:.0f} s at a {1e3 * h:.3g} ms shift step "
            f"({n_shift} shifts; drive {drive.name!r})")
    feats = road.features
    bump_len = (feats[-1][1] - feats[0][0]) if feats else 0.0
    record = (t[-1] - s0) + T_REF + 0.1
    if needs_full_lead(effects) or not feats:
        duration = record
    else:
        # after the rear tyre has left the bump and the body has settled the response is
        # at rest: the model is held there (predict_channels), no long tail is simulated
        duration = min(record, T_REF + (L + bump_len) / (0.8 * speed)
                       + settle_time(vehicle, REST_FRACTION))
    resp = simulate_aligned(vehicle, road, [speed], max(duration, T_REF + 1.0), effects,
                            rate=sim_rate)[0]
    # model value at time tau after the arrival: f(tau_m), tau_m = tau0 + m h
    tau0 = (t[0] - s0) - (n_shift - 1) * h
    tau = tau0 + h * np.arange(n_model)
    f_all = predict_channels(resp, tau, {"t_bump": 0.0}, chans, effects, mount,
                             sensor=sensor)
    # data splatted on u_k = t0 + k h with linear-interpolation weights
    pos = (t - t[0]) / h
    k0 = np.minimum(np.floor(pos).astype(int), n_data - 2)
    w1 = pos - k0
    w0 = 1.0 - w1

    def splat(v):
        out = np.zeros(n_data)
        np.add.at(out, k0, w0 * v)
        np.add.at(out, k0 + 1, w1 * v)
        return out

    def corr(F, Y):  # C_j = sum_k Y_k F[k - j + n_shift - 1], j = 0..n_shift-1
        return scipy.signal.fftconvolve(F, Y[::-1], mode="valid")[::-1]

    ones = splat(np.ones(t.size))
    n = t.size
    gain = np.zeros(n_shift)
    corr_sum = np.zeros(n_shift)
    for c in chans:
        y = drive.channels[c] - drive.channels[c].mean()
        f = f_all[c]
        f_mean = f.mean()
        fc = f - f_mean  # conditioning: the regression is invariant to a constant in f
        sf = corr(fc, ones)
        sff = corr(fc * fc, ones)
        ym = corr(fc, splat(y))
        mm = np.maximum(sff - sf * sf / n, 0.0)
        scale_ok = mm > 1e-12 * max(float(np.max(mm)), 1e-300)
        g = np.where(scale_ok, ym ** 2 / np.where(scale_ok, mm, 1.0), 0.0)
        # only a positive gain is a physical match (a flipped sign is a different bump)
        g = np.where(ym > 0, g, 0.0)
        gain += g / sigma[c] ** 2
        corr_sum += np.where(scale_ok, ym / np.sqrt(np.where(scale_ok, mm, 1.0)
                                                    * (y @ y + 1e-300)), 0.0)
    grid = s0 + h * np.arange(n_shift)
    best = int(np.argmax(gain))
    stat = float(gain[best])
    corr_best = float(corr_sum[best] / len(chans))
    failed = []
    if stat < DETECTION_CHI2:
        failed.append(f"best chi-square gain {stat:.1f} < {DETECTION_CHI2:.0f}")
    if corr_best < DETECTION_CORRELATION:
        failed.append(f"correlation at the best alignment {corr_best:.2f} < "
                      f"{DETECTION_CORRELATION:.2f}")
    if failed:
        passed = []
        if stat >= DETECTION_CHI2:
            passed.append(f"chi-square gain {stat:.1f} passed")
        if corr_best >= DETECTION_CORRELATION:
            passed.append(f"correlation {corr_best:.2f} passed")
        raise AlignmentError(
            f"drive {drive.name!r} never crosses the bump: no alignment of the model with the "
            f"data beats noise ({' and '.join(failed)}"
            + (f"; {', '.join(passed)}" if passed else "") + "). Check the road in the "
            "scenario, the speed, or that the recording contains the bump.",
            statistic=stat, correlation=corr_best)
    return {"t_bump": float(grid[best]), "statistic": stat, "correlation": corr_best,
            "grid": grid, "gain": gain}


def simulate_drive(vehicle: VehicleParams, road: Road, speed: float, effects=(), *,
                   mount: ImuMount | None = None, rate: float = 10.0, noise=None,
                   t_bump: float = 2.0, duration: float = 10.0, seed: int | None = 0,
                   frame_id: str = "imu_link", sensor: SensorChain | None = None,
                   sim_rate: float = 1000.0) -> ImuSeries:
    """A synthetic measured drive: what the IMU reports when the front tyre meets the bump at
    ``t_bump`` (s on the recording's clock), with the same forward model the fit uses.

    ``noise`` is an :class:`~halfcar.sim.imu.ImuNoise` (default: none); ``sensor`` the IMU's
    signal chain (:class:`~halfcar.sim.sensor_chain.SensorChain`: low-pass at ``sim_rate``, stamp
    latency, scale and biases; default: ideal point sampling). With no effect and an ideal
    sensor this equals :func:`halfcar.sim.imu.synthesize_imu` of
    :func:`halfcar.sim.solver.simulate`.
    """
    from halfcar.sim.imu import ImuNoise

    mount = mount or ImuMount()
    noise = noise or ImuNoise()
    rng = np.random.default_rng(seed)
    # the simulation starts with the recording when an effect acts before the bump
    t_ref = full_lead_t_ref(t_bump, sim_rate) if needs_full_lead(effects) else T_REF
    sensor = sensor or IDEAL_SENSOR
    resp = simulate_aligned(vehicle, road, [speed], max(duration - t_bump, 0.0) + t_ref + 0.1,
                            effects, rate=sim_rate, t_ref=t_ref)[0]
    ts = np.arange(0.0, duration + 1e-12, 1.0 / rate)
    if noise.jitter_std:
        ts = np.sort(np.clip(ts + rng.normal(0.0, noise.jitter_std, ts.shape), 0.0, duration))
    ts = ts[rng.random(ts.shape) >= noise.drop_probability]
    if sensor.ideal:
        obs = nonlinear.observe(resp, ts - t_bump + t_ref, effects, mount)
        acc0, gyr0 = obs["accel"], obs["gyro"]
    else:
        from halfcar.sim.sensor_chain import sense

        fine = nonlinear.observe(resp, resp.t, effects, mount)
        acc0, gyr0, _ = sense(resp.t, fine["accel"], fine["gyro"], ts - t_bump + t_ref, sensor)
    acc = acc0 + np.asarray(noise.accel_bias) + rng.normal(0, noise.accel_std, acc0.shape)
    gyr = gyr0 + np.asarray(noise.gyro_bias) + rng.normal(0, noise.gyro_std, gyr0.shape)
    return ImuSeries(ts, acc, gyr, None, frame_id,
                     meta={"rate": rate, "mount": mount, "noise": noise, "t_bump": t_bump,
                           "speed": speed, "sensor": sensor})


"""Scenario file: what a user knows about a measured drive (YAML).

A scenario says which vehicle drove (some or all of Table 3's parameters),
how fast (as from GPS, possibly a little off), over which road, with which
IMU, which physical effects the model should include, and what to fit. The
time at which the front tyre meets the bump is deliberately *not* part of it:
:mod:`halfcar.calibration.fit` finds it from the data.

See ``docs/scenario.md`` for the schema with an example. :func:`load_scenario`
rejects unknown keys, missing required fields and wrong types with a message
naming the key and the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from halfcar.roads.profiles import Road, road_from_dict
from halfcar.sim.imu import ImuMount, ImuNoise
from halfcar.sim.sensor_chain import SensorChain, SensorError, sensor_from_dict
from halfcar.vehicle.params import PARAM_NAMES, ParameterError, VehicleParams


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file and the key."""


#: Nuisance terms the fitter knows (see :mod:`halfcar.calibration.fit`).
NUISANCE_NAMES = ("t_bump", "accel_bias", "gyro_bias", "speed_scale", "mount_pitch",
                  "pitch_bias", "sensor_cutoff", "accel_gain")
DEFAULT_NUISANCE = ("t_bump", "accel_bias", "gyro_bias", "speed_scale")
#: Channels a fit can use: raw IMU (default) or estimator output.
IMU_CHANNELS = ("accel_x", "accel_z", "gyro_y")
ESTIMATE_CHANNELS = ("pitch", "vertical_acceleration")
CHANNELS = IMU_CHANNELS + ESTIMATE_CHANNELS
DEFAULT_FIT_PARAMETERS = ("kfs", "krs", "bf", "br")


@dataclass(frozen=True)
class ImuSpec:
    """The IMU as the user knows it.

    rate : nominal sample rate (Hz), or None to take it from the data.
    topic : bag topic of ``sensor_msgs/Imu`` (None: the only Imu topic in the bag).
    mount : position/orientation on the body; ``mount_known`` says whether the
        user gave one (otherwise the CoG, level, is assumed).
    noise : per-channel white-noise std if known (used as the first weighting).
    sensor : the IMU's signal chain (:class:`halfcar.sim.sensor_chain.SensorChain`: internal
        low-pass, stamp latency, fusion lag, biases, scale) when the user states it;
        None: unknown (the analysis then fits the low-pass cutoff as a nuisance).
    """

    rate: float | None = None
    topic: str | None = None
    mount: ImuMount = field(default_factory=ImuMount)
    mount_known: bool = False
    noise: ImuNoise | None = None
    sensor: SensorChain | None = None


@dataclass(frozen=True)
class EffectSpec:
    """One physical effect named in the scenario, with parameter values."""

    name: str
    values: dict


@dataclass(frozen=True)
class FitSpec:
    """What to fit.

    parameters : model parameters: Table 3 names or ``"effect.param"``.
    bounds : name -> (lower, upper) in SI units; defaults per parameter.
    nuisance : nuisance terms (subset of :data:`NUISANCE_NAMES`).
    channels : measured channels the residual is built from.
    window : optional (start, end) of the measurement to use (s, on the data's clock).
    max_evaluations : budget of model evaluations (Jacobian columns included); when spent,
        fit reports its best-so-far result as "not converged".
    """

    parameters: tuple[str, ...] = DEFAULT_FIT_PARAMETERS
    bounds: dict = field(default_factory=dict)
    nuisance: tuple[str, ...] = DEFAULT_NUISANCE
    channels: tuple[str, ...] | None = None
    window: tuple[float, float] | None = None
    max_evaluations: int = 2000


@dataclass(frozen=True)
class Scenario:
    """Everything the user states about one or more drives (one vehicle, one road)."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    vehicle_defaulted: tuple[str, ...] = PARAM_NAMES
    speed: float = 4.57 / 3.6
    road: Road | None = None
    imu: ImuSpec = field(default_factory=ImuSpec)
    effects: tuple[EffectSpec, ...] = ()
    effect_files: tuple[Path, ...] = ()
    fit: FitSpec = field(default_factory=FitSpec)
    source: str = "<scenario>"

    def notes(self) -> list[str]:
        """Plain statements about defaults the user did not give (for the report)."""
        out = []
        if self.vehicle_defaulted:
            out.append("vehicle parameters not given, Table 3 defaults used: "
                       + ", ".join(self.vehicle_defaulted))
        if not self.imu.mount_known:
            out.append("IMU mount not given: assumed at the CoG, level")
        if self.effect_files and not self.effects:
            out.append("effect_files given without effects: the effects they define are "
                       "loaded as diagnosis candidates, not added to the model (name them "
                       "under effects: to add them)")
        if self.imu.sensor is None:
            out.append("IMU sensor chain not given: diagnose and lab estimate its low-pass "
                       "cutoff (sensor_cutoff nuisance; add it to fit.nuisance to fit it too)")
        return out

    def to_dict(self) -> dict:
        """JSON/YAML-able form (round-trips through :func:`scenario_from_dict`)."""
        m = self.imu.mount
        d = {
            "vehicle": self.vehicle.to_dict(),
            "speed": float(self.speed),
            "road": self.road.to_dict() if self.road is not None else None,
            "imu": {
                "rate": self.imu.rate, "topic": self.imu.topic,
                **({"mount": {"position": list(m.position),
                              "rpy_deg": [math.degrees(a) for a in m.rpy]}}
                   if self.imu.mount_known else {}),
            },
            "effects": [{"name": e.name, **({"values": dict(e.values)} if e.values else {})}
                        for e in self.effects],
            "effect_files": [str(p) for p in self.effect_files],
            "fit": {
                "parameters": list(self.fit.parameters),
                "bounds": {k: list(v) for k, v in self.fit.bounds.items()},
                "nuisance": list(self.fit.nuisance),
                **({"channels": list(self.fit.channels)} if self.fit.channels else {}),
                **({"window": list(self.fit.window)} if self.fit.window else {}),
                "max_evaluations": self.fit.max_evaluations,
            },
        }
        if self.imu.noise is not None:
            d["imu"]["noise"] = {"accel_std": self.imu.noise.accel_std,
                                 "gyro_std": self.imu.noise.gyro_std}
        if self.imu.sensor is not None:
            d["imu"]["sensor"] = self.imu.sensor.to_dict()
        return d


# -- schema -----------------------------------------------------------------------------

_TOP_KEYS = {"vehicle", "speed", "road", "imu", "effects", "effect_files", "fit", "name",
             "description"}
_REQUIRED = ("speed", "road")
_IMU_KEYS = {"rate", "topic", "mount", "noise", "sensor"}
_MOUNT_KEYS = {"position", "rpy_deg", "rpy"}
_NOISE_KEYS = {"accel_std", "gyro_std"}
_FIT_KEYS = {"parameters", "bounds", "nuisance", "channels", "window", "max_evaluations"}
_EFFECT_KEYS = {"name", "values"}


class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, msg: str):
        raise ScenarioError(f"{self.source}: {key}: {msg}")

    def mapping(self, value, key):
        if not isinstance(value, dict):
            self.fail(key, f"must be a mapping; got {type(value).__name__} {value!r}")
        return value

    def keys(self, mapping, allowed, key):
        unknown = sorted(set(map(str, mapping)) - set(allowed))
        if unknown:
            where = f"{key}." if key else ""
            self.fail(where + unknown[0],
                      f"unknown key {unknown[0]!r}; allowed here: {sorted(allowed)}")

    def number(self, value, key, *, positive=False, allow_none=False):
        if value is None and allow_none:
            return None
        if isinstance(value, str):  # YAML 1.1 reads 1e6 (no dot) as a string
            from halfcar.common.node_parameters import ConfigError, as_number

            try:
                value = as_number(value, key)
            except ConfigError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number; got {value!r}")
        v = float(value)
        if not math.isfinite(v) or (positive and v <= 0):
            self.fail(key, f"must be finite{' and > 0' if positive else ''}; got {value!r}")
        return v

    def vector(self, value, key, n):
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(key, f"must be a list of {n} numbers; got {value!r}")
        return tuple(self.number(v, f"{key}[{i}]") for i, v in enumerate(value))

    def string(self, value, key, allow_none=False):
        if value is None and allow_none:
            return None
        if not isinstance(value, str) or not value:
            self.fail(key, f"must be a non-empty string; got {value!r}")
        return value

    def strings(self, value, key):
        if isinstance(value, str):
            value = [s.strip() for s in value.split(",") if s.strip()]
        if not isinstance(value, (list, tuple)):
            self.fail(key, f"must be a list of names; got {value!r}")
        return tuple(self.string(v, f"{key}[{i}]") for i, v in enumerate(value))


#: Largest scenario / vehicle YAML read (bytes): checked before parsing, as a YAML parse takes
#: ~60x its size in memory (a 29 MB file took 1.9 GB). ``HALFCAR_MAX_YAML_BYTES`` overrides it.
MAX_YAML_ENV = "HALFCAR_MAX_YAML_BYTES"
MAX_YAML_BYTES_DEFAULT = 1_000_000


def _max_yaml_bytes() -> int:
    import os

    text = os.environ.get(MAX_YAML_ENV, "").strip()
    if not text:
        return MAX_YAML_BYTES_DEFAULT
    try:
        return int(float(text))
    except ValueError:
        raise ScenarioError(f"{MAX_YAML_ENV}: expected a number of bytes, got {text!r}") from None


def _read_yaml(path: Path):
    """Parsed YAML of ``path``; a ScenarioError naming the file for bad bytes or bad YAML."""
    import yaml

    size, limit = path.stat().st_size, _max_yaml_bytes()
    if size > limit:
        raise ScenarioError(f"{path}: {size} bytes, over the {limit} bytes a scenario "
                            "or vehicle file may have (they are a few kB; is it the right "
                            f"file?); set {MAX_YAML_ENV} to raise the limit")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}): is it a YAML "
                            "file?") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None


def load_scenario(path) -> Scenario:
    """Read and validate a scenario YAML file.

    Raises
    ------
    ScenarioError
        For a missing file, invalid YAML, unknown keys, missing required fields
        or wrong types; the message names the file and the key.
    """

    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found")
    data = _read_yaml(path)
    if data is None:
        data = {}
    return scenario_from_dict(data, source=str(path), base_dir=path.parent)


def scenario_from_dict(data, *, source: str = "<scenario>", base_dir=None) -> Scenario:
    """Validate a scenario given as a mapping (the parsed YAML).

    Parameters
    ----------
    data : the parsed YAML (top-level mapping).
    source : the file's name, in every error message.
    base_dir : the folder relative ``effect_files`` are resolved against.

    Returns
    -------
    Scenario
        The checked scenario; a bad field raises :class:`ScenarioError` naming it and its value.
    """
    c = _Ctx(source)
    c.mapping(data, "(top level)")
    c.keys(data, _TOP_KEYS, "")
    for key in _REQUIRED:
        if key not in data:
            c.fail(key, "required field is missing")
    vehicle, defaulted = _vehicle_of(c, data, source)
    speed = c.number(data["speed"], "speed", positive=True)
    road = _road_of(c, data, source)
    imu = _imu_of(c, data, source)
    effects = _effects_of(c, data)
    files = _effect_files_of(c, data, base_dir)
    fit = _fit_of(c, data, effects)
    return Scenario(vehicle=vehicle, vehicle_defaulted=defaulted, speed=speed, road=road,
                    imu=imu, effects=tuple(effects), effect_files=tuple(files), fit=fit,
                    source=source)


def _vehicle_of(c: _Ctx, data, source: str) -> tuple[VehicleParams, tuple]:
    """``vehicle:``: the given Table 3 names over the defaults, and the names defaulted."""
    vdata = c.mapping(data.get("vehicle") or {}, "vehicle")
    c.keys(vdata, PARAM_NAMES, "vehicle")
    values = {k: c.number(v, f"vehicle.{k}") for k, v in vdata.items()}
    try:
        vehicle = VehicleParams(**values)
    except ParameterError as exc:
        raise ScenarioError(f"{source}: vehicle: {exc}") from None
    defaulted = tuple(k for k in PARAM_NAMES if k not in values)
    return vehicle, defaulted


def _road_of(c: _Ctx, data, source: str) -> Road:
    """``road:``: a road type and its numeric fields."""
    rdata = dict(c.mapping(data["road"], "road"))
    for k, v in rdata.items():
        if k != "type" and k != "class":
            c.number(v, f"road.{k}")
    try:
        road = road_from_dict(rdata)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"{source}: road: {exc}") from None
    return road


def _imu_of(c: _Ctx, data, source: str) -> ImuSpec:
    """``imu:``: rate, topic, mount (rad or degrees), noise and signal chain."""
    idata = c.mapping(data.get("imu") or {}, "imu")
    c.keys(idata, _IMU_KEYS, "imu")
    mount, known = ImuMount(), False
    if idata.get("mount") is not None:
        mdata = c.mapping(idata["mount"], "imu.mount")
        c.keys(mdata, _MOUNT_KEYS, "imu.mount")
        if "rpy" in mdata and "rpy_deg" in mdata:
            c.fail("imu.mount", "give either rpy (rad) or rpy_deg (deg), not both")
        pos = c.vector(mdata.get("position", [0, 0, 0]), "imu.mount.position", 3)
        if "rpy_deg" in mdata:
            rpy = tuple(math.radians(a) for a in c.vector(mdata["rpy_deg"], "imu.mount.rpy_deg",
                                                          3))
        else:
            rpy = c.vector(mdata.get("rpy", [0, 0, 0]), "imu.mount.rpy", 3)
        mount, known = ImuMount(position=pos, rpy=rpy), True
    noise = None
    if idata.get("noise") is not None:
        ndata = c.mapping(idata["noise"], "imu.noise")
        c.keys(ndata, _NOISE_KEYS, "imu.noise")
        noise = ImuNoise(**{k: c.number(v, f"imu.noise.{k}", positive=True)
                            for k, v in ndata.items()})
    sensor = None
    if idata.get("sensor") is not None:
        try:
            sensor = sensor_from_dict(idata["sensor"])
        except SensorError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
    return ImuSpec(rate=c.number(idata.get("rate"), "imu.rate", positive=True, allow_none=True),
                   topic=c.string(idata.get("topic"), "imu.topic", allow_none=True),
                   mount=mount, mount_known=known, noise=noise, sensor=sensor)


def _effects_of(c: _Ctx, data) -> list:
    """``effects:``: a list of names or ``{name, values}`` (or the ``{name: values}`` form)."""
    effects = []
    edata = data.get("effects") or []
    if isinstance(edata, dict):  # {name: {param: value}} shorthand
        edata = [{"name": k, "values": v or {}} for k, v in edata.items()]
    if not isinstance(edata, list):
        c.fail("effects", f"must be a list of effects; got {edata!r}")
    for i, e in enumerate(edata):
        key = f"effects[{i}]"
        if isinstance(e, str):  # "name" or "name:param=value,..." as on the command line
            from halfcar.effects.base import EffectError
            from halfcar.effects.registry import parse_spec_string

            try:
                name, vals = parse_spec_string(e)
            except EffectError as exc:
                c.fail(key, str(exc))
            e = {"name": name, "values": vals}
        c.mapping(e, key)
        c.keys(e, _EFFECT_KEYS, key)
        if "name" not in e:
            c.fail(f"{key}.name", "required field is missing")
        vals = c.mapping(e.get("values") or {}, f"{key}.values")
        effects.append(EffectSpec(c.string(e["name"], f"{key}.name"),
                                  {k: c.number(v, f"{key}.values.{k}") for k, v in vals.items()}))
    return effects


def _effect_files_of(c: _Ctx, data, base_dir) -> list[Path]:
    """``effect_files:``: the user's effect files, relative ones against ``base_dir``."""
    files = []
    for i, f in enumerate(data.get("effect_files") or []):
        p = Path(c.string(f, f"effect_files[{i}]"))
        if not p.is_absolute() and base_dir is not None:
            # a relative path stays in the scenario's folder (symlinks resolved): a scenario
            # someone sent cannot point at code elsewhere on the machine by `../`
            base = Path(base_dir).resolve()
            if base not in (Path(base_dir) / p).resolve().parents:
                c.fail(f"effect_files[{i}]", f"{str(f)!r} leaves the scenario's folder {base}; "
                       "give an absolute path if you mean a file elsewhere")
            p = Path(base_dir) / p
        if not p.is_file():
            c.fail(f"effect_files[{i}]", f"file not found: {p}")
        files.append(p)
    return files


def _fit_of(c: _Ctx, data, effects) -> FitSpec:
    """``fit:``: parameters (Table 3 names or ``effect.param``), bounds, nuisance, channels,
    window and evaluation budget."""
    fdata = c.mapping(data.get("fit") or {}, "fit")
    c.keys(fdata, _FIT_KEYS, "fit")
    params = c.strings(fdata.get("parameters", list(DEFAULT_FIT_PARAMETERS)), "fit.parameters")
    effect_names = {e.name for e in effects}
    for i, p in enumerate(params):
        if "." in p:
            ename = p.split(".", 1)[0]
            if ename not in effect_names:
                c.fail(f"fit.parameters[{i}]",
                       f"{p!r} refers to effect {ename!r}, which is not in effects: "
                       f"{sorted(effect_names)}")
        elif p not in PARAM_NAMES:
            c.fail(f"fit.parameters[{i}]",
                   f"unknown parameter {p!r}; known: {list(PARAM_NAMES)} or 'effect.param'")
    bdata = c.mapping(fdata.get("bounds") or {}, "fit.bounds")
    bounds = {}
    for k, v in bdata.items():
        if k not in params:
            c.fail(f"fit.bounds.{k}", f"bounds given for {k!r}, which is not fitted "
                                      f"(fit.parameters: {list(params)})")
        lo, hi = c.vector(v, f"fit.bounds.{k}", 2)
        if not lo < hi:
            c.fail(f"fit.bounds.{k}", f"lower bound must be < upper; got {[lo, hi]}")
        bounds[k] = (lo, hi)
    nuisance = c.strings(fdata.get("nuisance", list(DEFAULT_NUISANCE)), "fit.nuisance")
    for i, n in enumerate(nuisance):
        if n not in NUISANCE_NAMES:
            c.fail(f"fit.nuisance[{i}]", f"unknown nuisance term {n!r}; known: "
                                         f"{list(NUISANCE_NAMES)}")
    channels = None
    if fdata.get("channels") is not None:
        channels = c.strings(fdata["channels"], "fit.channels")
        for i, ch in enumerate(channels):
            if ch not in CHANNELS:
                c.fail(f"fit.channels[{i}]", f"unknown channel {ch!r}; known: {list(CHANNELS)}")
        if set(channels) & set(IMU_CHANNELS) and set(channels) & set(ESTIMATE_CHANNELS):
            c.fail("fit.channels", "mix raw IMU channels and estimator channels in one fit "
                                   "is not supported; choose one family")
    window = None
    if fdata.get("window") is not None:
        window = c.vector(fdata["window"], "fit.window", 2)
        if not window[0] < window[1]:
            c.fail("fit.window", f"start must be < end; got {list(window)}")
    max_eval = fdata.get("max_evaluations", 2000)
    if isinstance(max_eval, bool) or not isinstance(max_eval, int) or max_eval < 1:
        c.fail("fit.max_evaluations", f"must be a positive integer; got {max_eval!r}")
    return FitSpec(parameters=params, bounds=bounds, nuisance=nuisance, channels=channels,
                   window=window, max_evaluations=max_eval)


def write_vehicle_yaml(params: VehicleParams, path, *, force: bool = False,
                       header: str | None = None, extra: dict | None = None) -> Path:
    """Write ``vehicle:`` with all 12 Table 3 names; refuses to overwrite unless ``force``."""
    import yaml

    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; not overwriting it (use --force to replace)")
    doc = {"vehicle": {k: float(np.asarray(v)) for k, v in params.to_dict().items()}}
    if extra:
        doc.update(extra)
    text = yaml.safe_dump(doc, sort_keys=False)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def read_vehicle_yaml(path) -> tuple[VehicleParams, list[str]]:
    """The one reader of vehicle YAML files: ``(vehicle, names given in the file)``.

    Accepts a ``vehicle:`` mapping (what ``halfcar fit``/``lab`` write, a scenario) or a
    top-level mapping of Table 3 names (the DOE's vehicle files); names missing from the
    file keep their Table 3 value. Errors name the file and the key.
    """

    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: vehicle file not found")
    data = _read_yaml(path)
    c = _Ctx(str(path))
    c.mapping(data if data is not None else {}, "(top level)")
    data = data or {}
    key = "vehicle"
    if "vehicle" in data:
        vdata = c.mapping(data["vehicle"], "vehicle")
    elif data and set(map(str, data)) <= set(PARAM_NAMES):
        vdata, key = data, "(top level)"
    else:
        c.fail("vehicle", "required field is missing (a 'vehicle:' mapping of Table 3 names, "
                          "or those names at the top level)")
    if not vdata:
        c.fail(key, "no vehicle parameters found")
    c.keys(vdata, PARAM_NAMES, "vehicle" if key == "vehicle" else "")
    prefix = "vehicle." if key == "vehicle" else ""
    try:
        v = VehicleParams(**{k: c.number(x, f"{prefix}{k}") for k, x in vdata.items()})
    except ParameterError as exc:
        raise ScenarioError(f"{path}: vehicle: {exc}") from None
    return v, sorted(vdata)


def load_vehicle_yaml(path) -> VehicleParams:
    """Read a vehicle YAML (:func:`read_vehicle_yaml`); missing names -> Table 3."""
    return read_vehicle_yaml(path)[0]


def load_alignment(path) -> list:
    """The per-drive alignment a calibrated YAML's ``alignment:`` holds (``halfcar fit``
    writes it): ``[{drive, t_start, t_end, n_samples, nuisance: {name: value}}]``; empty
    when the file has none."""
    path = Path(path)
    data = _read_yaml(path) or {}
    c = _Ctx(str(path))
    out = []
    for i, a in enumerate(data.get("alignment") or []):
        c.mapping(a, f"alignment[{i}]")
        nu = c.mapping(a.get("nuisance") or {}, f"alignment[{i}].nuisance")
        out.append({"drive": c.string(a.get("drive"), f"alignment[{i}].drive"),
                    **{k: c.number(a.get(k), f"alignment[{i}].{k}")
                       for k in ("t_start", "t_end", "n_samples")},
                    "nuisance": {k: c.number(v, f"alignment[{i}].nuisance.{k}")
                                 for k, v in nu.items()}})
    return out


def load_calibrated_effects(path) -> dict:
    """``effect name -> {param: value}`` from a calibrated YAML's ``effects:`` (may be empty)."""

    path = Path(path)
    data = _read_yaml(path) or {}
    c = _Ctx(str(path))
    out = {}
    for i, e in enumerate(data.get("effects") or []):
        c.mapping(e, f"effects[{i}]")
        name = c.string(e.get("name"), f"effects[{i}].name")
        vals = c.mapping(e.get("values") or {}, f"effects[{i}].values")
        out[name] = {k: c.number(v, f"effects[{i}].values.{k}") for k, v in vals.items()}
    return out

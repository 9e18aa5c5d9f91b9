"""The independent hit-rate set: drives, their answer key, and what the data can show.

Independent of ``hidden_cases``: the effects, magnitudes, speeds, sensor chains and
scenario errors are chosen here from the physics. A :class:`Case` builds its drive with
:func:`build` (a bag and a scenario on disk) and says, from the generator alone, whether its
effect is identifiable from such data (:func:`identifiability`).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .car import Car, integrate
from .effects import Bump, Effects
from .sensor import CHAINS, measure
from .writer import write_bag, write_scenario

KMH = 1 / 3.6
#: The effect's parameter count in the diagnosis' library (k in its BIC penalty).
LIBRARY_K = {"tire_damping": 2, "damper_asymmetry": 1, "coulomb_friction": 2,
             "progressive_spring": 2, "tire_enveloping": 1, "wheel_liftoff": 1,
             "sensor_offset": 2, "sensor_tilt": 1, "braking_pitch": 2}
#: The diagnosis' threshold: an effect is named when dBIC < -10.
THRESHOLD = 10.0


@dataclass(frozen=True)
class Case:
    """One drive: ``effect`` (the verdict expected; None for a control) and its physics.

    vehicle_error : relative error of the scenario's vehicle against the truth per parameter
        (scenario = truth * (1 + e)); None draws +-10 % on kfs, krs, bf, br from the seed.
    truth : factors on Table 3 for the true car (default: the Table 3 SUV itself).
    chain_changes : ``(field, value)`` pairs replacing fields of the sensor chain (ablations:
        e.g. ``(("jitter", 0.0),)``); part of the label.
    also : further hidden library effects (a two-effect drive names both).
    settle : seconds recorded after the rear axle has left the bump.
    min_duration : the drive lasts at least this long (s); the default keeps slow and fast
        drives alike in length, 0 gives the shortest drive holding run-in, bump and settle.
    """

    name: str
    effect: str | None
    effects: Effects = field(default_factory=Effects)
    magnitude: str = "-"
    speed: float = 4.57 * KMH
    chain: str = "phone10_lpf20"
    seed: int = 0
    vehicle_error: dict | None = None
    truth: tuple = ()
    chain_changes: tuple = ()
    #: further hidden effects the diagnosis should name besides ``effect`` (two-effect drives)
    also: tuple = ()
    settle: float = 4.0
    min_duration: float = 8.0

    @property
    def sensor(self):
        """The sensor chain of this drive (before its per-drive draw of the cutoff)."""
        return replace(CHAINS[self.chain], **dict(self.chain_changes))

    @property
    def car(self) -> Car:
        base = Car()
        return base.with_(**{k: getattr(base, k) * f for k, f in self.truth})

    @property
    def expected(self) -> str:
        return self.effect or "none"

    @property
    def expected_all(self) -> tuple:
        """Every hidden library effect (``effect`` then ``also``); empty for a control."""
        return ((self.effect,) if self.effect else ()) + tuple(self.also)

    @property
    def rate(self) -> float:
        return self.sensor.rate

    @property
    def label(self) -> str:
        extra = "".join(f" {k}={v}" for k, v in self.chain_changes)
        return f"{self._identity}{extra}"

    @property
    def _identity(self) -> str:
        return f"{self.name} {self.magnitude} {self.speed:.2f}m/s {self.chain} s{self.seed}"

    @property
    def stream(self) -> int:
        """Seed of this drive's random draws: the seed and the drive's identity, so biases,
        stamps, bump time and vehicle errors differ between drives of one seed (an ablation's
        ``chain_changes`` keep the draws, so it differs from its drive only in what it says)."""
        return zlib.crc32(self._identity.encode()) ^ (self.seed * 7919)


#: Strong and moderate magnitude of each effect (label, Effects).
MAGNITUDES = {
    "tire_damping": [("ct=3000", Effects(tyre_damping_front=3000.0, tyre_damping_rear=3000.0)),
                     ("ct=1500", Effects(tyre_damping_front=1500.0, tyre_damping_rear=1500.0))],
    "damper_asymmetry": [("R=3", Effects(rebound_ratio=3.0)),
                         ("R=1.8", Effects(rebound_ratio=1.8))],
    "coulomb_friction": [("F=200N", Effects(friction_front=200.0, friction_rear=200.0)),
                         ("F=100N", Effects(friction_front=100.0, friction_rear=100.0))],
    "progressive_spring": [("k3=4e7", Effects(cubic_front=4e7, cubic_rear=4e7)),
                           ("k3=1.5e7", Effects(cubic_front=1.5e7, cubic_rear=1.5e7))],
    "tire_enveloping": [("l=0.20m", Effects(patch_length=0.20)),
                        ("l=0.12m", Effects(patch_length=0.12))],
    "wheel_liftoff": [("unilateral", Effects(unilateral_tyre=True))],
    "sensor_offset": [("x=0.8,z=0.3", Effects(sensor_x=0.8, sensor_z=0.3)),
                      ("x=0.4,z=0.15", Effects(sensor_x=0.4, sensor_z=0.15))],
    "sensor_tilt": [("2.3deg", Effects(sensor_tilt=0.04)), ("1.1deg", Effects(sensor_tilt=0.02))],
    "braking_pitch": [("a=2.0", Effects(decel=2.0, cg_height=0.7)),
                      ("a=0.5", Effects(decel=0.5, cg_height=0.7))],
}
#: Speeds (m/s) per effect: 1-10 m/s; lift-off needs speed to happen at all, braking room.
SPEEDS = {"wheel_liftoff": [5.0, 8.0, 10.0], "braking_pitch": [6.0, 10.0]}
DEFAULT_SPEEDS = [4.57 * KMH, 3.0, 6.0, 10.0]
#: The second control's true car: kfs and bf 20 % above Table 3, which its scenario states.
CONTROL_TRUTH = (("kfs", 1.2), ("bf", 1.2))


def controls(chain: str, seed: int, speed: float = 4.57 * KMH) -> list[Case]:
    """The two controls: noise only (the scenario's vehicle is the truth), and a car 20 % off
    the scenario's in kfs and bf (a different drive, not just a different starting guess)."""
    zero = {k: 0.0 for k in ("kfs", "krs", "bf", "br")}
    off = {**zero, **{k: 1.0 / f - 1.0 for k, f in CONTROL_TRUTH}}
    return [Case("noise_only", None, speed=speed, chain=chain, seed=seed, vehicle_error=zero),
            Case("vehicle_20pct_off", None, speed=speed, chain=chain, seed=seed,
                 vehicle_error=off, truth=CONTROL_TRUTH)]


def full_set(seeds=(0, 1), chains=tuple(CHAINS)) -> list[Case]:
    """Every effect x magnitudes x speeds x seeds x sensor chains, plus the controls."""
    out = []
    for chain in chains:
        for seed in seeds:
            for eff, mags in MAGNITUDES.items():
                for label, fx in mags:
                    for v in SPEEDS.get(eff, DEFAULT_SPEEDS):
                        out.append(Case(eff, eff, fx, label, v, chain, seed))
            for v in (4.57 * KMH, 6.0):
                out += controls(chain, seed, v)
    return out


def quick_set() -> list[Case]:
    """~10 min: the strong magnitude of each effect at one speed, 10 Hz 20 Hz-low-pass phone,
    lift-off and tyre damping also at 100 Hz, both controls."""
    out = controls("phone10_lpf20", 0)
    for eff, mags in MAGNITUDES.items():
        v = SPEEDS.get(eff, [3.0])[0]
        chain = "phone100_lpf40" if eff == "wheel_liftoff" else "phone10_lpf20"
        out.append(Case(eff, eff, mags[0][1], mags[0][0], v, chain, 0))
    out.append(Case("tire_damping", "tire_damping", MAGNITUDES["tire_damping"][0][1],
                    "ct=3000", 3.0, "phone100_lpf40", 0))
    return out


def fourteen(seed: int = 7) -> list[Case]:
    """The 14 drives of issue 9's "Why", with new seeds (the check run outside the project):
    both controls, a tyre-damping drive at 100 Hz, rebound 3x compression at 6 m/s, and one
    drive of every other effect, all through a phone chain with a ~20 Hz low-pass.

    ``seed`` 7 is the held-out set; other seeds are its variants (other draws of the noise,
    biases, scale errors, bump time, vehicle error and cutoff)."""
    s = seed
    m = {k: v[0] for k, v in MAGNITUDES.items()}

    def case(eff, v, chain="phone10_lpf20", mag=None):
        label, fx = mag or m[eff]
        return Case(eff, eff, fx, label, v, chain, s)

    return [
        *controls("phone10_lpf20", s),
        case("tire_damping", 3.0, "phone100_lpf40"),
        case("damper_asymmetry", 6.0),
        case("damper_asymmetry", 4.57 * KMH, mag=MAGNITUDES["damper_asymmetry"][1]),
        case("tire_damping", 6.0),
        case("coulomb_friction", 3.0),
        case("progressive_spring", 3.0),
        case("tire_enveloping", 3.0),
        case("tire_enveloping", 3.0, "phone100_lpf40"),
        case("wheel_liftoff", 8.0, "phone100_lpf40"),
        case("sensor_offset", 4.57 * KMH),
        case("sensor_tilt", 4.57 * KMH),
        case("braking_pitch", 6.0),
    ]


SETS = {"quick": quick_set, "fourteen": fourteen, "full": full_set}

# -- building a drive -------------------------------------------------------------------------


def _drive_plan(case: Case, car: Car):
    rng = np.random.default_rng([case.stream, 1])
    t_bump = float(rng.uniform(1.0, 2.5))
    duration = max(case.min_duration, t_bump + (0.4 + car.wheelbase) / case.speed + case.settle)
    err = case.vehicle_error
    if err is None:
        err = {k: float(rng.uniform(-0.1, 0.1)) for k in ("kfs", "krs", "bf", "br")}
    gps = case.speed * (1.0 + float(rng.normal(0.0, 0.02)))
    return t_bump, duration, err, gps


def simulate(case: Case, car: Car | None = None, *, effects: Effects | None = None,
             rtol: float = 1e-8, **changes):
    """The motion and the phone's samples of ``case`` (``effects`` overrides the case's)."""
    car = car or case.car
    fx = case.effects if effects is None else effects
    t_bump, duration, _, _ = _drive_plan(case, car)
    t_bump = changes.get("t_bump", t_bump)
    chain = changes.get("chain", case.sensor)
    motion = integrate(car, fx, Bump(), speed=changes.get("speed", case.speed), t_bump=t_bump,
                       duration=duration, rtol=rtol, atol=rtol * 1e-2)
    return motion, measure(motion, fx, chain, seed=case.stream)


def build(case: Case, folder, chain=None) -> dict:
    """Write the drive of ``case`` to ``folder``: ``drive_bag/`` and ``scenario.yaml``.

    ``chain`` (a :class:`SensorChain`) replaces the case's, for experiments.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    car = case.car
    motion, samples = simulate(case, car, **({"chain": chain} if chain else {}))
    _, _, err, gps = _drive_plan(case, car)
    chain = samples.truth["chain"]
    bag = write_bag(folder / "drive_bag", samples,
                    noise=(chain.accel_noise, chain.gyro_noise))
    vehicle = {k: getattr(car, k) * (1.0 + e) for k, e in err.items()}
    scen = write_scenario(folder / "scenario.yaml", vehicle=vehicle, speed=gps, bump=Bump(),
                          rate=chain.rate, name=f"independent drive {case.label}")
    return {"bag": bag, "scenario": scen, "motion": motion, "samples": samples,
            "airborne": motion.airborne, "cutoff": chain.cutoff}


# -- what the data can show -------------------------------------------------------------------

CHANNELS = ("accel_x", "accel_z", "gyro_y")


def _channels(samples) -> np.ndarray:
    a, g = samples.truth["accel"], samples.truth["gyro"]
    return np.stack([a[:, 0], a[:, 2], g[:, 1]], axis=1)


def _after_calibration(d: np.ndarray, basis: list[np.ndarray], sigma: np.ndarray) -> float:
    """``chi2`` of the whitened signature ``d`` left after least squares on ``basis``."""
    y = (d / sigma).ravel()
    A = np.stack([(b / sigma).ravel() for b in basis], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ coef
    return float(r @ r)


def identifiability(case: Case) -> dict:
    """Is the effect visible in such data at all, and does the sensor's bandwidth mimic one?

    The *signature* is the difference, at the same stamps and through the same chain
    (noiseless), between the drive with its effect and without. What a calibration of the
    base model cannot absorb is its part orthogonal to the base model's local sensitivities
    (kfs, krs, bf, br, the bump time, the speed, a constant per channel, and the low-pass
    cutoff when the chain has one: the tools fit it, not knowing it), whitened by the
    chain's noise: ``chi2_after``. The effect is called identifiable when
    ``chi2_after > 2 (10 + k ln n)`` (twice what dBIC < -10 needs, for margin over noise
    draws). This is a necessary condition, linearised, and blind to confusion between
    candidates. ``lpf_chi2`` is the same for the sensor's low-pass itself (with vs without
    it, effect on): what an unmodelled sensor bandwidth leaves for some effect to imitate.
    """
    car = case.car
    m_on, s_on = simulate(case, car)
    y_on = _channels(s_on)
    chain = s_on.truth["chain"]
    sigma = np.array([chain.accel_noise, chain.accel_noise, chain.gyro_noise])
    base_fx = replace(Effects(), cg_height=case.effects.cg_height)
    _, s_off = simulate(case, car, effects=base_fx)
    y_off = _channels(s_off)
    t_bump = _drive_plan(case, car)[0]
    basis = [np.repeat(np.eye(3)[[i]], len(y_off), axis=0) for i in range(3)]
    for name in ("kfs", "krs", "bf", "br"):
        _, s = simulate(case, car.with_(**{name: getattr(car, name) * 1.05}), effects=base_fx)
        basis.append(_channels(s) - y_off)
    basis.append(_channels(simulate(case, car, effects=base_fx, t_bump=t_bump + 0.01)[1]) - y_off)
    basis.append(_channels(simulate(case, car, effects=base_fx, speed=case.speed * 1.02)[1])
                 - y_off)
    m_off = simulate(case, car, effects=base_fx)[0]
    if case.sensor.cutoff is not None:
        # The tools do not know the phone's low-pass: its cutoff is a fitted nuisance, and
        # what it can absorb of a signature (an enveloping patch also softens the bump) is
        # not evidence of the effect.
        faster = replace(case.sensor, cutoff=case.sensor.cutoff * 1.1)
        basis.append(_channels(measure(m_off, base_fx, faster, seed=case.stream)) - y_off)
    n = y_on.size
    out = {"n": n, "airborne": m_on.airborne, "cutoff": chain.cutoff}
    no_lpf = replace(chain, cutoff=None)
    s_raw = measure(m_on, case.effects, no_lpf, seed=case.stream)
    out["lpf_chi2"] = (_after_calibration(y_on - _channels(s_raw), basis, sigma)
                       if chain.cutoff is not None else 0.0)
    if case.effect is None:
        out.update(chi2_raw=0.0, chi2_after=0.0, identifiable=True,
                   why="control: nothing to find")
        return out
    d = y_on - y_off
    raw = float(np.sum((d / sigma) ** 2))
    after = _after_calibration(d, basis, sigma)
    need = 2 * (THRESHOLD + LIBRARY_K[case.effect] * math.log(n))
    # Not only linearised: the base model seen through a low-pass of any cutoff in
    # CUTOFF_SCAN (the tools fit it over such a range) may imitate the effect outright.
    scan = after
    if case.sensor.cutoff is not None and case.effect not in ("sensor_tilt", "sensor_offset"):
        for fc in CUTOFF_SCAN:
            chain_c = replace(case.sensor, cutoff=fc / _drawn_factor(case))
            y_c = _channels(measure(m_off, base_fx, chain_c, seed=case.stream))
            scan = min(scan, _after_calibration(y_on - y_c, basis, sigma))
    ok = after > need and scan > need
    if case.effect == "wheel_liftoff" and not m_on.airborne:
        ok, why = False, "the tyres never unload at this speed: there is no lift-off to see"
    elif ok:
        why = f"signature chi2 {min(after, scan):.0f} after calibration > {need:.0f}"
    elif after > need:
        why = (f"signature chi2 {after:.0f} after calibration > {need:.0f}, but a low-pass of "
               f"another cutoff leaves only {scan:.0f}: the base model seen through it "
               "imitates the effect (the cutoff is unknown to the tools)")
    else:
        why = (f"signature chi2 {after:.0f} after calibration (raw {raw:.0f}) < {need:.0f}: "
               + _reason(case))
    out.update(chi2_raw=raw, chi2_after=after, identifiable=bool(ok), why=why)
    return out


#: Low-pass cutoffs (Hz) over which :func:`identifiability` looks for a sensor bandwidth that
#: imitates the effect (the tools fit the cutoff from 2 Hz up).
CUTOFF_SCAN = tuple(float(x) for x in np.geomspace(3.0, 60.0, 16))


def _drawn_factor(case: Case) -> float:
    """The factor by which this drive's draw scales the chain's nominal cutoff."""
    rng = np.random.default_rng(case.stream)
    drawn = case.sensor.drawn(rng)
    return float(drawn.cutoff / case.sensor.cutoff)


def _reason(case: Case) -> str:
    if case.effect == "tire_damping":
        return "it damps the 16-17 Hz wheel hop, which the phone's rate/low-pass hides"
    if case.effect in ("sensor_tilt", "braking_pitch"):
        return "mostly a constant on accel_x, which the accelerometer bias absorbs"
    if case.effect in ("progressive_spring", "coulomb_friction", "damper_asymmetry"):
        return "the suspension barely moves at this speed; calibration absorbs the rest"
    return "below the noise once calibration has absorbed what it can"

"""DOE responses from the batched simulator, in chunks that bound memory.

Each run of a design is one vehicle of a batch; every scenario (road and
speed) is one :func:`halfcar.sim.solver.simulate` call per chunk. Only the scalar
responses are kept, never the trajectories, so a 729-run DOE needs the memory
of one chunk.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from halfcar.doe import iso2631
from halfcar.roads.profiles import ParabolicBump, Road, road_from_dict
from halfcar.sim.solver import DEFAULT_SPEED, simulate
from halfcar.vehicle.model import state_space
from halfcar.vehicle.params import VehicleParams

#: name -> (unit, description). The first two are the paper's responses.
RESPONSES = {
    "peak_acceleration": ("m/s^2", "peak |vertical acceleration| of the body at the CoG"),
    "peak_pitch": ("rad", "peak |pitch angle| of the body"),
    "wk_rms": ("m/s^2", "ISO 2631-1 Wk-weighted RMS vertical acceleration over the run"),
    "vdv": ("m/s^1.75", "ISO 2631-1 vibration dose value (Wk-weighted, 4th power)"),
    "peak_travel": ("m", "peak |suspension travel| about static, worst axle"),
    "peak_tyre_load": ("N", "peak |dynamic tyre load|, worst axle"),
    "tyre_load_ratio": ("1", "peak |dynamic tyre load| / static tyre load, worst axle "
                              "(road holding: at 1 an unloading tyre would leave the road)"),
}
PAPER_RESPONSES = ("peak_acceleration", "peak_pitch")
#: Default sample rate of DOE runs (Hz): the bump peaks move < 0.01 % against 10 kHz.
DOE_RATE = 500.0


@dataclass(frozen=True)
class Manoeuvre:
    """One manoeuvre: a road driven at a constant speed (m/s) (a DOE run condition; not
    :class:`halfcar.io.scenario.Scenario`, which is what a user knows about a measured drive)."""

    road: Road = field(default_factory=ParabolicBump)
    speed: float = DEFAULT_SPEED
    duration: float | None = None
    name: str = ""

    def __post_init__(self):
        if not (np.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"scenario speed must be finite and > 0 m/s; got {self.speed!r}")
        if not self.name:
            kind = self.road.to_dict().get("type", "road")
            object.__setattr__(self, "name", f"{kind}@{3.6 * self.speed:.2f}km/h")

    @classmethod
    def from_dict(cls, d: dict) -> Manoeuvre:
        d = dict(d)
        road = road_from_dict(d.pop("road", {"type": "bump"}))
        if "speed_kmh" in d:
            d["speed"] = float(d.pop("speed_kmh")) / 3.6
        return cls(road=road, **d)

    def to_dict(self) -> dict:
        return {"name": self.name, "road": self.road.to_dict(), "speed": self.speed,
                "speed_kmh": 3.6 * self.speed, "duration": self.duration}


def scenarios_at_speeds(speeds: Sequence[float], road: Road | None = None) -> list[Manoeuvre]:
    """One scenario per speed (m/s) on the same road (default the paper's bump)."""
    road = ParabolicBump() if road is None else road
    return [Manoeuvre(road, float(v)) for v in speeds]


def _check_names(names):
    unknown = [n for n in names if n not in RESPONSES]
    if unknown:
        raise ValueError(f"unknown response(s) {unknown}; known: {list(RESPONSES)}")


def _peak(x: np.ndarray, axis=-1) -> np.ndarray:
    """max |x| without an |x| temporary."""
    return np.maximum(x.max(axis=axis), -x.min(axis=axis))


def response_summary(params: VehicleParams, scenario: Manoeuvre,
                     names: Sequence[str] = tuple(RESPONSES),
                     rate: float = DOE_RATE) -> np.ndarray:
    """Simulate one batch in one scenario; ``(B, len(names))`` response values (SI).

    Computed straight from the states (one contiguous copy per state), equal to
    :meth:`halfcar.sim.response.Response.summary` and friends, without their
    ``(B, N, 8)`` derivative and ``(B, N, 2)`` temporaries.
    """
    _check_names(names)
    r = simulate(params, scenario.road, scenario.speed, duration=scenario.duration, rate=rate)
    want = set(names)
    p = params.arrays(r.batch)
    S = np.moveaxis(r.states, 2, 0)  # (8, B, N) view; rows copied on use below
    out = {}
    if want & {"peak_acceleration", "wk_rms", "vdv"}:
        A, Bm = state_space(params)
        # Only the heave-acceleration row of s' = A s + B u is needed.
        acc = np.einsum("jbn,bj->bn", S, A[:, 6, :]) + np.einsum("bnj,bj->bn", r.u,
                                                                 Bm[:, 6, :])
        out["peak_acceleration"] = _peak(acc, 1)
        if want & {"wk_rms", "vdv"}:
            aw = iso2631.wk_filter(acc, rate, axis=1)
            aw *= aw
            out["wk_rms"] = np.sqrt(np.mean(aw, axis=1))
            aw *= aw
            out["vdv"] = (np.sum(aw, axis=1) / rate) ** 0.25
    x1, x2 = np.ascontiguousarray(S[0]), np.ascontiguousarray(S[1])
    x3, phi = np.ascontiguousarray(S[2]), np.ascontiguousarray(S[3])
    if "peak_pitch" in want:
        out["peak_pitch"] = _peak(phi, 1)
    if "peak_travel" in want:
        front = x3 + p["lf"][:, None] * phi - x1
        rear = x3 - p["lr"][:, None] * phi - x2
        out["peak_travel"] = np.maximum(_peak(front, 1), _peak(rear, 1))
    if want & {"peak_tyre_load", "tyre_load_ratio"}:
        u = np.moveaxis(r.u, 2, 0)
        f = np.stack([p["kft"] * _peak(u[0] - x1, 1), p["krt"] * _peak(u[1] - x2, 1)], 1)
        out["peak_tyre_load"] = f.max(axis=1)
        out["tyre_load_ratio"] = (f / r.static_tyre_load()).max(axis=1)
    return np.stack([out[n] for n in names], axis=1)


@dataclass
class ResponseTable:
    """Responses of ``n`` runs in ``S`` scenarios: ``values`` is ``(n, S, R)`` (SI)."""

    values: np.ndarray
    scenarios: list[Manoeuvre]
    names: list[str]

    def get(self, name: str, scenario: int | None = 0) -> np.ndarray:
        """``(n,)`` one response in one scenario, or ``(n, S)`` when ``scenario`` is None."""
        j = self.names.index(name)
        v = self.values[:, :, j]
        return v if scenario is None else v[:, scenario]

    def frame(self, scenario: int = 0):
        import pandas as pd

        return pd.DataFrame(self.values[:, scenario, :], columns=self.names)


def evaluate(params: VehicleParams, scenarios: Sequence[Manoeuvre] | None = None,
             names: Sequence[str] = tuple(RESPONSES), *, rate: float = DOE_RATE,
             chunk: int = 128,
             progress: Callable[[int, int], None] | None = None) -> ResponseTable:
    """Responses of a batch of vehicles in every scenario, ``chunk`` vehicles at a time.

    ``progress(done, total)`` is called after every chunk (total = runs x scenarios).
    """
    names = list(names)
    _check_names(names)
    scenarios = [Manoeuvre()] if not scenarios else list(scenarios)
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1; got {chunk!r}")
    n = params.batch_size or 1
    arrays = params.arrays(n)
    out = np.empty((n, len(scenarios), len(names)))
    total, done = n * len(scenarios), 0
    for s, sc in enumerate(scenarios):
        for i in range(0, n, chunk):
            sl = slice(i, min(i + chunk, n))
            batch = VehicleParams(**{k: v[sl] for k, v in arrays.items()})
            out[sl, s, :] = response_summary(batch, sc, names, rate)
            done += sl.stop - sl.start
            if progress is not None:
                progress(done, total)
    return ResponseTable(out, scenarios, names)

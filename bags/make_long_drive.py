#!/usr/bin/env python3
"""A long simulated phone drive with many road events (issue 10 item 8), made on demand.

A 10-minute drive at 100 Hz of the Table 3 SUV:

* road: a sampled ISO 8608 class B (or C) profile (own spectral synthesis, below)
  plus 8-12 discrete events of different kinds and sizes -- parabolic bumps,
  round speed humps and potholes (dips) -- added to it;
* speed: 3-15 m/s with braking (-1.5 to -3 m/s^2) and acceleration (+1 to +2 m/s^2)
  phases with smooth (cosine) jerk; the body pitches under the braking moment
  ``-m3 a_x h_cg`` (h_cg = 0.6 m) and the accelerometer sees ``a_x``;
* phone: in a cup holder 0.3 m ahead of, 0.2 m left of and 0.15 m below the CoG,
  leaning back 35 deg, turned 15 deg, rolled 4 deg; white noise, biases, 1 ms stamp
  jitter (halfcar.sim.imu.synthesize_imu);
* bag: ``/imu`` (sensor_msgs/Imu) and ``/speed`` (geometry_msgs/TwistStamped, 10 Hz,
  0.05 m/s noise, like a car's CAN speed or a GPS);
* ``<name>.truth.json``: every event's kind, size, road position, the times the front
  tyre reaches and leaves it, the time the rear reaches it, and the speed there; the speed
  profile (1 Hz);
* ``<name>.scenario.yaml``: what a user would know (vehicle, mount, rate, topic).

The bag is about 20 MB, so it is not committed: tests and benchmarks call
:func:`ensure_long_drive`, which builds it deterministically from the seed into a
cache folder (default ``out/cache`` at the repository root, gitignored) and reuses it.
The vehicle is simulated by :func:`halfcar.sim.solver.simulate_inputs` (exact FOH) for
the road and, by superposition, :func:`scipy.signal.lsim` for the braking moment;
the event detector under test (halfcar.analysis.events) shares none of this code.

Usage: ``python bags/make_long_drive.py [--duration 600] [--rate 100] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DEFAULT_CACHE = REPO / "out" / "cache"
#: Bumped whenever the drive this script makes changes, so a stale cached copy is not reused
#: (2: the braking moment's sign, nose-down as in halfcar.effects.BrakingPitch).
GENERATOR_VERSION = 2
WHEELBASE_NOTE = "wheelbase = lf + lr of the scenario's vehicle"
H_CG = 0.6  # m, CoG height above the ground (braking moment arm)
MOUNT_POSITION = (0.3, 0.2, -0.15)
MOUNT_RPY_DEG = (4.0, -35.0, 15.0)
SPEED_RATE = 10.0  # Hz of /speed
SPEED_NOISE = 0.05  # m/s
SIM_RATE = 1000.0


@dataclass(frozen=True)
class EventShape:
    """One road event as a height profile: ``kind`` in bump, hump, pothole.

    ``height`` is signed (negative for a pothole), ``width`` its length along the road
    and ``start`` where it begins (m). bump and pothole: parabolic arc; hump: a raised
    cosine (a round speed hump / cushion).
    """

    kind: str
    height: float
    width: float
    start: float

    def __call__(self, x):
        xi = (np.asarray(x, float) - self.start) / self.width
        inside = (xi >= 0) & (xi <= 1)
        if self.kind == "hump":
            shape = 0.5 * (1 - np.cos(2 * np.pi * np.clip(xi, 0, 1)))
        else:
            shape = 4.0 * xi * (1.0 - xi)
        return np.where(inside, self.height * shape, 0.0)


def event_road(shape: EventShape):
    """A :class:`halfcar.roads.profiles.Road` of one event alone (for per-event model
    comparison)."""
    from halfcar.roads.profiles import Road

    class _One(Road):
        def height(self, x):
            return shape(x)

        @property
        def features(self):
            return [(shape.start, shape.start + shape.width)]

        def to_dict(self):
            return {"type": f"long_drive_{shape.kind}", "height": shape.height,
                    "width": shape.width, "start": shape.start}

    return _One()


def iso8608_profile(length: float, road_class: str, rng, dx: float = 0.05):
    """Road heights on a grid of ``dx`` over ``length`` m with the ISO 8608 PSD of ``road_class``.

    White Gaussian noise shaped in the frequency domain to
    ``Gd(n) = Gd(0.1) (n / 0.1)^-2`` for 0.011 <= n <= 2.83 cycles/m (one-sided);
    the variance equals the PSD's integral over that band.
    """
    gd0 = {c: 16e-6 * 4 ** i for i, c in enumerate("ABCDEFGH")}[road_class]
    n = int(math.ceil(length / dx)) + 1
    nfft = 1 << (n - 1).bit_length()
    freq = np.fft.rfftfreq(nfft, dx)
    band = (freq >= 0.011) & (freq <= 2.83)
    psd = np.zeros_like(freq)
    psd[band] = gd0 * (freq[band] / 0.1) ** -2.0
    df = freq[1] - freq[0]
    spec = (rng.normal(size=freq.size) + 1j * rng.normal(size=freq.size)) * np.sqrt(psd * df / 2)
    z = np.fft.irfft(spec, nfft) * nfft  # sum of cosines with variance sum(psd df)
    return np.arange(n) * dx, z[:n]


def speed_profile(duration: float, rng, dt: float):
    """Speed (m/s) on a grid of ``dt``: cruise phases joined by smooth braking/acceleration."""
    t = np.arange(int(round(duration / dt)) + 1) * dt
    a = np.zeros_like(t)
    v0 = float(rng.uniform(7.0, 11.0))
    v = v0
    s = 0.0
    while True:
        s += float(rng.uniform(10.0, 35.0))  # cruise
        if s >= duration - 5.0:
            break
        target = float(rng.uniform(3.0, 15.0))
        if abs(target - v) < 2.0:
            target = 3.0 + (v + 6.0 - 3.0) % 12.0
        acc = float(rng.uniform(1.0, 2.0)) if target > v else -float(rng.uniform(1.5, 3.0))
        ramp = 0.6  # s of cosine jerk at each end
        span = abs(target - v) / abs(acc) + ramp  # the ramps lose half their area each
        if s + span > duration - 2.0:
            break
        tau = t - s
        m = (tau >= 0) & (tau <= span)
        prof = np.ones(m.sum())
        tt = tau[m]
        up = tt < ramp
        down = tt > span - ramp
        prof[up] = 0.5 * (1 - np.cos(np.pi * tt[up] / ramp))
        prof[down] = 0.5 * (1 - np.cos(np.pi * (span - tt[down]) / ramp))
        a[m] += acc * prof
        v = target
        s += span
    speed = v0 + np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])
    return t, speed, a


def simulate_long_drive(duration: float = 600.0, rate: float = 100.0, *, seed: int = 7,
                        road_class: str = "B", n_events: int | None = None):
    """Simulate the drive: returns ``(imu, speed_samples, truth_dict)`` (no files written)."""
    from scipy.signal import lsim

    from halfcar.sim.imu import ImuMount, ImuNoise, synthesize_imu
    from halfcar.sim.response import Response
    from halfcar.sim.solver import simulate_inputs
    from halfcar.vehicle.model import state_space
    from halfcar.vehicle.params import VehicleParams, second_order

    rng = np.random.default_rng(seed)
    params = VehicleParams()
    L = float(params.wheelbase)
    dt = 1.0 / SIM_RATE
    t, v, ax = speed_profile(duration, rng, dt)
    xf = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)]) + L + 5.0
    length = xf[-1] + 10.0
    xr, zr = iso8608_profile(length, road_class, rng)
    # fade the roughness in over the first 5 m (the car starts at rest on it)
    zr = zr * np.clip(xr / 5.0, 0, 1)

    # events: spread over the drive, at least 25 s apart, away from both ends
    n_ev = n_events if n_events is not None else int(rng.integers(8, 13))
    n_ev = max(1, int(round(n_ev * duration / 600.0))) if n_events is None else n_ev
    slots = np.linspace(12.0, duration - 12.0, n_ev + 1)
    t_events = 0.5 * (slots[:-1] + slots[1:]) + rng.uniform(-0.2, 0.2, n_ev) * np.diff(slots)
    # every other event while braking or accelerating, when a speed change lies in its slot
    changing = np.abs(ax) > 0.5
    for k in range(1, n_ev, 2):
        inside = changing & (t > slots[k] + 3.0) & (t < slots[k + 1] - 3.0)
        if np.any(inside):
            cand = t[inside]
            t_events[k] = float(cand[int(rng.integers(0, cand.size))])
    kinds = ["bump", "pothole", "hump"]
    shapes = []
    for k, te in enumerate(t_events):
        kind = kinds[k % 3] if k < 3 else kinds[int(rng.integers(0, 3))]
        if kind == "bump":
            h, w = rng.uniform(0.03, 0.08), rng.uniform(0.3, 0.6)
        elif kind == "pothole":
            h, w = -rng.uniform(0.03, 0.07), rng.uniform(0.3, 0.9)
        else:
            h, w = rng.uniform(0.06, 0.10), rng.uniform(2.5, 4.0)
        start = float(np.interp(te, t, xf))
        shapes.append(EventShape(kind, float(h), float(w), start))

    def road(x):
        z = np.interp(x, xr, zr)
        for sh in shapes:
            z = z + sh(x)
        return z

    u = np.stack([road(xf), road(xf - L)], axis=-1)
    states = simulate_inputs(params, t, u)[0]
    A, B = state_space(params)
    sdot = states @ A[0].T + u @ B[0].T
    # braking/driving moment at the ground, h_cg below the CoG (superposed: the model is linear)
    M = np.linalg.inv(second_order(params).M[0])
    b_m = np.zeros((8, 1))
    b_m[4:, 0] = M[:, 3]
    # braking (ax < 0) pitches nose-down (phi + nose-up), as effects.BrakingPitch
    moment = params.m3 * ax * H_CG
    step = int(round(SIM_RATE / 100.0))
    tc = t[::step]
    _, _, xm = lsim((A[0], b_m, np.eye(8), np.zeros((8, 1))), moment[::step], tc)
    xm = np.column_stack([np.interp(t, tc, xm[:, j]) for j in range(8)])
    states = states + xm
    sdot = sdot + xm @ A[0].T + moment[:, None] * b_m[:, 0]
    resp = Response(t=t, states=states[None], u=u[None], params=params, speed=None,
                    front_position=xf, road=None, _sdot=sdot[None])
    mount = ImuMount(MOUNT_POSITION, tuple(np.radians(MOUNT_RPY_DEG).tolist()))
    noise = ImuNoise(accel_std=0.05, gyro_std=0.004, accel_bias=(0.06, -0.04, 0.08),
                     gyro_bias=(0.003, -0.002, 0.001), jitter_std=0.001)
    imu, _ = synthesize_imu(resp, rate, mount=mount, noise=noise, longitudinal_acceleration=ax,
                            seed=seed + 1)
    # /speed: the car's speed at 10 Hz with noise
    ts = np.arange(0.0, duration + 1e-9, 1.0 / SPEED_RATE)
    vs = np.interp(ts, t, v) + rng.normal(0, SPEED_NOISE, ts.size)
    vs = np.clip(vs, 0.0, None)

    events = []
    for i, sh in enumerate(shapes):
        t_front = float(np.interp(sh.start, xf, t))
        t_front_end = float(np.interp(sh.start + sh.width, xf, t))
        t_rear = float(np.interp(sh.start + L, xf, t))
        events.append({"index": i, "kind": sh.kind, "height_m": sh.height, "width_m": sh.width,
                       "x_start_m": sh.start, "t_front_s": t_front,
                       "t_front_end_s": t_front_end, "t_rear_s": t_rear,
                       "speed_mps": float(np.interp(t_front, t, v)),
                       "longitudinal_acceleration_mps2": float(np.interp(t_front, t, ax))})
    truth = {
        "name": "long_drive", "duration_s": duration, "rate_hz": rate, "seed": seed,
        "road_class": road_class, "wheelbase_m": L, "h_cg_m": H_CG,
        "mount_position_m": list(MOUNT_POSITION), "mount_rpy_deg": list(MOUNT_RPY_DEG),
        "speed_min_mps": float(v.min()), "speed_max_mps": float(v.max()),
        "speed_topic": {"topic": "/speed", "rate_hz": SPEED_RATE, "noise_std_mps": SPEED_NOISE},
        "events": events,
        "speed_profile": {"t_s": t[::1000].tolist(), "speed_mps": v[::1000].tolist(),
                          "longitudinal_acceleration_mps2": ax[::1000].tolist()},
    }
    return imu, (ts, vs), truth


def speed_messages(ts, vs, offset_ns: int = 0):
    """``(topic, msgtype, bag_time_ns, msg)`` records of geometry_msgs/TwistStamped on /speed."""
    from halfcar.io.bag_format import seconds_to_ns, typestore

    T = typestore().types
    TwS, Tw, V3 = (T["geometry_msgs/msg/TwistStamped"], T["geometry_msgs/msg/Twist"],
                   T["geometry_msgs/msg/Vector3"])
    Hdr, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    ns = seconds_to_ns(ts, offset_ns)
    for k, (stamp, v) in enumerate(zip(ns, vs, strict=True)):
        hdr = Hdr(stamp=Time(sec=int(stamp // 1_000_000_000), nanosec=int(stamp % 1_000_000_000)),
                  frame_id="base_link")
        msg = TwS(header=hdr, twist=Tw(linear=V3(x=float(v), y=0.0, z=0.0),
                                        angular=V3(x=0.0, y=0.0, z=0.0)))
        yield "/speed", "geometry_msgs/msg/TwistStamped", int(ns[k]), msg


def scenario_text(truth: dict) -> str:
    rpy = truth["mount_rpy_deg"]
    pos = truth["mount_position_m"]
    return (
        f"# Scenario for the long drive (bags/make_long_drive.py, seed {truth['seed']}): "
        f"{truth['duration_s']:g} s at {truth['rate_hz']:g} Hz, speed "
        f"{truth['speed_min_mps']:.1f}-{truth['speed_max_mps']:.1f} m/s from /speed.\n"
        "# Only what a user would know: the vehicle, where the phone sits, the IMU topic.\n"
        "# The road here is the default single bump (per-event roads come from halfcar events).\n"
        "name: long drive (simulated)\n"
        "vehicle: {}\n"
        f"speed: {np.mean([truth['speed_min_mps'], truth['speed_max_mps']]):.3f}\n"
        "road:\n  type: bump\n"
        f"imu:\n  rate: {truth['rate_hz']:g}\n  topic: /imu\n  mount:\n"
        f"    position: [{pos[0]}, {pos[1]}, {pos[2]}]\n"
        f"    rpy_deg: [{rpy[0]}, {rpy[1]}, {rpy[2]}]\n")


def write_long_drive(out_dir, duration: float = 600.0, rate: float = 100.0, *, seed: int = 7,
                     road_class: str = "B", storage: str = "sqlite3",
                     name: str | None = None) -> dict:
    """Simulate and write the bag, truth JSON and scenario; returns the paths."""
    from halfcar.io.bag_write import imu_messages, write_bag

    imu, (ts, vs), truth = simulate_long_drive(duration, rate, seed=seed, road_class=road_class)
    name = name or f"long_drive_{int(duration)}s_{int(rate)}hz_{road_class}_s{seed}"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / name

    def records():
        for stamp, msg in imu_messages(imu):
            yield "/imu", "sensor_msgs/msg/Imu", stamp, msg
        yield from speed_messages(ts, vs)

    write_bag(bag, records(), storage, overwrite=True)
    truth_path = out / f"{name}.truth.json"
    truth_path.write_text(json.dumps(truth, indent=1) + "\n")
    scen = out / f"{name}.scenario.yaml"
    scen.write_text(scenario_text(truth))
    return {"bag": bag, "truth": truth_path, "scenario": scen, "name": name}


def ensure_long_drive(duration: float = 600.0, rate: float = 100.0, *, seed: int = 7,
                      road_class: str = "B", cache=None) -> dict:
    """Paths of the long drive, built into ``cache`` (default out/cache) the first time."""
    cache = Path(cache) if cache else DEFAULT_CACHE
    name = f"long_drive_{int(duration)}s_{int(rate)}hz_{road_class}_s{seed}_v{GENERATOR_VERSION}"
    paths = {"bag": cache / name, "truth": cache / f"{name}.truth.json",
             "scenario": cache / f"{name}.scenario.yaml", "name": name}
    if not (paths["truth"].exists() and (paths["bag"] / "metadata.yaml").exists()
            and paths["scenario"].exists()):
        paths = write_long_drive(cache, duration, rate, seed=seed, road_class=road_class,
                                 name=name)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="s (default 600)")
    ap.add_argument("--rate", type=float, default=100.0, help="IMU rate, Hz (default 100)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--road-class", default="B", choices=list("ABCD"))
    ap.add_argument("--storage", default="sqlite3", choices=["sqlite3", "mcap"])
    ap.add_argument("--out", type=Path, default=DEFAULT_CACHE, help="output folder")
    a = ap.parse_args(argv)
    p = write_long_drive(a.out, a.duration, a.rate, seed=a.seed, road_class=a.road_class,
                         storage=a.storage)
    print(f"wrote {p['bag']}, {p['truth']}, {p['scenario']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

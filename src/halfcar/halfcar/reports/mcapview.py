"""Measured, model, residual and estimator channels as one MCAP file, for Foxglove.

ROS users scrub drives in Foxglove (or PlotJuggler): this module writes what
``compare``, ``diagnose``, ``lab`` and ``estimate`` computed as MCAP topics on **one
clock** (the bag's: ``log_time = time_offset_ns + t``), so a plot of ``/measured.accel_z``,
``/model.accel_z`` and ``/residual.accel_z`` shows on one time axis where the model fails,
with the estimator's output (``/estimate.*``) beside it. The layout in
``docs/foxglove_layout.json`` opens those plots (docs/foxglove.md).

Encoding: JSON messages with a JSON Schema per topic (MCAP's ``json`` /
``jsonschema`` well-known encodings, which Foxglove and the ``mcap`` tools read
without ROS message definitions). Each message is one sample: the channel values as
numbers (``null`` where not finite: JSON has no NaN) and ``timestamp`` ``{sec, nsec}``
(the same instant as the log time). Written with the ``mcap`` library (pinned in
requirements.txt); the tests read the file back with its reader, not with this code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Channel units, said in each topic's schema (``description``).
UNITS = {"accel_x": "m/s^2", "accel_z": "m/s^2", "gyro_y": "rad/s", "pitch": "rad",
         "vertical_acceleration": "m/s^2", "road_front": "m"}


@dataclass
class Topic:
    """One MCAP topic: sample times ``t`` (s, on the clock of ``offset_ns``) and named
    (N,) series of equal length."""

    name: str
    t: np.ndarray
    fields: dict
    description: str = ""
    units: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        if self.t.ndim != 1:
            raise ValueError(f"MCAP topic {self.name}: t must be 1-D; got {self.t.shape}")
        out = {}
        for k, v in self.fields.items():
            v = np.asarray(v, dtype=float)
            if v.shape != self.t.shape:
                raise ValueError(f"MCAP topic {self.name}: field {k} has shape {v.shape}, "
                                 f"t has {self.t.shape}")
            out[k] = v
        if not out:
            raise ValueError(f"MCAP topic {self.name}: no field")
        self.fields = out


def _schema(topic: Topic) -> bytes:
    props = {"timestamp": {"type": "object", "title": "time",
                           "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}}
    for k in topic.fields:
        unit = topic.units.get(k) or UNITS.get(k, "")
        props[k] = {"type": ["number", "null"], "description": unit}
    return json.dumps({"title": topic.name.strip("/"), "description": topic.description,
                       "type": "object", "properties": props}).encode()


def write_mcap(path, topics, *, offset_ns: int = 0, metadata: dict | None = None) -> Path:
    """Write ``topics`` (:class:`Topic`) to the MCAP file ``path`` on one clock.

    ``log_time`` and ``publish_time`` of a sample at ``t`` s are ``offset_ns + round(t
    * 1e9)`` ns (the bag's ``time_offset_ns``: the recording's own clock); messages are
    written in time order across topics. ``metadata`` (str -> str) goes into one MCAP
    metadata record ``halfcar``. Returns ``path``.
    """
    from mcap.writer import CompressionType, Writer

    path = Path(path)
    records = []
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="halfcar")
        for tp in topics:
            sid = w.register_schema(name=tp.name.strip("/") or "halfcar", encoding="jsonschema",
                                    data=_schema(tp))
            cid = w.register_channel(topic=tp.name, message_encoding="json", schema_id=sid)
            ns = int(offset_ns) + np.rint(tp.t * 1e9).astype(np.int64)
            # one JSON template per topic, filled row by row (json.dumps of a dict per sample
            # is 3x slower); repr(float) is JSON's number, non-finite values become null
            tmpl = '{"timestamp":{"sec":%d,"nsec":%d}' + "".join(
                f',{json.dumps(k)}:%s' for k in tp.fields) + "}"
            vals = np.column_stack([tp.fields[k] for k in tp.fields])
            finite = np.isfinite(vals)
            for i, (row, ok) in enumerate(zip(vals.tolist(), finite, strict=True)):
                t_ns = int(ns[i])
                cells = tuple(repr(v) if f else "null" for v, f in zip(row, ok, strict=True))
                records.append((t_ns, cid, (tmpl % ((t_ns // 10**9, t_ns % 10**9) + cells))
                                .encode()))
        records.sort(key=lambda r: (r[0], r[1]))
        for t_ns, cid, data in records:
            w.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data)
        if metadata:
            w.add_metadata("halfcar", {str(k): str(v) for k, v in metadata.items()})
        w.finish()
    return path


def compare_topics(result, prefix: str = "") -> list[Topic]:
    """``/measured``, ``/model``, ``/residual`` (measured - model) and ``/road`` (the road
    under the front tyre) of a :class:`halfcar.analysis.compare.CompareResult`, on its stamps."""
    t = np.asarray(result.t, float)
    meas = {c: np.asarray(v, float) for c, v in result.measured.items()}
    model = {c: np.asarray(result.model[c], float) for c in meas}
    out = [Topic(f"{prefix}/measured", t, meas, "measured channels (the drive as fitted)"),
           Topic(f"{prefix}/model", t, model, "the model's prediction at the drive's stamps"),
           Topic(f"{prefix}/residual", t, {c: meas[c] - model[c] for c in meas},
                 "measured - model")]
    if result.road_input is not None and np.shape(result.road_input) == t.shape:
        out.append(Topic(f"{prefix}/road", t, {"road_front": result.road_input},
                         "road height under the front tyre (model input)"))
    return out


def estimate_topic(t, frame, name: str = "/estimate") -> Topic:
    """The estimator's output (the columns ``halfcar estimate`` writes, a pandas frame
    without ``t_s``) as one topic."""
    cols = {c: np.asarray(frame[c], float) for c in frame.columns if c not in ("t_s",)}
    return Topic(name, t, cols, "estimator output (halfcar.estimation)",
                 {c: _unit_of_column(c) for c in cols})


def imu_topic(imu, name: str = "/imu") -> Topic:
    """The raw IMU samples as one topic (absent sensors left out)."""
    f = {}
    if imu.accel is not None:
        f.update({f"accel_{a}": imu.accel[:, k] for k, a in enumerate("xyz")})
    if imu.gyro is not None:
        f.update({f"gyro_{a}": imu.gyro[:, k] for k, a in enumerate("xyz")})
    units = {k: ("m/s^2" if k.startswith("accel") else "rad/s") for k in f}
    return Topic(name, imu.t, f, "raw IMU samples (REP-103, specific force)", units)


def _unit_of_column(c: str) -> str:
    for suffix, unit in (("_rad", "rad"), ("_rad2", "rad^2"), ("_m_s2", "m/s^2"),
                         ("_rad_s", "rad/s"), ("_m", "m")):
        if c.endswith(suffix):
            return unit
    return ""


def estimator_topic(imu, scenario=None) -> tuple[Topic | None, str]:
    """The model-aided estimator run over ``imu`` as ``/estimate`` (as ``halfcar estimate``
    runs it), or ``(None, why)`` when it cannot run (no gyro: there is no accelerometer-only
    estimator)."""
    from halfcar.analysis.events import has_gyro

    if not has_gyro(imu):
        return None, ("no /estimate: the recording has no gyro and the estimators integrate "
                      "one")
    from halfcar.estimation import ModelFilterConfig, make_estimator

    cfg = ModelFilterConfig() if imu.rate < 50 else ModelFilterConfig.for_imu()
    vehicle = mount = position = None
    if scenario is not None:
        vehicle = scenario.vehicle
        cfg = ModelFilterConfig(**{**cfg.__dict__, "speed": float(scenario.speed)})
        if scenario.imu.mount_known:
            mount, position = scenario.imu.mount, scenario.imu.mount.position
    est = make_estimator("model", vehicle=vehicle, config=cfg, mount=mount, position=position)
    res = est.run(imu)
    cols = {"pitch_rep103_rad": res.pitch, "pitch_rate_rad_s": res.pitch_rate,
            "vertical_acc_m_s2": res.vertical_acceleration,
            "travel_front_m": res.travel[:, 0], "travel_rear_m": res.travel[:, 1]}
    return Topic("/estimate", imu.t, cols, "model-aided estimator (halfcar.estimation)",
                 {c: _unit_of_column(c) for c in cols}), "/estimate: the model-aided estimator"

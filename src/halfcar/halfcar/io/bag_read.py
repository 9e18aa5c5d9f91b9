"""Reading rosbag2 files without rclpy: bag info, messages, IMU, speed, GPS and truth.

The conventions (stamps, REP-145 absent fields, truth topics) are in
:mod:`halfcar.io.bag_format`.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from halfcar.io.bag_format import (
    ACCEL_STAMPED,
    FIX_TOPIC,
    IMU_TYPE,
    JOINT_STATE,
    NAV_SAT_FIX,
    ODOMETRY,
    SPEED_TOPIC,
    SPEED_TYPES,
    TRAVEL_JOINTS,
    TRUTH_IMU_TOPIC,
    TRUTH_PREFIX,
    TRUTH_TOPICS,
    TWIST_STAMPED,
    VECTOR3_STAMPED,
    BagError,
    _split_offset,
    _stamp_ns,
    decode_stamped,
    normalize_topic,
    typestore,
)
from halfcar.io.series import FixSeries, SpeedSeries, make_imu_series
from halfcar.sim.imu import ImuSeries
from halfcar.sim.truth import TruthSeries


def _imu_from_values(stamp, bag_t, frames, vals, topic, info) -> ImuSeries:
    """An ImuSeries from decoded Imu fields (N, 37), absent fields per REP-145."""
    offset = _split_offset(stamp)
    t = (stamp - offset) / 1e9
    cov = {"orientation": vals[:, 4:13], "angular_velocity": vals[:, 16:25],
           "linear_acceleration": vals[:, 28:37]}
    meta = {"topic": topic, "path": str(info.path), "storage": info.storage,
            "time_offset_ns": offset, "stamp_ns": stamp, "bag_time_ns": bag_t,
            "covariance": cov, "frame_ids": sorted(frames)}
    fields = {}
    for name, key, sl in (("orientation", "orientation", slice(0, 4)),
                          ("gyro", "angular_velocity", slice(13, 16)),
                          ("accel", "linear_acceleration", slice(25, 28))):
        valid = cov[key][:, 0] != -1.0
        if valid.all():
            fields[name] = vals[:, sl]
        elif not valid.any():
            fields[name] = None
        else:  # some messages carry it: NaN where they do not, with the mask in meta
            fields[name] = np.where(valid[:, None], vals[:, sl], np.nan)
            meta[f"{name}_valid"] = valid
    frame = sorted(frames)[0] if frames else "imu_link"
    return make_imu_series(t, fields["accel"], fields["gyro"], fields["orientation"], frame,
                           meta)


# -- reading ----------------------------------------------------------------------------------
@contextlib.contextmanager
def _open_reader(path):
    """Open a bag for reading; any failure becomes a :class:`BagError` naming the file."""
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"bag {p} does not exist")
    if p.is_file() and p.suffix not in (".mcap", ".db3") and p.name == "metadata.yaml":
        p = p.parent
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # rosbags, sqlite3, yaml and struct errors alike
        raise BagError(f"{p}: not a readable rosbag2 ({type(exc).__name__}: {exc}); "
                       "the bag may be truncated or corrupt (if its recorder died, "
                       "`halfcar bag reindex` recovers what was committed)") from exc
    try:
        yield reader, p
    except (BagError, GeneratorExit):
        raise
    except Exception as exc:  # metadata that opened but does not describe the file
        raise BagError(f"{p}: not a readable rosbag2 ({type(exc).__name__}: {exc}); "
                       "the bag may be truncated or corrupt") from exc
    finally:
        with contextlib.suppress(Exception):  # a half-opened reader may fail to close
            reader.close()


def deserialize(data, msgtype: str):
    """CDR bytes to a rosbags message, tolerating up to 7 trailing alignment bytes.

    rclpy (Fast CDR) pads an empty trailing sequence of doubles to 8 bytes, e.g.
    a ``sensor_msgs/JointState`` with no ``effort`` as the simulator node sends;
    ``rosbags`` accepts at most 3 such bytes. Anything else still raises.
    """
    from rosbags.serde import SerdeError

    ts = typestore()
    try:
        return ts.deserialize_cdr(data, msgtype)
    except SerdeError as exc:
        if "size mismatch" not in str(exc):
            raise
        msgdef = ts.get_msgdef(msgtype)
        func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        msg, pos = func(memoryview(data)[4:], 0, msgdef.cls, ts)
        if len(data) - (pos + 4) < 8:
            return msg
        raise


def _topic_list(reader) -> str:
    return ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    serialization_format: str = "cdr"


@dataclass
class BagInfo:
    """Summary of a bag, as :func:`bag_info` returns and ``halfcar bag info`` prints."""

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicInfo]

    @property
    def duration(self) -> float:
        """Seconds from first to last message."""
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0

    def to_dict(self) -> dict:
        return {"path": str(self.path), "storage": self.storage, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "duration_s": self.duration,
                "message_count": self.message_count,
                "topics": [vars(t) for t in self.topics]}

    def __str__(self):
        lines = [f"Bag:        {self.path}",
                 f"Storage:    {self.storage}",
                 f"Duration:   {self.duration:.3f} s",
                 f"Start:      {self.start_ns / 1e9:.9f} s",
                 f"End:        {self.end_ns / 1e9:.9f} s",
                 f"Messages:   {self.message_count}",
                 "Topics:"]
        w = max((len(t.name) for t in self.topics), default=0)
        for t in self.topics:
            rate = (t.count - 1) / self.duration if self.duration > 0 and t.count > 1 else 0.0
            lines.append(f"  {t.name:<{w}}  {t.msgtype:<32} {t.count:>7} msgs  {rate:8.2f} Hz")
        return "\n".join(lines)


def _storage_of(path: Path) -> str:
    files = [path] if path.is_file() else list(path.iterdir())
    if any(f.suffix == ".mcap" for f in files):
        return "mcap"
    if any(f.suffix == ".db3" for f in files):
        return "sqlite3"
    return "unknown"


def bag_info(path) -> BagInfo:
    """Topics, types, message counts, time span and storage of a bag (reads metadata only)."""
    with _open_reader(path) as (reader, p):
        topics = [TopicInfo(c.topic, c.msgtype, int(c.msgcount),
                            getattr(c.ext, "serialization_format", "cdr"))
                  for c in reader.connections]
        count = int(reader.message_count)
        start = int(reader.start_time) if count else 0
        end = int(reader.end_time) - 1 if count else 0  # rosbags' end is exclusive
    return BagInfo(p, _storage_of(p), start, end, count, topics)


def iter_messages(path, topics=None, *, raw: bool = False, start_ns=None, stop_ns=None):
    """Yield ``(connection, bag_time_ns, message_or_bytes)`` in bag-time order.

    Checks that as many messages are read as the bag's index promises, so a
    truncated bag is reported, never silently shortened.
    """
    with _open_reader(path) as (reader, p):
        conns = reader.connections
        if topics is not None:
            wanted = {normalize_topic(t) for t in topics}
            missing = wanted - {c.topic for c in conns}
            if missing:
                raise BagError(f"{p}: topic {', '.join(sorted(missing))} not in the bag; "
                               f"topics present: {_topic_list(reader)}")
            conns = [c for c in conns if c.topic in wanted]
        expected = {c.id: int(c.msgcount) for c in conns}
        seen = dict.fromkeys(expected, 0)
        windowed = start_ns is not None or stop_ns is not None
        try:
            for conn, tb, data in reader.messages(connections=conns, start=start_ns,
                                                  stop=stop_ns):
                seen[conn.id] += 1
                yield conn, int(tb), (bytes(data) if raw else deserialize(data, conn.msgtype))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{p}: failed while reading messages ({type(exc).__name__}: {exc}); "
                           "the bag may be truncated or corrupt") from exc
        if not windowed:
            for c in conns:
                if seen[c.id] != expected[c.id]:
                    raise BagError(f"{p}: topic {c.topic}: the bag's index lists "
                                   f"{expected[c.id]} messages but {seen[c.id]} could be read; "
                                   "the bag is truncated or corrupt")


def imu_topics(path) -> list[str]:
    """Names of the ``sensor_msgs/msg/Imu`` topics in a bag."""
    return [t.name for t in bag_info(path).topics if t.msgtype == IMU_TYPE]


def _resolve_imu_topic(path, topic):
    info = bag_info(path)
    present = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics) or "none"
    if topic is None:
        imus = [t.name for t in info.topics if t.msgtype == IMU_TYPE]
        if len(imus) == 1:
            return imus[0], info
        if not imus:
            raise BagError(f"{info.path}: no {IMU_TYPE} topic in the bag; topics present: "
                           f"{present}")
        raise BagError(f"{info.path}: {len(imus)} {IMU_TYPE} topics ({', '.join(imus)}); "
                       "name the one to read (topic=... / --topic)")
    topic = normalize_topic(topic)
    match = [t for t in info.topics if t.name == topic]
    if not match:
        raise BagError(f"{info.path}: topic {topic} not in the bag; topics present: {present}")
    if match[0].msgtype != IMU_TYPE:
        raise BagError(f"{info.path}: topic {topic} is {match[0].msgtype}, not {IMU_TYPE}")
    return topic, info


def read_raw(path, topic: str):
    """``(bag_time_ns (N,) int64, [CDR bytes])`` of one topic, in bag order.

    The count read is checked against the bag's index (a truncated bag raises
    :class:`BagError`), as :func:`iter_messages` does.
    """
    with _open_reader(path) as (reader, p):
        topic = normalize_topic(topic)
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagError(f"{p}: topic {topic} not in the bag; topics present: "
                           f"{_topic_list(reader)}")
        expected = sum(int(c.msgcount) for c in conns)
        # no filter when the topic is the whole bag (rosbags' filter costs a join)
        everything = len(conns) == len(reader.connections)
        try:
            rows = list(reader.messages(connections=() if everything else conns))
        except Exception as exc:
            raise BagError(f"{p}: failed while reading messages ({type(exc).__name__}: {exc}); "
                           "the bag may be truncated or corrupt") from exc
    if len(rows) != expected:
        raise BagError(f"{p}: topic {topic}: the bag's index lists {expected} messages but "
                       f"{len(rows)} could be read; the bag is truncated or corrupt")
    tb = np.fromiter((r[1] for r in rows), np.int64, len(rows))
    return tb, [r[2] for r in rows]


def _imu_values_slow(raw, msgtype=IMU_TYPE):
    """Per-message decoding (any byte order or frame ids): ``(stamp, frames, (N, 37))``."""
    n = len(raw)
    stamp, vals, frames = np.empty(n, np.int64), np.empty((n, 37)), set()
    for i, data in enumerate(raw):
        m = deserialize(data, msgtype)
        stamp[i] = _stamp_ns(m.header)
        q, w, a = m.orientation, m.angular_velocity, m.linear_acceleration
        vals[i, 0:4] = (q.x, q.y, q.z, q.w)
        vals[i, 4:13] = m.orientation_covariance
        vals[i, 13:16] = (w.x, w.y, w.z)
        vals[i, 16:25] = m.angular_velocity_covariance
        vals[i, 25:28] = (a.x, a.y, a.z)
        vals[i, 28:37] = m.linear_acceleration_covariance
        frames.add(m.header.frame_id)
    return stamp, sorted(frames), vals


def read_imu(path, topic: str | None = None) -> ImuSeries:
    """Read a ``sensor_msgs/msg/Imu`` topic into an :class:`~halfcar.sim.imu.ImuSeries`.

    ``topic=None`` picks the bag's only Imu topic. Samples keep the bag's order
    (bag time); ``t`` comes from ``header.stamp``. ``meta`` holds ``topic``,
    ``path``, ``storage``, ``time_offset_ns``, ``stamp_ns`` and ``bag_time_ns``
    (int64), the per-message ``covariance`` arrays (N, 9) and ``frame_ids``.
    A field whose covariance[0] is -1 (REP-145 "no data") in every message is
    None (``orientation``, ``gyro`` for an accelerometer-only phone, ``accel``);
    in some messages only: NaN there, with ``meta["<field>_valid"]`` (N,) bool.

    Messages sharing one byte layout (one frame_id, little endian: everything
    written here or by rclpy) are decoded at once with numpy.
    """
    topic, info = _resolve_imu_topic(path, topic)
    bag_t, raw = read_raw(info.path, topic)
    dec = decode_stamped(raw, 37)
    stamp, frames, vals = dec if dec is not None else _imu_values_slow(raw)
    imu = _imu_from_values(stamp, bag_t, frames, vals, topic, info)
    return imu


def _resolve_typed(path, topic, types, what, default=None, exclude_prefix=TRUTH_PREFIX):
    """The topic to read among those of ``types`` (or the named one, checked)."""
    info = bag_info(path)
    present = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics) or "none"
    kinds = " or ".join(types)
    if topic is not None:
        topic = normalize_topic(topic)
        match = [t for t in info.topics if t.name == topic]
        if not match:
            raise BagError(f"{info.path}: topic {topic} not in the bag; topics present: "
                           f"{present}")
        if match[0].msgtype not in types:
            raise BagError(f"{info.path}: topic {topic} is {match[0].msgtype}; {what} needs "
                           f"{kinds}")
        return match[0], info
    cands = [t for t in info.topics if t.msgtype in types
             and not t.name.startswith(exclude_prefix + "/")]
    named = [t for t in cands if t.name == default]
    if named:
        return named[0], info
    if len(cands) == 1:
        return cands[0], info
    if not cands:
        raise BagError(f"{info.path}: no {what} in the bag (expected {default} or a topic of "
                       f"type {kinds}); topics present: {present}")
    raise BagError(f"{info.path}: {len(cands)} {what} topics "
                   f"({', '.join(t.name for t in cands)}); name the one to read (topic=...)")


def _imu_offset(info) -> int | None:
    """``time_offset_ns`` that :func:`read_imu` gives the bag's only Imu topic (or None).

    Callers that have read the IMU pass its offset instead (``offset_ns=``) and skip this."""
    imus = [t.name for t in info.topics if t.msgtype == IMU_TYPE]
    if len(imus) != 1:
        return None
    return read_imu(info.path, imus[0]).meta["time_offset_ns"]


def read_speed(path, topic: str | None = None, *, offset_ns: int | None = None) -> SpeedSeries:
    """The vehicle speed in a bag: ``t, v = read_speed(bag)`` (s, m/s).

    Takes ``geometry_msgs/msg/TwistStamped`` or ``nav_msgs/msg/Odometry``; the
    speed is ``twist.linear.x`` (``twist.twist.linear.x``), the forward speed in
    the message's (body) frame. ``topic=None``: ``/speed``, else the only such
    topic outside ``/truth``. ``t`` is on the time base of the bag's IMU topic
    (``read_imu(bag).meta["time_offset_ns"]``) unless ``offset_ns`` is given, so
    ``np.interp(imu.t, *read_speed(bag))`` is the speed at the IMU samples.
    Raises :class:`BagError` listing the topics when the bag has no speed.
    """
    conn, info = _resolve_typed(path, topic, SPEED_TYPES, "speed", SPEED_TOPIC)
    bag_t, raw = read_raw(info.path, conn.name)
    dec = decode_stamped(raw, 6) if conn.msgtype == TWIST_STAMPED else None
    if dec is not None:
        stamp, frames, vals = dec
        v = vals[:, 0]
    else:
        stamp, v, frames = np.empty(len(raw), np.int64), np.empty(len(raw)), set()
        for i, data in enumerate(raw):
            m = deserialize(data, conn.msgtype)
            stamp[i] = _stamp_ns(m.header)
            tw = m.twist.twist if conn.msgtype == ODOMETRY else m.twist
            v[i] = tw.linear.x
            frames.add(m.child_frame_id if conn.msgtype == ODOMETRY else m.header.frame_id)
        frames = sorted(frames)
    if offset_ns is None:
        offset_ns = _imu_offset(info)
    off = _split_offset(stamp) if offset_ns is None else int(offset_ns)
    return SpeedSeries((stamp - off) / 1e9, v, frames[0] if frames else "base_link",
                       {"topic": conn.name, "msgtype": conn.msgtype, "path": str(info.path),
                        "time_offset_ns": off, "stamp_ns": stamp, "bag_time_ns": bag_t})


def read_fix(path, topic: str | None = None, *, offset_ns: int | None = None) -> FixSeries:
    """GPS fixes (``sensor_msgs/msg/NavSatFix``; ``/fix`` or the only one) as a FixSeries.

    Time base as in :func:`read_speed`. Fixes with ``position_covariance_type``
    unknown have ``position_covariance`` NaN; none known: None.
    """
    conn, info = _resolve_typed(path, topic, (NAV_SAT_FIX,), "GPS fix", FIX_TOPIC)
    bag_t, raw = read_raw(info.path, conn.name)
    n = len(raw)
    stamp = np.empty(n, np.int64)
    lat, lon, alt, status = np.empty(n), np.empty(n), np.empty(n), np.empty(n, np.int8)
    cov = np.full((n, 9), np.nan)
    frames = set()
    for i, data in enumerate(raw):
        m = deserialize(data, NAV_SAT_FIX)
        stamp[i] = _stamp_ns(m.header)
        lat[i], lon[i], alt[i], status[i] = m.latitude, m.longitude, m.altitude, m.status.status
        if m.position_covariance_type != 0:
            cov[i] = m.position_covariance
        frames.add(m.header.frame_id)
    if offset_ns is None:
        offset_ns = _imu_offset(info)
    off = _split_offset(stamp) if offset_ns is None else int(offset_ns)
    known = np.all(np.isfinite(cov), axis=1)
    return FixSeries((stamp - off) / 1e9, lat, lon, alt, cov if known.any() else None, status,
                     sorted(frames)[0] if frames else "gps",
                     {"topic": conn.name, "path": str(info.path), "time_offset_ns": off,
                      "stamp_ns": stamp, "bag_time_ns": bag_t})


def read_topic(path, topic: str):
    """All messages of one topic: ``(connection msgtype, [(bag_time_ns, message), ...])``."""
    rows, mt = [], None
    for conn, tb, m in iter_messages(path, [topic]):
        mt = conn.msgtype
        rows.append((tb, m))
    return mt, rows


def _truth_arrays(path, topic, msgtype, fields):
    mt, rows = read_topic(path, topic)
    if rows and mt != msgtype:
        raise BagError(f"{path}: topic {topic} is {mt}, not {msgtype}")
    stamp = np.array([_stamp_ns(m.header) for _, m in rows], dtype=np.int64)
    cols = [np.array([f(m) for _, m in rows], dtype=float).reshape(len(rows), -1)
            for f in fields]
    return stamp, cols


def read_truth(path, prefix: str = TRUTH_PREFIX) -> TruthSeries:
    """Read the ground-truth topics under ``prefix`` back into a :class:`TruthSeries`.

    Works for bags written here and for bags recorded from the simulator node
    (which have no ``imu_acceleration``: it is then None).
    """
    prefix = normalize_topic(prefix).rstrip("/")
    info = bag_info(path)
    names = {t.name for t in info.topics}
    missing = [f"{prefix}/{k}" for k in TRUTH_TOPICS if f"{prefix}/{k}" not in names]
    if missing:
        present = ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics) or "none"
        raise BagError(f"{info.path}: ground-truth topic {', '.join(missing)} not in the bag; "
                       f"topics present: {present}")
    got = {
        "pitch": _truth_arrays(info.path, f"{prefix}/pitch", VECTOR3_STAMPED,
                               [lambda m: m.vector.y]),
        "twist": _truth_arrays(info.path, f"{prefix}/twist", TWIST_STAMPED,
                               [lambda m: m.twist.linear.z, lambda m: m.twist.angular.y]),
        "vertical_acceleration": _truth_arrays(
            info.path, f"{prefix}/vertical_acceleration", ACCEL_STAMPED,
            [lambda m: m.accel.linear.z, lambda m: m.accel.angular.y]),
        "travel": _truth_arrays(info.path, f"{prefix}/travel", JOINT_STATE,
                                [lambda m: _joint(m, "position"),
                                 lambda m: _joint(m, "velocity")]),
    }
    imu_topic = f"{prefix}/{TRUTH_IMU_TOPIC[0]}"
    if imu_topic in names:
        got["imu"] = _truth_arrays(info.path, imu_topic, ACCEL_STAMPED,
                                   [lambda m: (m.accel.linear.x, m.accel.linear.y,
                                               m.accel.linear.z)])
    stamp = got["pitch"][0]
    for k, (st, _) in got.items():
        if st.shape != stamp.shape or np.any(st != stamp):
            raise BagError(f"{info.path}: truth topic {k} is not stamped like {prefix}/pitch; "
                           "cannot align the ground truth")
    offset = _split_offset(stamp)
    theta = got["pitch"][1][0][:, 0]
    hv, w = (c[:, 0] for c in got["twist"][1])
    ha, dw = (c[:, 0] for c in got["vertical_acceleration"][1])
    pos, vel = got["travel"][1]
    imu = got["imu"][1][0] if "imu" in got else None
    return TruthSeries((stamp - offset) / 1e9, -theta, -w, -dw, hv, ha, pos, vel, imu,
                       meta={"time_offset_ns": offset, "path": str(info.path)})


def _joint(m, field_name):
    """Front/rear values of a travel JointState, by joint name."""
    vals = dict(zip(m.name, getattr(m, field_name), strict=False))
    try:
        return [vals[j] for j in TRAVEL_JOINTS]
    except KeyError:
        raise BagError(f"travel JointState lacks joint(s) {TRAVEL_JOINTS}; has {list(m.name)}"
                       ) from None

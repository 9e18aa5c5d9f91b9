"""Writing rosbag2 files without rclpy: messages, whole bags and crash-safe recordings.

The conventions (stamps, REP-145 absent fields, truth topics) are in
:mod:`halfcar.io.bag_format`.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from halfcar.io.bag_format import (
    ACCEL_STAMPED,
    BAG_VERSION,
    IMU_TYPE,
    JOINT_STATE,
    NAV_SAT_FIX,
    TRAVEL_JOINTS,
    TRUTH_IMU_TOPIC,
    TRUTH_PREFIX,
    TWIST_STAMPED,
    VECTOR3_STAMPED,
    BagError,
    _header,
    default_qos,
    normalize_topic,
    seconds_to_ns,
    stamped_cdr,
    storage_plugin,
    typestore,
)
from halfcar.io.series import FixSeries, SpeedSeries
from halfcar.sim.imu import ImuSeries
from halfcar.sim.truth import TruthSeries


# -- message construction ---------------------------------------------------------------------
def _noise_covariance(imu: ImuSeries):
    noise = imu.meta.get("noise")
    acc = np.zeros(9)
    gyr = np.zeros(9)
    if noise is not None:
        acc[[0, 4, 8]] = float(noise.accel_std) ** 2
        gyr[[0, 4, 8]] = float(noise.gyro_std) ** 2
    return acc, gyr


def _covariances(imu: ImuSeries) -> dict[str, np.ndarray]:
    """(N, 9) covariances per message: from ``meta['covariance']`` or the noise model."""
    n = len(imu)
    acc, gyr = _noise_covariance(imu)
    ori = np.zeros(9)
    if imu.orientation is None:
        ori[0] = -1.0
    if imu.gyro is None:  # REP-145: element 0 = -1 means "no data" for this field
        gyr = np.zeros(9)
        gyr[0] = -1.0
    if imu.accel is None:
        acc = np.zeros(9)
        acc[0] = -1.0
    out = {"orientation": ori, "angular_velocity": gyr, "linear_acceleration": acc}
    given = imu.meta.get("covariance") or {}
    for k in out:
        if k in given:
            out[k] = np.asarray(given[k], dtype=float)
    for k, v in out.items():
        v = np.broadcast_to(v, (n, 9)) if v.shape in ((9,), (1, 9), (n, 9)) else None
        if v is None:
            raise ValueError(f"ImuSeries.meta['covariance']['{k}'] must have shape (9,) or "
                             f"({n}, 9)")
        out[k] = v
    for name, key in (("orientation", "orientation"), ("gyro", "angular_velocity"),
                      ("accel", "linear_acceleration")):
        if getattr(imu, name) is None and np.any(out[key][:, 0] != -1.0):
            raise ValueError(f"ImuSeries without {name} needs {key}_covariance[0] = -1")
    return out


def imu_messages(imu: ImuSeries, offset_ns: int | None = None):
    """Yield ``(stamp_ns, sensor_msgs/msg/Imu)`` for every sample of ``imu``."""
    T = typestore().types
    Imu, Quat, Vec3 = (T["sensor_msgs/msg/Imu"], T["geometry_msgs/msg/Quaternion"],
                       T["geometry_msgs/msg/Vector3"])
    off = int(imu.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    stamps = seconds_to_ns(imu.t, off)
    cov = _covariances(imu)
    quat = (np.tile([0.0, 0.0, 0.0, 1.0], (len(imu), 1)) if imu.orientation is None
            else imu.orientation)
    zero = np.zeros((len(imu), 3))
    accel = zero if imu.accel is None else imu.accel
    gyro = zero if imu.gyro is None else imu.gyro
    for i in range(len(imu)):
        q, a, w = quat[i], accel[i], gyro[i]
        msg = Imu(
            header=_header(stamps[i], imu.frame_id),
            orientation=Quat(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            orientation_covariance=np.array(cov["orientation"][i], dtype=np.float64),
            angular_velocity=Vec3(x=float(w[0]), y=float(w[1]), z=float(w[2])),
            angular_velocity_covariance=np.array(cov["angular_velocity"][i], dtype=np.float64),
            linear_acceleration=Vec3(x=float(a[0]), y=float(a[1]), z=float(a[2])),
            linear_acceleration_covariance=np.array(cov["linear_acceleration"][i],
                                                    dtype=np.float64),
        )
        yield int(stamps[i]), msg


def truth_messages(truth: TruthSeries, prefix: str = TRUTH_PREFIX, offset_ns: int | None = None):
    """Yield ``(topic, msgtype, stamp_ns, message)`` for the truth topics of every sample."""
    T = typestore().types
    V3S, Vec3 = T[VECTOR3_STAMPED], T["geometry_msgs/msg/Vector3"]
    TwS, Tw = T[TWIST_STAMPED], T["geometry_msgs/msg/Twist"]
    AcS, Ac = T[ACCEL_STAMPED], T["geometry_msgs/msg/Accel"]
    JS = T[JOINT_STATE]
    prefix = normalize_topic(prefix).rstrip("/")
    off = int(truth.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    stamps = seconds_to_ns(truth.t, off)
    zero = Vec3(x=0.0, y=0.0, z=0.0)

    def v3(x=0.0, y=0.0, z=0.0):
        return Vec3(x=float(x), y=float(y), z=float(z))

    for i in range(len(truth)):
        ns = int(stamps[i])

        def hdr(ns=ns):
            return _header(ns, truth.frame_id)

        yield (f"{prefix}/pitch", VECTOR3_STAMPED, ns,
               V3S(header=hdr(), vector=v3(y=-truth.pitch[i])))
        yield (f"{prefix}/twist", TWIST_STAMPED, ns,
               TwS(header=hdr(), twist=Tw(linear=v3(z=truth.heave_velocity[i]),
                                          angular=v3(y=-truth.pitch_rate[i]))))
        yield (f"{prefix}/vertical_acceleration", ACCEL_STAMPED, ns,
               AcS(header=hdr(), accel=Ac(linear=v3(z=truth.heave_acceleration[i]),
                                          angular=v3(y=-truth.pitch_acceleration[i]))))
        yield (f"{prefix}/travel", JOINT_STATE, ns,
               JS(header=hdr(), name=list(TRAVEL_JOINTS),
                  position=np.array(truth.travel[i], dtype=np.float64),
                  velocity=np.array(truth.travel_rate[i], dtype=np.float64),
                  effort=np.zeros(0, dtype=np.float64)))
        if truth.imu_acceleration is not None:
            a = truth.imu_acceleration[i]
            yield (f"{prefix}/{TRUTH_IMU_TOPIC[0]}", ACCEL_STAMPED, ns,
                   AcS(header=hdr(), accel=Ac(linear=v3(*a), angular=zero)))


def speed_messages(speed: SpeedSeries, offset_ns: int | None = None):
    """Yield ``(stamp_ns, geometry_msgs/msg/TwistStamped)``: ``twist.linear.x`` = speed."""
    T = typestore().types
    TwS, Tw, Vec3 = T[TWIST_STAMPED], T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    off = int(speed.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    zero = Vec3(x=0.0, y=0.0, z=0.0)
    for ns, v in zip(seconds_to_ns(speed.t, off), speed.speed, strict=True):
        yield int(ns), TwS(header=_header(int(ns), speed.frame_id),
                           twist=Tw(linear=Vec3(x=float(v), y=0.0, z=0.0), angular=zero))


def fix_messages(fix: FixSeries, offset_ns: int | None = None):
    """Yield ``(stamp_ns, sensor_msgs/msg/NavSatFix)`` (service GPS). The covariance type is
    ``meta["covariance_type"]`` (default 2, diagonal known) where the covariance is
    finite, else 0 (unknown)."""
    T = typestore().types
    Fix, Status = T[NAV_SAT_FIX], T["sensor_msgs/msg/NavSatStatus"]
    off = int(fix.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    cov = fix.position_covariance
    kind = int(fix.meta.get("covariance_type", Fix.COVARIANCE_TYPE_DIAGONAL_KNOWN))
    for i, ns in enumerate(seconds_to_ns(fix.t, off)):
        known = cov is not None and np.all(np.isfinite(cov[i]))
        yield int(ns), Fix(
            header=_header(int(ns), fix.frame_id),
            status=Status(status=int(fix.status[i]), service=Status.SERVICE_GPS),
            latitude=float(fix.latitude[i]), longitude=float(fix.longitude[i]),
            altitude=float(fix.altitude[i]),
            position_covariance=(np.array(cov[i], dtype=np.float64) if known
                                 else np.zeros(9, dtype=np.float64)),
            position_covariance_type=(kind if known else Fix.COVARIANCE_TYPE_UNKNOWN))


def imu_cdr(imu: ImuSeries, offset_ns: int | None = None):
    """``(stamps_ns, [CDR bytes])`` of every sample of ``imu`` as ``sensor_msgs/msg/Imu``:
    the same bytes as serialising :func:`imu_messages`, built at once."""
    n = len(imu)
    off = int(imu.meta.get("time_offset_ns", 0)) if offset_ns is None else offset_ns
    stamps = seconds_to_ns(imu.t, off)
    cov = _covariances(imu)
    vals = np.empty((n, 37))
    if imu.orientation is None:
        vals[:, 0:4] = (0.0, 0.0, 0.0, 1.0)
    else:
        vals[:, 0:4] = imu.orientation
    vals[:, 4:13] = cov["orientation"]
    vals[:, 13:16] = 0.0 if imu.gyro is None else imu.gyro
    vals[:, 16:25] = cov["angular_velocity"]
    vals[:, 25:28] = 0.0 if imu.accel is None else imu.accel
    vals[:, 28:37] = cov["linear_acceleration"]
    return stamps, stamped_cdr(stamps, imu.frame_id, vals)


# -- writing ----------------------------------------------------------------------------------
def prepare_bag_path(path, overwrite: bool) -> Path:
    """Make way for a new bag at ``path`` (Python API; the CLI stages through
    halfcar.common.outputs).

    An existing output is replaced only with ``overwrite`` and only if it is a file, an empty
    folder, a rosbag2 folder (also a dead recording's) or a folder halfcar wrote.
    """
    from halfcar.common.outputs import OutputError, _remove, check_output

    path = Path(path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise BagError(f"{path} exists already; not overwriting it (overwrite=True replaces "
                       "it)")
    try:
        check_output(path, (), overwrite)
    except OutputError as exc:
        raise BagError(str(exc)) from None
    if path.exists() or path.is_symlink():
        _remove(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def write_bag(path, records, storage: str = "sqlite3", *, overwrite: bool = False,
              qos_depth: int = 1000) -> Path:
    """Write ``records``: an iterable of ``(topic, msgtype, bag_time_ns, message)``.

    ``message`` is a rosbags message or its CDR bytes (written as they are).

    Messages are written in bag-time order (stable for equal times). Returns the
    bag directory.
    """
    from rosbags.rosbag2 import Writer

    plugin = storage_plugin(storage)
    ts = typestore()
    # (time, k) is unique, so plain tuple order never compares the messages
    rows = sorted((int(tb), k, topic, mt, msg) for k, (topic, mt, tb, msg) in enumerate(records))
    path = prepare_bag_path(path, overwrite)
    qos = [default_qos(qos_depth)]
    with Writer(path, version=BAG_VERSION, storage_plugin=plugin) as w:
        conns = {}
        batch = []
        for tb, _, topic, mt, msg in rows:
            key = (topic, mt)
            if key not in conns:
                if any(t == topic for t, _ in conns):
                    raise BagError(f"{path}: topic {topic} given with two message types")
                conns[key] = w.add_connection(topic, mt, typestore=ts, offered_qos_profiles=qos)
            batch.append((conns[key], tb, msg if isinstance(msg, (bytes, bytearray, memoryview))
                          else ts.serialize_cdr(msg, mt)))
        write_many(w, batch)
    return path


def write_many(writer, items) -> None:
    """``writer.write(conn, t, data)`` for every item, in order; one ``executemany`` on sqlite3.

    rosbags' sqlite3 storage runs one INSERT per message; this inserts the same
    rows in one statement and keeps the writer's counts and time span, so the
    bag (database and metadata.yaml) is the same. Other storages (mcap) and
    other writers go message by message.
    """
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

    storage = getattr(writer, "storage", None)
    fast = (isinstance(writer, Writer) and isinstance(storage, Sqlite3Writer)
            and getattr(writer, "compression_mode", None) is not None
            and writer.compression_mode.name == "NONE" and hasattr(storage, "cursor"))
    if not fast:
        for conn, t, data in items:
            writer.write(conn, t, data)
        return
    known = {c.id for c in writer.connections}
    if any(c.id not in known for c, _, _ in items):
        raise BagError("write_many: a connection that was not added to this writer")
    storage.cursor.executemany("INSERT INTO messages (topic_id, timestamp, data) "
                               "VALUES(?, ?, ?)", [(c.id, t, d) for c, t, d in items])
    for c, _, _ in items:
        writer.counts[c.id] += 1
    if items:
        times = [t for _, t, _ in items]
        writer.min_timestamp = min(writer.min_timestamp, min(times))
        writer.max_timestamp = max(writer.max_timestamp, max(times))


#: A recording commits its messages and rewrites metadata.yaml at least this often (s).
COMMIT_INTERVAL = 1.0


def _metadata(path: Path, storage: str, conns, counts, start_ns: int, end_ns: int,
              version: int = BAG_VERSION) -> dict:
    """rosbag2 ``metadata.yaml`` content for one storage file ``path.name``.<ext>."""
    from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9

    dump = dump_qos_v9 if version >= 9 else dump_qos_v8
    n = int(sum(counts.values()))
    start = int(start_ns) if n else 0
    duration = max(0, int(end_ns) - start) if n else 0
    fname = f"{path.name}.{'db3' if storage == 'sqlite3' else 'mcap'}"
    return {"rosbag2_bagfile_information": {
        "version": version, "storage_identifier": storage, "relative_file_paths": [fname],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": n,
        "topics_with_message_count": [
            {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                "serialization_format": c.ext.serialization_format,
                                "offered_qos_profiles": dump(c.ext.offered_qos_profiles),
                                "type_description_hash": c.digest},
             "message_count": int(counts.get(c.id, 0))} for c in conns],
        "compression_format": "", "compression_mode": "",
        "files": [{"path": fname, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": n}],
        "custom_data": None, "ros_distro": "rosbags"}}


def _write_metadata(path: Path, meta: dict) -> None:
    """Write ``metadata.yaml`` atomically (a reader sees the old or the new, never half)."""
    import os

    import yaml

    tmp = path / ".metadata.yaml.tmp"
    with open(tmp, "w", encoding="utf8") as f:
        f.write(yaml.safe_dump(meta, default_flow_style=False, sort_keys=False))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path / "metadata.yaml")


class RecordingWriter:
    """A bag that survives its recorder: committed at least every ``interval`` seconds.

    sqlite3: one transaction per interval; mcap: one chunk per interval. ``metadata.yaml`` is
    written at the start and after every commit, so a recorder killed by SIGKILL, the OOM killer
    or a power cut leaves a readable bag with everything but the last interval
    (``halfcar bag reindex`` makes the metadata match the data exactly).
    """

    def __init__(self, writer, path: Path, storage: str, interval: float = COMMIT_INTERVAL):
        import time

        self._w = writer
        self.path = path
        self.storage = storage
        self.interval = float(interval)
        self._clock = time.monotonic
        self._last = self._clock()
        self.checkpoint()

    def add(self, topic, msgtype):
        ts = typestore()
        if msgtype not in ts.types:
            raise ValueError(f"topic {topic}: message type {msgtype} is unknown to the "
                             "ROS 2 Jazzy typestore")
        conn = self._w.add_connection(normalize_topic(topic), msgtype, typestore=ts,
                                      offered_qos_profiles=self._qos)
        self.checkpoint()
        return conn

    def write(self, conn, bag_time_ns, data):
        self._w.write(conn, int(bag_time_ns), data)
        self.tick()

    def tick(self):
        """Commit if the interval has passed (call it also when no message arrives)."""
        if self._clock() - self._last >= self.interval:
            self.checkpoint()

    def checkpoint(self):
        """Make everything written so far durable, then describe it in metadata.yaml."""
        import os

        st = self._w.storage
        if self.storage == "sqlite3":
            st.conn.commit()
        elif st.chunk.bio.tell():
            st.close_chunk()  # a chunk record on disk holds its messages whole
        if self.storage == "mcap":
            st.bio.flush()
            os.fsync(st.bio.fileno())
        w = self._w
        _write_metadata(self.path, _metadata(self.path, self.storage, w.connections, w.counts,
                                             w.min_timestamp, w.max_timestamp))
        self._last = self._clock()


@contextlib.contextmanager
def open_writer(path, storage: str = "sqlite3", *, overwrite: bool = False,
                qos_depth: int = 1000, commit_interval: float = COMMIT_INTERVAL):
    """A crash-safe rosbag2 writer for a recording: ``with open_writer(p) as w:``.

    ``w.add(topic, msgtype)`` returns a connection, ``w.write(conn, bag_time_ns,
    cdr_bytes)`` stores a message, ``w.tick()`` commits when due. The output is claimed
    (checked and locked, see :mod:`halfcar.common.outputs`) for the whole recording; it is written
    in
    place, committed every ``commit_interval`` s (see :class:`RecordingWriter`) and closed
    properly when the block ends, also on KeyboardInterrupt; on other errors what was
    committed stays.
    """
    from rosbags.rosbag2 import Writer

    from halfcar.common.outputs import OutputError, _remove, claim

    plugin = storage_plugin(storage)
    path = Path(path)
    try:
        c = claim([path], (), overwrite).__enter__()
    except OutputError as exc:
        raise BagError(str(exc)) from None
    try:
        if path.exists() or path.is_symlink():
            _remove(path)  # checked replaceable: a bag, a dead recording or an empty folder
        w = Writer(path, version=BAG_VERSION, storage_plugin=plugin)
        w.open()
        rw = RecordingWriter(w, path, storage, commit_interval)
        rw._qos = [default_qos(qos_depth)]
        try:
            yield rw
        except KeyboardInterrupt:
            pass  # keep what was recorded: leave the block normally so the bag closes
        except BaseException:
            with contextlib.suppress(Exception):
                rw.checkpoint()
            with contextlib.suppress(Exception):
                w.abort()
            raise
        w.close()
    finally:
        c.__exit__(None, None, None)


def write_imu_bag(path, imu: ImuSeries, topic: str = "/imu", storage: str = "sqlite3",
                  extra: dict | None = None, *, truth: TruthSeries | None = None,
                  truth_prefix: str = TRUTH_PREFIX, receive_time=None,
                  overwrite: bool = False) -> Path:
    """Write an IMU stream (and optionally more streams and ground truth) to a rosbag2.

    Parameters
    ----------
    path : bag directory to create.
    imu : samples; written as ``sensor_msgs/msg/Imu`` on ``topic`` (an absent
        ``gyro``/``accel``/``orientation`` as REP-145 "no data": covariance[0] = -1).
    storage : ``"sqlite3"`` or ``"mcap"``.
    extra : ``{topic: ImuSeries | TruthSeries | SpeedSeries | FixSeries}`` further
        streams (a TruthSeries topic is the prefix of its truth topics; a
        SpeedSeries is ``geometry_msgs/msg/TwistStamped``, a FixSeries
        ``sensor_msgs/msg/NavSatFix``).
    truth : ground truth written under ``truth_prefix`` (see the module docstring).
    receive_time : (N,) receive times (s) used as the bag timestamps of ``imu``;
        default: the sample times.
    overwrite : replace an existing bag directory.

    Messages are serialised at once per stream (:func:`imu_cdr`) and written in
    bag-time order (stable for equal times: streams in the order given).
    """
    streams = {normalize_topic(topic): imu}
    for k, v in (extra or {}).items():
        k = normalize_topic(k)
        if k in streams:
            raise ValueError(f"topic {k} given twice")
        streams[k] = v
    if truth is not None:
        streams[normalize_topic(truth_prefix)] = truth
    ts = typestore()
    topics: list[tuple[str, str]] = []   # (topic, msgtype) per connection key
    keys, times, blobs = [], [], []

    def add(topic_name, msgtype, bag_times, data):
        if any(t == topic_name for t, _ in topics):
            raise BagError(f"{path}: topic {topic_name} given twice")
        topics.append((topic_name, msgtype))
        keys.append(np.full(len(data), len(topics) - 1, np.int32))
        times.append(np.asarray(bag_times, np.int64))
        blobs.extend(data)

    for name, series in streams.items():
        if isinstance(series, ImuSeries):
            stamps, data = imu_cdr(series)
            bag_t = stamps
            if series is imu and receive_time is not None:
                rt = np.asarray(receive_time, dtype=float)
                if rt.shape != imu.t.shape:
                    raise ValueError(f"receive_time must have shape {imu.t.shape}; "
                                     f"got {rt.shape}")
                bag_t = seconds_to_ns(rt, int(imu.meta.get("time_offset_ns", 0)))
            add(name, IMU_TYPE, bag_t, data)
        elif isinstance(series, TruthSeries):
            per_topic: dict[tuple[str, str], tuple[list, list]] = {}
            for t_name, mt, ns, msg in truth_messages(series, name):
                tl, dl = per_topic.setdefault((t_name, mt), ([], []))
                tl.append(ns)
                dl.append(ts.serialize_cdr(msg, mt))
            for (t_name, mt), (tl, dl) in per_topic.items():
                add(t_name, mt, tl, dl)
        elif isinstance(series, SpeedSeries):
            # header + twist (linear x y z, angular x y z): the vectorised layout
            ns = seconds_to_ns(series.t, int(series.meta.get("time_offset_ns", 0)))
            vals = np.zeros((ns.size, 6))
            vals[:, 0] = series.speed
            add(name, TWIST_STAMPED, ns, stamped_cdr(ns, series.frame_id, vals))
        elif isinstance(series, FixSeries):
            pairs = list(fix_messages(series))
            add(name, NAV_SAT_FIX, [ns for ns, _ in pairs],
                [ts.serialize_cdr(m, NAV_SAT_FIX) for _, m in pairs])
        else:
            raise TypeError(f"stream {name}: expected ImuSeries, TruthSeries, SpeedSeries or "
                            f"FixSeries, got {type(series).__name__}")
    key = np.concatenate(keys) if keys else np.zeros(0, np.int32)
    tb = np.concatenate(times) if times else np.zeros(0, np.int64)
    # bag-time order; equal times keep the order of streams, then of samples
    order = np.lexsort((np.arange(tb.size), key, tb))
    tbl, keyl = tb.tolist(), key.tolist()
    return write_bag(path, ((*topics[keyl[i]], tbl[i], blobs[i]) for i in order.tolist()),
                     storage, overwrite=overwrite)

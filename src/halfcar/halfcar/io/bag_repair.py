"""Repairing and converting rosbag2 files: reindex a dead recording, change storage.
"""

from __future__ import annotations

from pathlib import Path

from halfcar.io.bag_format import BAG_VERSION, BagError, storage_plugin, typestore
from halfcar.io.bag_read import BagInfo, _open_reader, bag_info, iter_messages
from halfcar.io.bag_write import _metadata, _write_metadata


def reindex_bag(path) -> BagInfo:
    """Rebuild ``metadata.yaml`` of a bag whose recorder died (like ``ros2 bag reindex``).

    sqlite3: the database is opened read-write, so sqlite rolls back an unfinished transaction
    from its journal; topics and per-topic counts and times are read from its tables. mcap: the
    complete records are scanned (a torn last chunk is dropped) and the bag is rewritten with an
    index and footer. Returns the bag's new :func:`bag_info`.
    """
    p = Path(path)
    if not p.is_dir():
        raise BagError(f"{p}: not a rosbag2 folder")
    db3 = sorted(p.glob("*.db3"))
    mcaps = sorted(p.glob("*.mcap"))
    if db3:
        _reindex_sqlite(p, db3[0])
    elif mcaps:
        _reindex_mcap(p, mcaps[0])
    else:
        raise BagError(f"{p}: no .db3 or .mcap storage file to reindex")
    return bag_info(p)


def _reindex_sqlite(p: Path, db: Path) -> None:
    import sqlite3
    from types import SimpleNamespace

    from rosbags.rosbag2.metadata import parse_qos

    try:
        con = sqlite3.connect(str(db))
        try:
            con.execute("PRAGMA schema_version").fetchone()  # rolls back a hot journal
            topics = con.execute("SELECT id, name, type, serialization_format, "
                                 "offered_qos_profiles, "
                                 "COALESCE(type_description_hash, '') FROM topics").fetchall()
            stats = {tid: (n, lo, hi) for tid, n, lo, hi in con.execute(
                "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages "
                "GROUP BY topic_id")}
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise BagError(f"{db}: cannot reindex ({exc}); the database is damaged beyond its "
                       "journal") from None
    conns, counts, lo, hi = [], {}, [], []
    for tid, name, mt, fmt, qos_text, digest in topics:
        try:
            qos = parse_qos(qos_text) if qos_text else []
        except Exception:
            qos = []
        conns.append(SimpleNamespace(id=tid, topic=name, msgtype=mt, digest=digest,
                                     ext=SimpleNamespace(serialization_format=fmt,
                                                         offered_qos_profiles=qos)))
        n, a, b = stats.get(tid, (0, None, None))
        counts[tid] = n
        if n:
            lo.append(a)
            hi.append(b)
    meta = _metadata(p, "sqlite3", conns, counts, min(lo, default=0), max(hi, default=0))
    # the metadata names the storage file: keep the name the recorder gave it
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = [db.name]
    meta["rosbag2_bagfile_information"]["files"][0]["path"] = db.name
    _write_metadata(p, meta)


def _reindex_mcap(p: Path, mcap: Path) -> None:
    """Scan the complete records of an mcap file and rewrite it as a closed bag."""
    import os
    import shutil
    import struct

    from rosbags.rosbag2 import Writer

    from halfcar.common.outputs import _remove

    data = mcap.read_bytes()
    if len(data) < 8 or data[:5] != b"\x89MCAP":
        raise BagError(f"{mcap}: not an mcap file (no magic); nothing to reindex")
    schemas, channels, msgs = {}, {}, []

    def records(buf, pos, end):
        while pos + 9 <= end:
            op = buf[pos]
            (n,) = struct.unpack_from("<Q", buf, pos + 1)
            if pos + 9 + n > end:
                return  # torn last record: the recorder died while writing it
            yield op, buf[pos + 9:pos + 9 + n]
            pos += 9 + n

    def string(b, i):
        (n,) = struct.unpack_from("<I", b, i)
        return bytes(b[i + 4:i + 4 + n]).decode(), i + 4 + n

    def handle(op, r):
        if op == 0x03:  # Schema
            (sid,) = struct.unpack_from("<H", r, 0)
            name, i = string(r, 2)
            enc, i = string(r, i)
            (n,) = struct.unpack_from("<I", r, i)
            schemas[sid] = (name, enc, bytes(r[i + 4:i + 4 + n]).decode())
        elif op == 0x04:  # Channel
            cid, sid = struct.unpack_from("<HH", r, 0)
            topic, i = string(r, 4)
            enc, i = string(r, i)
            (mlen,) = struct.unpack_from("<I", r, i)
            j, end, meta = i + 4, i + 4 + mlen, {}
            while j < end:
                k, j = string(r, j)
                v, j = string(r, j)
                meta[k] = v
            channels[cid] = (topic, sid, enc, meta)
        elif op == 0x05:  # Message
            cid, _seq, logt, _pub = struct.unpack_from("<HIQQ", r, 0)
            msgs.append((cid, logt, bytes(r[22:])))
        elif op == 0x06:  # Chunk (uncompressed, as recordings write them)
            (_s, _e, _u, _crc) = struct.unpack_from("<QQQI", r, 0)
            comp, i = string(r, 28)
            (n,) = struct.unpack_from("<Q", r, i)
            if comp:
                raise BagError(f"{mcap}: compressed chunks ({comp}) cannot be reindexed")
            inner = bytes(r[i + 8:i + 8 + n])
            for op2, r2 in records(inner, 0, len(inner)):
                handle(op2, r2)

    try:
        for op, r in records(data, 8, len(data)):
            if op in (0x02, 0x0F):  # Footer / DataEnd: the file was closed; index what is there
                break
            handle(op, r)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:  # damage inside a record
        raise BagError(f"{mcap}: cannot reindex: a record before the torn end is damaged "
                       f"({type(exc).__name__}: {exc})") from None
    from rosbags.rosbag2.metadata import parse_qos

    ts = typestore()
    tmp = p.parent / f".{p.name}.reindex"
    _remove(tmp)
    with Writer(tmp, version=BAG_VERSION, storage_plugin=storage_plugin("mcap")) as w:
        out = {}
        for cid, (topic, sid, enc, meta) in sorted(channels.items()):
            mt = schemas.get(sid, ("", "", ""))[0]
            try:
                qos = parse_qos(meta.get("offered_qos_profiles", "")) \
                    if meta.get("offered_qos_profiles") else []
            except Exception:
                qos = []
            known = mt in ts.types
            out[cid] = w.add_connection(topic, mt, typestore=ts if known else None,
                                        msgdef=None if known else schemas.get(
                                            sid, ("", "", ""))[2],
                                        rihs01=None if known else "",
                                        serialization_format=enc or "cdr",
                                        offered_qos_profiles=qos)
        for cid, logt, raw in sorted(msgs, key=lambda m: m[1]):
            if cid in out:
                w.write(out[cid], logt, raw)
    new = tmp / f"{tmp.name}.mcap"
    os.replace(new, mcap)
    meta = (tmp / "metadata.yaml").read_text().replace(new.name, mcap.name)
    (p / ".metadata.yaml.tmp").write_text(meta)
    os.replace(p / ".metadata.yaml.tmp", p / "metadata.yaml")
    shutil.rmtree(tmp)


def convert_bag(src, dst, storage: str, *, overwrite: bool = False) -> Path:
    """Copy every message of ``src`` into a new bag ``dst`` with ``storage``, unchanged.

    The serialized bytes, bag timestamps, message definitions and offered QoS
    profiles are copied as they are. ``dst`` follows :mod:`halfcar.common.outputs`: checked before
    reading (never the source, inside it or around it; an existing one only with
    ``overwrite``), written beside and renamed into place when complete.
    """
    from rosbags.rosbag2 import Writer

    from halfcar.common.outputs import claim

    plugin = storage_plugin(storage)
    dst = Path(dst)
    with claim([dst], [src], overwrite) as c:
        with _open_reader(src) as (reader, p):
            conns = list(reader.connections)
        with c.stage(dst) as tmp, Writer(tmp, version=BAG_VERSION, storage_plugin=plugin) as w:
            out = {}
            for c_ in conns:
                msgdef = getattr(c_.msgdef, "data", None) or None
                known = c_.msgtype in typestore().types
                out[c_.id] = w.add_connection(
                    c_.topic, c_.msgtype,
                    msgdef=None if known and not (msgdef and c_.digest) else msgdef,
                    rihs01=c_.digest if msgdef and c_.digest else None,
                    typestore=typestore() if known else None,
                    serialization_format=getattr(c_.ext, "serialization_format", "cdr"),
                    offered_qos_profiles=getattr(c_.ext, "offered_qos_profiles", []))
            for conn, tb, data in iter_messages(p, raw=True):
                w.write(out[conn.id], tb, data)
    return dst

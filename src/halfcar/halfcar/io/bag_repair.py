"""Repairing and converting rosbag2 files, never losing a byte: reindex, convert.

``halfcar bag reindex BAG`` (like ``ros2 bag reindex``) rebuilds what a dead or damaged bag
lacks: its ``metadata.yaml`` (sqlite3), or its index and footer (mcap). The rules:

* **Nothing is lost.** In place, everything the repair replaces is first moved (or, for a
  database sqlite must roll back, copied) into ``BAG.before-reindex/`` beside the bag; with
  ``-o NEW`` the repaired bag is a new bag and ``BAG`` is not touched at all.
* **What is readable is recovered.** mcap: every complete record is scanned, also the complete
  messages inside a chunk the file was cut in (uncompressed chunks, as recorders write them);
  sqlite3: the rows that read (one by one when the database is damaged).
* **Less than the input held is refused.** When the bag's own ``metadata.yaml`` lists more
  messages than could be recovered, an in-place repair is refused with one line saying how many
  were recovered of how many; ``-o NEW`` writes the recovered ones to a new bag (the input
  stays as it is, for a better tool or a second look).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

from halfcar.io.bag_format import BAG_VERSION, BagError, storage_plugin, typestore
from halfcar.io.bag_read import BagInfo, _open_reader, bag_info, iter_messages
from halfcar.io.bag_write import _metadata, _write_metadata, write_many

#: Suffix of the folder beside a bag that keeps what an in-place repair replaced.
BACKUP_SUFFIX = ".before-reindex"


@dataclass
class Repair:
    """What a repair found and did (printed by ``halfcar bag reindex``).

    Attributes
    ----------
    path : the repaired bag (the input in place, or the new bag).
    storage : ``"sqlite3"`` or ``"mcap"``.
    recovered : messages in the repaired bag.
    listed : messages the input's ``metadata.yaml`` listed (None: no readable metadata).
    backup : the folder holding what an in-place repair replaced (None with ``-o``).
    notes : plain statements about damage found (a torn end, rows that did not read).
    """

    path: Path
    storage: str
    recovered: int
    listed: int | None
    backup: Path | None = None
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: what was reindexed, how many messages were recovered, where the backup is."""
        of = (f" of the {self.listed} messages its metadata listed" if self.listed is not None
              else " messages")
        line = f"reindexed {self.path}: recovered {self.recovered}{of}"
        if self.backup is not None:
            line += f"; what was replaced is kept in {self.backup}"
        return line


def _listed(p: Path) -> int | None:
    """Messages the bag's own metadata.yaml lists (None if absent or unreadable)."""
    import yaml

    try:
        info = yaml.safe_load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return int(sum(int(t.get("message_count", 0))
                       for t in info.get("topics_with_message_count") or []))
    except Exception:  # noqa: BLE001 - absent, torn or foreign metadata: nothing listed
        return None


def _backup_dir(p: Path) -> Path:
    b = p.parent / f"{p.name}{BACKUP_SUFFIX}"
    k = 2
    while b.exists() or b.is_symlink():
        b = p.parent / f"{p.name}{BACKUP_SUFFIX}-{k}"
        k += 1
    return b


def reindex(path, out=None, *, force: bool = False) -> Repair:
    """Repair the bag at ``path`` in place (``out=None``) or into the new bag ``out``.

    Raises :class:`~halfcar.io.bag_format.BagError` (one line naming the bag) when the bag is not a
    rosbag2 folder, when nothing is recoverable, or, in place, when fewer messages were
    recovered than its ``metadata.yaml`` lists; the input is then unchanged.
    """
    p = Path(path)
    if not p.is_dir():
        raise BagError(f"{p}: not a rosbag2 folder")
    db3 = sorted(p.glob("*.db3"))
    mcaps = sorted(p.glob("*.mcap"))
    if not db3 and not mcaps:
        raise BagError(f"{p}: no .db3 or .mcap storage file to reindex")
    listed = _listed(p)
    if out is not None:
        from halfcar.common.outputs import OutputError, claim

        try:
            with claim([out], [p], force) as c, c.stage(out) as tmp:
                rep = (_sqlite(p, db3[0], listed, tmp) if db3 else
                       _mcap(p, mcaps[0], listed, tmp))
        except OutputError as exc:
            raise BagError(str(exc)) from None
        rep.path = Path(out)
        return rep
    from halfcar.common.outputs import OutputError, _lock

    try:  # a recorder still writing holds this lock: repairing under it would mix the two
        fd, lock = _lock(p)
    except OutputError as exc:
        raise BagError(str(exc)) from None
    try:
        return _sqlite(p, db3[0], listed, None) if db3 else _mcap(p, mcaps[0], listed, None)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)


def _refuse_short(p: Path, recovered: int, listed: int | None, why: str) -> None:
    if listed is not None and recovered < listed:
        raise BagError(f"{p}: recovered only {recovered} of the {listed} messages its "
                       f"metadata.yaml lists ({why}); not repairing it in place, so nothing is "
                       f"lost: `halfcar bag reindex {p} -o NEW` writes the {recovered} readable "
                       "messages to a new bag and leaves this one as it is")


# -- sqlite3 ----------------------------------------------------------------------------------
def _sqlite(p: Path, db: Path, listed, out: Path | None) -> Repair:
    import sqlite3

    journal = [db.with_name(db.name + s) for s in ("-journal", "-wal", "-shm")]
    hot = [j for j in journal if j.exists() and j.stat().st_size > 0]
    notes = []
    if out is None and hot:
        # sqlite rolls an unfinished transaction back from its journal when the database is
        # opened for writing; a read-only look cannot. Counted on a copy first.
        src = _scratch_copy(p, [db, *hot])
        work = src / db.name
    elif out is not None:
        src = _scratch_copy(p, [db, *hot])
        work = src / db.name
    else:
        src, work = None, db
    try:
        topics, stats, rows_bad = _sqlite_read(work, out is not None)
        recovered = sum(n for n, _, _ in stats.values())
        if rows_bad:
            notes.append(f"{rows_bad} row(s) of the database did not read and were left out")
        if out is not None:
            written = _sqlite_copy_rows(work, topics, out)
            if written < recovered:
                notes.append(f"{recovered - written} row(s) whose data did not read were left "
                             "out")
            return Repair(out, "sqlite3", written, listed, None, notes)
        _refuse_short(p, recovered, listed, "the database holds fewer rows")
        keep = [f for f in (p / "metadata.yaml", *hot) if f.exists()]
        backup = _backup_dir(p) if keep else None  # nothing replaced: nothing to keep
        if backup is not None:
            backup.mkdir()
        for f in keep:
            shutil.copy2(f, backup / f.name)
        if hot:  # the database before its rollback: the uncommitted rows were there
            shutil.copy2(db, backup / db.name)
            con = sqlite3.connect(str(db))
            try:
                con.execute("PRAGMA schema_version").fetchone()  # rolls back the hot journal
            finally:
                con.close()
        _sqlite_metadata(p, db, topics, stats)
        return Repair(p, "sqlite3", recovered, listed, backup, notes)
    except sqlite3.DatabaseError as exc:
        raise BagError(f"{db}: cannot reindex in place ({exc}); the database is damaged "
                       f"beyond its journal: `halfcar bag reindex {p} -o NEW` copies the rows "
                       "that read into a new bag") from None
    finally:
        if src is not None:
            shutil.rmtree(src, ignore_errors=True)


def _scratch_copy(p: Path, files) -> Path:
    d = p.parent / f".{p.name}.reindex-{os.getpid()}"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir()
    for f in files:
        shutil.copy2(f, d / f.name)
    return d


def _sqlite_read(db: Path, salvage: bool):
    """``(topics, {topic_id: (count, min_t, max_t)}, rows that did not read)``."""
    import sqlite3

    con = sqlite3.connect(str(db))
    try:
        con.execute("PRAGMA schema_version").fetchone()  # rolls back a hot journal (a copy)
        topics = con.execute("SELECT id, name, type, serialization_format, "
                             "offered_qos_profiles, COALESCE(type_description_hash, '') "
                             "FROM topics").fetchall()
        try:
            stats = {tid: (n, lo, hi) for tid, n, lo, hi in con.execute(
                "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages "
                "GROUP BY topic_id")}
            return topics, stats, 0
        except sqlite3.DatabaseError:
            if not salvage:
                raise
        # damaged pages: read the rows one by one, keep those that read
        stats, bad = {}, 0
        ids = _readable_ids(con)
        for i in ids:
            try:
                row = con.execute("SELECT topic_id, timestamp FROM messages WHERE id = ?",
                                  (i,)).fetchone()
            except sqlite3.DatabaseError:
                bad += 1
                continue
            if row is None:  # an id the damaged index gave, or a gap in the rowids
                continue
            n, lo, hi = stats.get(row[0], (0, row[1], row[1]))
            stats[row[0]] = (n + 1, min(lo, row[1]), max(hi, row[1]))
        return topics, stats, bad
    finally:
        con.close()


def _readable_ids(con) -> list[int]:
    import sqlite3

    try:
        return [r[0] for r in con.execute("SELECT id FROM messages ORDER BY id")]
    except sqlite3.DatabaseError:
        hi = con.execute("SELECT MAX(rowid) FROM messages").fetchone()[0] or 0
        return list(range(1, hi + 1))


def _sqlite_copy_rows(db: Path, topics, out: Path) -> int:
    """A new sqlite3 bag at ``out`` with every row of ``db`` that reads; returns how many."""
    import sqlite3

    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.metadata import parse_qos

    ts = typestore()
    con = sqlite3.connect(str(db))
    written = 0
    try:
        with Writer(out, version=BAG_VERSION, storage_plugin=storage_plugin("sqlite3")) as w:
            conns = {}
            for tid, name, mt, fmt, qos_text, _digest in topics:
                try:
                    qos = parse_qos(qos_text) if qos_text else []
                except Exception:  # noqa: BLE001 - a foreign QoS text: recorded without it
                    qos = []
                known = mt in ts.types
                conns[tid] = w.add_connection(name, mt, typestore=ts if known else None,
                                              msgdef=None if known else "", rihs01=None
                                              if known else "", serialization_format=fmt,
                                              offered_qos_profiles=qos)
            for i in _readable_ids(con):
                try:
                    row = con.execute("SELECT topic_id, timestamp, data FROM messages "
                                      "WHERE id = ?", (i,)).fetchone()
                except sqlite3.DatabaseError:
                    continue
                if row is not None and row[0] in conns:
                    write_many(w, [(conns[row[0]], int(row[1]), bytes(row[2]))])
                    written += 1
    finally:
        con.close()
    return written


def _sqlite_metadata(p: Path, db: Path, topics, stats) -> None:
    from types import SimpleNamespace

    from rosbags.rosbag2.metadata import parse_qos

    conns, counts, lo, hi = [], {}, [], []
    for tid, name, mt, fmt, qos_text, digest in topics:
        try:
            qos = parse_qos(qos_text) if qos_text else []
        except Exception:  # noqa: BLE001 - a foreign QoS text: recorded without it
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


# -- mcap -------------------------------------------------------------------------------------
def scan_mcap(path) -> tuple[dict, dict, list, list[str]]:
    """The complete records of an mcap file: ``(schemas, channels, messages, notes)``.

    Every complete top-level record is read; a chunk the file was cut in gives the complete
    records inside it (uncompressed chunks only: a compressed one cannot be read in part).
    ``messages`` are ``(channel_id, log_time_ns, bytes)`` in file order.
    """
    data = Path(path).read_bytes()
    if len(data) < 8 or data[:5] != b"\x89MCAP":
        raise BagError(f"{path}: not an mcap file (no magic); nothing to reindex")
    schemas, channels, msgs, notes = {}, {}, [], []

    def records(buf, pos, end, torn_ok):
        while pos + 9 <= end:
            op = buf[pos]
            (n,) = struct.unpack_from("<Q", buf, pos + 1)
            if pos + 9 + n > end:
                if torn_ok and op == 0x06:
                    yield op, buf[pos + 9:end], True  # the chunk the file was cut in
                elif torn_ok:
                    notes.append(f"the file ends inside a record ({end - pos} bytes torn off)")
                return
            yield op, buf[pos + 9:pos + 9 + n], False
            pos += 9 + n

    def string(b, i):
        (n,) = struct.unpack_from("<I", b, i)
        if i + 4 + n > len(b):
            raise IndexError("string past the record")
        return bytes(b[i + 4:i + 4 + n]).decode(), i + 4 + n

    def handle(op, r, torn=False):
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
        elif op == 0x06:  # Chunk
            comp, i = string(r, 28)
            (n,) = struct.unpack_from("<Q", r, i)
            if comp:
                if torn:
                    notes.append(f"the file was cut inside a {comp}-compressed chunk; its "
                                 "messages cannot be read in part")
                    return
                raise BagError(f"{path}: compressed chunks ({comp}) cannot be reindexed")
            inner = bytes(r[i + 8:i + 8 + n])
            if torn:
                notes.append("the file was cut inside a chunk: its complete messages are kept")
            for op2, r2, _ in records(inner, 0, len(inner), False):
                handle(op2, r2)

    try:
        for op, r, torn in records(data, 8, len(data), True):
            if op in (0x02, 0x0F):  # Footer / DataEnd: the file was closed; index what is there
                break
            handle(op, r, torn)
    except (struct.error, UnicodeDecodeError, IndexError) as exc:  # damage inside a record
        raise BagError(f"{path}: cannot reindex: a record before the torn end is damaged "
                       f"({type(exc).__name__}: {exc})") from None
    return schemas, channels, msgs, notes


def _mcap(p: Path, mcap: Path, listed, out: Path | None) -> Repair:
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.metadata import parse_qos

    schemas, channels, msgs, notes = scan_mcap(mcap)
    msgs = [m for m in msgs if m[0] in channels]
    if out is None:
        _refuse_short(p, len(msgs), listed, "; ".join(notes) or "the file holds fewer")
    ts = typestore()
    tmp = out if out is not None else p.parent / f".{p.name}.reindex-{os.getpid()}"
    if out is None:
        shutil.rmtree(tmp, ignore_errors=True)
    try:
        with Writer(tmp, version=BAG_VERSION, storage_plugin=storage_plugin("mcap")) as w:
            conns = {}
            for cid, (topic, sid, enc, meta) in sorted(channels.items()):
                mt = schemas.get(sid, ("", "", ""))[0]
                try:
                    qos = parse_qos(meta.get("offered_qos_profiles", "")) \
                        if meta.get("offered_qos_profiles") else []
                except Exception:  # noqa: BLE001 - a foreign QoS text: recorded without it
                    qos = []
                known = mt in ts.types
                conns[cid] = w.add_connection(topic, mt, typestore=ts if known else None,
                                              msgdef=None if known else schemas.get(
                                                  sid, ("", "", ""))[2],
                                              rihs01=None if known else "",
                                              serialization_format=enc or "cdr",
                                              offered_qos_profiles=qos)
            for cid, logt, raw in sorted(msgs, key=lambda m: m[1]):
                w.write(conns[cid], logt, raw)
        if out is not None:
            return Repair(out, "mcap", len(msgs), listed, None, notes)
        backup = _backup_dir(p)
        backup.mkdir()
        new = tmp / f"{tmp.name}.mcap"
        os.rename(mcap, backup / mcap.name)  # moved, not copied: the original bytes, kept
        os.rename(new, mcap)
        if (p / "metadata.yaml").exists():
            os.rename(p / "metadata.yaml", backup / "metadata.yaml")
        meta = (tmp / "metadata.yaml").read_text().replace(new.name, mcap.name)
        (p / ".metadata.yaml.tmp").write_text(meta)
        os.replace(p / ".metadata.yaml.tmp", p / "metadata.yaml")
        return Repair(p, "mcap", len(msgs), listed, backup, notes)
    finally:
        if out is None:
            shutil.rmtree(tmp, ignore_errors=True)


def reindex_bag(path) -> BagInfo:
    """Repair a bag whose recorder died, in place (:func:`reindex`); its new :func:`bag_info`.

    Nothing is lost: what is replaced is kept in ``BAG.before-reindex``, and a bag from which
    fewer messages can be recovered than its metadata lists is refused (``BagError``), not
    shrunk.
    """
    return bag_info(reindex(path).path)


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

"""ROS side of ``halfcar bag play`` and ``halfcar bag record`` (DDS); thin adapters.

The bag bytes are CDR exactly as rclpy serialises them (tested), so messages go
out and come in serialized: no per-message conversion. Every decision about what
to play when is made in the pure :mod:`halfcar.io.bag_play`.
"""

from __future__ import annotations

import importlib
import math
import os
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from halfcar.io import bag_format, bag_read, bag_write
from halfcar.io.bag_play import PlayOptions, PlayReport, wall_offsets

IGNORED_TOPICS = ("/rosout", "/parameter_events")


def message_class(msgtype: str):
    """``sensor_msgs/msg/Imu`` -> the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise ValueError(f"message type {msgtype} is not installed in this Python "
                         "environment; cannot play or record it") from None


def qos(reliability: str = "reliable", depth: int = 1000) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=(ReliabilityPolicy.RELIABLE if reliability == "reliable"
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=DurabilityPolicy.VOLATILE)


def _init():
    # DDS must never leave this machine (read by rcl when the context starts).
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Not sys.argv: rcl would read our own "--remap OLD:=NEW" operand as a (deprecated,
    # process-wide) remap rule of its own.
    rclpy.init(args=[sys.argv[0]] if sys.argv else [])


def _log(msg):
    print(f"[halfcar bag] {msg}", file=sys.stderr, flush=True)


class _Pause:
    """Pause state shared by the services and the playback loop."""

    def __init__(self, paused: bool):
        self.paused = paused
        self.since = time.monotonic() if paused else None
        self.total = 0.0
        self.lock = threading.Lock()

    def set(self, paused: bool):
        with self.lock:
            if paused and not self.paused:
                self.since = time.monotonic()
            elif not paused and self.paused:
                self.total += time.monotonic() - self.since
            self.paused = paused

    def elapsed_paused(self) -> float:
        with self.lock:
            return self.total + (time.monotonic() - self.since if self.paused else 0.0)


def play(bag, options: PlayOptions, report: PlayReport | None = None) -> int:
    """Publish the messages of ``bag`` into the ROS graph; returns the number published.

    ``report`` (a :class:`halfcar.io.bag_play.PlayReport`), when given, is filled with what
    was published, late, failed or left unacknowledged (see its ``problems``).
    """
    report = PlayReport(options.rate) if report is None else report
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger

    info = bag_read.bag_info(bag)
    conns = [t for t in info.topics if t.name not in IGNORED_TOPICS]
    if options.topics:
        wanted = {bag_format.normalize_topic(t) for t in options.topics}
        missing = wanted - {t.name for t in conns}
        if missing:
            raise bag_format.BagError(f"{info.path}: topic {', '.join(sorted(missing))} not in the "
                                 "bag; topics present: "
                                 + ", ".join(f"{t.name} ({t.msgtype})" for t in info.topics))
        conns = [t for t in conns if t.name in wanted]
    unknown = set(options.remap) - {t.name for t in info.topics}
    if unknown:
        raise ValueError(f"--remap: topic {', '.join(sorted(unknown))} is not in {info.path}")
    start_ns, stop_ns = options.window(info.start_ns)
    names = [t.name for t in conns]
    counts = [t.count for t in conns]
    if not sum(counts) or (stop_ns is not None and stop_ns <= info.start_ns) or \
            start_ns > info.end_ns:
        _log(f"nothing to play in {info.path} for the chosen topics/window")
        return 0

    def rows():  # streamed from the bag each pass: memory stays flat for long drives
        for c, tb, data in bag_read.iter_messages(info.path, names, raw=True, start_ns=start_ns,
                                               stop_ns=stop_ns):
            yield c.topic, tb, data

    _init()
    node = rclpy.create_node(options.node_name)
    sent = 0
    try:
        profile = qos(options.reliability, options.depth)
        pubs = {t.name: node.create_publisher(message_class(t.msgtype), options.out_topic(t.name),
                                              profile) for t in conns}
        clock_pub = (node.create_publisher(Clock, "/clock", qos(options.reliability, 10))
                     if options.clock else None)
        pause = _Pause(options.start_paused)

        def _srv(paused):
            def cb(_req, resp):
                pause.set(paused)
                resp.success, resp.message = True, "paused" if paused else "playing"
                return resp
            return cb

        node.create_service(Trigger, "~/pause", _srv(True))
        node.create_service(Trigger, "~/resume", _srv(False))

        if options.wait_for_subscribers:
            _wait_for_subscribers(node, pubs, clock_pub, options)
        if options.start_paused:
            _log(f"paused; call the service /{options.node_name}/resume (std_srvs/Trigger)"
                 + (" or press Enter" if sys.stdin.isatty() else ""))
            if sys.stdin.isatty():
                threading.Thread(target=lambda: (sys.stdin.readline(), pause.set(False)),
                                 daemon=True).start()
            while pause.paused and rclpy.ok():
                rclpy.spin_once(node, timeout_sec=0.05)

        clock_period = 1.0 / options.clock if options.clock else None
        loop_no = 0
        wall_done = span_done = 0.0  # over the loops before this one
        while rclpy.ok():
            loop_no += 1
            wall_done, span_done = report.wall_s, report.bag_span_s
            t_wall0 = time.monotonic()
            paused0 = pause.elapsed_paused()
            next_clock = 0.0
            first = None
            for topic, tb, data in rows():
                first = tb if first is None else first
                d = float(wall_offsets([first, tb], options.rate)[1])
                while rclpy.ok():  # wait until due; serve services and /clock meanwhile
                    now = time.monotonic() - t_wall0 - (pause.elapsed_paused() - paused0)
                    if not pause.paused and now >= d:
                        break
                    wait = 0.05 if pause.paused else d - now
                    if clock_pub is not None and not pause.paused:
                        if now >= next_clock:
                            bag_now = first + int(now * options.rate * 1e9)
                            clock_pub.publish(_clock(Clock, min(bag_now, tb)))
                            next_clock = now + clock_period
                        wait = min(wait, max(next_clock - now, 0.0))
                    if wait > 0.002:
                        rclpy.spin_once(node, timeout_sec=min(wait, 0.05))
                    else:
                        time.sleep(max(wait, 0.0))
                if not rclpy.ok():
                    break  # shut down while waiting (SIGTERM): stop, do not count failures
                if clock_pub is not None:
                    clock_pub.publish(_clock(Clock, tb))
                try:
                    pubs[topic].publish(data)
                except Exception as exc:  # noqa: BLE001 - counted and said, playing goes on
                    report.failure(topic, exc)
                    continue
                sent += 1
                now = time.monotonic() - t_wall0 - (pause.elapsed_paused() - paused0)
                report.sent(now - d if math.isfinite(options.rate) else 0.0)
                report.wall_s = wall_done + now
                report.bag_span_s = span_done + (tb - first) / 1e9
            if first is None:
                _log(f"nothing to play in {info.path} for the chosen window")
                break
            if not options.loop or (options.loops is not None and loop_no >= options.loops):
                break
        for name, p in [*pubs.items(), *([("/clock", clock_pub)] if clock_pub else [])]:
            # Reliable: readers get the tail; one that has not acknowledged may lose some.
            if not p.wait_for_all_acked(Duration(seconds=5.0)) and \
                    options.reliability == "reliable":
                report.unacked.append(options.out_topic(name))
    except (KeyboardInterrupt, ExternalShutdownException):
        _log(f"interrupted after {sent} messages")
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return sent


def _clock(Clock, ns: int):
    m = Clock()
    m.clock.sec, m.clock.nanosec = divmod(int(ns), 1_000_000_000)
    return m


def _wait_for_subscribers(node, pubs, clock_pub, options):
    deadline = time.monotonic() + options.wait_timeout
    need = int(options.wait_for_subscribers)
    targets = list(pubs.items())
    if clock_pub is not None:  # use_sim_time nodes need /clock from the first message on
        targets.append(("/clock", clock_pub))
    _log(f"waiting up to {options.wait_timeout:g} s for {need} subscriber(s) on "
         + ", ".join(options.out_topic(n) if n != "/clock" else n for n, _ in targets))
    while True:
        short = [name for name, p in targets if p.get_subscription_count() < need]
        if not short:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {options.wait_timeout:g} s for {need} subscriber(s) on "
                               f"{', '.join(options.out_topic(n) for n in short)}; none came")
        rclpy.spin_once(node, timeout_sec=0.05)


def record(path, topics=None, *, storage="sqlite3", duration=None, count=None, idle=None,
           wait_timeout=30.0, reliability="reliable", depth=1000, overwrite=False,
           node_name="halfcar_bag_recorder") -> dict:
    """Subscribe to ``topics`` and write every message (serialized, as received) to a bag.

    The bag timestamp is the receive time (system clock, ns). Stops after
    ``duration`` s from the first message, after ``count`` messages in all,
    after ``idle`` s without messages (once one arrived), or on Ctrl-C.
    ``topics=None`` records ``/imu`` and every ``/truth/*`` topic found.
    Returns ``{topic: messages}``. The bag is committed (and its metadata written) at
    least once a second, so a recorder killed with SIGKILL loses at most the last second
    (``halfcar bag reindex`` then makes its metadata exact).
    """
    _init()
    node = rclpy.create_node(node_name)
    counts = {}
    try:
        types = _discover(node, topics, wait_timeout)
        profile = qos(reliability, depth)
        first = [None]
        last = [None]
        total = [0]
        with bag_write.open_writer(path, storage, overwrite=overwrite, qos_depth=depth) as w:
            for name, mt in types.items():
                conn = w.add(name, mt)
                counts[name] = 0

                def cb(data, conn=conn, name=name):
                    if count is not None and total[0] >= count:
                        return
                    now = time.time_ns()
                    w.write(conn, now, data)
                    counts[name] += 1
                    total[0] += 1
                    first[0] = first[0] or time.monotonic()
                    last[0] = time.monotonic()

                node.create_subscription(message_class(mt), name, cb, profile, raw=True)
            _log(f"recording {', '.join(types)} to {path}")
            try:  # inside the writer, so an interrupt still closes the bag properly
                while rclpy.ok():
                    rclpy.spin_once(node, timeout_sec=0.05)
                    w.tick()  # commit + metadata at least once a second, messages or not
                    now = time.monotonic()
                    if count is not None and total[0] >= count:
                        break
                    if duration is not None and first[0] is not None and \
                            now - first[0] >= duration:
                        break
                    if idle is not None and last[0] is not None and now - last[0] >= idle:
                        break
            except (KeyboardInterrupt, ExternalShutdownException):
                _log("interrupted; closing the bag")
    except (KeyboardInterrupt, ExternalShutdownException):
        _log("interrupted before recording started")
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return counts


def _discover(node, topics, wait_timeout) -> dict[str, str]:
    """Wait until the wanted topics are visible in the graph; ``{topic: type}``."""
    wanted = None if topics is None else [bag_format.normalize_topic(t) for t in topics]
    deadline = time.monotonic() + wait_timeout
    grace = None
    while True:
        graph = {n: t[0] for n, t in node.get_topic_names_and_types() if t}
        if wanted is None:
            found = {n: t for n, t in graph.items()
                     if n == "/imu" or n.startswith(bag_format.TRUTH_PREFIX + "/")}
            if "/imu" in found:
                # the truth publishers of the same node show up within moments
                grace = grace or time.monotonic() + 1.0
                if time.monotonic() >= grace:
                    return dict(sorted(found.items()))
        else:
            found = {n: graph[n] for n in wanted if n in graph}
            if len(found) == len(wanted):
                return found
        if time.monotonic() > deadline:
            missing = (["/imu"] if wanted is None else [n for n in wanted if n not in graph])
            raise TimeoutError(f"waited {wait_timeout:g} s for topic {', '.join(missing)} to "
                               "appear; topics seen: " + (", ".join(sorted(graph)) or "none"))
        rclpy.spin_once(node, timeout_sec=0.1)

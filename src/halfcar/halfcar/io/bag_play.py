"""What ``halfcar bag play`` publishes and when, without ROS (the node lives in halfcar_sim).

Playback is paced by the bag (receive) timestamps, like ``ros2 bag play``:
a message recorded ``dt`` after the first played one is published
``dt / rate`` seconds of wall time after playback starts (pauses excluded).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from halfcar.io.bag_format import normalize_topic

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_TOPIC = re.compile(r"/([A-Za-z_][A-Za-z0-9_]*)(/[A-Za-z_][A-Za-z0-9_]*)*")


def check_node_name(name: str, option: str = "--node-name") -> str:
    """A ROS 2 node name: letters, digits and underscores, not starting with a digit."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"{option}: {name!r} is not a valid ROS node name (letters, digits "
                         "and _, not starting with a digit)")
    return name


def check_topic_name(name: str, option: str = "topic") -> str:
    """An absolute ROS 2 topic name (``/a/b_c``): tokens of letters, digits and ``_``."""
    full = normalize_topic(str(name).strip())
    if not _TOPIC.fullmatch(full):
        raise ValueError(f"{option}: {name!r} is not a valid ROS topic name (tokens of "
                         "letters, digits and _ separated by /, none starting with a digit)")
    return full


def parse_remaps(items) -> dict[str, str]:
    """``["/imu:=/phone/imu", ...]`` -> ``{"/imu": "/phone/imu"}`` (names made absolute)."""
    out = {}
    for item in items or ():
        old, sep, new = str(item).partition(":=")
        if not sep or not old.strip() or not new.strip():
            raise ValueError(f"--remap expects OLD:=NEW; got {item!r}")
        old = check_topic_name(old, "--remap")
        new = check_topic_name(new, "--remap")
        if old in out:
            raise ValueError(f"--remap: topic {old} remapped twice")
        out[old] = new
    return out


@dataclass
class PlayOptions:
    """Options of ``halfcar bag play`` (see docs/bags.md).

    rate : wall-clock speed factor (> 0; ``inf`` plays as fast as possible).
    loop : start again at the end (until interrupted, or ``loops`` times).
    start_offset : skip this many seconds from the bag's first message.
    duration : play at most this many bag seconds (after the offset).
    remap : ``{old: new}`` topic names.
    topics : play only these topics (default all).
    clock : publish ``/clock`` at this rate (Hz) and with every message; None = off.
    start_paused : wait for the ``resume`` service (or Enter on a terminal).
    wait_for_subscribers : before playing, wait until every publisher has this
        many matched subscriptions (so no first message is lost).
    wait_timeout : seconds to wait for subscribers before giving up.
    reliability : ``reliable`` or ``best_effort``; depth: keep-last queue depth.
    """

    rate: float = 1.0
    loop: bool = False
    loops: int | None = None
    start_offset: float = 0.0
    duration: float | None = None
    remap: dict = field(default_factory=dict)
    topics: list | None = None
    clock: float | None = None
    start_paused: bool = False
    wait_for_subscribers: int = 0
    wait_timeout: float = 30.0
    reliability: str = "reliable"
    depth: int = 1000
    node_name: str = "halfcar_bag_player"

    def __post_init__(self):
        if not (self.rate > 0) or math.isnan(self.rate):
            raise ValueError(f"--rate must be > 0 (inf = as fast as possible); got {self.rate!r}")
        if not (math.isfinite(self.start_offset) and self.start_offset >= 0):
            raise ValueError(f"--start-offset must be >= 0 s; got {self.start_offset!r}")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            raise ValueError(f"--duration must be > 0 s; got {self.duration!r}")
        if self.clock is not None and not (math.isfinite(self.clock) and self.clock > 0):
            raise ValueError(f"--clock rate must be > 0 Hz; got {self.clock!r}")
        if int(self.wait_for_subscribers) != self.wait_for_subscribers or \
                self.wait_for_subscribers < 0:
            raise ValueError("--wait-for-subscribers must be an integer >= 0; got "
                             f"{self.wait_for_subscribers!r}")
        if not (self.wait_timeout > 0):
            raise ValueError(f"--wait-timeout must be > 0 s; got {self.wait_timeout!r}")
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError("--qos-reliability must be reliable or best_effort; got "
                             f"{self.reliability!r}")
        if int(self.depth) != self.depth or self.depth < 1:
            raise ValueError(f"--qos-depth must be an integer >= 1; got {self.depth!r}")
        if self.loops is not None and (int(self.loops) != self.loops or self.loops < 1):
            raise ValueError(f"--loops must be an integer >= 1; got {self.loops!r}")
        check_node_name(self.node_name)
        for old, new in dict(self.remap).items():
            check_topic_name(old, "--remap")
            check_topic_name(new, "--remap")
        for t in self.topics or ():
            check_topic_name(t, "--topics")
        self.remap = dict(self.remap)

    def window(self, bag_start_ns: int) -> tuple[int, int | None]:
        """``[start, stop)`` bag-time window in ns for the offset and duration."""
        start = bag_start_ns + int(round(self.start_offset * 1e9))
        stop = None if self.duration is None else start + int(round(self.duration * 1e9))
        return start, stop

    def out_topic(self, topic: str) -> str:
        return self.remap.get(topic, topic)


def wall_offsets(bag_times_ns, rate: float) -> np.ndarray:
    """Seconds after playback start at which each message is due (first one at 0)."""
    tb = np.asarray(bag_times_ns, dtype=np.int64)
    if tb.size == 0:
        return np.zeros(0)
    if math.isinf(rate):
        return np.zeros(tb.shape)
    return (tb - tb[0]) / 1e9 / rate


@dataclass
class PlayReport:
    """What ``bag play`` did, against what was asked (filled by the player, said at the end).

    A player cannot see its subscribers' queues. What it can see, and says: messages it
    could not publish (``failed``), messages published more than ``late_after`` s after
    they were due (``late``: the player fell behind, so the stream's timing is not the
    bag's), the rate it achieved over the bag time it covered against ``requested_rate``,
    and -- with reliable QoS -- topics whose subscribers had not acknowledged every message
    when it stopped (``unacked``: those messages may never arrive).
    """

    requested_rate: float = 1.0
    late_after: float = 0.01
    published: int = 0
    failed: int = 0
    late: int = 0
    max_late: float = 0.0
    bag_span_s: float = 0.0
    wall_s: float = 0.0
    unacked: list = field(default_factory=list)
    errors: list = field(default_factory=list)

    def sent(self, lateness_s: float) -> None:
        """One message published ``lateness_s`` after it was due."""
        self.published += 1
        if lateness_s > self.late_after:
            self.late += 1
        if lateness_s > self.max_late:
            self.max_late = lateness_s

    def failure(self, topic: str, exc: BaseException) -> None:
        self.failed += 1
        if len(self.errors) < 5:
            self.errors.append(f"{topic}: {type(exc).__name__}: {exc}")

    @property
    def achieved_rate(self) -> float:
        """Bag seconds played per wall second (nan before a second message)."""
        if self.wall_s <= 0 or self.bag_span_s <= 0:
            return float("nan")
        return self.bag_span_s / self.wall_s

    @property
    def behind(self) -> bool:
        """The achieved rate fell short of the requested one by more than 5 %."""
        a = self.achieved_rate
        return math.isfinite(self.requested_rate) and math.isfinite(a) and \
            a < 0.95 * self.requested_rate

    @property
    def problems(self) -> list[str]:
        """One line per problem (empty: everything was published on time and delivered)."""
        out = []
        if self.failed:
            out.append(f"{self.failed} message(s) could not be published ("
                       + "; ".join(self.errors) + ")")
        if self.behind:
            out.append(f"played at {self.achieved_rate:.3g}x, {self.requested_rate:g}x "
                       "requested: the player fell behind (this machine is too busy for the "
                       "rate); subscribers got the messages later than the bag says")
        if self.late:
            out.append(f"{self.late} of {self.published} messages were published more than "
                       f"{1e3 * self.late_after:g} ms late (worst {1e3 * self.max_late:.0f} ms)")
        if self.unacked:
            out.append("not every message was acknowledged by the subscribers of "
                       + ", ".join(self.unacked) + " (reliable QoS): they may have lost some")
        return out

    def summary(self) -> str:
        rate = ("as fast as possible" if math.isinf(self.requested_rate)
                else f"{self.requested_rate:g}x requested")
        a = self.achieved_rate
        return (f"published {self.published} messages in {self.wall_s:.1f} s"
                + (f" ({a:.3g}x the bag's time, {rate})" if math.isfinite(a) else ""))

"""Motion-capture sources for ``hmodquad fly``: the structure's pose, stamped on arrival in host time.

Two kinds, chosen by a SOURCE string:

- ``mavlink:udpin:HOST:PORT`` (any pymavlink connection string after ``mavlink:``):
  ``ATT_POS_MOCAP`` and ``ODOMETRY`` (local NED frames), converted NED/FRD -> ENU/FLU;
- ``motioncapture:TYPE:key=value,...:BODY``: the ``motioncapture`` package (vicon,
  optitrack, qualisys, vrpn, mock), the rigid body chosen by name. Poses are ENU already.

Each source runs a reader thread and keeps the newest pose in a :class:`PoseStream`,
which is what the commander calls (a ``PoseSource``). A pose's time is its arrival
time minus the latency the user states (``latency_us``, default 0: the arrival
time itself); modules compensate that age from the stamp. The stream's rate and
age are watched so a stalled source is reported.
"""

from __future__ import annotations

import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .commander import Pose
from .frames import ned_to_enu

Clock = Callable[[], int]  # host time, us

MAV_FRAME_LOCAL_NED, MAV_FRAME_MOCAP_NED = 1, 14
USUAL_TYPES = ("vicon", "optitrack", "qualisys", "vrpn", "mock")  # the package may know more
RESTART_US = 1_000_000  # a MAVLink source whose clock jumps back this far restarted: follow it


class MocapError(ValueError):
    """A SOURCE string that cannot be used, or a source that cannot be opened."""


def host_clock_us() -> int:
    return time.monotonic_ns() // 1000


@dataclass(frozen=True)
class StreamStats:
    frames: int
    rate_hz: float  # over the last second
    age_s: float  # since the newest pose arrived; inf before the first
    rejected: int  # not finite, out of order, or in a frame we do not convert


class PoseStream:
    """The newest pose, thread-safe; called with host time it returns it (a PoseSource)."""

    def __init__(self, clock: Clock = host_clock_us, latency_us: int = 0) -> None:
        self.clock = clock
        self.latency_us = latency_us
        self._lock = threading.Lock()
        self._pose: Pose | None = None
        self._arrivals: deque[int] = deque(maxlen=1000)
        self._history: deque[Pose] = deque(maxlen=8192)  # about a minute at 120 Hz, for the flight's metrics
        self._frames = 0
        self.rejected = 0

    def push(self, pos: np.ndarray, quat: np.ndarray) -> None:
        now = self.clock()
        pos, quat = np.asarray(pos, dtype=np.float64), np.asarray(quat, dtype=np.float64)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))) or np.linalg.norm(quat) < 0.5:
            self.reject()
            return
        with self._lock:
            self._pose = Pose(now - self.latency_us, pos, quat / np.linalg.norm(quat))
            self._history.append(self._pose)
            self._arrivals.append(now)
            self._frames += 1

    def reject(self) -> None:
        with self._lock:
            self.rejected += 1

    def __call__(self, now_us: int) -> Pose | None:
        with self._lock:
            return self._pose

    def since(self, t_us: int) -> list[Pose]:
        """The poses stamped after t_us, oldest first (the newest 8192 at most)."""
        with self._lock:
            return [p for p in self._history if p.t_us > t_us]

    def stats(self) -> StreamStats:
        now = self.clock()
        with self._lock:
            recent = sum(1 for t in self._arrivals if now - t <= 1_000_000)
            age = (now - self._arrivals[-1]) / 1e6 if self._arrivals else float("inf")
            return StreamStats(self._frames, float(recent), age, self.rejected)

    def wait_healthy(self, min_rate_hz: float = 30.0, timeout_s: float = 5.0) -> StreamStats:
        """Block until the stream runs at min_rate_hz; raises MocapError after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            s = self.stats()
            if s.rate_hz >= min_rate_hz and s.age_s < 0.1:
                return s
            time.sleep(0.05)
        s = self.stats()
        raise MocapError(
            f"motion capture not healthy after {timeout_s:g} s: {s.frames} frames, "
            f"{s.rate_hz:.0f} Hz in the last second (need {min_rate_hz:g}), {s.rejected} rejected"
        )


class MocapSource:
    """A reader thread feeding a PoseStream; close() stops it."""

    def __init__(self, stream: PoseStream) -> None:
        self.stream = stream
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)

    def start(self) -> MocapSource:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.read_once()

    def read_once(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def __enter__(self) -> MocapSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MavlinkMocap(MocapSource):
    """ATT_POS_MOCAP / ODOMETRY over any pymavlink connection (e.g. udpin:0.0.0.0:14550)."""

    def __init__(self, connection: str, stream: PoseStream) -> None:
        super().__init__(stream)
        from pymavlink import mavutil

        try:
            self.conn = mavutil.mavlink_connection(connection, dialect="common", source_system=255)
        except Exception as e:  # pymavlink raises whatever the socket layer raises
            raise MocapError(f"mavlink:{connection}: cannot open: {e}") from e
        self._last_time_usec = -1

    def read_once(self) -> None:
        msg = self.conn.recv_match(type=["ATT_POS_MOCAP", "ODOMETRY"], blocking=True, timeout=0.1)
        if msg is None:
            return
        if msg.get_type() == "ODOMETRY" and msg.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_MOCAP_NED):
            self.stream.reject()
            return
        older = msg.time_usec <= self._last_time_usec
        if older and msg.time_usec > self._last_time_usec - RESTART_US:  # out of order or repeated
            self.stream.reject()
            return
        self._last_time_usec = msg.time_usec
        pos, quat = ned_to_enu(np.array([msg.x, msg.y, msg.z]), np.array(msg.q))
        self.stream.push(pos, quat)

    def close(self) -> None:
        super().close()
        self.conn.close()


class MotionCaptureMocap(MocapSource):
    """The motioncapture package: vicon, optitrack, qualisys, vrpn, mock."""

    def __init__(self, kind: str, config: dict[str, str], body: str, stream: PoseStream) -> None:
        super().__init__(stream)
        import motioncapture

        try:
            self.mc = motioncapture.connect(kind, config)
        except Exception as e:  # the C++ binding raises RuntimeError, or worse, for a bad config
            if "Unknown motion capture type" in str(e):
                raise MocapError(f"unknown motioncapture type {kind!r}; the usual: {', '.join(USUAL_TYPES)}") from e
            raise MocapError(f"motioncapture:{kind}: cannot connect: {e}") from e
        self.body = body

    def read_once(self) -> None:
        self.mc.waitForNextFrame()
        body = self.mc.rigidBodies.get(self.body)
        if body is None:
            self.stream.reject()
            return
        r = body.rotation
        self.stream.push(np.array(body.position, dtype=np.float64), np.array([r.w, r.x, r.y, r.z]))


def _parse_config(text: str) -> dict[str, str]:
    """key=value,key=value; a value may hold commas (the mock's rigid_bodies list does)."""
    if not text:
        return {}
    out = {}
    for part in re.split(r",(?=[A-Za-z_]\w*=)", text):
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise MocapError(f"motioncapture option {part!r} is not key=value")
        out[key] = value
    return out


def open_source(spec: str, *, clock: Clock = host_clock_us, latency_us: int = 0) -> MocapSource:
    """Open (and start) the source a SOURCE string names."""
    stream = PoseStream(clock, latency_us)
    kind, _, rest = spec.partition(":")
    if kind == "mavlink":
        if not rest:
            raise MocapError("mavlink source needs a connection, e.g. mavlink:udpin:0.0.0.0:14550")
        return MavlinkMocap(rest, stream).start()
    if kind == "motioncapture":
        parts = rest.split(":")
        if len(parts) != 3 or not parts[0] or not parts[2]:
            raise MocapError("motioncapture source is motioncapture:TYPE:key=value,...:BODY (options may be empty)")
        mc_type, options, body = parts
        return MotionCaptureMocap(mc_type, _parse_config(options), body, stream).start()
    raise MocapError(f"unknown mocap source {spec!r}: use mavlink:CONNECTION or motioncapture:TYPE:OPTIONS:BODY")

"""The commander's in-flight streams inside the simulator's C loop (``sim/csrc/hmq_streams.h``, issue 15).

The Python commander drives the session (configuration, sync, arming, start,
landing, rotor-failure announcements) through the protocol exactly as before;
only :meth:`Commander.pump`, the waiting it does between its own steps, runs
in C when the transport is the simulator's radio: the 50 Hz sync beacons, the
120 Hz motion-capture relay and the STATUS replies the commander only stores.
The loop hands back to Python for every packet Python acts on (anything but a
STATUS whose mode it already knows), when a rotor-failure announcement is due,
and at the deadline; so a flight is the same, bit for bit, as with the Python
streams (``run(..., streams="python")``; tests/test_fast_streams.py).

State is shared, not copied: the commander's stream timers and the motion
capture's current frame live in the C struct, which Python reads and writes
through ctypes when it runs the streams itself (in its request/reply waits).
The motion capture's randomness stays numpy's: records are drawn ahead in
Python in the order :class:`~hmodquad.sim.world.MocapFrames` would draw them
(whether the frame is lost, then its six normals) and consumed in that order
by whichever side takes the next frame.
"""

from __future__ import annotations

import ctypes as C
import functools
import time
from dataclasses import dataclass

import numpy as np

from hmodquad import protocol as P
from hmodquad.commander import Commander, Pose
from hmodquad.streams import StreamScheduler
from hmodquad.transport import Transport

from .cradio import PacketC as _Packet
from .cworld import CWorld, _lib
from .transport import SimTransport
from .world import MocapFrames, WithMocap, _noisy_quat

RECORDS, MAX_M = 256, 8
OUT = 2 * 256  # 2 x HMQ_RADIO_QUEUE
NO_WAKE = 2**64 - 1
POSE_TIMES = 512
DEADLINE, PACKETS, WAKE, RECORDS_OUT, OUT_FULL, PROBE = range(6)


class _Record(C.Structure):
    _fields_ = [("dropped", C.c_uint8), ("has_noise", C.c_uint8), ("noise", C.c_double * 6)]


class StreamState(C.Structure):
    """struct hmq_streams."""

    _fields_ = [
        ("beacon_period_us", C.c_int64),
        ("pose_period_us", C.c_int64),
        ("probing", C.c_uint8),
        ("next_beacon_us", C.c_int64),
        ("next_pose_us", C.c_int64),
        ("next_probe_us", C.c_int64),
        ("last_pose_t_us", C.c_int64),
        ("beacon_seq", C.c_uint32),
        ("poses_sent", C.c_uint32),
        ("mocap_rejected", C.c_uint32),
        ("n_channels", C.c_uint32),
        ("channel_broadcast", C.c_uint8 * MAX_M),
        ("channel_n", C.c_uint8 * MAX_M),
        ("channel_modules", (C.c_uint8 * MAX_M) * MAX_M),
        ("resume", C.c_uint8),
        ("relay", C.c_uint8),
        ("mocap_on", C.c_uint8),
        ("mocap_latency_us", C.c_int64),
        ("frame_period_us", C.c_int64),
        ("dropout", C.c_double),
        ("noise_m", C.c_double),
        ("noise_rad", C.c_double),
        ("frame", C.c_int64),
        ("frame_has_pose", C.c_uint8),
        ("frame_t_us", C.c_int64),
        ("frame_pos", C.c_double * 3),
        ("frame_quat", C.c_double * 4),
        ("records", _Record * RECORDS),
        ("n_records", C.c_uint32),
        ("next_record", C.c_uint32),
        ("known_mode", C.c_uint8 * MAX_M),
        ("out", _Packet * OUT),
        ("n_out", C.c_uint32),
        ("pose_times", C.c_int64 * POSE_TIMES),
        ("n_pose_times", C.c_uint32),
        ("beacons_sent", C.c_uint32),
        ("statuses_kept", C.c_uint32),
        ("handbacks", C.c_uint32),
    ]


SHARED = ("next_beacon_us", "next_pose_us", "next_probe_us", "last_pose_t_us", "beacon_seq", "poses_sent")


def _shared(name: str) -> property:
    def get(self: SharedScheduler) -> int:
        return int(getattr(self._s, name))

    def put(self: SharedScheduler, value: int) -> None:
        setattr(self._s, name, int(value))

    return property(get, put)


class SharedScheduler(StreamScheduler):
    """The commander's StreamScheduler, its timers and counters in the C struct the loop runs them from."""

    next_beacon_us = _shared("next_beacon_us")
    next_pose_us = _shared("next_pose_us")
    next_probe_us = _shared("next_probe_us")
    last_pose_t_us = _shared("last_pose_t_us")
    beacon_seq = _shared("beacon_seq")
    poses_sent = _shared("poses_sent")

    @classmethod
    def taking_over(cls, old: StreamScheduler, state: StreamState) -> SharedScheduler:
        new = cls.__new__(cls)
        new.__dict__.update({k: v for k, v in vars(old).items() if k not in SHARED})
        new._s = state
        for name in SHARED:
            setattr(new, name, getattr(old, name))
        return new


@functools.cache
def _streams_lib() -> C.CDLL:
    dll = _lib()
    dll.hmq_streams_pump.argtypes = [C.c_void_p, C.c_void_p, C.POINTER(StreamState), C.c_uint64, C.c_uint64]
    dll.hmq_streams_pump.restype = C.c_int
    dll.hmq_streams_sizeof.restype = C.c_ulong
    if dll.hmq_streams_sizeof() != C.sizeof(StreamState):
        raise RuntimeError(f"struct hmq_streams is {dll.hmq_streams_sizeof()} bytes, the mirror {C.sizeof(StreamState)}")
    return dll


class SharedMocapFrames(MocapFrames):
    """MocapFrames whose current frame and pre-drawn records live in the C struct, shared with the loop."""

    def __init__(self, frames: MocapFrames, state: StreamState) -> None:
        super().__init__(frames.imp, frames.rng, frames.pose_at, 1e6 / frames.period_us)
        self.period_us = frames.period_us
        self._s = s = state
        imp = frames.imp
        s.mocap_latency_us, s.frame_period_us = int(imp.mocap_latency_us), int(frames.period_us)
        s.dropout, s.noise_m, s.noise_rad = float(imp.mocap_dropout), float(imp.mocap_noise_m), float(imp.mocap_noise_rad)
        frame, pose = frames._frame
        s.frame, s.frame_has_pose = int(frame), pose is not None
        if pose is not None:
            s.frame_t_us = pose.t_us
            s.frame_pos[:], s.frame_quat[:] = [float(v) for v in pose.pos], [float(v) for v in pose.quat]
        s.mocap_on = frames.on

    @property  # type: ignore[override]
    def on(self) -> bool:
        return bool(self._s.mocap_on)

    @on.setter
    def on(self, on: bool) -> None:
        if hasattr(self, "_s"):
            self._s.mocap_on = bool(on)

    def _draw(self) -> tuple[bool, list[float] | None]:
        """One frame's draws, as MocapFrames.__call__ makes them: lost?, then (if not) its six normals."""
        imp = self.imp
        if imp.mocap_dropout and self.rng.random() < imp.mocap_dropout:
            return True, None
        if imp.mocap_noise_m or imp.mocap_noise_rad:
            return False, self.rng.standard_normal(6).tolist()
        return False, None

    def _next_record(self) -> tuple[bool, list[float] | None]:
        s = self._s
        if s.next_record < s.n_records:  # drawn ahead: those come first
            r = s.records[s.next_record]
            s.next_record += 1
            return bool(r.dropped), list(r.noise) if r.has_noise else None
        return self._draw()

    def refill(self) -> None:
        """Draw records ahead until the buffer is full (the ones left move to its front)."""
        s = self._s
        left = [(bool(r.dropped), list(r.noise) if r.has_noise else None) for r in s.records[s.next_record:s.n_records]]
        left += [self._draw() for _ in range(RECORDS - len(left))]
        for k, (dropped, noise) in enumerate(left):
            r = s.records[k]
            r.dropped, r.has_noise = dropped, noise is not None
            if noise is not None:
                r.noise[:] = noise
        s.n_records, s.next_record = len(left), 0

    def __call__(self, now_us: int) -> Pose | None:
        s = self._s
        if not s.mocap_on:
            return None
        frame = (now_us - self.imp.mocap_latency_us) // self.period_us
        if frame < 0:
            return None
        if frame != s.frame:
            taken = int(frame * self.period_us)
            pos, quat = self.pose_at(taken)
            dropped, noise = self._next_record()
            s.frame_has_pose = not dropped
            if not dropped:
                if noise is not None:
                    sm, sr = self.imp.mocap_noise_m, self.imp.mocap_noise_rad
                    pos = [pos[k] + sm * noise[k] for k in range(3)]
                    if sr:
                        quat = _noisy_quat(quat, sr * noise[3], sr * noise[4], sr * noise[5])
                s.frame_t_us = taken
                s.frame_pos[:], s.frame_quat[:] = [float(v) for v in pos], [float(v) for v in quat]
            s.frame = frame
        if not s.frame_has_pose:
            return None
        return Pose(int(s.frame_t_us), np.array(s.frame_pos[:]), np.array(s.frame_quat[:]))


def fast_path_refusal(transport: Transport, world: CWorld, commander: Commander) -> str | None:
    """Why the streams cannot run in C for this session (None: they can)."""
    if not isinstance(transport, SimTransport):
        return f"the transport is {type(transport).__name__}, not the simulator's radio"
    if type(getattr(commander, "streams", None)) not in (StreamScheduler, SharedScheduler):
        return "the commander's streams are not the ones this loop mirrors (host/streams.py StreamScheduler)"
    if any(len(c.modules) == 0 for c in commander.streams.channels):
        return "a radio serves no module"
    if transport.n_modules > MAX_M:
        return f"{transport.n_modules} modules, the loop's streams take {MAX_M}"
    mocap = commander.mocap
    if mocap is not None and not (getattr(mocap, "__self__", None) is world
                                  and getattr(mocap, "__func__", None) is WithMocap.mocap):  # fmt: skip
        return "the commander's pose source is not the simulated world's motion capture"
    return None


@dataclass
class StreamCounts:
    beacons: int  # plain ones (poses carry one each)
    poses: int
    statuses_kept: int
    handbacks: int
    loop_wall_s: float  # wall-clock time spent inside the loop's pump (physics, modules, radio, streams)
    loop_cpu_s: float  # this process's CPU time in there (what other jobs on the machine do not inflate)


class FastStreams:
    """Commander.pump() in C: install() it on a commander whose transport is a SimTransport on `world`."""

    def __init__(self, world: CWorld, transport: SimTransport, commander: Commander) -> None:
        refusal = fast_path_refusal(transport, world, commander)
        if refusal is not None:
            raise ValueError(refusal)
        self._lib = _streams_lib()
        self.world, self.transport, self.commander = world, transport, commander
        s = self.state = StreamState()
        channels = commander.streams.channels
        s.n_channels = len(channels)
        for k, c in enumerate(channels):
            s.channel_broadcast[k], s.channel_n[k] = c.broadcast, len(c.modules)
            for j, i in enumerate(c.modules):
                s.channel_modules[k][j] = i
        s.relay = commander.mocap is not None
        for i in range(MAX_M):
            s.known_mode[i] = 0xFF
        commander.streams = SharedScheduler.taking_over(commander.streams, s)
        self.mocap = SharedMocapFrames(world._mocap, s)
        world._mocap = self.mocap
        self._w = C.addressof(world._w)
        self._modules = C.cast(world._modules, C.c_void_p)
        self._ref = C.byref(s)
        self.loop_wall_s = self.loop_cpu_s = 0.0

    def counts(self) -> StreamCounts:
        s = self.state
        return StreamCounts(int(s.beacons_sent), int(s.poses_sent), int(s.statuses_kept), int(s.handbacks), self.loop_wall_s,
                            self.loop_cpu_s)

    def _rates(self) -> None:
        """What Python decides (the rates, the phase, probing): the periods the loop runs the streams at."""
        st, s = self.commander.streams, self.state
        pose_hz = st.rates.pose_hz if self.commander.mocap is not None and st.phase == "flight" else 0.0
        s.beacon_period_us = st.beacon_period_us()
        s.pose_period_us = int(1e6 / pose_hz) if pose_hz > 0 else 0
        s.probing = bool(st.probing and st.rates.probe_hz > 0)

    def _probe(self) -> None:
        """StreamScheduler.run's last part: the probe that is due (the loop ran this instant's poses and beacons)."""
        c = self.commander
        st = c.streams
        targets = st._probe_targets()
        st.next_probe_us = self.transport.now_us() + int(1e6 / st.rates.probe_hz / len(targets))
        kind, which = targets[st.probe_next % len(targets)]
        (c._probe_channel if kind == "channel" else c._sync_request)(which)
        st.probe_next += 1

    def pump(self, seconds: float) -> None:
        """Commander.pump(seconds), with the streams and the waiting in C."""
        c, s = self.commander, self.state
        if getattr(self.transport, "_inbox", None):  # what advance() kept for the next receive(): Python's
            Commander.pump(c, seconds)
            return
        deadline = self.transport.now_us() + int(seconds * 1e6)
        self._rates()
        while True:
            wake = c._announce_next_us if c._announce else NO_WAKE  # checked where pump's _run_streams would
            t0, c0 = time.perf_counter(), time.process_time()
            stop = self._lib.hmq_streams_pump(self._w, self._modules, self._ref, deadline, max(0, wake))
            self.loop_wall_s += time.perf_counter() - t0
            self.loop_cpu_s += time.process_time() - c0
            if s.n_pose_times:  # before the STATUS packets that count them (PoseDelivery)
                c.streams.pose_times.extend(s.pose_times[: s.n_pose_times])
                s.n_pose_times = 0
            if s.n_out:  # in arrival order, as receive() would have handed them
                arrived = [(int(p.module), bytes(p.data[: p.len]), int(p.at_us)) for p in s.out[: s.n_out]]
                s.n_out = 0
                for module, packet, at_us in arrived:  # a kept STATUS is handed back late: when it came counts
                    c._dispatch(module, packet, at_us)
            if s.mocap_rejected:
                c.streams.rejected_poses += int(s.mocap_rejected)
                s.mocap_rejected = 0
            if stop == DEADLINE:
                return
            if stop == WAKE:
                c._send_announcement()
            elif stop == RECORDS_OUT:
                self.mocap.refill()
            elif stop == PROBE:
                self._probe()
            elif stop not in (PACKETS, OUT_FULL):
                raise RuntimeError(f"hmq_streams_pump returned {stop}")
            self._rates()  # a reply's handling may have changed them


class SimCommander(Commander):
    """The commander, with pump() handed to the loop's streams once fast_streams is set."""

    fast_streams: FastStreams | None = None

    def pump(self, seconds: float) -> None:
        if self.fast_streams is None:
            super().pump(seconds)
        else:
            self.fast_streams.pump(seconds)

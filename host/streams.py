"""The commander's background streams (sync beacons, motion-capture poses, clock probes) and their budget.

Everything the commander sends on its own, without waiting for an answer, is
scheduled here and nowhere else:

- **poses**: the newest motion-capture frame, at most ``pose_hz``, the same
  packet to every module: one broadcast per channel, or one unicast per module,
  each with a sync beacon in it (MOCAP_BEACON: the clocks get a sample with
  every pose, at the cost of 11 bytes on air). Only once the clocks are
  synchronised: before, every module drops poses (their stamps are in a time it
  cannot read yet).
- **beacons** on their own: 100 Hz while synchronising; then, when no pose
  carried one for a while, 20 Hz where one broadcast reaches a channel's
  modules, 50 Hz to each module where it does not. Where the transport can
  stamp a broadcast as it leaves the radio (``broadcast_stamped``), it does.
- **probes**: clock exchanges (the commander's skew measurement), ``probe_hz``
  per module while flying if asked for: where a channel broadcasts and the
  transport stamps broadcasts as they leave, one SYNC_REQUEST broadcast per
  channel (every module's clock sees the same instant); elsewhere a round trip
  with each module, one at a time in turn (sent together, the later ones
  would wait behind the others on a shared radio and read that wait as clock
  error).

The **budget** prices each channel's traffic per second with the radio's
figures (:class:`hmodquad.radio.RadioParams`, the simulator's channel model's
formulas): the streams, the replies the modules send (which ride on
acknowledgements, or need cflib's polls where the host only broadcasts), and
re-addressing the dongle around every broadcast. A channel is full at
``MAX_UTILISATION``: the rest is for retransmissions and the polls that carry
replies back. Probes and the sync phase's rates give way first; poses and
in-flight beacons never do: a structure whose flight traffic cannot fit is
refused before anything flies (:class:`TrafficError`, naming the channel).
"""

from __future__ import annotations

import bisect
import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from . import protocol as P
from .transport import Channel, Transport, broadcast_on, channels_of

MAX_UTILISATION = 0.8  # of a channel's time; the rest: retransmissions, polls for replies, jitter
CRTP_HEADER = 1  # byte on air before the app-channel packet


def _size(cls: type[P.Message]) -> int:
    return P.HEADER + struct.calcsize("<" + cls.FORMAT)


# bytes on air per message (CRTP header + packet)
BEACON_B = CRTP_HEADER + _size(P.SyncBeacon)
POSE_B = CRTP_HEADER + _size(P.Mocap)
POSE_BEACON_B = CRTP_HEADER + _size(P.MocapBeacon)
REQUEST_B = CRTP_HEADER + _size(P.SyncRequest)
RTT_B = CRTP_HEADER + _size(P.SyncRtt)
REPLY_B = CRTP_HEADER + _size(P.SyncReply)
STATUS_B = CRTP_HEADER + P.MTU  # the STATUS packet, at most the MTU
NULL_B = 1  # cflib's null packet (0xFF) that polls a link


class TrafficError(ValueError):
    """A channel cannot carry the traffic asked of it; the message names the channel and the figures."""


@dataclass(frozen=True)
class StreamRates:
    """What the commander streams, per second. beacon_hz 0: 20 Hz broadcast, 50 Hz unicast."""

    pose_hz: float = 120.0
    beacon_hz: float = 0.0
    probe_hz: float = 10.0  # clock probes per module while flying (when asked for)
    status_hz: float = 5.0  # STATUS each module sends unasked (the runtime's status_period_us, 200 ms)
    sync_beacon_hz: float = 100.0
    sync_exchange_hz: float = 25.0

    def flight_beacon_hz(self, broadcast: bool) -> float:
        return self.beacon_hz or (20.0 if broadcast else 50.0)

    def validate(self) -> None:
        for name in ("pose_hz", "beacon_hz", "probe_hz", "status_hz", "sync_beacon_hz", "sync_exchange_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 1000):
                raise TrafficError(f"{name} must be within 0..1000 Hz, got {v!r}")
        if self.sync_beacon_hz <= 0 or self.sync_exchange_hz <= 0:
            raise TrafficError("sync_beacon_hz and sync_exchange_hz must be positive")


@dataclass(frozen=True)
class ChannelLoad:
    """One channel's traffic in one phase: microseconds of radio time per second, by stream."""

    channel: Channel
    phase: str  # "sync" or "flight"
    rates: StreamRates
    us_per_s: dict[str, float] = field(default_factory=dict)
    round_trip_us: float = 0.0  # a request and its reply, when the radio is busy (for reply timeouts)

    @property
    def utilisation(self) -> float:
        return sum(self.us_per_s.values()) / 1e6

    @property
    def fits(self) -> bool:
        return self.channel.radio is None or self.utilisation <= MAX_UTILISATION

    def describe(self) -> str:
        parts = ", ".join(f"{k} {v / 1e3:.0f}" for k, v in self.us_per_s.items() if v > 0)
        return (f"{self.channel.name or 'channel'} ({len(self.channel.modules)} modules, "
                f"{'broadcast' if self.channel.broadcast else 'unicast'}): {self.utilisation:.0%} of its time "
                f"[ms per s: {parts}]")  # fmt: skip

    def to_json(self) -> dict[str, object]:
        return {
            "channel": self.channel.name,
            "modules": list(self.channel.modules),
            "broadcast": self.channel.broadcast,
            "phase": self.phase,
            "utilisation": round(self.utilisation, 4),
            "fits": self.fits,
            "ms_per_s": {k: round(v / 1e3, 2) for k, v in self.us_per_s.items()},
            "round_trip_ms": round(self.round_trip_us / 1e3, 2),
        }


def load(channel: Channel, rates: StreamRates, phase: str, mocap: bool = True) -> ChannelLoad:
    """Price a channel's traffic in a phase ("sync": beacons and exchanges; "flight": poses, beacons, probes)."""
    radio = channel.radio
    if radio is None:
        return ChannelLoad(channel, phase, rates)
    n = len(channel.modules)
    addr = radio.usb_setup_us if n > 1 else 0.0  # re-addressing the dongle between modules
    pose_hz = rates.pose_hz if mocap and phase == "flight" else 0.0
    if phase == "sync":
        beacon_hz, exchange_hz = rates.sync_beacon_hz, rates.sync_exchange_hz
    else:
        beacon_hz, exchange_hz = rates.flight_beacon_hz(channel.broadcast), rates.probe_hz
    cost: dict[str, float] = {}
    if phase == "flight" and channel.broadcast:  # one broadcast probe for all, answered by each (no SYNC_RTT)
        unicasts = 0.0
        cost["requests"] = exchange_hz * radio.broadcast_us(REQUEST_B)
    else:  # per module: SYNC_REQUEST and SYNC_RTT
        unicasts = exchange_hz * 2
        cost["requests"] = n * exchange_hz * (radio.unicast_us(REQUEST_B) + radio.unicast_us(RTT_B) + 2 * addr)
    beacon_hz = max(0.0, beacon_hz - pose_hz)  # every pose carries a beacon: plain ones only make up the rest
    if channel.broadcast:
        cost["poses"] = pose_hz * radio.broadcast_us(POSE_BEACON_B)
        cost["beacons"] = beacon_hz * radio.broadcast_us(BEACON_B)
        # acknowledgements off and the broadcast address, then back, around every broadcast
        cost["re-addressing"] = (pose_hz + beacon_hz) * 4 * radio.usb_setup_us
    else:
        cost["poses"] = n * pose_hz * (radio.unicast_us(POSE_BEACON_B) + addr)
        cost["beacons"] = n * beacon_hz * (radio.unicast_us(BEACON_B) + addr)
        unicasts += pose_hz + beacon_hz
    # replies (STATUS unasked, a SYNC_REPLY per exchange) ride on the acks of unicasts to their module;
    # those that find none wait for one of cflib's polls
    replies = rates.status_hz + exchange_hz
    carried = min(replies, unicasts)
    cost["replies"] = n * (carried * radio.on_air_us(STATUS_B) + (replies - carried) * (radio.unicast_us(NULL_B, STATUS_B) + addr))
    # a busy radio serves its links in turn: a request waits for each other module's transaction, and so does its reply
    turn = radio.unicast_us(NULL_B, STATUS_B) + addr
    burst = (radio.broadcast_us(POSE_BEACON_B) + 4 * radio.usb_setup_us) if channel.broadcast else 0.0
    round_trip = 2 * (n * turn + burst) + radio.unicast_us(REQUEST_B, REPLY_B)
    return ChannelLoad(channel, phase, rates, cost, round_trip)


def plan(channels: list[Channel], rates: StreamRates, mocap: bool = True, probes: bool = True) -> tuple[StreamRates, list[ChannelLoad]]:
    """Rates every channel can carry: the sync phase's and the probes' reduced where needed (never below
    20 Hz beacons and 5 Hz exchanges, 1 Hz probes); raises TrafficError when the flight's poses and beacons
    cannot fit. Returns the rates and each channel's load in both phases."""
    rates.validate()
    if not probes:
        rates = replace(rates, probe_hz=0.0)
    # the exchanges (a round trip with each module) give way before the beacons (one broadcast feeds every
    # module's clock filter; its drift estimate needs buckets of 16 samples spanning 1 s)
    while not all(load(c, rates, "sync").fits for c in channels):
        if rates.sync_exchange_hz > 5.0:
            smaller = replace(rates, sync_exchange_hz=max(5.0, rates.sync_exchange_hz / 2))
        else:
            smaller = replace(rates, sync_beacon_hz=max(20.0, rates.sync_beacon_hz / 2))
        if smaller == rates:
            bad = next(c for c in channels if not load(c, rates, "sync").fits)
            raise TrafficError(f"cannot synchronise: {load(bad, rates, 'sync').describe()}")
        rates = smaller
    while not all(load(c, rates, "flight", mocap).fits for c in channels) and rates.probe_hz > 1.0:
        rates = replace(rates, probe_hz=max(1.0, rates.probe_hz / 2))
    bad = [c for c in channels if not load(c, rates, "flight", mocap).fits]
    if bad:
        worst = load(bad[0], rates, "flight", mocap)
        raise TrafficError(
            f"the flight's traffic does not fit: {worst.describe()}; the most is {MAX_UTILISATION:.0%}. "
            f"Use broadcast, more radios (fewer modules on each), or a lower pose rate"
        )
    loads = [load(c, rates, phase, mocap) for phase in ("sync", "flight") for c in channels]
    return rates, loads


PoseSource = Callable[[int], "object | None"]


class StreamScheduler:
    """Sends the streams when they are due. The commander calls run() whenever it has the thread."""

    def __init__(self, transport: Transport, rates: StreamRates | None = None) -> None:
        self.transport = transport
        self.channels = channels_of(transport)
        self.rates = rates or StreamRates()
        self.phase = "sync"
        self.probing = False
        self.beacon_seq = 0
        self.next_beacon_us = 0
        self.next_pose_us = 0
        self.next_probe_us = 0
        self.probe_next = 0  # the target probed next (see _probe_targets)
        self.last_pose_t_us = -1
        self.poses_sent = 0
        self.pose_times: deque[int] = deque(maxlen=4096)  # host times the last poses were sent (34 s at 120 Hz)
        self.rejected_poses = 0

    # ---- rates ----

    def beacon_period_us(self) -> int:
        broadcast = all(c.broadcast for c in self.channels)
        hz = self.rates.sync_beacon_hz if self.phase == "sync" else self.rates.flight_beacon_hz(broadcast)
        return int(1e6 / hz)

    def set_phase(self, phase: str) -> None:
        """"sync": beacons at the sync rate; "flight": the flight's beacon rate, and poses."""
        self.phase = phase
        self.next_beacon_us = min(self.next_beacon_us, self.transport.now_us() + self.beacon_period_us())

    def next_due_us(self, mocap: bool) -> int:
        due = self.next_beacon_us
        if mocap and self.rates.pose_hz > 0 and self.phase == "flight":
            due = min(due, self.next_pose_us)
        if self.probing and self.rates.probe_hz > 0:
            due = min(due, self.next_probe_us)
        return due

    # ---- sending ----

    def stamped(self, channel: int, packet: bytes) -> None:
        """A broadcast whose u64 host time at byte 4 (beacons, sync requests) the transport stamps as it leaves
        the radio, where it can; else stamped now."""
        stamp = getattr(self.transport, "broadcast_stamped", None)
        if stamp is not None:
            stamp(channel, packet, P.BEACON_STAMP_AT)
        else:
            broadcast_on(self.transport, channel, packet)

    def _probe_targets(self) -> list[tuple[str, int]]:
        targets: list[tuple[str, int]] = []
        for k, c in enumerate(self.channels):
            if c.broadcast:
                targets.append(("channel", k))
            else:
                targets += [("module", i) for i in c.modules]
        return targets

    def _beacons(self) -> None:
        t = self.transport
        self.beacon_seq = (self.beacon_seq + 1) & 0xFFFF
        for k, c in enumerate(self.channels):
            if c.broadcast:
                self.stamped(k, P.SyncBeacon(self.beacon_seq, t.now_us(), P.BEACON_BROADCAST).encode())
            else:  # each stamped as it leaves: sending to the others first must not age it
                for i in self._in_turn(c.modules, self.beacon_seq):
                    t.send(i, P.SyncBeacon(self.beacon_seq, t.now_us(), 0).encode())

    def poses_sent_between(self, t0_us: int, t1_us: int) -> int:
        """Poses sent in (t0, t1], as far back as pose_times goes."""
        times = list(self.pose_times)
        return bisect.bisect_right(times, t1_us) - bisect.bisect_right(times, t0_us)

    @staticmethod
    def _in_turn(modules: tuple[int, ...], round_: int) -> tuple[int, ...]:
        """The modules, starting with a different one each round: on a radio shared by several, the later
        packets of a round wait for the earlier ones, and a beacon always sent last would read that wait as
        its module's clock (the modules' clock filters keep each one's least-delayed beacon)."""
        k = round_ % len(modules)
        return modules[k:] + modules[:k]

    def _pose(self, pose: P.Mocap) -> None:
        """The pose with a beacon (MOCAP_BEACON): one broadcast per channel, or one to each module."""
        t = self.transport
        self.pose_times.append(t.now_us())
        self.beacon_seq = (self.beacon_seq + 1) & 0xFFFF
        for k, c in enumerate(self.channels):
            if c.broadcast:
                self.stamped(k, P.MocapBeacon.of(self.beacon_seq, t.now_us(), P.BEACON_BROADCAST, pose).encode())
            else:  # each stamped as it leaves
                for i in self._in_turn(c.modules, self.poses_sent):
                    t.send(i, P.MocapBeacon.of(self.beacon_seq, t.now_us(), 0, pose).encode())
        self.poses_sent += 1

    def run(self, mocap: PoseSource | None, probe: Callable[[int], None], probe_channel: Callable[[int], None]) -> None:
        """Send whatever is due now."""
        now = self.transport.now_us()
        pose_hz = self.rates.pose_hz if mocap is not None and self.phase == "flight" else 0.0
        carried = False
        if pose_hz > 0 and now >= self.next_pose_us:
            self.next_pose_us = now + int(1e6 / pose_hz)
            pose = mocap(now)  # type: ignore[misc]
            if pose is not None and pose.t_us != self.last_pose_t_us:  # type: ignore[attr-defined]
                self.last_pose_t_us = pose.t_us  # type: ignore[attr-defined]
                try:
                    packet = P.Mocap.from_pose(pose.t_us, pose.pos, pose.quat)  # type: ignore[attr-defined]
                except P.ProtocolError:
                    # out of the packet's +-32.7 m or not finite: not sent, and the modules'
                    # own mocap timeout takes over if it lasts
                    self.rejected_poses += 1
                else:
                    self._pose(packet)
                    carried = True
        if carried:  # the pose carried a beacon: the next plain one only if poses stop
            self.next_beacon_us = now + self.beacon_period_us()
        elif now >= self.next_beacon_us:
            self.next_beacon_us = now + self.beacon_period_us()
            self._beacons()
        if self.probing and self.rates.probe_hz > 0 and now >= self.next_probe_us:
            targets = self._probe_targets()
            self.next_probe_us = now + int(1e6 / self.rates.probe_hz / len(targets))
            kind, which = targets[self.probe_next % len(targets)]
            (probe_channel if kind == "channel" else probe)(which)
            self.probe_next += 1


@dataclass
class PoseDelivery:
    """One module's poses, as its STATUS counts them (bytes 25..27) against what the commander sent."""

    window_us: int = 1_000_000
    intervals: deque[tuple[int, int, int, int]] = field(default_factory=lambda: deque(maxlen=64))  # t, sent, got, age
    last: tuple[int, int] | None = None  # (structure time, poses_rx) of the last STATUS
    sent_total: int = 0
    received_total: int = 0
    age_max_ms: float = float("nan")  # the oldest pose on arrival, ever reported

    def on_status(self, status: P.Status, sent_between: Callable[[int, int], int]) -> None:
        t, rx = status.structure_time_us, status.poses_rx
        if self.last is not None and 0 < t - self.last[0] <= 2_000_000:  # within two wraps of the u8 counter
            got = (rx - self.last[1]) & 0xFF
            sent = sent_between(self.last[0], t)
            self.intervals.append((t, sent, got, status.pose_age_max_100us * 100))
            self.sent_total += sent
            self.received_total += got
        age_ms = status.pose_age_max_100us / 10
        if status.pose_age_max_100us and not age_ms <= self.age_max_ms:  # (nan at first)
            self.age_max_ms = age_ms
        self.last = (t, rx)

    def delivered(self) -> float:
        """The fraction of the poses sent that arrived, since the first two STATUS packets (nan: none sent)."""
        return min(1.0, self.received_total / self.sent_total) if self.sent_total else float("nan")

    def recent(self) -> tuple[float, float]:
        """(fraction of the poses sent that arrived, the oldest on arrival in ms) over the last window; nan, nan
        before two STATUS packets."""
        if not self.intervals:
            return float("nan"), float("nan")
        t_end = self.intervals[-1][0]
        last = [iv for iv in self.intervals if t_end - iv[0] < self.window_us]
        sent = sum(iv[1] for iv in last)
        got = sum(iv[2] for iv in last)
        fraction = min(1.0, got / sent) if sent else (1.0 if got == 0 else float("nan"))
        return fraction, max(iv[3] for iv in last) / 1e3

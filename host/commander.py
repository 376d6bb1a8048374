"""The commander: configures, synchronises, feeds and flies a structure's modules.

It talks through any :class:`hmodquad.transport.Transport` and never blocks
forever: every request has a reply timeout and a bounded number of retries,
and a failure names the module and the step. While it waits it keeps the
background streams going: sync beacons and motion-capture poses.
"""

from __future__ import annotations

import ctypes as C
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import _native as N
from . import protocol as P
from .streams import BEACON_B, ChannelLoad, PoseDelivery, StreamRates, StreamScheduler, TrafficError, plan
from .structure import StructureSpec, build
from .trajectory import Trajectory
from .transport import Transport, channels_of


DOWN_MODES = ("idle", "configured", "synced", "emergency")  # motors off, or never on


class CommanderError(RuntimeError):
    """A step failed; ``module`` is 0-based, or None for the whole structure."""

    def __init__(self, step: str, message: str, module: int | None = None, name: str | None = None) -> None:
        self.step = step
        self.module = module
        who = f"module {module + 1}" + (f" ({name})" if name else "") + ": " if module is not None else ""
        super().__init__(f"{who}{step}: {message}")


class InfeasibleProgram(CommanderError):
    """The program asks for a wrench the rotors cannot give (``verdict`` says when and along which axis)."""

    def __init__(self, verdict: Any) -> None:
        self.verdict = verdict
        super().__init__("upload program", f"{verdict.describe()}; nothing uploaded (check=False flies it anyway)")


@dataclass(frozen=True)
class Pose:
    """A motion-capture pose of S, taken at host time t_us."""

    t_us: int
    pos: np.ndarray  # m, world
    quat: np.ndarray  # ^W q_S, (w, x, y, z)


PoseSource = Callable[[int], Pose | None]  # host time -> the newest pose, or None


@dataclass(frozen=True)
class _Ask:
    """A request to one module: the packet, what its reply looks like, the step it belongs to."""

    packet: bytes
    match: Callable[[P.Message], bool]
    step: str


@dataclass(frozen=True)
class ConfigureReport:
    rank: int
    dof: int
    digests: list[int]
    host_digest: int  # what this host's build of the core computes; boards may round differently


@dataclass(frozen=True)
class SyncReport:
    """Each module's structure-clock error against the host, as the modules' replies show it."""

    errors_us: list[float]  # per module, from its least-delayed exchange
    rtt_us: list[int]  # per module, least round-trip time seen
    skew_us: float  # how far apart the modules' clocks are (see skew_method)
    synced: list[bool]
    # "broadcast probes": the spread of when the modules' clocks saw the same broadcast requests (their
    # least delay each), which the reply path does not enter; "round trips": the spread of errors_us,
    # which assumes each module's two legs equally fast (a busy shared radio makes replies wait longer)
    skew_method: str = "round trips"


@dataclass
class _SyncSample:
    t4_us: int
    rtt_us: int
    broadcast: bool  # the answer to a broadcast probe (measurement only: no SYNC_RTT)
    # the module's structure-clock error plus the uplink delay, and minus the downlink delay;
    # None while the module is not synced
    error_plus_up_us: int | None
    error_minus_down_us: int | None


@dataclass
class Commander:
    transport: Transport
    structure: StructureSpec
    reply_timeout_s: float = 0.05
    retries: int = 10
    mocap: PoseSource | None = None
    rates: StreamRates = field(default_factory=StreamRates)  # what the streams ask for; plan_streams() fits them
    statuses: dict[int, P.Status] = field(default_factory=dict)
    _pending: list[tuple[int, P.Message]] = field(default_factory=list)
    _sync_t1: dict[tuple[int, int], int] = field(default_factory=dict)
    _probe_seqs: set[int] = field(default_factory=set)  # broadcast probes, stamped as they left
    _sync_samples: dict[int, list[_SyncSample]] = field(default_factory=dict)
    _seq: int = 0
    failed_rotors: int = 0  # bit 4 i + j: rotors announced failed (the allocation leaves them out)
    auto_announce: bool = True  # a module's ROTOR_REPORT is announced to every module at once
    rotor_reports: list[tuple[int, P.RotorReport, int]] = field(default_factory=list)  # (module, report, host us)
    _announce: set[int] = field(default_factory=set)  # modules yet to acknowledge the current mask
    _announce_next_us: int = 0
    streams: StreamScheduler = field(init=False)
    loads: list[ChannelLoad] = field(init=False, default_factory=list)  # each channel's traffic, as planned
    delivery: dict[int, PoseDelivery] = field(init=False, default_factory=dict)  # each module's poses, from its STATUS
    # from watch_silence() on (fly: the ARM): when the host last heard each module (any packet, garbled included:
    # the link carried it), host us, and the longest it went without one
    heard_us: dict[int, int] = field(init=False, default_factory=dict)
    silence_max_us: dict[int, int] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        if self.transport.n_modules != len(self.structure.modules):
            raise CommanderError(
                "connect",
                f"the structure has {len(self.structure.modules)} modules, the transport {self.transport.n_modules}",
            )
        self.streams = StreamScheduler(self.transport, self.rates)

    @property
    def mocap_rejected(self) -> int:
        """Poses that could not be sent (out of the packet's range, not finite)."""
        return self.streams.rejected_poses

    def plan_streams(self, probes: bool = False) -> list[ChannelLoad]:
        """Fit the streams to every channel (the sync phase's rates and the probes give way first); raises
        CommanderError("budget") naming the channel when the flight's traffic cannot fit. probes: the
        commander will probe the clocks while flying (see probe_in_flight)."""
        try:
            rates, self.loads = plan(channels_of(self.transport), self.rates, self.mocap is not None, probes)
        except TrafficError as e:
            raise CommanderError("budget", str(e)) from None
        self.streams.rates = rates
        rtt_s = max(load.round_trip_us for load in self.loads) / 1e6
        self.reply_timeout_s = max(self.reply_timeout_s, 2.5 * rtt_s)  # a busy radio answers late, not never
        return self.loads

    def pose_delivery(self, module: int) -> tuple[float, float]:
        """(fraction of the poses sent that reached the module, the oldest on arrival in ms) over the last second,
        as the module's STATUS reports them; nan before it reported twice."""
        d = self.delivery.get(module)
        return d.recent() if d is not None else (float("nan"), float("nan"))

    def probe_in_flight(self, on: bool = True) -> None:
        """Keep probing every module's clock while flying, at the planned rate (sync_report() stays current)."""
        self.streams.probing = on

    # ---- plumbing ----

    @property
    def n(self) -> int:
        return self.transport.n_modules

    def _name(self, i: int) -> str:
        return self.structure.modules[i].name

    def _fail(self, step: str, message: str, module: int | None = None) -> CommanderError:
        return CommanderError(step, message, module, self._name(module) if module is not None else None)

    # ---- rotor failures ----

    def _on_rotor_report(self, module: int, msg: P.RotorReport) -> None:
        self.rotor_reports.append((module, msg, self.transport.now_us()))
        del self.rotor_reports[:-64]
        if not (0 <= msg.module < self.n) or msg.module != module or not 0 < msg.rotors < 16:
            return  # a module reports its own rotors only
        mask = self.failed_rotors | (msg.rotors << (4 * module))
        if self.auto_announce and mask != self.failed_rotors:
            self.announce_failed_rotors(mask)

    def announce_failed_rotors(self, mask: int, wait_s: float = 0.0) -> None:
        """Tell every module to allocate without these rotors (bit 4 i + j: module i's M(j+1)); the
        mask only grows. The announcement is repeated to each module every 20 ms until it acknowledges
        (while the commander pumps); wait_s > 0 pumps until all have, raising if they have not."""
        n_rotors = 4 * self.n
        if mask < 0 or mask >> n_rotors:
            raise self._fail("announce rotor failure", f"mask 0x{mask:x} names rotors beyond the structure's {n_rotors}")
        self.failed_rotors |= mask
        self._announce = set(range(self.n))
        self._announce_next_us = 0
        self._send_announcement()
        deadline = self.transport.now_us() + int(wait_s * 1e6)
        while self._announce and self.transport.now_us() < deadline:
            self.pump(min(0.01, wait_s))
        if wait_s > 0 and self._announce:
            i = min(self._announce)
            raise self._fail("announce rotor failure", "no acknowledgement", i)

    def _send_announcement(self) -> None:
        now = self.transport.now_us()
        if not self._announce or now < self._announce_next_us:
            return
        packet = P.RotorFailed(self.failed_rotors).encode()
        if self.transport.supports_broadcast and len(self._announce) == self.n:
            self.transport.broadcast(packet)
        else:
            for i in sorted(self._announce):
                self.transport.send(i, packet)
        self._announce_next_us = now + 20_000

    def _run_streams(self) -> None:
        self._send_announcement()
        self.streams.run(self.mocap, self._sync_request, self._probe_channel)

    def watch_silence(self) -> None:
        """From now on, silence_max_us holds the longest each module went unheard (heard_us restarts now)."""
        now = self.transport.now_us()
        self.heard_us = dict.fromkeys(range(self.n), now)
        self.silence_max_us = dict.fromkeys(range(self.n), 0)

    def silent_us(self, module: int, now_us: int | None = None) -> int:
        """How long the host has gone without a packet from the module (since watch_silence() at most; 0 before)."""
        now = self.transport.now_us() if now_us is None else now_us
        return max(0, now - self.heard_us.get(module, now))

    def longest_silence_us(self, module: int) -> int | None:
        """The longest the host went without a packet from the module since watch_silence(), the silence now
        included; None before watch_silence()."""
        if module not in self.silence_max_us:
            return None
        return max(self.silence_max_us[module], self.silent_us(module))

    def _dispatch(self, module: int, packet: bytes, at_us: int | None = None) -> None:
        """Handle one packet from the module, which arrived at at_us (now when None)."""
        if module in self.heard_us:  # every module index once watch_silence() ran
            at = self.transport.now_us() if at_us is None else at_us
            self.silence_max_us[module] = max(self.silence_max_us[module], at - self.heard_us[module])
            self.heard_us[module] = max(at, self.heard_us[module])
        try:
            msg = P.decode(packet)
        except P.ProtocolError:
            return  # a garbled reply: the request will time out and be retried
        if isinstance(msg, P.Status):
            self.statuses[module] = msg
            self.delivery.setdefault(module, PoseDelivery()).on_status(msg, self.streams.poses_sent_between)
        elif isinstance(msg, P.RotorReport):
            self._on_rotor_report(module, msg)
        elif isinstance(msg, P.Ack) and msg.for_type == P.RotorFailed.TYPE:
            if msg.code == 0:
                self._announce.discard(module)
        elif isinstance(msg, P.SyncReply):
            self._on_sync_reply(module, msg)
        else:
            self._pending.append((module, msg))
            del self._pending[:-256]  # never grows without bound

    def pump(self, seconds: float) -> None:
        """Let time pass (up to `seconds`), streaming beacons and poses and collecting replies."""
        deadline = self.transport.now_us() + int(seconds * 1e6)
        while True:
            self._run_streams()
            now = self.transport.now_us()
            if now >= deadline:
                return
            wake = min(deadline, self.streams.next_due_us(self.mocap is not None))
            for module, packet in self.transport.receive(max(0.0, (wake - now) / 1e6)):
                self._dispatch(module, packet)

    def _await(self, module: int, match: Callable[[P.Message], bool], timeout_s: float) -> P.Message | None:
        deadline = self.transport.now_us() + int(timeout_s * 1e6)
        while True:
            for k, (i, msg) in enumerate(self._pending):
                if i == module and match(msg):
                    del self._pending[k]
                    return msg
            now = self.transport.now_us()
            if now >= deadline:
                return None
            self._run_streams()
            wake = min(deadline, self.streams.next_due_us(self.mocap is not None))
            for i, packet in self.transport.receive(max(0.0, (wake - now) / 1e6)):
                self._dispatch(i, packet)

    def _request(self, module: int, message: P.Message, match: Callable[[P.Message], bool], step: str) -> P.Message:
        packet = message.encode()
        self._pending = [(i, m) for i, m in self._pending if i != module]  # stale answers
        for _ in range(self.retries):
            self.transport.send(module, packet)
            reply = self._await(module, match, self.reply_timeout_s)
            if reply is not None:
                return reply
        raise self._fail(step, f"no reply after {self.retries} tries of {self.reply_timeout_s * 1e3:.0f} ms", module)

    def _command(self, module: int, message: P.Message, step: str) -> P.Ack:
        reply = self._request(module, message, lambda m: isinstance(m, P.Ack) and m.for_type == message.TYPE, step)
        assert isinstance(reply, P.Ack)
        return reply

    # ---- uploads ----

    def _upload_steps(self, module: int, kind: int, data: bytes, step: str) -> Generator[_Ask, P.Message, P.CommitResult]:
        """One module's upload as the requests it takes, each answered by the reply it yields back."""
        ack = yield _Ask(P.UploadBegin(kind, len(data), P.crc32(data)).encode(),
                         lambda m: isinstance(m, P.Ack) and m.for_type == P.UploadBegin.TYPE, f"{step} (begin)")  # fmt: skip
        assert isinstance(ack, P.Ack)
        if ack.code != 0:
            raise self._fail(step, N.strerror(ack.code), module)
        parts = P.chunks(kind, data)
        k, budget = 0, len(parts) * self.retries
        while k < len(parts):
            budget -= 1
            if budget < 0:
                raise self._fail(step, "too many chunk retries", module)
            want = k
            reply = yield _Ask(
                parts[k].encode(),
                lambda m, want=want: isinstance(m, P.ChunkAck) and m.kind == kind and (m.seq == want or m.code != 0),
                f"{step} (chunk {k + 1}/{len(parts)})",
            )
            assert isinstance(reply, P.ChunkAck)
            if reply.code == 0:
                k += 1
            elif reply.code == -44 and reply.seq <= len(parts):  # out of order: resume where the module is
                k = reply.seq
            else:
                raise self._fail(step, N.strerror(reply.code), module)
        result = yield _Ask(P.UploadCommit(kind).encode(), lambda m: isinstance(m, P.CommitResult) and m.kind == kind,
                            f"{step} (commit)")  # fmt: skip
        assert isinstance(result, P.CommitResult)
        if result.code != 0:
            raise self._fail(step, N.strerror(result.code), module)
        return result

    def _run_all(self, machines: dict[int, Generator[_Ask, P.Message, P.CommitResult]]) -> dict[int, P.CommitResult]:
        """Every module's requests at once, each module's next one sent as soon as its reply comes: on a radio
        shared by several modules an upload to all takes little longer than an upload to one."""
        self._pending = [(i, m) for i, m in self._pending if i not in machines]  # stale answers
        asks: dict[int, _Ask] = {}
        tries: dict[int, int] = {}
        deadline: dict[int, int] = {}
        done: dict[int, P.CommitResult] = {}

        def send(i: int, ask: _Ask) -> None:
            asks[i], tries[i] = ask, 1
            self.transport.send(i, ask.packet)
            deadline[i] = self.transport.now_us() + int(self.reply_timeout_s * 1e6)

        failed: dict[int, CommanderError] = {}

        def advance(i: int, reply: P.Message) -> None:
            try:
                send(i, machines[i].send(reply))
            except StopIteration as stop:
                done[i] = stop.value
                del asks[i]
            except CommanderError as e:  # the others go on: the error named is the first module's
                failed[i] = e
                del asks[i]

        for i, machine in machines.items():
            send(i, next(machine))
        while asks:
            for k, (i, msg) in enumerate(list(self._pending)):
                if i in asks and asks[i].match(msg):
                    self._pending.remove((i, msg))
                    advance(i, msg)
            now = self.transport.now_us()
            for i in [i for i in asks if now >= deadline[i]]:
                if tries[i] >= self.retries:
                    raise self._fail(asks[i].step, f"no reply after {self.retries} tries of {self.reply_timeout_s * 1e3:.0f} ms", i)
                tries[i] += 1
                self.transport.send(i, asks[i].packet)
                deadline[i] = now + int(self.reply_timeout_s * 1e6)
            if not asks:
                break
            self._run_streams()
            wake = min(min(deadline[i] for i in asks), self.streams.next_due_us(self.mocap is not None))
            for i, raw in self.transport.receive(max(0.0, (wake - self.transport.now_us()) / 1e6)):
                self._dispatch(i, raw)
        if failed:
            raise failed[min(failed)]
        return done

    def _upload(self, module: int, kind: int, data: bytes, step: str) -> P.CommitResult:
        return self._run_all({module: self._upload_steps(module, kind, data, step)})[module]

    def configure(self) -> ConfigureReport:
        """Upload the structure to every module; all must compute the same configuration."""
        self.failed_rotors, self._announce = 0, set()  # a new configuration counts every rotor again
        done = self._run_all({i: self._upload_steps(i, P.UPLOAD_CONFIG, P.encode_config(self.structure, i), "configure")
                              for i in range(self.n)})  # fmt: skip
        results = [done[i] for i in range(self.n)]
        for i, r in enumerate(results):
            if r.module != i:
                raise self._fail("configure", f"module reports index {r.module}, expected {i}", i)
        digests = [r.digest for r in results]
        if len(set(digests)) != 1:
            listing = ", ".join(f"{self._name(i)}: {d:08x}" for i, d in enumerate(digests))
            raise self._fail("configure", f"modules computed different configurations ({listing})")
        host = build(self.structure)
        host_digest = int(N.lib().hmq_config_digest(C.byref(host.config)))
        return ConfigureReport(results[0].rank, results[0].dof, digests, host_digest)

    def upload_program(self, segments: Sequence[tuple[float, Trajectory]], *, check: bool = True,
                       horizon_s: float | None = None) -> None:  # fmt: skip
        """Upload a trajectory program ((duration s, trajectory) segments) to every module.

        First (unless check=False) the program's wrench is evaluated along its whole length (an
        open-ended last segment to horizon_s of program time, default 30 s) against what the rotors,
        less the failed ones, can give (hmodquad.feasibility); a program they cannot fly raises
        InfeasibleProgram naming the time and the axis, and nothing is uploaded.
        """
        if check:
            from .feasibility import check_program

            verdict = check_program(build(self.structure), segments, horizon_s=horizon_s,
                                    failed_rotors=self.failed_rotors)  # fmt: skip
            if not verdict.feasible:
                raise InfeasibleProgram(verdict)
        data = P.encode_program(segments)
        self._run_all({i: self._upload_steps(i, P.UPLOAD_PROGRAM, data, "upload program") for i in range(self.n)})

    # ---- clock ----

    def _on_sync_reply(self, module: int, msg: P.SyncReply) -> None:
        t1 = self._sync_t1.pop((module, msg.seq), None)
        if t1 is None:
            return
        broadcast = msg.seq in self._probe_seqs
        if broadcast:  # stamped when it left the radio, after t1: its low 32 bits say how much later
            late = (msg.host_us_lo - t1) & 0xFFFFFFFF
            if late > 1_000_000:
                return
            t1 += late
        elif (t1 & 0xFFFFFFFF) != msg.host_us_lo:
            return
        t4 = self.transport.now_us()
        rtt = max(0, t4 - t1 - msg.turnaround_us)
        if not broadcast:
            # every module is told the structure's least round trip of the last window: they all
            # subtract the same latency from the same broadcast, which keeps them together
            recent = [s.rtt_us for ss in self._sync_samples.values() for s in ss
                      if t4 - s.t4_us <= 2_000_000 and not s.broadcast]  # fmt: skip
            least = min([rtt, *recent, *self._radio_round_trip_us(module)])
            self.transport.send(module, P.SyncRtt(msg.seq, min(least, 1_000_000)).encode())
        plus_up = minus_down = None
        if msg.struct_rx_us != 2**64 - 1:
            plus_up = msg.struct_rx_us - t1
            minus_down = msg.struct_rx_us + msg.turnaround_us - t4
        samples = self._sync_samples.setdefault(module, [])
        samples.append(_SyncSample(t4, rtt, broadcast, plus_up, minus_down))
        del samples[:-128]

    def _radio_round_trip_us(self, module: int) -> list[int]:
        """Twice the one-way delay of a beacon that found the radio free, from the radio's figures, where the
        module's channel has them (else nothing). A module subtracts half the round trip it is told from its
        beacons, which assumes the two legs are equally fast; on a radio that polls its links in turn (cflib's)
        a reply waits for its module's turn and the round trips grow by that wait, which a beacon, stamped as
        it leaves, never has. So the least round trip reported is never more than twice this (docs/radio.md)."""
        for c in self.streams.channels:
            if module in c.modules and c.radio is not None:
                r = c.radio
                readdress = r.usb_setup_us if not c.broadcast and len(c.modules) > 1 else 0
                one_way = readdress + r.usb_bulk_us + r.settle_us + r.on_air_us(BEACON_B) + r.board_latency_us
                return [int(2 * one_way)]
        return []

    def probe_clocks(self) -> None:
        """One round-trip exchange with every module (keeps sync_report() current during a flight)."""
        self._sync_requests()

    def _sync_requests(self) -> None:
        for i in range(self.n):
            self._sync_request(i)

    def _sync_request(self, i: int) -> None:
        self._seq = (self._seq + 1) & 0xFFFF
        t1 = self.transport.now_us()
        self._sync_t1[(i, self._seq)] = t1
        self._probe_seqs.discard(self._seq)
        self.transport.send(i, P.SyncRequest(self._seq, t1).encode())
        self._forget_old_requests()

    def _probe_channel(self, channel: int) -> None:
        """One SYNC_REQUEST broadcast on a channel, stamped as it leaves: every module's clock sees the same
        instant, which measures their skew without the replies' path (sync_report)."""
        self._seq = (self._seq + 1) & 0xFFFF
        t1 = self.transport.now_us()
        for i in self.streams.channels[channel].modules:
            self._sync_t1[(i, self._seq)] = t1
        self._probe_seqs.add(self._seq)
        self.streams.stamped(channel, P.SyncRequest(self._seq, t1).encode())
        self._forget_old_requests()

    def _forget_old_requests(self) -> None:
        if len(self._sync_t1) > 512:  # replies that never came
            for key in list(self._sync_t1)[:-256]:
                del self._sync_t1[key]

    def sync_report(self, window_s: float = 2.0) -> SyncReport:
        """Each module's clock error, NTP-style with each leg min-filtered on its own.

        error + up >= error + min(up) and error - down <= error - min(down): the least of
        the first and the greatest of the second bound the error, and their mean cancels
        the latencies when the links are symmetric.
        """
        now = self.transport.now_us()
        errors, rtts, heard = [], [], []
        for i in range(self.n):
            recent = [s for s in self._sync_samples.get(i, []) if now - s.t4_us <= window_s * 1e6]
            synced = [s for s in recent if s.error_plus_up_us is not None]
            rtts.append(min((s.rtt_us for s in recent if not s.broadcast), default=-1))
            probes = [s.error_plus_up_us for s in synced if s.broadcast]
            heard.append(min(probes) if len(probes) >= 3 else None)  # type: ignore[type-var]
            if not synced:
                errors.append(float("nan"))
                continue
            upper = min(s.error_plus_up_us for s in synced)  # type: ignore[type-var]
            lower = max(s.error_minus_down_us for s in synced)  # type: ignore[type-var]
            errors.append((upper + lower) / 2)
        finite = [e for e in errors if np.isfinite(e)]
        skew = max(finite) - min(finite) if len(finite) == self.n else float("nan")
        method = "round trips"
        if all(h is not None for h in heard):  # every module answered broadcast probes: the better measure
            skew, method = float(max(heard) - min(heard)), "broadcast probes"  # type: ignore[type-var]
        synced_flags = [bool(self.statuses[i].flags & 4) if i in self.statuses else False for i in range(self.n)]
        return SyncReport(errors, rtts, skew, synced_flags, method)

    def sync(self, seconds: float = 2.0, beacon_hz: float | None = None, exchange_hz: float | None = None) -> SyncReport:
        """Synchronise every module's structure clock; raises if one does not get there. The rates default
        to the plan's (plan_streams(): 100 Hz beacons and 25 Hz exchanges where the channels carry them)."""
        if not self.loads:  # a caller that did not plan: the plan's rates, else a busy radio starves the replies
            self.plan_streams()
        streams = self.streams
        if beacon_hz is not None:
            streams.rates = replace(streams.rates, sync_beacon_hz=beacon_hz)
        streams.set_phase("sync")
        streams.next_beacon_us = 0
        end = self.transport.now_us() + int(seconds * 1e6)
        # each module's exchange in turn, spread over the period: on a radio shared by several modules a
        # request sent together with the others' would wait behind them, and read that wait as its clock
        tick = int(1e6 / (exchange_hz or streams.rates.sync_exchange_hz) / self.n)
        k = 0
        while self.transport.now_us() < end:
            self._sync_request(k % self.n)
            k += 1
            self.pump(min(tick, end - self.transport.now_us()) / 1e6)
        # keep the clocks locked: 20 Hz broadcast; without, 50 Hz to each module (each has only its own)
        streams.set_phase("flight")
        self.refresh_status(tries=self.retries)  # a lossy link: as many tries as any request gets
        report = self.sync_report(window_s=seconds)
        for i, ok in enumerate(report.synced):
            if not ok:
                raise self._fail("sync", "the module's clock did not synchronise (too few beacons or no round trip)", i)
        return report

    # ---- flight ----

    def refresh_status(self, tries: int = 3, modules: Sequence[int] | None = None) -> list[P.Status]:
        """Ask each module (every one by default) for its status; returns the statuses of those that answered."""
        fresh: set[int] = set()
        asked = range(self.n) if modules is None else modules
        for _ in range(tries):
            missing = [i for i in asked if i not in fresh]
            if not missing:
                break
            for i in missing:
                self.statuses.pop(i, None)
                self.transport.send(i, P.StatusRequest().encode())
            self.pump(self.reply_timeout_s)
            fresh |= {i for i in missing if i in self.statuses}
        return [self.statuses[i] for i in sorted(fresh)]

    def modes(self) -> list[str]:
        return [P.MODES[self.statuses[i].mode] if i in self.statuses else "unknown" for i in range(self.n)]

    def _command_all(self, message: P.Message, step: str) -> list[P.Ack]:
        """The command to every module at once, then their acks (each retried until it comes): on a radio
        shared by several modules this takes one round trip, not one per module (a START must reach them all
        before its time)."""
        got = self._send_to_all(message)
        if len(got) < self.n:
            i = min(set(range(self.n)) - got.keys())
            raise self._fail(step, f"no reply after {self.retries} tries of {self.reply_timeout_s * 1e3:.0f} ms", i)
        acks = [got[i] for i in range(self.n)]
        refused = [(i, a) for i, a in enumerate(acks) if a.code != 0]
        if refused:
            i, a = refused[0]
            raise self._fail(step, f"refused: {N.strerror(a.code)} (mode {P.MODES[a.mode]})", i)
        return acks

    def _send_to_all(self, message: P.Message) -> dict[int, P.Ack]:
        """_command_all's exchange: the acks that came, by module, after every retry (none raised)."""
        packet = message.encode()
        want = set(range(self.n))
        self._pending = [(i, m) for i, m in self._pending if i not in want]  # stale answers
        got: dict[int, P.Ack] = {}
        for _ in range(self.retries):
            for i in sorted(want - got.keys()):
                self.transport.send(i, packet)
            deadline = self.transport.now_us() + int(self.reply_timeout_s * 1e6)
            while len(got) < self.n:
                for k in range(len(self._pending) - 1, -1, -1):
                    i, msg = self._pending[k]
                    if i in want and i not in got and isinstance(msg, P.Ack) and msg.for_type == message.TYPE:
                        got[i] = msg
                        del self._pending[k]
                now = self.transport.now_us()
                if len(got) == self.n or now >= deadline:
                    break
                self._run_streams()
                wake = min(deadline, self.streams.next_due_us(self.mocap is not None))
                for i, raw in self.transport.receive(max(0.0, (wake - now) / 1e6)):
                    self._dispatch(i, raw)
            if len(got) == self.n:
                break
        return got

    def arm(self) -> None:
        """Arm every module; if one refuses, the others are disarmed again."""
        try:
            self._command_all(P.Arm(), "arm")
        except CommanderError:
            self.disarm(strict=False)
            raise

    def start(self, delay_s: float = 0.5) -> int:
        """Start the program on every module at one structure time, delay_s from now; returns it (us)."""
        start_us = self.transport.now_us() + int(delay_s * 1e6)
        try:
            self._command_all(P.Start(start_us), "start")
        except CommanderError:
            self.land(wait_s=0.0)
            raise
        return start_us

    def land(self, wait_s: float = 10.0, watch: Callable[[], None] | None = None,
             gone: Callable[[int], bool] | None = None) -> None:  # fmt: skip
        """Land every module; waits (streaming poses) until all are down, up to wait_s (a module in failsafe
        ignores the landing and comes down on its own; it is disarmed once its motors stop). watch() is called
        at every look at the modules while it waits (it may raise to end the wait: fly's silence watch); a
        module gone(i) says is out of reach (fly: unheard too long) is neither asked nor waited for: it comes
        down on its own."""
        self._send_to_all(P.Land())  # every module at once: they come down together, not one round trip apart;
        # a module that does not answer lands on its own host timeout, one that refuses is down already
        if wait_s <= 0:
            return
        end = self.transport.now_us() + int(wait_s * 1e6)
        while self.transport.now_us() < end:
            self.pump(0.2)
            if watch is not None:  # before the status round, whose retries to a silent module take 0.15 s
                watch()
            here = [i for i in range(self.n) if gone is None or not gone(i)]
            self.refresh_status(modules=here)
            modes = self.modes()
            if all(modes[i] in DOWN_MODES for i in here):
                return
            if any(modes[i] == "failsafe" for i in here):  # down on its own; DISARM, refused while its motors run
                self.disarm(strict=False, modules=here)
        raise self._fail("land", f"not all modules landed within {wait_s:g} s: modes {self.modes()}")

    def disarm(self, strict: bool = True, modules: Sequence[int] | None = None) -> None:
        """DISARM each module (every one by default); strict: a refusal or no answer raises."""
        for i in range(self.n) if modules is None else modules:
            try:
                ack = self._command(i, P.Disarm(), "disarm")
            except CommanderError:
                if strict:
                    raise
                continue
            if ack.code != 0 and strict:
                raise self._fail("disarm", N.strerror(ack.code), i)

    def emergency(self, repeats: int = 3) -> None:
        """Cut every module's motors now. Fire and forget, repeated: no waiting on a lossy link."""
        packet = P.Emergency().encode()
        for _ in range(repeats):
            for i in range(self.n):
                self.transport.send(i, packet)
        self.pump(self.reply_timeout_s)

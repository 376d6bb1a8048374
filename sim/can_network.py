"""The simulated modules on a CAN bus: the host's CanTransport on one end of a python-can bus, the bus model
(:mod:`hmodquad.sim.can_bus`) and the world's modules on the other.

The host side is a real :class:`hmodquad.can_transport.CanTransport` over python-can's ``virtual``
interface (in this process); this network holds the other end of that channel. What the host sends
there is queued on the simulated wire when its adapter puts it there; each module's frames are queued
at the control step that produced them; the wire sends them one at a time by arbitration, and a frame
reaches every node at the end of its EOF: the modules whose filters (:func:`can_frames.module_filters`)
accept it get it at that instant on their own clocks (the C loop delivers it between control steps),
and a reply goes on the wire at once, as a board's receive handler sends it (unsolicited STATUS at the
control step that produced it); the host's adapter hands the modules' frames on to the host.

The network is also the transport's clock: while the commander waits it runs the world (physics,
sensors, the modules' steps) until the deadline or until a frame for the host has arrived.

The host's adapter: a USB adapter hands frames over in USB frames, so each frame between the host and
the wire takes ``adapter_latency_us`` + uniform [0, ``adapter_jitter_us``] each way (defaults 125 us +
[0, 875] us: full-speed USB's 1 ms frames, a high-speed adapter does better). The modules' side has no
such delay: a board stamps a frame in its CAN receive interrupt. The adapter is a queue each way (USB
bulk transfers and the driver's buffers keep order): its delay never lets a frame overtake one handed to
it earlier, so the host's frames reach the wire, and the wire's frames reach the host, in order.
"""

from __future__ import annotations

import ctypes as C
import heapq
import itertools
import math
import random
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from hmodquad import can_frames as F
from hmodquad.can_transport import CanTransport, open_log, write_or_stop
from hmodquad.loopback import Link
from hmodquad.runtime import ModuleRuntime

from .can_bus import BusTiming, CanBus, Transmission
from .cworld import CWorld, _World

_channels = itertools.count()


@dataclass(frozen=True)
class CanLink:
    """The simulated bus: bit rates and the host adapter's delay (each way)."""

    timing: BusTiming = BusTiming()
    adapter_latency_us: int = 125
    adapter_jitter_us: int = 875

    @classmethod
    def ideal(cls, timing: BusTiming | None = None) -> CanLink:
        return cls(timing or BusTiming(), 0, 0)


@dataclass(frozen=True)
class _FromHost:
    node: int
    packet: bytes
    sent_us: int  # when the host sent it


@dataclass(frozen=True)
class _FromModule:
    module: int
    packet: bytes


def _bind(lib: C.CDLL) -> None:
    if getattr(lib, "_can_bound", False):
        return
    world = C.POINTER(_World)
    lib.hmq_world_deliver.argtypes = [world, C.POINTER(C.c_void_p), C.c_uint32, C.c_char_p, C.c_size_t, C.c_uint64]
    lib.hmq_world_deliver.restype = None
    lib.hmq_world_pop_sent.argtypes = [world, C.POINTER(C.c_void_p), C.c_char_p, C.POINTER(C.c_int), C.POINTER(C.c_uint64)]
    lib.hmq_world_pop_sent.restype = C.c_size_t
    lib._can_bound = True


class CanNetwork:
    """A structure's modules on a simulated CAN FD bus; the host joins through :meth:`transport`."""

    def __init__(
        self,
        world: CWorld,
        links: list[Link],
        link: CanLink | None = None,
        *,
        seed: int = 0,
        log: str | Path | None = None,
    ) -> None:
        self.world = world
        self.link = link or CanLink()
        self.modules = [ModuleRuntime() for _ in links]
        world.attach(self.modules, links)  # their clocks; the radio's settings are not used
        self._lib = world._lib
        _bind(self._lib)
        self._w = C.byref(world._w)
        self._mods = world._modules
        self.wire = CanBus(self.link.timing)
        self._log = open_log(log) if log is not None else None  # first: a log that cannot be written stops here
        self.log_error: str | None = None  # why the log stopped, if it did
        self._rng = random.Random(seed)
        self.channel = f"hmodquad-sim-can-{next(_channels)}"
        self._far_end = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True,
                                receive_own_messages=False, ignore_config=True)  # fmt: skip
        self._filters = [F.module_filters(i) for i in range(len(links))]
        self._masks: dict[int, int] = {}
        self._to_host: list[tuple[int, int, Transmission]] = []  # (host has it, order, frame): in the adapter
        self._order = itertools.count()
        self._buf = C.create_string_buffer(64)
        self._from, self._at = C.c_int(0), C.c_uint64(0)
        self._now = int(world._w.now_us)
        self.host_latency_us: list[int] = []  # each host frame: the host sent it -> the modules have it
        self._transport: CanTransport | None = None
        self._host_sent = -2
        self._to_wire_us = 0  # when the adapter last put a host frame on the wire (FIFO: never before that)
        self._to_host_us = 0  # when it last handed a frame to the host

    def transport(self) -> CanTransport:
        """The host's end: a CanTransport on the same virtual channel, on this network's clock."""
        if self._transport is None:
            bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False, ignore_config=True)
            self._transport = CanTransport(bus, len(self.modules), name=f"can://virtual/{self.channel}",
                                           bitrate_switch=self.link.timing.switches, clock=self)  # fmt: skip
        return self._transport

    # ---- the transport's clock ----

    def now_us(self) -> int:
        return self._now

    def wait(self, timeout_s: float) -> None:
        """Run the world until timeout_s has passed or a frame has reached the host."""
        deadline = self._now + max(0, int(timeout_s * 1e6))
        self._take_host_frames()
        while True:
            t_wire = self.wire.next_event_ns()
            t_next = min(
                deadline,
                math.ceil(t_wire / 1000) if t_wire is not None else deadline,
                self._to_host[0][0] if self._to_host else deadline,
            )
            if self.world.next_step_us < t_next:  # the steps before it, stopping when a module sends
                self._lib.hmq_world_run(self._w, self._mods, t_next - 1)
                if self._take_module_frames():
                    continue
            self._now = max(self._now, t_next)
            if self._hand_to_host(t_next):
                return
            for tx in self.wire.advance(t_next * 1000):
                self._arrive(tx)
            if t_next >= deadline:
                return

    # ---- frames ----

    def _adapter_delay(self) -> int:
        j = self.link.adapter_jitter_us
        return self.link.adapter_latency_us + (self._rng.randint(0, j) if j else 0)

    def _take_host_frames(self) -> None:
        """What the host sent since the last look: on the wire once its adapter has passed it on."""
        sent = self._transport.frames_sent if self._transport is not None else -1
        if sent == self._host_sent:
            return  # nothing new (polling the channel costs more than the rest of a wait)
        self._host_sent = sent
        while (msg := self._far_end.recv(0.0)) is not None:
            try:
                frame = F.from_message(msg)
            except F.FrameError:
                continue  # not a packet of ours (an error frame a test injects, say): the wire ignores it
            ready_us = self._to_wire_us = max(self._to_wire_us, self._now + self._adapter_delay())
            self.wire.queue(ready_us * 1000, msg.arbitration_id, bytes(msg.data), _FromHost(frame.node, frame.packet, self._now))

    def _take_module_frames(self, at_us: int | None = None) -> bool:
        """What the modules queued: at the step that produced it, or (at_us) the packet they just received."""
        got = False
        while (n := self._lib.hmq_world_pop_sent(self._w, self._mods, self._buf, C.byref(self._from), C.byref(self._at))) > 0:
            module, packet = self._from.value, self._buf.raw[:n]
            arbitration_id, data = F.encode(packet, to_host=True, node=module)
            ready_us = int(self._at.value) if at_us is None else at_us
            self.wire.queue(ready_us * 1000, arbitration_id, data, _FromModule(module, packet))
            got = True
        return got

    def _arrive(self, tx: Transmission) -> None:
        """A frame's EOF has passed: every node has it."""
        at_us = math.ceil(tx.end_ns / 1000)
        sent = tx.tag
        if isinstance(sent, _FromHost):
            mask = self._masks.get(tx.arbitration_id)
            if mask is None:  # which modules' filters take this identifier (each identifier once)
                mask = self._masks[tx.arbitration_id] = sum(
                    1 << i for i, flt in enumerate(self._filters) if F.accepts(flt, tx.arbitration_id))
            if mask:  # a board's receive handler hands the packet in and sends its reply at once
                self._lib.hmq_world_deliver(self._w, self._mods, mask, sent.packet, len(sent.packet), at_us)
                self._take_module_frames(at_us)
            self.host_latency_us.append(at_us - sent.sent_us)
            self._write_log(tx, rx=False)
        else:
            self._to_host_us = max(self._to_host_us, at_us + self._adapter_delay())  # FIFO, as on the host side
            heapq.heappush(self._to_host, (self._to_host_us, next(self._order), tx))
            self._write_log(tx, rx=True)

    def _hand_to_host(self, now_us: int) -> bool:
        handed = False
        while self._to_host and self._to_host[0][0] <= now_us:
            _, _, tx = heapq.heappop(self._to_host)
            msg = can.Message(timestamp=now_us / 1e6, arbitration_id=tx.arbitration_id, is_extended_id=False,
                              data=tx.data, is_fd=True, bitrate_switch=self.link.timing.switches, is_rx=True)  # fmt: skip
            self._far_end.send(msg)
            handed = True
        return handed

    def _write_log(self, tx: Transmission, rx: bool) -> None:
        """As the transport's log: one that fails (a full disk) stops and says why in log_error, the flight goes on."""
        if self._log is None:
            return
        msg = can.Message(timestamp=tx.end_ns / 1e9, arbitration_id=tx.arbitration_id, is_extended_id=False,
                          data=tx.data, is_fd=True, bitrate_switch=self.link.timing.switches, is_rx=rx, channel=1)  # fmt: skip
        if (error := write_or_stop(self._log, msg)) is not None:
            self.log_error, self._log = error, None

    # ---- the bus's figures ----

    def load(self) -> float:
        """The fraction of time frames occupied the wire so far."""
        return self.wire.busy_ns / max(1, self._now * 1000)

    def figures(self) -> dict[str, float]:
        """The bus's load and traffic, and the host -> module delay (adapter, arbitration, frame) so far."""
        lat = np.array(self.host_latency_us or [0])
        return {
            "can_bus_load": self.load(),
            "can_frames": float(self.wire.frames),
            "can_lost_arbitrations": float(self.wire.lost_arbitrations),
            "can_host_to_module_p50_us": float(np.percentile(lat, 50)),
            "can_host_to_module_p99_us": float(np.percentile(lat, 99)),
            "can_host_to_module_max_us": float(lat.max()),
        }

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
        if self._log is not None:
            self._log.stop()
            self._log = None
        self._far_end.shutdown()

"""The simulator's transport: the radio in C, inside the same loop as the physics and the modules.

It implements :class:`hmodquad.transport.Transport`, so the commander drives
simulated modules exactly as it drives the loopback or a radio. Packets to
the modules are delivered at their arrival times within the C loop; Python
only wakes up when the commander has something to do or a packet has reached
the host. The channel is ``sim/csrc/hmq_radio.h``'s (one per simulated radio);
with the ideal channel it is the link model of :class:`hmodquad.loopback.Link`.
"""

from __future__ import annotations

import ctypes as C

import numpy as np

from hmodquad.loopback import Link
from hmodquad.runtime import ModuleRuntime
from hmodquad.transport import Channel

from .cworld import CWorld


class SimTransport:
    def __init__(self, world: CWorld, links: list[Link], *, broadcast: bool = True) -> None:
        self.world = world
        self.links = links
        self.modules = [ModuleRuntime() for _ in links]
        world.attach(self.modules, links)
        self._broadcast = broadcast
        self._w = C.byref(world._w)
        self._lib = world._lib
        self._buf = C.create_string_buffer(32)
        self._from = C.c_int(0)
        self._state = world._w
        self._radio = world._w.radio
        self._inbox: list[tuple[int, bytes]] = []  # what reached the host during advance()

    @property
    def n_modules(self) -> int:
        return len(self.links)

    @property
    def supports_broadcast(self) -> bool:
        return self._broadcast

    @property
    def channels(self) -> list[Channel]:
        """One per simulated radio, with its figures (None for the ideal channel)."""
        of = self.world.radio_of
        return [
            Channel(tuple(i for i, r in enumerate(of) if r == k), self._broadcast, self.world.radio_params, f"radio {k}")
            for k in range(max(of) + 1)
        ]

    def now_us(self) -> int:
        return int(self._state.now_us)

    @property
    def last_step_us(self) -> int:
        return self.world.next_step_us - 2000

    @property
    def forces(self) -> np.ndarray:
        return self.world.last_forces()

    @property
    def sent(self) -> int:
        return int(self.world._w.radio.sent)

    @property
    def lost(self) -> int:
        return int(self.world._w.radio.lost)

    def send(self, module: int, packet: bytes) -> None:
        if not 0 <= module < self.n_modules:
            raise IndexError(f"module {module} outside 0..{self.n_modules - 1}")
        self._lib.hmq_world_send(self._w, module, packet, len(packet), self.now_us())

    def broadcast(self, packet: bytes) -> None:
        if not self._broadcast:
            raise RuntimeError("this transport was built without broadcast")
        self._lib.hmq_world_broadcast(self._w, packet, len(packet), self.now_us())

    def broadcast_on(self, channel: int, packet: bytes) -> None:
        """One broadcast on one radio: its modules only."""
        if not self._broadcast:
            raise RuntimeError("this transport was built without broadcast")
        if not 0 <= channel <= max(self.world.radio_of):
            raise IndexError(f"radio {channel} outside 0..{max(self.world.radio_of)}")
        self._lib.hmq_world_broadcast_on(self._w, channel, packet, len(packet), self.now_us())

    def broadcast_stamped(self, channel: int, packet: bytes, stamp_at: int) -> None:
        """A broadcast on one radio whose u64 host time at byte stamp_at is stamped when it leaves (after it
        waited for the radio): beacons and sync requests."""
        if not self._broadcast:
            raise RuntimeError("this transport was built without broadcast")
        self._lib.hmq_radio_broadcast_stamped(C.byref(self._radio), channel, packet, len(packet), stamp_at, self.now_us())

    def _pop(self) -> list[tuple[int, bytes]]:
        out = []
        now = self.now_us()
        while (n := self._lib.hmq_world_host_pop(self._w, now, self._buf, C.byref(self._from))) > 0:
            out.append((self._from.value, self._buf.raw[:n]))
        return out

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        out, self._inbox = self._inbox, []
        if self._radio.n_up:
            out += self._pop()
        if not out:
            self._lib.hmq_world_run_radio(self._w, self.world._modules, self.now_us() + max(0, int(timeout_s * 1e6)))
            out = self._pop()
        return out

    def advance(self, seconds: float) -> None:
        """Let time pass with nobody listening: packets reaching the host wait for the next receive()."""
        end = self.now_us() + int(seconds * 1e6)
        while self.now_us() < end:
            self._lib.hmq_world_run_radio(self._w, self.world._modules, end)
            self._inbox += self._pop()  # (a packet left in the pool would stop every run at once)

    def close(self) -> None:
        pass

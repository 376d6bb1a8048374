"""The simulator's transport: the radio in C, inside the same loop as the physics and the modules.

It implements :class:`hmodquad.transport.Transport`, so the commander drives
simulated modules exactly as it drives the loopback or a radio. Packets to
the modules are delivered at their arrival times within the C loop; Python
only wakes up when the commander has something to do or a packet has reached
the host. Same link model as :class:`hmodquad.loopback.Link`.
"""

from __future__ import annotations

import ctypes as C

import numpy as np

from hmodquad.loopback import Link
from hmodquad.runtime import ModuleRuntime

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

    @property
    def n_modules(self) -> int:
        return len(self.links)

    @property
    def supports_broadcast(self) -> bool:
        return self._broadcast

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

    def _pop(self) -> list[tuple[int, bytes]]:
        out = []
        now = self.now_us()
        while (n := self._lib.hmq_world_host_pop(self._w, now, self._buf, C.byref(self._from))) > 0:
            out.append((self._from.value, self._buf.raw[:n]))
        return out

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        out = self._pop() if self._radio.n_up else []
        if not out:
            self._lib.hmq_world_run_radio(self._w, self.world._modules, self.now_us() + max(0, int(timeout_s * 1e6)))
            out = self._pop()
        return out

    def advance(self, seconds: float) -> None:
        """Let time pass with nobody listening: packets reaching the host wait for the next receive()."""
        end = self.now_us() + int(seconds * 1e6)
        while self.now_us() < end:
            self._lib.hmq_world_run_radio(self._w, self.world._modules, end)
            if self.now_us() < end:  # stopped for a packet for the host: leave it queued, go on
                self._lib.hmq_world_run(self._w, self.world._modules, self.now_us())

    def close(self) -> None:
        pass

"""A loopback transport: the commander talks to N in-process module runtimes.

Each module is the compiled C runtime (:class:`hmodquad.runtime.ModuleRuntime`)
with its own crystal: local_us = boot_offset + (1 + drift) * host_us. Every
packet, both ways, is delayed by latency + jitter (uniform) and lost with a
probability; time is simulated, so a test runs as fast as the CPU allows. The
modules step at their 500 Hz control rate with sensors of a structure at rest,
unless a ``sensors`` callback or a ``world`` (physics: :mod:`hmodquad.sim.world`)
says otherwise.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable
from typing import Protocol
from dataclasses import dataclass, field

import numpy as np

from .runtime import ModuleRuntime

CONTROL_PERIOD_US = 2000

# (module, host_us) -> (gyro rad/s, specific force m/s^2), both in the module frame
SensorModel = Callable[[int, int], tuple[np.ndarray, np.ndarray]]


class World(Protocol):
    """Physics for the modules: what they sense, and what their rotor forces do."""

    def sensors(self, module: int, now_us: int) -> tuple[np.ndarray, np.ndarray]: ...

    def apply(self, forces: np.ndarray, now_us: int, dt_us: int) -> None: ...


@dataclass(frozen=True)
class Link:
    """One module's radio link and clock."""

    latency_us: int = 1000  # one way, minimum
    jitter_us: int = 3000  # added uniformly in [0, jitter]
    # a broadcast is one transmission: every module hears it after the same latency and
    # jitter, plus its own uniform [0, broadcast_spread] (task scheduling on the board; unmeasured)
    broadcast_spread_us: int = 0
    loss: float = 0.0  # probability a packet is lost, each way
    drift_ppm: float = 0.0  # the module's crystal against the host's
    boot_offset_us: int = 0  # the module's local clock at host time 0


@dataclass(order=True)
class _Event:
    at_us: int
    order: int
    to_host: bool = field(compare=False)
    module: int = field(compare=False)
    packet: bytes = field(compare=False)


class LoopbackTransport:
    """The Transport interface over simulated radio links to in-process modules."""

    def __init__(
        self,
        links: list[Link],
        *,
        seed: int = 0,
        broadcast: bool = True,
        sensors: SensorModel | None = None,
        world: World | None = None,
    ) -> None:
        if not links:
            raise ValueError("a loopback needs at least one module link")
        self.links = links
        self.modules = [ModuleRuntime() for _ in links]
        self._rng = random.Random(seed)
        self._broadcast = broadcast
        self._world = world
        self._sensors = sensors
        if world is not None and hasattr(world, "attach"):
            world.attach(self.modules, links)  # it steps them itself
        elif world is not None:
            self._sensors = world.sensors
            if hasattr(world, "watch"):
                world.watch(self.modules)  # the platform arms with its module (the simulated actuators' idle)
        self._now = 0
        self._next_step = 0
        self._events: list[_Event] = []
        self._order = 0
        self._inbox: list[tuple[int, bytes]] = []
        self.forces = np.zeros((len(links), 4))
        self.last_step_us = 0  # host time of the latest control step
        self.sent = 0
        self.lost = 0

    # ---- the Transport interface ----

    @property
    def n_modules(self) -> int:
        return len(self.links)

    @property
    def supports_broadcast(self) -> bool:
        return self._broadcast

    def now_us(self) -> int:
        return self._now

    def send(self, module: int, packet: bytes) -> None:
        if not 0 <= module < self.n_modules:
            raise IndexError(f"module {module} outside 0..{self.n_modules - 1}")
        self._schedule(False, module, packet)

    def broadcast(self, packet: bytes) -> None:
        if not self._broadcast:
            raise RuntimeError("this loopback was built without broadcast")
        common = self._rng.randint(0, max(link.jitter_us for link in self.links))
        for i, link in enumerate(self.links):
            self._schedule(False, i, packet, jitter_us=min(common, link.jitter_us) + self._rng.randint(0, link.broadcast_spread_us))

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        deadline = self._now + max(0, int(timeout_s * 1e6))
        if not self._inbox:
            self._advance(deadline, stop_at_host_packet=True)
        out, self._inbox = self._inbox, []
        return out

    def close(self) -> None:
        self._events.clear()

    # ---- simulation ----

    def local_us(self, module: int, host_us: int | None = None) -> int:
        """Module's local clock at a host time (default: now)."""
        link = self.links[module]
        t = self._now if host_us is None else host_us
        return int(link.boot_offset_us + (1.0 + link.drift_ppm * 1e-6) * t)

    def advance(self, seconds: float) -> None:
        """Let simulated time pass, keeping whatever arrives for the next receive()."""
        self._advance(self._now + int(seconds * 1e6))

    def _schedule(self, to_host: bool, module: int, packet: bytes, jitter_us: int | None = None) -> None:
        link = self.links[module]
        self.sent += 1
        if self._rng.random() < link.loss:
            self.lost += 1
            return
        delay = link.latency_us + (self._rng.randint(0, link.jitter_us) if jitter_us is None else jitter_us)
        self._order += 1
        heapq.heappush(self._events, _Event(self._now + delay, self._order, to_host, module, packet))

    def _step_modules(self) -> None:
        for i, m in enumerate(self.modules):
            gyro, accel = self._sensors(i, self._now) if self._sensors else (None, None)
            self.forces[i] = m.step(self.local_us(i), gyro, accel)
            for packet in m.pop_tx():
                self._schedule(True, i, packet)
        if self._world is not None:
            self._world.apply(self.forces, self._now, CONTROL_PERIOD_US)

    def _run_batch(self, until_us: int) -> None:
        """A world that steps the modules itself (in C): all the steps up to the next event at once."""
        world = self._world
        world.run_until(until_us)  # type: ignore[union-attr]
        self._next_step = world.next_step_us  # type: ignore[union-attr]
        self._now = self.last_step_us = self._next_step - CONTROL_PERIOD_US
        self.forces = world.last_forces()  # type: ignore[union-attr]
        for i, m in enumerate(self.modules):
            for packet in m.pop_tx():
                self._schedule(True, i, packet)

    def _advance(self, until_us: int, stop_at_host_packet: bool = False) -> None:
        """Run deliveries and control steps in time order up to until_us (or the first packet for the host)."""
        while True:
            next_event = self._events[0].at_us if self._events else None
            if next_event is not None and next_event <= self._next_step and next_event <= until_us:
                e = heapq.heappop(self._events)
                self._now = max(self._now, e.at_us)
                if e.to_host:
                    self._inbox.append((e.module, e.packet))
                    if stop_at_host_packet:
                        return
                else:
                    self.modules[e.module].receive(e.packet, self.local_us(e.module, e.at_us))
            elif self._next_step <= until_us:
                if hasattr(self._world, "run_until"):
                    self._run_batch(until_us if next_event is None else min(until_us, next_event - 1))
                    continue
                self._now = self._next_step
                self.last_step_us = self._now
                self._step_modules()
                self._next_step += CONTROL_PERIOD_US
            else:
                break
        self._now = max(self._now, until_us)

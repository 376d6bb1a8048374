"""hmodquad fly's flight (host/fly.py) over the simulated CAN bus, in simulated time.

The host's real CanTransport on python-can's virtual interface, sim/can_network.py's bus and modules on
the other end, the world's motion capture as fly's pose stream: fly() runs as on a real bus, but every
wait lets simulated time pass, so a session does not depend on how loaded the machine is.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from hmodquad.commander import Pose
from hmodquad.mocap import PoseStream, StreamStats
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.can_network import CanLink, CanNetwork
from hmodquad.sim.cworld import CWorld
from hmodquad.sim.world import Imperfections, radio_links
from hmodquad.structure import StructureSpec, build


class _Clock(Protocol):
    def now_us(self) -> int: ...


class SimPoses(PoseStream):
    """fly's pose stream fed by the world's motion capture at the simulated link's clock (a CanNetwork's, a
    SimTransport's): each frame once, when asked."""

    def __init__(self, world: CWorld, network: _Clock) -> None:
        super().__init__(clock=network.now_us)
        self.world = world
        self._last_t_us = -1
        self.during: Callable[[int], None] | None = None  # called with the bus's time whenever asked for a pose

    def _take(self, now_us: int) -> None:
        if self.during is not None:
            self.during(now_us)
        pose = self.world.mocap(now_us)
        if pose is not None and pose.t_us != self._last_t_us:
            self._last_t_us = pose.t_us
            self.push(pose.pos, pose.quat)

    def __call__(self, now_us: int) -> Pose | None:
        self._take(now_us)
        return super().__call__(now_us)

    def stats(self) -> StreamStats:
        self._take(self.clock())
        return super().stats()

    def wait_healthy(self, min_rate_hz: float = 30.0, timeout_s: float = 5.0) -> StreamStats:
        self._take(self.clock())  # the world's mocap runs from its first frame on
        return super().stats()


class CanFlight:
    """A structure's modules on a simulated CAN FD bus, ready for fly(): .transport, .poses, .world."""

    def __init__(self, name: str = "rect5", seed: int = 1, link: CanLink | None = None) -> None:
        self.spec: StructureSpec = preset_structure(name)
        self.trajectory = preset_trajectory(name)
        structure = build(self.spec)
        imp = Imperfections()  # on the floor at the origin, as the bridge starts: fly takes off from there
        self.world = CWorld(structure, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), imperfections=imp, seed=seed)
        self.network = CanNetwork(self.world, radio_links(imp, len(self.spec.modules), seed), link or CanLink(), seed=seed)
        self.transport = self.network.transport()
        self.poses = SimPoses(self.world, self.network)
        self._flying_since_us: int | None = None

    def run_for(self, seconds: float) -> None:
        """Let simulated time pass with the host silent (the modules on their own)."""
        end = self.network.now_us() + int(seconds * 1e6)
        while self.network.now_us() < end:
            self.network.wait((end - self.network.now_us()) / 1e6)

    def flying_since_us(self) -> int | None:
        """When every module was first seen flying (by the harness, from their runtimes), else None."""
        if self._flying_since_us is None and all(m.status().mode == "flying" for m in self.network.modules):
            self._flying_since_us = self.network.now_us()
        return self._flying_since_us

    def motors_running(self) -> bool:
        return bool(np.any(self.world.last_forces() > 0.0))

    def close(self) -> None:
        self.network.close()

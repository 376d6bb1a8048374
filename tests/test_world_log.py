"""The simulated world's step log, as the bridge keeps it: every step once, whatever stops the drain."""

from __future__ import annotations

import numpy as np

from hmodquad.presets import preset_structure
from hmodquad.sim.cworld import CWorld
from hmodquad.sim.transport import SimTransport
from hmodquad.sim.world import Imperfections, radio_links
from hmodquad.structure import build


def _world() -> CWorld:
    """rect6 on the floor, its modules idle: the world steps them and logs every step."""
    world = CWorld(build(preset_structure("rect6")), np.array([0.0, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), seed=3)
    world.transport = SimTransport(world, radio_links(Imperfections(), 4, 3))  # attaches the modules
    return world


def test_kept_log_has_every_step_once_even_when_a_drain_was_cut_before_its_mark() -> None:
    world = _world()
    world.run_until(20_000)
    first = world.drain_log(keep=True)
    world.run_until(40_000)
    read_before = world._read
    cut = world.drain_log(keep=True)
    world._read = read_before  # a Ctrl-C between keeping the steps and marking them read
    world.run_until(60_000)
    world.drain_log(keep=True)  # reads the cut drain's steps again
    kept = world.kept_log()
    assert kept is not None and len(first) and len(cut)
    t = kept["t_us"].astype(np.int64)
    assert len(kept) == int(world._w.total_steps), (len(kept), int(world._w.total_steps))
    assert np.all(np.diff(t) > 0), "a step twice or out of order"
    np.testing.assert_array_equal(kept[: len(first)], first)


def test_drains_without_keep_leave_nothing_behind() -> None:
    world = _world()
    world.run_until(20_000)
    assert len(world.drain_log())
    assert world.kept_log() is None

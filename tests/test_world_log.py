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


def test_a_forked_process_flies_its_own_copy_of_the_world() -> None:
    """Review (b1a5b04): the world's struct moved into mmap.mmap(-1, size), whose default is MAP_SHARED, so a
    process forked from one holding a world (multiprocessing's fork start method, a pool started after a
    world was built) wrote into the parent's world: the child's steps moved the parent's structure (here
    its z became the child's 42.0). ctypes' own buffer, before, was private to each process like any object."""
    import os

    world = _world()
    world.run_until(20_000)
    steps, z = int(world._w.total_steps), world._w.pos[2]
    pid = os.fork()
    if pid == 0:  # the child: its own world from here on
        try:
            world._w.pos[2] = 42.0
            world.run_until(60_000)
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status)
    assert (int(world._w.total_steps), world._w.pos[2]) == (steps, z)
    world.run_until(40_000)  # and the parent's world still steps on its own
    assert int(world._w.total_steps) > steps

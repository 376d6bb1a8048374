"""One module's radio link dead for a while, the others' poses on time (docs/radio.md, A link that stops answering).

On 2026-12-22 making module 1's link lose every packet for 0.25 s during rect6's take-off (one Crazyradio for
the four modules, poses and beacons broadcast) took every module's poses away for 402 ms and all four failed
safe. The simulated radio served cflib's resends of module 1's unanswered packet (101 sends of ARC + 1 attempts)
as one transaction, 401 ms during which the broadcasts queued, 16 of them, the rest dropped. cflib does not:
each resend is a request of its own on the shared radio's queue, and the broadcaster takes the dongle between
any two (radiodriver.py's _RadioDriverThread.run and _SharedRadio.run; radio_broadcast.LockedRadio). The model
now does the same. Here fly() flies rect6 in simulated time (SimTransport, default imperfections) with module
1's link dead for a window; before the model's fix every case below failed every module safe.
"""

from __future__ import annotations

import numpy as np

from can_flight import SimPoses
from hmodquad import _native as N
from hmodquad.commander import Commander
from hmodquad.fly import FlightReport, FlyOptions, fly
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.cworld import CWorld
from hmodquad.sim.transport import SimTransport
from hmodquad.sim.world import Imperfections, radio_links
from hmodquad.structure import build
from hmodquad.trajectory_spec import parse_trajectory_spec

NO_MOCAP = N.strerror(-51)  # HMQ_ERR_NO_MOCAP (firmware/core/hmq_error.h): its mocap timeout


def dead_for(t0_s: float, width_s: float, trajectory: str | None = None, module: int = 0,
             seed: int = 1) -> tuple[FlightReport, CWorld]:  # fmt: skip
    """rect6 from the floor, module's link losing every packet (and every broadcast) for [t0, t0 + width) after
    every module is flying (take-off 3 s, then 4 s of the trajectory)."""
    spec = preset_structure("rect6")
    imp = Imperfections()
    world = CWorld(build(spec), np.zeros(3), np.array([1.0, 0, 0, 0]), imperfections=imp, seed=seed)
    w = world._w
    w.held, w.has_ground, w.on_ground, w.ground_z = False, True, True, 0.0
    transport = SimTransport(world, radio_links(imp, len(spec.modules), seed))
    poses = SimPoses(world, transport)
    commander = Commander(transport, spec, mocap=poses)
    loss0, start = w.radio.link[module].loss, []

    def during(now: int) -> None:
        if not start and all(m.status().mode == "flying" for m in transport.modules):
            start.append(now)
        if start:
            t = (now - start[0]) / 1e6
            w.radio.link[module].loss = 1.0 if t0_s <= t < t0_s + width_s else loss0

    poses.during = during
    traj = parse_trajectory_spec(trajectory) if trajectory else preset_trajectory("rect6")
    report = fly(commander, poses, traj, FlyOptions(duration_s=4.0, takeoff_s=3.0))
    return report, world


def test_a_link_dead_for_50_ms_in_flight_leaves_every_module_flying() -> None:
    """Shorter than the modules' mocap timeout (100 ms): module 1 misses its poses for that long, nobody else
    any; before the fix one failed send held the radio 400 ms and all four failed safe."""
    for traj in ("hover:z=1", None):
        report, world = dead_for(5.0, 0.05, traj)
        assert report.outcome == "landed", (traj, report.outcome)
        assert all(m.safety_reason == "" for m in report.modules), [m.safety_reason for m in report.modules]
        assert max(m.pose_age_max_ms for m in report.modules) < 20.0, [m.pose_age_max_ms for m in report.modules]
        s = world._w.radio.channel[0].stats
        assert s.queue_drops == 0 and s.cast_wait_max_us < 6_000  # a pose waits for one failed send at most
        assert s.resends >= 1  # cflib did send module 1's packet again


def test_a_link_dead_for_250_ms_fails_only_its_own_module_safe() -> None:
    """The lead's case, in flight and at take-off: module 1 hears nothing for 250 ms and fails safe (its own
    mocap timeout); the others' poses stay fresh (before the fix: 402 ms old for all four, all failsafe). At
    take-off fly then cuts every module's motors (module 1 stopping alone on the floor tipped the structure
    over, 57.6 deg: tests/test_lone_failsafe.py), so every module's last reason is the host's emergency."""
    for t0 in (5.0, 0.3):
        report, world = dead_for(t0, 0.25)
        m1, others = report.modules[0], report.modules[1:]
        assert report.outcome.startswith("module 1 (m1) went to ") and f"({NO_MOCAP})" in report.outcome, report.outcome
        if t0 < 1.0:
            assert "motors cut" in report.outcome, report.outcome
        else:
            assert m1.safety_reason == NO_MOCAP, (t0, m1.safety_reason)
            assert all(m.safety_reason != NO_MOCAP for m in others), (t0, [m.safety_reason for m in others])
        assert max(m.pose_age_max_ms for m in others) < 20.0, (t0, [m.pose_age_max_ms for m in others])
        s = world._w.radio.channel[0].stats
        assert s.queue_drops == 0 and s.cast_wait_max_us < 6_000

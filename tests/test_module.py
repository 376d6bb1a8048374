"""The module runtime (the compiled C) driven by the commander over loopback links.

No physics: poses come from a scripted motion-capture source, the sensors say
"at rest". What is asserted is what each module decided: modes, replies,
refusals, rotor outputs, timings.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np
import pytest

import hmodquad.protocol as P
from hmodquad.commander import Commander, CommanderError, Pose
from hmodquad.control import Gains
from hmodquad.loopback import Link, LoopbackTransport
from hmodquad.presets import preset_structure
from hmodquad.runtime import Limits, ModuleRuntime
from hmodquad.structure import ModuleSpec, StructureSpec, build
from hmodquad.trajectory import Trajectory

MOCAP_LATENCY_US = 10_000


@dataclass
class MocapScript:
    """A motion-capture stream the test moves by hand."""

    pos: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    on: bool = True

    def __call__(self, now_us: int) -> Pose | None:
        return Pose(now_us - MOCAP_LATENCY_US, self.pos.copy(), self.quat) if self.on else None


def rig(
    preset: str = "rect5", *, loss: float = 0.0, broadcast: bool = True, seed: int = 0
) -> tuple[LoopbackTransport, Commander, MocapScript]:
    spec = preset_structure(preset)
    rng = random.Random(seed)
    links = [
        Link(latency_us=1000, jitter_us=3000, loss=loss, drift_ppm=rng.uniform(-100, 100), boot_offset_us=rng.randint(0, 10**9))
        for _ in spec.modules
    ]
    transport = LoopbackTransport(links, seed=seed, broadcast=broadcast)
    mocap = MocapScript()
    return transport, Commander(transport, spec, mocap=mocap), mocap


HOVER_PROGRAM = [(0.0, Trajectory(kind="hover", z=1.0))]


def ready(transport: LoopbackTransport, commander: Commander, program=HOVER_PROGRAM) -> None:  # type: ignore[no-untyped-def]
    commander.configure()
    commander.upload_program(program)
    commander.sync(2.0)


def modes(transport: LoopbackTransport) -> list[str]:
    return [m.status().mode for m in transport.modules]


def test_configure_sync_arm_start_fly_land() -> None:
    transport, c, mocap = rig("rect5")
    report = c.configure()
    assert report.dof == 5 and len(set(report.digests)) == 1 and report.digests[0] == report.host_digest
    assert modes(transport) == ["configured"] * 2
    c.upload_program(HOVER_PROGRAM)
    sync = c.sync(2.0)
    assert all(sync.synced) and modes(transport) == ["synced"] * 2
    assert sync.skew_us < 1000
    c.arm()
    assert modes(transport) == ["armed"] * 2
    np.testing.assert_array_equal(transport.forces, 0.0)
    start = c.start(delay_s=0.5)
    c.pump(0.3)
    assert modes(transport) == ["armed"] * 2, "nobody starts early"
    c.pump(0.5)
    assert modes(transport) == ["flying"] * 2
    assert transport.now_us() > start
    # at the reference and at rest: every rotor at the hover thrust
    hover = build(preset_structure("rect5")).hover.thrusts
    np.testing.assert_allclose(transport.forces.ravel(), hover, atol=0.02)
    c.land(wait_s=0.0)
    assert modes(transport) == ["landing"] * 2
    # the mocap shows the descent the controller asks for
    for _ in range(60):
        mocap.pos = mocap.pos - np.array([0.0, 0.0, 0.03])
        mocap.pos[2] = max(mocap.pos[2], 0.02)
        c.pump(0.1)
        if modes(transport) == ["synced"] * 2:
            break
    assert modes(transport) == ["synced"] * 2
    np.testing.assert_array_equal(transport.forces, 0.0)


def test_modules_start_at_the_same_structure_time() -> None:
    transport, c, _ = rig("rect6", seed=3)
    ready(transport, c)
    c.arm()
    start = c.start(delay_s=0.3)
    first_flying: dict[int, int] = {}
    while len(first_flying) < 4 and transport.now_us() < start + 1_000_000:
        c.pump(0.002)
        for i, m in enumerate(transport.modules):
            if i not in first_flying and m.status().mode == "flying":
                first_flying[i] = transport.last_step_us
    assert len(first_flying) == 4
    assert max(first_flying.values()) - min(first_flying.values()) <= 2000, "within one 2 ms control step"
    assert min(first_flying.values()) >= start - 2000


def test_a_refused_configuration_keeps_the_previous_one() -> None:
    transport, c, _ = rig("rect5")
    c.configure()
    assert [m.status().dof for m in transport.modules] == [5, 5]
    a, b = c.structure.modules
    side_by_side = StructureSpec((a, ModuleSpec(b.name, (0.0, -0.12), 0.0, b.tilts, b.params)))
    bad = Commander(transport, side_by_side)
    with pytest.raises(CommanderError, match="module 1 .*configure.*cannot hover"):
        bad.configure()
    assert [m.status().dof for m in transport.modules] == [5, 5]
    assert [m.status().configured for m in transport.modules] == [True, True]


def test_arming_is_refused_with_the_reason() -> None:
    transport, c, mocap = rig("rect5")
    with pytest.raises(CommanderError, match="arm: refused: no configuration"):
        c.arm()
    c.configure()
    with pytest.raises(CommanderError, match="arm: refused: clock not synchronised"):
        c.arm()
    c.sync(2.0)
    with pytest.raises(CommanderError, match="arm: refused: no valid trajectory program"):
        c.arm()
    c.upload_program(HOVER_PROGRAM)
    mocap.on = False
    c.pump(0.3)
    with pytest.raises(CommanderError, match="arm: refused: no fresh motion-capture pose"):
        c.arm()
    assert "armed" not in modes(transport)
    mocap.on = True
    c.pump(0.1)
    c.arm()
    assert modes(transport) == ["armed"] * 2


def test_a_program_the_dof_cannot_fly_is_refused() -> None:
    transport, c, _ = rig("helix4")
    c.configure()
    with pytest.raises(CommanderError, match="upload program.*more controllable DOF"):
        c.upload_program([(0.0, Trajectory(kind="hover", z=1.0, pitch=0.1))])
    assert not transport.modules[0].status().has_program


def test_a_lossy_link_still_configures_and_flies() -> None:
    transport, c, _ = rig("rect6", loss=0.2, seed=5)
    ready(transport, c)
    assert transport.lost > 50
    c.arm()
    c.start(0.5)
    c.pump(1.0)
    assert modes(transport) == ["flying"] * 4


def test_mocap_dropout_holds_then_descends_then_stops() -> None:
    transport, c, mocap = rig("rect5")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    hover = transport.forces.copy()
    assert modes(transport) == ["flying"] * 2
    mocap.on = False
    c.pump(0.3)
    assert modes(transport) == ["failsafe"] * 2
    np.testing.assert_allclose(transport.forces, hover, atol=1e-3)  # attitude hold at hover thrust
    c.pump(1.0)
    # the blind descent at land_speed on the IMU's velocity (0 here: the loopback's sensors are at rest)
    kv, speed = Gains.default().kv[2], Limits.default().land_speed
    np.testing.assert_allclose(transport.forces, hover * (1 - kv * speed / 9.81), atol=3e-3)
    c.pump(3.0)
    np.testing.assert_array_equal(transport.forces, 0.0)  # motors off
    c.disarm()
    assert modes(transport) == ["synced"] * 2


def test_mocap_back_during_the_hold_lands_under_control() -> None:
    transport, c, mocap = rig("rect5")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    mocap.on = False
    c.pump(0.3)
    assert modes(transport) == ["failsafe"] * 2
    mocap.on = True
    c.pump(0.1)
    assert modes(transport) == ["landing"] * 2


def test_emergency_stop_cuts_the_motors_at_once() -> None:
    transport, c, _ = rig("rect6")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    assert np.all(transport.forces > 0.1)
    c.emergency()
    assert modes(transport) == ["emergency"] * 4
    np.testing.assert_array_equal(transport.forces, 0.0)
    with pytest.raises(CommanderError, match="busy|armed or flying"):
        c.arm()
    c.disarm()
    assert modes(transport) == ["synced"] * 4


def test_a_new_program_while_flying_is_refused_and_changes_nothing() -> None:
    transport, c, _ = rig("rect5")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    before = transport.forces.copy()
    with pytest.raises(CommanderError, match="upload program.*armed or flying"):
        c.upload_program([(0.0, Trajectory(kind="hover", z=1.5))])
    c.pump(0.2)
    assert modes(transport) == ["flying"] * 2
    np.testing.assert_allclose(transport.forces, before, atol=1e-3)  # still holding z = 1
    with pytest.raises(CommanderError, match="configure.*armed or flying"):
        c.configure()


def test_a_silent_host_disarms_an_armed_module() -> None:
    transport, c, _ = rig("rect5")
    ready(transport, c)
    c.arm()
    transport.advance(Limits.default().host_timeout_us / 1e6 + 0.1)  # no packets at all
    assert modes(transport) == ["synced"] * 2


def test_a_silent_host_in_flight_ends_in_motors_off() -> None:
    transport, c, _ = rig("rect5")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    transport.advance(0.5)  # the host (and so the mocap) goes quiet
    assert modes(transport) == ["failsafe"] * 2
    transport.advance(4.5)
    np.testing.assert_array_equal(transport.forces, 0.0)


def test_the_program_ends_with_a_landing() -> None:
    transport, c, _ = rig("rect5")
    ready(transport, c, program=[(1.0, Trajectory(kind="hover", z=1.0))])
    c.arm()
    c.start(0.2)
    c.pump(0.6)
    assert modes(transport) == ["flying"] * 2
    c.pump(1.0)
    assert modes(transport) == ["landing"] * 2


def test_garbage_never_changes_state_and_is_counted() -> None:
    m = ModuleRuntime()
    rng = np.random.default_rng(0)
    before = m.status()
    bad = 0
    for _ in range(2000):
        packet = bytes(rng.integers(0, 256, rng.integers(0, 40), dtype=np.uint8))
        if m.receive(packet, 1000) != 0:
            bad += 1
        m.step(1000)
        m.pop_tx()
    after = m.status()
    assert after.mode == before.mode == "idle"
    assert not after.configured and not after.has_program
    assert after.rx_errors >= bad - 5  # a handful of random packets are valid (a status request, say)
    assert bad > 1900


def test_chunks_out_of_order_and_bad_crc_are_refused_with_replies() -> None:
    m = ModuleRuntime()
    blob = P.encode_config(preset_structure("helix4"), 0)
    assert m.receive(P.UploadBegin(P.UPLOAD_CONFIG, len(blob), P.crc32(blob) ^ 1).encode(), 10) == 0
    parts = P.chunks(P.UPLOAD_CONFIG, blob)
    assert m.receive(parts[1].encode(), 20) == -44
    m.receive(parts[0].encode(), 30)
    assert m.receive(parts[0].encode(), 40) == 0  # a retry: acknowledged again, not appended
    for part in parts[1:]:
        assert m.receive(part.encode(), 50) == 0
    assert m.receive(P.UploadCommit(P.UPLOAD_CONFIG).encode(), 60) == -45
    replies = [P.decode(p) for p in m.pop_tx()]
    assert isinstance(replies[1], P.ChunkAck) and replies[1].code == -44 and replies[1].seq == 0
    assert isinstance(replies[-1], P.CommitResult) and replies[-1].code == -45
    assert not m.status().configured


def test_a_lost_commit_reply_is_answered_again() -> None:
    m = ModuleRuntime()
    blob = P.encode_config(preset_structure("helix4"), 0)
    m.receive(P.UploadBegin(P.UPLOAD_CONFIG, len(blob), P.crc32(blob)).encode(), 10)
    for part in P.chunks(P.UPLOAD_CONFIG, blob):
        m.receive(part.encode(), 20)
    m.receive(P.UploadCommit(P.UPLOAD_CONFIG).encode(), 30)
    first = m.pop_tx()[-1]
    assert m.receive(P.UploadCommit(P.UPLOAD_CONFIG).encode(), 40) == 0
    assert m.pop_tx() == [first]
    assert P.decode(first).code == 0  # type: ignore[attr-defined]


def test_unicast_only_transport_works_the_same() -> None:
    transport, c, _ = rig("rect5", broadcast=False, seed=2)
    ready(transport, c)
    c.arm()
    c.start(0.3)
    c.pump(0.6)
    assert modes(transport) == ["flying"] * 2


def test_clock_agreement_after_two_seconds_of_broadcast_sync() -> None:
    """The issue's requirement, asserted loosely here; make bench measures it over many seeds."""
    transport, c, _ = rig("rect6", seed=11)
    c.configure()
    report = c.sync(2.0)
    skews, host = [], []
    for _ in range(50):
        c.pump(0.02)
        errors = [m.status().structure_time_us - transport.last_step_us for m in transport.modules]
        skews.append(max(errors) - min(errors))
        host += [abs(e) for e in errors]
    assert max(skews) < 300
    assert max(host) < 1000
    assert math.isfinite(report.skew_us) and report.skew_us < 1000


def test_times_near_the_top_of_the_clock_are_refused_not_overflowed() -> None:
    """A fuzz find: a beacon stamped near 2^63 us overflowed the clock filter's arithmetic."""
    m = ModuleRuntime()
    assert m.receive(P.SyncBeacon(1, 1000, 0).encode(), 5000) == 0
    assert m.receive(P.SyncBeacon(2, 2**63 + 5).encode(), 6000) == -43
    assert m.receive(P.SyncBeacon(3, 2**62).encode(), 7000) == -43
    assert m.status().rx_errors == 2


@pytest.mark.parametrize("latency_ms", [10, 40])
def test_the_estimate_compensates_mocap_latency_and_tracks_velocity(latency_ms: int) -> None:
    """Poses of a structure moving at 0.5 m/s, each arriving latency_ms late but stamped when taken."""
    transport, c, _ = rig("rect5", seed=4)
    c.configure()
    c.sync(2.0)
    velocity = np.array([0.5, -0.2, 0.1])
    t0 = transport.now_us()

    def moving(now_us: int) -> Pose:
        taken = now_us - latency_ms * 1000
        return Pose(taken, np.array([0.0, 0.0, 1.0]) + velocity * (taken - t0) / 1e6, np.array([1.0, 0, 0, 0]))

    c.mocap = moving
    c.pump(3.0)
    s = transport.modules[0].status()
    truth_now = np.array([0.0, 0.0, 1.0]) + velocity * (transport.last_step_us - t0) / 1e6
    lag = np.linalg.norm(velocity) * latency_ms / 1000
    assert np.linalg.norm(s.pos - truth_now) < 0.1 * lag + 0.002, "not lagging by the latency"
    np.testing.assert_allclose(s.vel, velocity, atol=0.02)


def test_a_pose_the_packet_cannot_carry_is_dropped_and_the_modules_failsafe() -> None:
    transport, c, mocap = rig("rect5")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    mocap.pos = np.array([40.0, 0.0, 1.0])  # beyond the int16 millimetres
    c.pump(0.3)
    assert c.mocap_rejected > 10
    assert modes(transport) == ["failsafe"] * 2


def test_status_counts_the_poses_that_arrive_and_the_oldest_on_arrival() -> None:
    """STATUS bytes 25..27: poses received (mod 256) and the oldest on arrival since the last STATUS, 0.1 ms."""
    transport, c, mocap = rig("rect5", seed=4)
    ready(transport, c)
    c.pump(1.0)
    c.refresh_status()
    first = {i: s.poses_rx for i, s in c.statuses.items()}
    sent0 = c.streams.poses_sent
    c.pump(1.0)
    c.refresh_status()
    sent = c.streams.poses_sent - sent0
    assert sent > 100
    for i, s in c.statuses.items():
        got = (s.poses_rx - first[i]) & 0xFF
        assert sent - 2 <= got <= sent + 2  # no loss: all of them, give or take those in flight at each end
        assert 105 <= s.pose_age_max_100us <= 150  # 10 ms of mocap latency, 1..4 ms of link, within the clock's error
        assert s.pose_age_max_100us == 0 or s.pose_age_max_100us * 100 >= MOCAP_LATENCY_US
    # late poses show in the next STATUS; one after that forgets them
    late = 40_000
    c.mocap = lambda now: Pose(now - late, mocap.pos.copy(), mocap.quat)
    c.pump(0.25)
    c.refresh_status()
    assert all(s.pose_age_max_100us >= 400 for s in c.statuses.values())
    c.mocap = mocap
    c.pump(0.05)
    c.refresh_status()
    c.pump(0.3)
    c.refresh_status()
    assert all(s.pose_age_max_100us < 200 for s in c.statuses.values())
    # none at all: the count stands still, and the commander's delivery figure says so
    mocap.on = False
    c.pump(0.1)  # those on their way arrive
    c.refresh_status()
    before = {i: s.poses_rx for i, s in c.statuses.items()}
    c.pump(0.5)
    c.refresh_status()
    assert {i: s.poses_rx for i, s in c.statuses.items()} == before
    mocap.on = True
    assert all(c.pose_delivery(i)[0] > 0.9 for i in range(2))


def test_the_commander_sees_a_module_whose_poses_are_lost() -> None:
    """Poses to module 2 lost on its link (its STATUS says so); module 1's arrive."""
    transport, c, _ = rig("rect5", seed=5, broadcast=False)
    ready(transport, c)
    lossy = transport.links[1]
    transport.links[1] = Link(lossy.latency_us, lossy.jitter_us, lossy.broadcast_spread_us, 0.5, lossy.drift_ppm,
                              lossy.boot_offset_us)  # fmt: skip
    for _ in range(10):
        c.pump(0.2)
        c.refresh_status()
    good, bad = c.pose_delivery(0)[0], c.pose_delivery(1)[0]
    assert good > 0.95 and 0.3 < bad < 0.7, (good, bad)
    assert c.delivery[1].delivered() < 0.7 < c.delivery[0].delivered()

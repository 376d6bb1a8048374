"""A rotor that stops: the announcement, the reallocation, the detection, and the flight that survives it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hmodquad.protocol as P
from case_report import report
from hmodquad.cli import main
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.runner import run
from test_module import ready, rig

ERR_RANGE, ERR_NO_CONFIG, ERR_LENGTH = -43, -52, -40


def test_codec_round_trips() -> None:
    for msg in (P.RotorFailed(0x10), P.RotorReport(1, 1, 3, 100, 100, 100, 5210)):
        assert P.decode(msg.encode()) == msg
    status = P.Status(4, 0, 31, 1, 10, 900, 8, 0, 0, 123456, -60, 200, 431, 0x11, 1)
    assert len(status.encode()) == 30 and P.decode(status.encode()) == status


def test_every_module_reallocates_at_its_next_step() -> None:
    """"within two control steps of hearing it": the very next step leaves the rotor out."""
    transport, c, mocap = rig("rect6")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(1.0)
    assert all(m.status().mode == "flying" for m in transport.modules)
    assert transport.modules[1].status().forces[0] > 0.1
    packet = P.RotorFailed(1 << 4).encode()
    for i, m in enumerate(transport.modules):  # heard by every module at one instant, then one step
        assert m.receive(packet, transport.local_us(i)) == 0
        m.step(transport.local_us(i) + 2000)
    for m in transport.modules:
        assert m.status().failed_rotors == 1 << 4
    assert transport.modules[1].status().forces[0] == 0.0  # module 2's M1: nothing
    assert transport.modules[1].status().forces[1] > 0.1  # the others carry on


def test_announcement_through_the_commander_reaches_every_module_over_a_lossy_link() -> None:
    transport, c, _ = rig("rect6", loss=0.3, seed=3)
    ready(transport, c)
    c.announce_failed_rotors(1 << 4, wait_s=1.0)
    assert [m.status().failed_rotors for m in transport.modules] == [16] * 4
    assert c.failed_rotors == 16
    with pytest.raises(Exception):
        c.announce_failed_rotors(1 << 16)  # rect6 has 16 rotors: 0..15
    c.configure()  # a new configuration counts every rotor again, on both sides
    assert [m.status().failed_rotors for m in transport.modules] == [0] * 4 and c.failed_rotors == 0


def test_refusals_keep_the_last_mask() -> None:
    transport, c, _ = rig("rect6")
    m = transport.modules[0]
    assert m.receive(P.RotorFailed(1).encode(), transport.local_us(0)) == ERR_NO_CONFIG  # not configured
    ready(transport, c)
    now = transport.local_us(0)
    assert m.receive(P.RotorFailed(1 << 16).encode(), now) == ERR_RANGE  # beyond the structure's rotors
    assert m.receive(bytes((1, 0x50, 1, 0, 0)), now) == ERR_LENGTH
    assert m.receive(P.RotorFailed(0b11).encode(), now) == 0
    assert m.status().failed_rotors == 0b11
    assert m.receive(P.RotorFailed(0).encode(), now) == 0  # on the ground a rotor may be given back
    assert m.status().failed_rotors == 0
    m.receive(P.RotorFailed(0b1).encode(), now)
    c.arm()
    c.start(0.2)
    c.pump(0.5)
    now = transport.local_us(0)
    assert m.receive(P.RotorFailed(0).encode(), now) == 0  # in flight: never given back (the set is kept)
    assert m.status().failed_rotors == 0b1
    assert m.receive(P.RotorFailed(0b101).encode(), now) == 0  # but it may grow
    assert m.status().failed_rotors == 0b101


def test_reported_announced_and_flown_rect6_loses_module_2_m1_at_5_s() -> None:
    """The issue's case: the owner detects it, the commander announces it, the rectangle is landed."""
    r = run(preset_structure("rect6"), preset_trajectory("rect6"), 22.0, fail_rotors=[(1, 0, 5.0)], seed=2)
    assert all(m == "flying" for m in r.modes)
    assert all(m.failed_rotors == 1 << 4 for m in r.modules)  # every module left it out
    assert r.rotor_reports and all(i == 1 and bits == 1 for i, bits, _ in r.rotor_reports)  # only the owner, only M1
    assert r.metrics["detect_latency_s"] < 0.2
    assert r.metrics["pos_rmse_m"] <= 0.05, r.metrics
    c = r.columns
    after = c["t"] >= 5.0
    err = np.sqrt(sum((c[k] - c[k + "_ref"]) ** 2 for k in "xyz"))
    report(f"rect6, module 2's M1 stopped at 5 s: reported after {1e3 * r.metrics['detect_latency_s']:.0f} ms, "
           f"RMSE {1e3 * r.metrics['pos_rmse_m']:.1f} mm over the flight, max {1e3 * err[after].max():.1f} mm after it")  # fmt: skip


def test_without_reallocation_the_papers_law_loses_the_rectangle() -> None:
    """The same failure with nobody told: the pseudo-inverse keeps using the dead rotor."""
    r = run(preset_structure("rect6"), preset_trajectory("rect6"), 12.0, fail_rotors=[(1, 0, 5.0)], seed=2,
            announce=False)  # fmt: skip
    assert r.metrics["pos_rmse_m"] > 0.03
    report(f"rect6, module 2's M1 stopped at 5 s, not announced: RMSE {1e3 * r.metrics['pos_rmse_m']:.1f} mm, "
           f"attitude {r.metrics['att_rmse_deg']:.1f} deg")  # fmt: skip


def test_no_false_alarm_in_the_papers_experiments() -> None:
    for name in ("helix4", "rect5", "rect6"):
        r = run(preset_structure(name), preset_trajectory(name), 8.0, seed=5)
        assert r.rotor_reports == [], name
        assert all(m.rotors_detected == 0 for m in r.modules)


@pytest.mark.parametrize("bad", ["2:5@1", "0:1@1", "2:1@-1", "2:1", "2:1@nan"])
def test_cli_names_a_bad_fail_rotor(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "rect6", "--fail-rotor", bad, "--duration", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fail-rotor" in err[0]


def test_cli_sim_fails_a_rotor(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "rect6", "--fail-rotor", "2:1@2", "--duration", "4"]) == 0
    out = capsys.readouterr().out
    assert "module 2 M1 stopped at 2 s" in out and "ms later" in out


def fly_from_the_floor(name: str, dead: tuple[int, ...] = (), imperfections: object = None, seed: int = 1,
                       flight_s: float = 9.5) -> tuple[object, object, object]:  # fmt: skip
    """Stand `name` on the floor (as the bridge starts), stop the rotors `dead` before anything moves, take
    off over 3 s to its trajectory's start, fly it and land on the floor: (commander, transport, world)."""
    from hmodquad.commander import Commander
    from hmodquad.fly import takeoff_segment
    from hmodquad.sim.cworld import CWorld
    from hmodquad.sim.transport import SimTransport
    from hmodquad.sim.world import Imperfections, radio_links
    from hmodquad.structure import build

    spec = preset_structure(name)
    s = build(spec)
    imp = Imperfections() if imperfections is None else imperfections
    world = CWorld(s, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), imperfections=imp, seed=seed)
    w = world._w  # standing on the floor, as the bridge starts
    w.held, w.has_ground, w.on_ground, w.ground_z = False, True, True, 0.0
    for c in range(len(s.max_thrust)):
        w.thrust[c] = 0.0
    for c in dead:
        world.fail_rotor(c, 1)  # dead from the world's first microsecond: on the floor, before arming
    transport = SimTransport(world, radio_links(imp, len(spec.modules), seed))
    c = Commander(transport, spec, mocap=world.mocap)
    c.configure()
    trajectory = preset_trajectory(name)
    c.upload_program([(3.0, takeoff_segment(np.zeros(3), trajectory, 3.0)), (6.0, trajectory)])
    c.sync(2.0)
    c.arm()
    c.start(0.3)
    c.pump(flight_s)
    c.refresh_status()
    return c, transport, world


def test_no_false_alarm_taking_off_from_and_landing_on_the_floor() -> None:
    """On the floor the floor takes up what the rotors give: the watch starts only once airborne."""
    c, transport, world = fly_from_the_floor("rect6")  # take-off, 6 s of rectangle, then the landing down to the floor
    assert c.rotor_reports == [] and c.failed_rotors == 0
    assert all(m.status().rotors_detected == 0 for m in transport.modules)
    assert world.pose_at(transport.now_us())[0][2] > 0.5  # it flew


def test_the_bridge_takes_the_same_failures() -> None:
    """hmodquad bridge --fail-rotor: the rotor stops at T s of the bridge's log time (its world's clock)."""
    from hmodquad.sim.bridge import Bridge
    from hmodquad.sim.bridge_session import free_port_base
    from hmodquad.sim.world import Imperfections

    b = Bridge(preset_structure("rect6"), port=free_port_base(4), imperfections=Imperfections.ideal(),
               fail_rotors=[(1, 0, 5.0), (3, 3, 7.5)])  # fmt: skip
    try:
        fail = list(b.world._w.rotor_fail_us)
        assert fail[4] == 5_000_000 and fail[15] == 7_500_000
        assert sum(1 for v in fail if v) == 2
    finally:
        b.close()
    assert main(["bridge", "rect6", "--fail-rotor", "5:1@2", "--duration", "1"]) == 2


def test_a_commander_that_restarts_in_flight_can_still_announce_a_second_failure() -> None:
    """Review (issue 13): the host process dies and a new commander takes over a flying structure.

    It knows nothing of the rotor already out; its announcement of a second one names only that one.
    Every module refused it (HMQ_ERR_BUSY: it would give the first rotor back), the new commander
    retried for ever, and the second rotor stayed in every allocation. In flight a module adds the
    announced rotors to its set instead: still never giving one back.
    """
    from hmodquad.commander import Commander

    transport, c, mocap = rig("rect6")
    ready(transport, c)
    c.arm()
    c.start(0.2)
    c.pump(1.0)
    c.announce_failed_rotors(1 << 4, wait_s=1.0)
    assert [m.status().failed_rotors for m in transport.modules] == [1 << 4] * 4
    restarted = Commander(transport, preset_structure("rect6"), mocap=mocap)  # the host came back
    restarted.announce_failed_rotors(1 << 9, wait_s=1.0)
    assert [m.status().failed_rotors for m in transport.modules] == [(1 << 4) | (1 << 9)] * 4
    assert all(m.status().mode == "flying" for m in transport.modules)


@pytest.mark.parametrize("late", ["2:1@1e30", "2:1@18446744073711.6", "2:1@3"])
def test_cli_refuses_a_failure_after_the_run(late: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Review (issue 13): a time beyond the run was taken, and one beyond 2^64 us wrapped in the world's
    uint64: `--fail-rotor 2:1@1e30` stopped the rotor at the start (84 mm RMSE instead of 0.8) while sim
    printed "module 2 M1 stopped at 1e+30 s"."""
    assert main(["sim", "rect6", "--fail-rotor", late, "--duration", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fail-rotor" in err[0]


def test_the_world_refuses_a_failure_time_its_clock_cannot_hold() -> None:
    from hmodquad.sim.cworld import CWorld
    from hmodquad.structure import build

    world = CWorld(build(preset_structure("rect6")), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]), seed=1)
    with pytest.raises(ValueError):
        world.fail_rotor(4, 2**64)  # a uint64 would keep 0: the rotor would stop at once
    assert list(world._w.rotor_fail_us)[4] == 0


@pytest.mark.parametrize("t_fail", [0.3, 0.45])
def test_a_rotor_that_stops_while_the_watch_settles_is_found(t_fail: float) -> None:
    """Review (issue 13): a rotor that stopped in the watch's first HMQ_DETECT_SETTLE_S (0.5 s after it
    starts: in flight, after lift-off) went into the residual's baseline, which fills quickly then, and
    was never found: rect6 flew the rest of its flight on the dead rotor (83 mm RMSE instead of 3 mm)."""
    r = run(preset_structure("rect6"), preset_trajectory("rect6"), 6.0, fail_rotors=[(1, 0, t_fail)], seed=2)
    assert r.rotor_reports and all(i == 1 and bits == 1 for i, bits, _ in r.rotor_reports)
    assert all(m.failed_rotors == 1 << 4 for m in r.modules)
    assert r.metrics["pos_rmse_m"] <= 0.02, r.metrics


@pytest.mark.xfail(strict=True, reason="a rotor dead before the watch starts goes into its baseline")
@pytest.mark.parametrize("t_fail", [0.0, 0.1])
def test_a_rotor_dead_before_the_watch_fills_its_baseline_is_found(t_fail: float) -> None:
    """Review (issue 13): a rotor already dead when the watch starts (t = 0: it starts with the flight) or
    dead in its first HMQ_DETECT_FILL_S went into the residual's baseline as a steady mismatch and was never
    reported: rect6 flew on with the allocation still counting on it (83 mm RMSE, 6.8 deg)."""
    r = run(preset_structure("rect6"), preset_trajectory("rect6"), 6.0, fail_rotors=[(1, 0, t_fail)], seed=2)
    assert r.rotor_reports and all(i == 1 and bits == 1 for i, bits, _ in r.rotor_reports)
    assert all(m.failed_rotors == 1 << 4 for m in r.modules)
    assert r.metrics["pos_rmse_m"] <= 0.02, r.metrics
    report(f"rect6, module 2's M1 dead at {t_fail} s: reported at {r.rotor_reports[0][2]:.3f} s, "
           f"RMSE {1e3 * r.metrics['pos_rmse_m']:.1f} mm")


@pytest.mark.xfail(strict=True, reason="a rotor dead before the watch starts goes into its baseline")
def test_a_rotor_dead_on_the_floor_is_found_after_lift_off() -> None:
    """The same from the floor: module 2's M1 dead before arming (unplugged, a broken propeller). The watch
    starts at 0.1 m on the take-off with the rotor already dead in its residual: nothing was reported."""
    c, transport, world = fly_from_the_floor("rect6", dead=(4,))
    assert [i for i, _, _ in c.rotor_reports] and all(i == 1 and r.rotors == 1 for i, r, _ in c.rotor_reports)
    assert c.failed_rotors == 1 << 4
    assert all(m.status().failed_rotors == 1 << 4 for m in transport.modules)
    assert world.pose_at(transport.now_us())[0][2] > 0.5  # it flew


@pytest.mark.parametrize("kw, seed", [
    ({"mass_error": 0.04, "com_offset_m": 0.004, "rotor_thrust_error": 0.05}, 2),
    ({"mass_error": 0.04, "com_offset_m": 0.006}, 2),
    ({"rotor_thrust_error": 0.0095, "rotor_tilt_error_deg": 0.27, "mass_error": 0.054, "inertia_error": 0.15,
      "com_offset_m": 0.0045}, 57),
])  # fmt: skip
def test_no_false_alarm_at_take_off_with_a_mass_error_of_about_one_rotor(kw: dict, seed: int) -> None:
    """Kept from the review of a check at the fill's end (taken out, docs/allocation.md): the false-alarm test took the top of each range (+10 % mass is 1.6 rotors of rect6, beyond
    HMQ_DETECT_FILL_MAX_DEFICIT); a mass error of about one rotor's share with a few mm of centre-of-mass offset
    (campaigns/robustness.yaml: mass 0-10 %, offset 0-5 mm, thrust 0-5 %) made a good rotor reported dead 0.24 s
    into rect6's flight and left out of every module's allocation. In a random draw of all five differences
    together inside the campaign's ranges, 2 of 60 rect6 flights (seed 7) did so; rect5 and helix4 0 of 60."""
    from hmodquad.sim.world import Imperfections

    r = run(preset_structure("rect6"), preset_trajectory("rect6"), 1.5, imperfections=Imperfections(**kw), seed=seed)
    assert r.rotor_reports == [], (kw, seed, r.rotor_reports)
    assert all(m.failed_rotors == 0 for m in r.modules)


@pytest.mark.parametrize("seed", [2, 3])
def test_no_false_alarm_at_take_off_on_grid8_with_a_centre_of_mass_offset(seed: int) -> None:
    """Review (issue 13): the false-alarm flights were helix4, rect5 and rect6 only; the examples' structures were
    not flown. grid8 hovering with the default sensors and a 5 mm offset alone (2 of 4 seeds)."""
    from hmodquad.sim.world import Imperfections
    from hmodquad.structure_file import load_structure_file
    from hmodquad.trajectory_spec import parse_trajectory_spec

    spec = load_structure_file(Path(__file__).resolve().parents[1] / "examples" / "grid8.yaml")
    r = run(spec, parse_trajectory_spec("hover:z=1"), 1.5, imperfections=Imperfections(com_offset_m=0.005), seed=seed)
    assert r.rotor_reports == [], r.rotor_reports
    assert all(m.failed_rotors == 0 for m in r.modules)


@pytest.mark.parametrize("c", [14, 23, 28])
def test_a_rotor_dead_at_the_start_of_grid8_is_not_mistaken_for_its_neighbour(c: int) -> None:
    from hmodquad.structure_file import load_structure_file
    from hmodquad.trajectory_spec import parse_trajectory_spec

    spec = load_structure_file(Path(__file__).resolve().parents[1] / "examples" / "grid8.yaml")
    r = run(spec, parse_trajectory_spec("hover:z=1"), 1.5, fail_rotors=[(c // 4, c % 4, 0.0)], seed=c)
    named = 0
    for i, bits, _ in r.rotor_reports:
        named |= bits << (4 * i)
    assert named & ~(1 << c) == 0, (c, r.rotor_reports)  # no good rotor named (missing the dead one is the old gap)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_false_alarm_at_take_off_with_a_saturated_start(seed: int) -> None:
    """A start the rotors cannot fly (refused before flight; flown with --force): with the allocation at its
    bounds, what the rotors cannot give looked like a good rotor that stopped (module 1's M1, module 3's M4,
    0.66-0.9 s in) until the deficit got its upper bound, HMQ_DETECT_MAX_DEFICIT: it grows through 1.1 .. 5
    there, a stopped rotor shows 1."""
    from hmodquad.trajectory_spec import parse_trajectory_spec

    traj = parse_trajectory_spec("rectangle:z=1,length=1,width=0.6,period=3,corner=0.1,ramp=0")
    r = run(preset_structure("rect6"), traj, 1.5, seed=seed)
    assert r.rotor_reports == [], r.rotor_reports


def test_no_false_alarm_at_take_off_on_a_pair_at_the_top_of_the_campaigns_ranges() -> None:
    from hmodquad.sim.world import Imperfections
    from hmodquad.structure_file import load_structure_file
    from hmodquad.trajectory_spec import parse_trajectory_spec

    spec = load_structure_file(Path(__file__).resolve().parents[1] / "examples" / "pair-cf2.yaml")
    imp = Imperfections(mass_error=0.1, com_offset_m=0.005, rotor_thrust_error=0.05, rotor_tilt_error_deg=1.0,
                        inertia_error=0.2)  # fmt: skip
    r = run(spec, parse_trajectory_spec("hover:z=1"), 1.5, imperfections=imp, seed=2)
    assert r.rotor_reports == [], r.rotor_reports

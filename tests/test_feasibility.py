"""Trajectories checked before flight against what the rotors can give (hmodquad.feasibility)."""

import numpy as np
import pytest

from case_report import report
from hmodquad.allocation import hover_wrench
from hmodquad.cli import main
from hmodquad.commander import Commander, InfeasibleProgram, Pose
from hmodquad.feasibility import check_program, required_wrenches
from hmodquad.loopback import Link, LoopbackTransport
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.structure import build
from hmodquad.trajectory import Trajectory
from hmodquad.trajectory_spec import parse_trajectory_spec

RECT = "rectangle:length=1.2,width=0.8,period={},z=1,corner=0.3"


def test_a_still_reference_needs_the_hover_wrench() -> None:
    for name in ("helix4", "rect5", "rect6"):
        s = build(preset_structure(name))
        t, w = required_wrenches(s, [(2.0, Trajectory(kind="hover", z=1.0))])
        np.testing.assert_allclose(w, np.tile(hover_wrench(s), (len(t), 1)), atol=1e-4)


def test_the_torque_is_the_attitude_references_own_motion() -> None:
    """6 DOF holds ^W R_S = Rot(z, yaw): the torque is I (0, 0, yaw acceleration) + w x I w, w = (0, 0, rate)."""
    s = build(preset_structure("rect6"))
    traj = parse_trajectory_spec("circle:z=1,radius=0.3,period=8,yaw_rate=40,ramp=2")
    t, w = required_wrenches(s, [(0.0, traj)], horizon_s=4.0)
    rate = np.array([traj.evaluate(x).yaw_rate for x in t])
    omega = np.column_stack([np.zeros_like(rate), np.zeros_like(rate), rate])
    expected = np.gradient(omega, t, axis=0) @ s.inertia.T + np.cross(omega, omega @ s.inertia.T)
    inner = (t > 0.05) & (t < 3.95)  # central differences inside
    err = np.abs(w[inner, 3:] - expected[inner]).max(axis=1) / np.abs(expected).max()
    # two numerical derivatives of float32 references (R_des vs the yaw rate) differ at the ramp's end kink
    assert np.mean(err < 2e-3) > 0.99 and err.max() < 0.2
    assert np.abs(expected[:, 2]).max() > 1e-4  # the ramp's yaw acceleration is there to see


def test_the_papers_experiments_are_feasible() -> None:
    for name in ("helix4", "rect5", "rect6"):
        v = check_program(build(preset_structure(name)), [(0.0, preset_trajectory(name))], horizon_s=22.0)
        assert v.feasible, v.describe()


def test_rect6_at_period_4_is_refused_naming_time_and_axis() -> None:
    s = build(preset_structure("rect6"))
    assert check_program(s, [(0.0, parse_trajectory_spec(RECT.format(6)))], horizon_s=22.0).feasible
    v = check_program(s, [(0.0, parse_trajectory_spec(RECT.format(4)))], horizon_s=22.0)
    assert not v.feasible and v.axis == "f_x" and 0.0 <= v.time_s < 1.0
    assert "f_x" in v.describe() and "t = " in v.describe()
    report(f"rect6 period 4: {v.describe()}")


def test_cli_sim_refuses_with_one_line_and_force_flies(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["sim", "--structure", "rect6", "--trajectory", RECT.format(4), "--duration", "2"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "t = 0.08 s" in err[0] and "f_x" in err[0] and "--force" in err[0]
    assert main([*args, "--force", "--json", "--ideal"]) == 0


def test_cli_fly_refuses_before_connecting(capsys: pytest.CaptureFixture[str]) -> None:
    uris = ",".join(f"udp://127.0.0.1:{9 + i}" for i in range(4))  # nothing listens: it must not get that far
    code = main(["fly", "rect6", "--uris", uris, "--mocap", "mavlink:udpin:127.0.0.1:9", "--trajectory", RECT.format(4),
                 "--connect-timeout", "0.5"])  # fmt: skip
    assert code == 2
    assert "f_x" in capsys.readouterr().err


def test_commander_refuses_and_uploads_nothing() -> None:
    spec = preset_structure("rect6")
    transport = LoopbackTransport([Link() for _ in spec.modules])
    c = Commander(transport, spec, mocap=lambda now: Pose(now - 10_000, [0, 0, 1.0], [1, 0, 0, 0]))
    c.configure()
    with pytest.raises(InfeasibleProgram) as e:
        c.upload_program([(0.0, parse_trajectory_spec(RECT.format(4)))], horizon_s=10.0)
    assert e.value.verdict.axis == "f_x"
    c.refresh_status()
    assert not any(st.flags & 2 for st in c.statuses.values())  # flag 2: a program
    c.upload_program([(0.0, parse_trajectory_spec(RECT.format(4)))], check=False)  # the operator's --force
    c.refresh_status()
    assert all(st.flags & 2 for st in c.statuses.values())


def test_rect6_at_period_6_tracks_under_4_cm() -> None:
    from hmodquad.sim.runner import run

    r = run(preset_structure("rect6"), parse_trajectory_spec(RECT.format(6)), 22.0, check=True)
    assert r.metrics["pos_rmse_m"] <= 0.04, r.metrics
    m = r.modules[0]
    report(f"rect6 period 6, 22 s: {1e3 * r.metrics['pos_rmse_m']:.1f} mm RMSE, rotors at a bound "
           f"{100 * r.metrics['saturation_fraction']:.1f} % of rotor steps; module 1 flew {m.bounded_steps} steps on "
           f"the bounded allocation, {m.short_steps} short of the wrench")  # fmt: skip


REPEATING = [
    "circle:z=1,radius=0.4,period=5,ramp=2",
    "rectangle:length=1.2,width=0.8,period=6,z=1,corner=0.3",
    "helix:radius=0.3,period_xy=7,period_z=7,z_min=0.6,z_max=1.2,ramp=1.5",
    "goto",  # not a spec of its own: a program's move between segments
]
GOTO = Trajectory(kind="goto", x=1.0, y=0.5, z=1.2, x0=0.0, y0=0.0, z0=1.0, period=4.0)


@pytest.mark.parametrize("spec", REPEATING)
def test_a_reference_said_to_repeat_repeats(spec: str) -> None:
    """The premise of sampling one period only (feasibility.repeats_after), held to the C trajectories."""
    from hmodquad.feasibility import repeats_after

    traj = GOTO if spec == "goto" else parse_trajectory_spec(spec)
    start = repeats_after(traj)
    assert start is not None
    rng = np.random.default_rng(1)
    times = start + rng.uniform(0.0, 12 * traj.period, 200)
    folded = start + np.mod(times - start, traj.period)
    a, b = traj.sample(times), traj.sample(folded)
    # float32 time near 100 s is good to 2^-24 * 100 = 6e-6 s; times the references' derivatives here
    # (speed < 2 m/s, acceleration < 5 m/s^2, jerk < 30 m/s^3) that is below 2e-4 in every field
    for key in ("pos", "vel", "acc"):
        np.testing.assert_allclose(a[key], b[key], atol=2e-4, err_msg=key)
    assert not np.allclose(traj.sample(times + 0.3 * traj.period)["pos"], a["pos"], atol=1e-2) or traj.kind == "goto"


def test_a_long_program_is_judged_on_one_period_with_the_same_verdict() -> None:
    s = build(preset_structure("rect6"))
    for period, feasible in ((6, True), (4, False)):
        traj = parse_trajectory_spec(RECT.format(period))
        short = check_program(s, [(0.0, traj)], horizon_s=22.0)
        long = check_program(s, [(0.0, traj)], horizon_s=3000.0)
        assert short.feasible == long.feasible == feasible
        assert (long.time_s, long.axis) == (short.time_s, short.axis)
        assert long.samples <= 2 * period / 0.01 + 2  # one period past the first loop, not 300,000 samples
    turning = parse_trajectory_spec("circle:z=1,radius=0.3,period=8,yaw_rate=40,ramp=2")
    t, _ = required_wrenches(s, [(0.0, turning)], horizon_s=40.0)
    assert len(t) == 4001  # a turning yaw repeats nothing: every sample is checked

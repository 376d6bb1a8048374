"""Trajectories: analytic derivatives against finite differences, continuity, shape, validation."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, strategies as st

from hmodquad.presets import preset_trajectory
from hmodquad.trajectory import Trajectory, TrajectoryError

# s, finite-difference step: truncation error ~ H^2/6 x the next derivative, rounding
# ~ (float32 time resolution x speed) / H; 10 ms balances both up to t = 60 s
H = 1e-2

# no ramp, or one long enough that its derivatives stay finite-difference friendly
ramps = st.just(0.0) | st.floats(0.5, 4)

trajectories = st.one_of(
    st.builds(
        Trajectory,
        kind=st.just("circle"),
        x=st.floats(-1, 1), y=st.floats(-1, 1), z=st.floats(0.3, 2),
        radius=st.floats(0.1, 1.0), period=st.floats(4, 20), ramp=ramps,
        yaw=st.floats(-3, 3), yaw_rate=st.floats(-1, 1),
    ),
    st.builds(
        Trajectory,
        kind=st.just("helix"),
        x=st.floats(-1, 1), y=st.floats(-1, 1),
        radius=st.floats(0.1, 1.0), period=st.floats(4, 20), ramp=ramps,
        z_min=st.floats(0.3, 1.0), z_max=st.floats(1.0, 2.0), period_z=st.floats(4, 20),
        yaw_rate=st.floats(-1, 1),
    ),
    st.builds(
        Trajectory,
        kind=st.just("rectangle"),
        x=st.floats(-1, 1), y=st.floats(-1, 1), z=st.floats(0.3, 2),
        length=st.floats(0.2, 2.0), width=st.floats(0.2, 2.0), period=st.floats(8, 30),
        corner=st.floats(0, 1),
    ),
    st.builds(
        Trajectory,
        kind=st.just("goto"),
        x0=st.floats(-1, 1), y0=st.floats(-1, 1), z0=st.floats(0, 0.5),
        x=st.floats(-1, 1), y=st.floats(-1, 1), z=st.floats(0.3, 2), period=st.floats(1, 10),
    ),
)


def central(traj: Trajectory, t: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = traj.evaluate(t - H), traj.evaluate(t + H)
    return (b.pos - a.pos) / (2 * H), (b.vel - a.vel) / (2 * H)


def joints(traj: Trajectory) -> list[float]:
    """Times where a higher derivative (jerk) jumps: ramp end, rectangle side starts and ends."""
    if traj.kind == "goto":
        return [traj.period]
    if traj.kind == "rectangle":
        q = traj.period / 4
        move = q * (1 + traj.corner)
        return [k * q for k in range(1, 40)] + [k * q + move for k in range(40)]
    return [traj.ramp] if traj.ramp > 0 else []


@given(trajectories, st.floats(0.02, 60.0))
def test_derivatives_match_finite_differences(traj: Trajectory, t: float) -> None:
    # a central difference across a jerk jump errs by ~jerk x H: stay clear of them
    assume(all(abs(t - tj) > 2 * H for tj in joints(traj)))
    traj.validate()
    r = traj.evaluate(t)
    dpos, dvel = central(traj, t)
    scale_v = max(1.0, float(np.abs(r.vel).max()))
    scale_a = max(1.0, float(np.abs(r.acc).max()))
    np.testing.assert_allclose(r.vel, dpos, atol=2e-3 * scale_v)
    np.testing.assert_allclose(r.acc, dvel, atol=1e-2 * scale_a)
    yaw_rate = (traj.evaluate(t + H).yaw - traj.evaluate(t - H).yaw) / (2 * H)
    assert r.yaw_rate == pytest.approx(yaw_rate, abs=2e-3)


@given(trajectories)
def test_starts_at_rest_when_ramped(traj: Trajectory) -> None:
    r0 = traj.evaluate(0.0)
    if traj.kind in ("rectangle", "goto") or traj.ramp > 0:
        np.testing.assert_allclose(r0.vel, 0, atol=1e-6)
        np.testing.assert_allclose(r0.acc, 0, atol=1e-6)
    # before the start: the start pose, at rest
    before = traj.evaluate(-1.0)
    np.testing.assert_allclose(before.pos, r0.pos, atol=1e-6)
    np.testing.assert_allclose(before.vel, 0, atol=1e-6)


@given(trajectories)
def test_velocity_and_acceleration_are_continuous(traj: Trajectory) -> None:
    """Across every joint: ramp end, rectangle side starts/ends, loop wrap."""
    for tj in [j for j in joints(traj) if j <= 2.5 * traj.period]:  # two loops and the wrap
        a, b = traj.evaluate(tj - 1e-4), traj.evaluate(tj + 1e-4)
        np.testing.assert_allclose(a.vel, b.vel, atol=1e-2 * max(1.0, float(np.abs(a.vel).max())))
        np.testing.assert_allclose(a.acc, b.acc, atol=5e-2 * max(1.0, float(np.abs(a.acc).max())))


def test_circle_geometry() -> None:
    traj = Trajectory(kind="circle", x=0.2, y=-0.1, z=1.2, radius=0.5, period=8.0, ramp=0.0)
    for t in np.linspace(0.01, 16, 33):
        r = traj.evaluate(float(t))
        assert math.hypot(r.pos[0] - 0.2, r.pos[1] + 0.1) == pytest.approx(0.5, abs=1e-5)
        assert r.pos[2] == pytest.approx(1.2)
        assert np.linalg.norm(r.vel) == pytest.approx(2 * math.pi * 0.5 / 8, rel=1e-4)
    np.testing.assert_allclose(traj.evaluate(0.0).pos, [0.7, -0.1, 1.2], atol=1e-6)


def test_ramp_reaches_full_speed_with_half_a_ramp_of_lag() -> None:
    ramped = Trajectory(kind="circle", radius=0.5, period=8.0, ramp=2.0)
    plain = Trajectory(kind="circle", radius=0.5, period=8.0, ramp=0.0)
    np.testing.assert_allclose(ramped.evaluate(5.0).pos, plain.evaluate(4.0).pos, atol=1e-5)


def test_helix_spans_z_range_with_its_period() -> None:
    traj = preset_trajectory("helix4")
    t = np.arange(0, 40, 0.01)
    z = traj.sample(t)["pos"][:, 2]
    assert z.min() == pytest.approx(0.45, abs=1e-4)
    assert z.max() == pytest.approx(0.95, abs=1e-4)
    # after the ramp, z repeats with period_z
    a, b = traj.evaluate(10.0), traj.evaluate(24.0)
    assert a.pos[2] == pytest.approx(b.pos[2], abs=1e-5)


def test_rectangle_shape_and_period() -> None:
    traj = Trajectory(kind="rectangle", x=0.0, y=0.0, z=1.0, length=0.8, width=0.6, period=20.0, corner=0.0)
    # sharp corners: at each quarter period the reference stops at a corner
    corners = [(-0.4, -0.3), (0.4, -0.3), (0.4, 0.3), (-0.4, 0.3), (-0.4, -0.3)]
    for k, (cx, cy) in enumerate(corners):
        r = traj.evaluate(5.0 * k)
        np.testing.assert_allclose(r.pos[:2], [cx, cy], atol=1e-5)
        np.testing.assert_allclose(r.vel, 0, atol=1e-6)
    rounded = traj.with_(corner=0.5)
    path = rounded.sample(np.arange(0, 60, 0.01))["pos"]
    assert path[:, 0].min() >= -0.4 - 1e-6 and path[:, 0].max() <= 0.4 + 1e-6
    assert path[:, 1].min() >= -0.3 - 1e-6 and path[:, 1].max() <= 0.3 + 1e-6
    # periodic after the first loop
    np.testing.assert_allclose(rounded.evaluate(23.0).pos, rounded.evaluate(43.0).pos, atol=1e-5)
    # rounded corners never stop after the first one
    speed = np.linalg.norm(rounded.sample(np.arange(6, 60, 0.01))["vel"], axis=1)
    assert speed.min() > 0.01


def test_goto_moves_from_start_to_end_and_holds() -> None:
    traj = Trajectory(kind="goto", x0=0.1, y0=0.2, z0=0.03, x=-0.5, y=0.0, z=1.0, period=3.0)
    np.testing.assert_allclose(traj.evaluate(0.0).pos, [0.1, 0.2, 0.03], atol=1e-6)
    np.testing.assert_allclose(traj.evaluate(1.5).pos, [-0.2, 0.1, 0.515], atol=1e-5)
    for t in (3.0, 10.0):
        r = traj.evaluate(t)
        np.testing.assert_allclose(r.pos, [-0.5, 0.0, 1.0], atol=1e-6)
        np.testing.assert_allclose(r.vel, 0, atol=1e-6)


def test_rect_presets_reference_attitude() -> None:
    r5 = preset_trajectory("rect5", pitch_deg=-5)
    assert r5.pitch == pytest.approx(math.radians(-5)) and r5.roll is None
    r6 = preset_trajectory("rect6")
    assert r6.pitch == 0.0 and r6.roll == 0.0
    assert preset_trajectory("helix4").pitch is None


def test_attitude_references_need_the_dof() -> None:
    t = Trajectory(kind="hover", pitch=0.1)
    t.validate(5)
    t.validate(6)
    with pytest.raises(TrajectoryError, match="DOF"):
        t.validate(4)
    roll = Trajectory(kind="hover", roll=0.1)
    roll.validate(6)
    with pytest.raises(TrajectoryError, match="DOF"):
        roll.validate(5)


@pytest.mark.parametrize(
    "change",
    [
        {"radius": 0.0, "kind": "circle"},
        {"period": -1.0, "kind": "circle"},
        {"z_min": 2.0, "z_max": 1.0, "kind": "helix"},
        {"corner": 1.5, "kind": "rectangle"},
        {"ramp": -1.0},
        {"x": float("nan")},
        {"pitch": math.radians(89.9)},
    ],
)
def test_bad_parameters_are_refused(change: dict) -> None:
    with pytest.raises(TrajectoryError):
        Trajectory(**change).validate()


def test_unknown_kind_is_refused() -> None:
    with pytest.raises(TrajectoryError, match="unknown trajectory"):
        Trajectory(kind="spiral").validate()

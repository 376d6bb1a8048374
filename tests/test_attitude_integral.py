"""The optional attitude integral (gains.kiR, hmq_module.h): what it integrates, where it stands still,
what bounds it, and what it does for a structure whose centre of mass is not where it was configured."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from module_driver import Driven

import hmodquad.protocol as P
from hmodquad.control import Gains
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.overrides import OverrideError, apply_gains
from hmodquad.sim.runner import run
from hmodquad.sim.world import Imperfections
from hmodquad.trajectory import Trajectory
from hmodquad.trajectory_spec import parse_trajectory_spec

KIR = (400.0, 400.0, 100.0)  # what docs/runtime.md measures with: a fifth of roll and pitch's bound, a quarter of yaw's
MAX_ALPHA = 100.0  # HMQ_ATT_INTEGRAL_MAX_ALPHA, rad/s^2


def rolled(deg: float) -> tuple[float, float, float, float]:
    a = math.radians(deg) / 2
    return (math.cos(a), math.sin(a), 0.0, 0.0)


def flying(kiR: tuple[float, float, float], at: tuple[float, float, float] = (0.0, 0.0, 1.0),
           structure: str = "rect6") -> Driven:
    """A structure whose F is S (rect6, rect5: a level pose is no attitude error) hovering at `at`, level."""
    d = Driven(spec=preset_structure(structure))
    d.rt.set_gains(replace(Gains.default(), kiR=kiR))
    d.take_off(at, [(0.0, Trajectory(kind="hover", z=at[2]))])
    return d


def alpha(d: Driven) -> np.ndarray:
    return np.array(d.status().integral_alpha)


def e_R(d: Driven) -> np.ndarray:
    """The attitude error the module controls on (its estimate against a level reference, F = S)."""
    w, x, y, z = d.status().quat / np.linalg.norm(d.status().quat)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    A = 0.5 * (R - R.T)
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


def test_it_integrates_the_attitude_error_at_kiR_per_axis() -> None:
    """Held rolled 2 deg, the integral adds -kiR e_R dt at every step, e_R the module's own (its estimate)."""
    d = flying(KIR)
    assert np.all(alpha(d) == 0.0)  # level until now
    expected = np.zeros(3)
    for k in range(250):  # 0.5 s, on run()'s schedule: a pose every 4 steps, a beacon every 25
        if k % 4 == 0:
            d.pose((0.0, 0.0, 1.0), rolled(2.0))
        if k % 25 == 0:
            d.beacon()
        d.step()
        expected += -np.array(KIR) * e_R(d) * 0.002  # the error this step controlled on (its estimate, after it)
    assert e_R(d)[0] == pytest.approx(math.sin(math.radians(2.0)), rel=0.05)  # the estimate follows the poses
    np.testing.assert_allclose(alpha(d), expected, rtol=0.02, atol=1e-4)
    assert alpha(d)[0] < -5.0 and d.mode == "flying"


def test_it_is_clamped_and_unwinds_at_once() -> None:
    d = flying((1900.0, 400.0, 100.0), structure="rect5")  # under roll's bound kR kw = 2100: the fastest wind-up
    d.run(2.0, lambda t: ((0.0, 0.0, 1.0), rolled(2.0)))  # 66 rad/s^3: past the clamp in 1.5 s
    assert alpha(d)[0] == -MAX_ALPHA
    d.run(0.2, lambda t: ((0.0, 0.0, 1.0), rolled(-2.0)))  # the other way: it leaves the clamp at once
    assert -MAX_ALPHA < alpha(d)[0] < -MAX_ALPHA + 0.2 * 1900 * math.sin(math.radians(2.0)) + 1e-3


def test_on_the_floor_it_stands_still() -> None:
    """Below land_z + 0.1 m the floor holds the attitude: an integral wound up there would kick at lift-off."""
    d = flying(KIR, at=(0.0, 0.0, 0.1))  # land_z 0.05: not airborne
    d.run(0.5, lambda t: ((0.0, 0.0, 0.1), rolled(5.0)))
    assert np.all(alpha(d) == 0.0)
    d.run(0.3, lambda t: ((0.0, 0.0, 0.2), rolled(5.0)))  # lifted: it integrates
    assert alpha(d)[0] < -1.0


def test_while_the_rotors_cannot_give_the_wrench_it_winds_no_further_and_is_kept_through_a_disturbance() -> None:
    d = flying(KIR)
    d.run(0.3, lambda t: ((0.0, 0.0, 1.0), rolled(5.0)))
    d.run(0.1, lambda t: ((0.0, 0.0, 1.0), rolled(20.0)))
    before, short0 = alpha(d), d.status().short_steps
    assert before[0] < -5.0
    d.run(0.2, lambda t: ((0.0, 0.0, 1.0), rolled(20.0)))
    assert d.status().short_steps - short0 == 100  # every step short: 20 deg asks more torque than there is
    assert np.array_equal(alpha(d), before)  # the error would wind it further: it stands still
    short0 = d.status().short_steps
    d.run(0.1, lambda t: ((0.0, 0.0, 1.0), rolled(-20.0)))
    assert d.status().short_steps - short0 == 50  # still short of the wrench at every step, the other way
    # the demand is the PD law's answer to -20 deg: unwinding the integral would only ask more of the rotors
    # (and lose the torque it learnt); it is kept
    assert np.array_equal(alpha(d), before)


def test_a_saturating_disturbance_of_either_sign_does_not_ratchet_the_integral_to_zero() -> None:
    """Saturated, an error that swings both ways about 0: an integral that could only shrink (never grow)
    would lose what it learnt to the half-waves against it; it is what it was before, but for the steps
    between the half-waves the rotors could follow (those integrate as unsaturated steps do)."""
    d = flying(KIR)
    d.run(0.5, lambda t: ((0.0, 0.0, 1.0), rolled(5.0)))
    before, short0 = alpha(d)[0], d.status().short_steps
    assert before < -10.0
    d.run(0.4, lambda t: ((0.0, 0.0, 1.0), rolled(20.0 if int(t / 0.05) % 2 == 0 else -20.0)))
    assert d.status().short_steps - short0 > 150 and d.mode == "flying"
    assert alpha(d)[0] <= before  # not drained toward 0 (c62cb98's rule left 0 here)


def test_an_integral_that_is_itself_what_the_rotors_cannot_give_still_unwinds() -> None:
    """rect6 with kiR_x at 1900 winds to what the rotors can give; held then at -1 deg (the error against
    the integral, the demand still the integral's) every step is short and it unwinds, as unsaturated."""
    d = flying((1900.0, 400.0, 100.0))
    d.run(2.0, lambda t: ((0.0, 0.0, 1.0), rolled(2.0)))
    wound, short0 = alpha(d)[0], d.status().short_steps
    assert wound < -50.0
    d.run(0.2, lambda t: ((0.0, 0.0, 1.0), rolled(-1.0)))
    assert d.status().short_steps - short0 == 100
    assert wound + 0.5 < alpha(d)[0] < wound + 0.2 * 1900 * math.sin(math.radians(1.0)) + 1e-3


def test_in_a_failsafe_it_is_applied_frozen() -> None:
    """The poses stop: it integrates no more, but the torque it took up (an offset centre of mass) stays
    applied: a twin without the integral, fed the same, commands other thrusts."""
    with_integral, without = flying(KIR), flying((0.0, 0.0, 0.0))
    for d in (with_integral, without):
        d.run(0.5, lambda t: ((0.0, 0.0, 1.0), rolled(2.0)))
        d.run(0.2)  # no poses: mocap timeout (0.1 s), failsafe
        assert d.mode == "failsafe"
    frozen = alpha(with_integral)
    assert frozen[0] < -4.0 and np.all(alpha(without) == 0.0)
    a = with_integral.run(0.3)
    b = without.run(0.3)
    assert np.array_equal(alpha(with_integral), frozen)
    assert not np.allclose(a[-1], b[-1], atol=1e-4)


def test_each_flight_starts_from_zero() -> None:
    d = flying(KIR)
    d.run(0.5, lambda t: ((0.0, 0.0, 1.0), rolled(2.0)))
    assert alpha(d)[0] < -1.0
    assert d.ack(P.Emergency()).code == 0 and d.mode == "emergency"
    assert d.ack(P.Disarm()).code == 0
    d.run(2.0, lambda t: ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)))  # on the ground, the estimate levels again
    assert np.abs(e_R(d)).max() < 1e-3
    assert alpha(d)[0] < -1.0  # kept until a new flight
    assert d.ack(P.Arm()).code == 0
    assert d.ack(P.Start(d.host_us() + 100_000)).code == 0
    d.run(0.1, lambda t: ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)))
    assert d.mode == "flying"
    assert np.abs(alpha(d)).max() < KIR[0] * 1e-3 * 0.1  # from 0, on what the level flight adds


def test_an_integral_at_its_loops_stability_bound_is_refused_with_the_axis_named() -> None:
    with pytest.raises(OverrideError, match=r"kiR_z = 400 must be below kR_z x kw_z = 400 \(the attitude loop"):
        apply_gains(Gains.default(), {"kiR": 400.0})
    with pytest.raises(OverrideError, match=r"ki_x = 24 must be below kp_x x kv_x = 24 \(the position loop"):
        apply_gains(Gains.default(), {"ki": 24.0})
    assert apply_gains(Gains.default(), {"kiR_x": 400.0, "kiR_y": 400.0, "kiR_z": 100.0}).kiR == KIR
    with pytest.raises(Exception, match="stability bound"):  # the core's own check, without the Python one
        replace(Gains.default(), kiR=(0.0, 0.0, 400.0)).to_c()


def test_it_takes_up_an_offset_centre_of_mass() -> None:
    """helix4 with its centre of mass 4.6 mm off (the robustness campaign's worst helix4 run): the PD law
    answers the torque with a steady 14 deg attitude error and flies 0.4 m off; the integral takes it up."""
    offset = replace(Imperfections(), com_offset_m=0.004613271033723761)
    spec, traj = preset_structure("helix4"), preset_trajectory("helix4")
    pd = run(spec, traj, 10.0, imperfections=offset, seed=84)
    pid = run(spec, traj, 10.0, imperfections=offset, seed=84, gains=replace(Gains.default(), kiR=KIR))
    assert pd.metrics["pos_rmse_m"] > 0.3 and pd.metrics["att_rmse_deg"] > 10.0
    assert pid.metrics["pos_rmse_m"] < 0.1 * pd.metrics["pos_rmse_m"] and pid.metrics["att_rmse_deg"] < 3.0


def test_the_bound_is_checked_in_float32_as_the_core_does() -> None:
    """23.9999999 is 24 in float32, at the bound kp_x kv_x = 24: named by the Python check, not refused
    by the core with its generic line."""
    with pytest.raises(OverrideError, match=r"ki_x = 24 must be below kp_x x kv_x = 24"):
        apply_gains(Gains.default(), {"ki_x": 23.9999999})


@pytest.mark.parametrize("poses", ["broadcast", "unicast_lossy"])
def test_the_modules_integrals_stay_together(poses: str) -> None:
    """Each module integrates its own estimate: a lasting difference between the estimates would make their
    integrals drift apart (a random walk or a ramp) and the modules fight. With a common motion capture
    they do not: the spread between rect6's four modules settles in the first seconds and is no larger
    after two minutes (0.9 / 1.0 rad/s^2 at 30 / 120 s, seed 0: 1 % of the clamp; broadcast poses, each
    module missing its own 1 %). Nor when each module gets each pose at its own time (unicast, a radio each,
    20 % of packets lost each way: every pose arrives, after 1.1 retransmissions on average, 21-25 ms old):
    0.8 / 0.7."""
    from hmodquad.sim.world import Imperfections

    g = replace(Gains.default(), kiR=KIR, ki=(3.0, 3.0, 3.0))
    link = {} if poses == "broadcast" else {"radios": 4, "broadcast": False,
                                            "imperfections": replace(Imperfections(), radio_loss=0.2)}  # fmt: skip
    spread = {}
    for seconds in (30.0, 120.0):
        r = run(preset_structure("rect6"), parse_trajectory_spec("hover:z=1"), seconds, seed=0, gains=g, **link)  # type: ignore[arg-type]
        a = np.array([m.integral_alpha for m in r.modules])
        assert all(m.mode == "flying" for m in r.modules)
        spread[seconds] = float((a.max(axis=0) - a.min(axis=0)).max())
    assert spread[120.0] < 1.5 * spread[30.0] and spread[120.0] < 0.05 * MAX_ALPHA, spread

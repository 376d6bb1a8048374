"""Flights with Bolt-like motors: the paper's experiments and the untuned structures of test_sim.py meet the same
bounds with a quadratic curve configured and simulated (board bolt: 16-bit commands, idle, the ESC's curve),
and a true curve unlike the configured one moves the flight by what the curves predict (the model is used)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hmodquad.control import Gains
from hmodquad.motor import MotorModel, command, thrust
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.runner import run
from hmodquad.sim.world import Imperfections
from hmodquad.structure import StructureSpec, build
from hmodquad.trajectory_spec import parse_trajectory_spec
from test_sim import SECONDS, UNTUNED, euler_after

BOLT_CURVE = (0.0, 0.25, 0.75)  # N at u: a brushless rotor, thrust ~ rpm^2 with some saturation; 1 N at full throttle
BOLT_IDLE = 7000 / 65535


def bolt_like(spec: StructureSpec, curve: tuple[float, float, float] = BOLT_CURVE) -> StructureSpec:
    """The same structure on Bolt boards with a quadratic motor curve (what examples/rect6-bolt.yaml says)."""
    motor = MotorModel.uniform(curve, BOLT_IDLE)
    modules = tuple(replace(m, params=replace(m.params, motor=motor, max_thrust=motor.max_thrust, board="bolt")) for m in spec.modules)
    return replace(spec, modules=modules, name=f"{spec.name}-bolt")


def test_helix4_on_bolts_tracks_with_s_pitched_about_minus_10_deg() -> None:
    r = run(bolt_like(preset_structure("helix4")), preset_trajectory("helix4"), SECONDS)
    assert r.metrics["pos_rmse_m"] <= 0.03, r.metrics
    assert abs(np.mean(euler_after(r.columns)[:, 1]) + 10.0) < 2.0


@pytest.mark.parametrize("pitch_deg", [0.0, -5.0])
def test_rect5_on_bolts_holds_its_pitch_while_translating(pitch_deg: float) -> None:
    r = run(bolt_like(preset_structure("rect5")), preset_trajectory("rect5", pitch_deg), SECONDS)
    assert r.metrics["pos_rmse_m"] <= 0.03, r.metrics
    pitch = euler_after(r.columns)[:, 1]
    assert math.sqrt(np.mean((pitch - pitch_deg) ** 2)) <= 1.0
    assert np.ptp(r.columns["x"]) + np.ptp(r.columns["y"]) > 0.2


def test_rect6_on_bolts_keeps_roll_and_pitch_level_while_translating() -> None:
    r = run(bolt_like(preset_structure("rect6")), preset_trajectory("rect6"), SECONDS)
    assert r.metrics["pos_rmse_m"] <= 0.03, r.metrics
    e = euler_after(r.columns)
    assert np.abs(e[:, 0]).max() <= 2.0 and np.abs(e[:, 1]).max() <= 2.0
    # the log's commanded thrust went through the curve: hover near u = 0.566 is 0.382 N
    u_hover = float(command(BOLT_CURVE, 0.382307))
    assert u_hover == pytest.approx(0.5665, abs=1e-3)
    assert np.median(r.columns["u1_1"]) == pytest.approx(0.382307, rel=0.1)


@pytest.mark.parametrize("case", sorted(UNTUNED))
def test_other_structures_on_bolts_fly_within_5_cm(case: str) -> None:
    spec, text = UNTUNED[case]
    spec = bolt_like(spec)
    assert build(spec).hover.feasible
    r = run(spec, parse_trajectory_spec(text), SECONDS, seed=3)
    assert r.metrics["pos_rmse_m"] <= 0.05, r.metrics
    assert r.metrics["att_rmse_deg"] <= 3.0, r.metrics
    assert all(m == "flying" for m in r.modes)


def late_z_error(spec: StructureSpec, imp: Imperfections, gains: Gains | None = None) -> float:
    c = run(spec, parse_trajectory_spec("hover:z=1"), 8.0, imperfections=imp, gains=gains, seed=2).columns
    late = c["t"] > 5.0
    return float(np.mean(c["z"][late] - c["z_ref"][late]))


def test_a_true_curve_unlike_the_configured_one_moves_the_flight_by_what_the_curves_predict() -> None:
    """rect6 hovers at 0.3823 N per rotor. The module inverts its configured curve; if the true rotor is
    T_true(u) = 0.35 u + 0.65 u^2, the thrust that holds the structure up comes at u* = T_true^-1(0.3823),
    where the module believes it gives T_cfg(u*): it believes the structure gets beta = T_cfg(u*) / 0.3823
    of its weight, so the PD law settles where M (g + kp_z e) = beta M g: e_z = (beta - 1) g / kp_z."""
    spec = bolt_like(preset_structure("rect6"))
    ideal = Imperfections.ideal()
    true = (0.0, 0.35, 0.65)
    hover = float(build(spec).hover.thrusts[0])
    u_star = float(command(true, hover))
    beta = float(thrust(BOLT_CURVE, u_star)) / hover
    predicted = -(beta - 1.0) * 9.81 / Gains.default().kp[2]  # z - z_ref
    assert predicted == pytest.approx(0.080, abs=0.002)  # 8 cm high: the true rotor is stronger at mid throttle
    matched = late_z_error(spec, ideal)
    mismatched = late_z_error(spec, replace(ideal, true_thrust_curve=true))
    assert abs(matched) < 0.005
    assert mismatched == pytest.approx(predicted, rel=0.05)
    # a configured curve equal to the true one takes the offset away: the model is what flies
    assert abs(late_z_error(bolt_like(preset_structure("rect6"), true), replace(ideal, true_thrust_curve=true))) < 0.005
    # and the optional integral removes it without the right curve
    with_ki = late_z_error(spec, replace(ideal, true_thrust_curve=true), replace(Gains.default(), ki=(3.0, 3.0, 3.0)))
    assert abs(with_ki) < 0.01


def test_a_sagging_battery_makes_an_uncompensated_bolt_sink_and_the_integral_holds_it() -> None:
    """Without compensation a Bolt's thrust at one command is s = (V / 7.6 V)^2 of the curve (the voltage it
    was measured at), so the module believes it gets 1 / s of what holds it up: the PD law, g + kp_z e_z +
    kv_z e_v = g / s, settles at z - z_ref = (1 - 1 / s) g / kp_z - (kv_z / kp_z) dz/dt, and sinks further as
    the pack drains (dz/dt < 0, a few mm/s here)."""
    spec = bolt_like(preset_structure("rect6"))
    # 22 %: on the LiPo curve's steeper end, and still within what the integral may add (2 m/s^2, docs/actuators.md)
    battery = replace(Imperfections.ideal(), battery_charge=0.22)
    hover = parse_trajectory_spec("hover:z=1")
    c = run(spec, hover, 20.0, imperfections=battery, seed=2).columns
    v = np.mean([c[f"vbat{i}"] for i in range(1, 5)], axis=0)
    late = c["t"] > 5.0
    first, last = slice(0, 1000), slice(-1000, None)  # the first and last 2 s of the late part
    assert v[late][last].mean() < v[late][first].mean() - 0.02, "the voltage falls as the pack drains"
    s = (v[late] / 7.6) ** 2
    g = Gains.default()
    z_rate = np.gradient(c["z"], c["t"])[late]
    predicted = (1.0 - 1.0 / s) * 9.81 / g.kp[2] - g.kv[2] / g.kp[2] * z_rate
    dz = c["z"][late] - c["z_ref"][late]
    assert predicted.mean() < -0.1, "about 7.0 V at 22 % and under load: over 10 cm low"
    assert dz.mean() == pytest.approx(predicted.mean(), abs=0.003)
    sink, sink_predicted = dz[last].mean() - dz[first].mean(), predicted[last].mean() - predicted[first].mean()
    assert sink == pytest.approx(sink_predicted, rel=0.05)  # (what is left: the rotor lag and dz/dt's own change)
    assert dz[last].mean() < dz[first].mean() - 0.005, "it sinks as the voltage falls"
    gains = replace(Gains.default(), ki=(3.0, 3.0, 3.0))
    ck = run(spec, hover, 20.0, imperfections=battery, seed=2, gains=gains).columns
    with_ki = (ck["z"] - ck["z_ref"])[late]
    # the integral (ki = 3/s^3) has caught up by the end: within 1 cm, against over 10 cm without it
    assert abs(with_ki[last].mean()) < 0.01 and abs(with_ki[last].mean()) < 0.1 * abs(dz[last].mean())

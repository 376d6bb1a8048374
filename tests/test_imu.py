"""Each module's accelerometer at its board: the lever arm from the centre of mass, and the rotors' vibration.

Hand-computed values for a two-module structure (module 'a' at the origin, 'b' docked behind it and
yawed 90 deg, both flat, the paper's 135 g, 12 x 12 x 6 cm module): the centre of mass sits halfway,
so each board is 6 cm from it along x. Both worlds, the C loop (sim/csrc) and its numpy twin
(sim/world.py), must read the same.
"""

from __future__ import annotations

import ctypes as C
import math
from dataclasses import replace

import numpy as np
import pytest

from hmodquad.sim.cworld import CWorld, _lib, _Vibration
from hmodquad.sim.vibration import (
    BOARD_ACCEL_LPF_HZ,
    ROTOR_HZ_AT_FULL_THRUST,
    BoardVibration,
    butterworth_lpf2,
    lpf2_gain,
    rotor_disks,
)
from hmodquad.sim.world import Imperfections, SimWorld
from hmodquad.structure import ModuleSpec, StructureSpec, build

PAIR = build(StructureSpec((ModuleSpec.r_module("a", (0.0, 0.0)), ModuleSpec.r_module("b", (-0.12, 0.0), yaw=math.pi / 2)), name="pair"))
MASS = 2 * 0.135  # kg
I_YY = 2 * (0.135 / 12 * (0.12**2 + 0.06**2) + 0.135 * 0.06**2)  # kg m^2: each cuboid about its centre, moved 6 cm
I_ZZ = 2 * (0.135 / 12 * (0.12**2 + 0.12**2) + 0.135 * 0.06**2)


def _worlds(structure=PAIR, imperfections: Imperfections | None = None):  # type: ignore[no-untyped-def]
    start, level = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0])
    return SimWorld(structure, start, level, imperfections=imperfections), CWorld(structure, start, level, imperfections=imperfections)


def _set_state(numpy_world: SimWorld, c_world: CWorld, omega: np.ndarray, thrust: np.ndarray) -> None:
    numpy_world.held = False
    numpy_world.physics.state.omega[:] = omega
    numpy_world.physics.thrust = thrust.astype(float).copy()
    w = c_world._w
    w.held = False
    for k in range(3):
        w.omega[k] = float(omega[k])
    for c, t in enumerate(thrust):
        w.thrust[c] = float(t)


def _accels(numpy_world: SimWorld, c_world: CWorld) -> list[tuple[np.ndarray, np.ndarray]]:
    """(numpy, C) accelerometer readings of every module."""
    return [(numpy_world.sensors(i, 0)[1], c_world.sense(i)[1]) for i in range(PAIR.n_modules)]


def test_the_model_is_the_hand_computed_one() -> None:
    assert PAIR.mass == pytest.approx(MASS, rel=1e-6)
    np.testing.assert_allclose(PAIR.com, [-0.06, 0.0, 0.0], atol=1e-7)
    assert PAIR.inertia[1, 1] == pytest.approx(I_YY, rel=1e-5) and PAIR.inertia[2, 2] == pytest.approx(I_ZZ, rel=1e-5)


def test_a_spinning_structure_reads_the_centripetal_acceleration_at_each_board() -> None:
    """Rotors off, spinning at 3 rad/s about z (a principal axis: no angular acceleration): -omega^2 r."""
    sim, cw = _worlds()
    _set_state(sim, cw, np.array([0.0, 0.0, 3.0]), np.zeros(8))
    (a_np, a_c), (b_np, b_c) = _accels(sim, cw)
    # board a at r = (+0.06, 0, 0): -9 x 0.06 = -0.54 m/s^2 along S's x, which is a's x
    np.testing.assert_allclose(a_np, [-0.54, 0.0, 0.0], atol=1e-9)
    # board b at r = (-0.06, 0, 0): +0.54 along S's x; b is yawed 90 deg, so that is its -y
    np.testing.assert_allclose(b_np, [0.0, -0.54, 0.0], atol=1e-9)
    np.testing.assert_allclose(a_c, a_np, atol=1e-6)  # the C world hands the core float32
    np.testing.assert_allclose(b_c, b_np, atol=1e-6)


def test_an_angular_acceleration_reads_alpha_cross_r_at_each_board() -> None:
    """At rest, only module a's rotors at 1 N: 4 N up at x = +6 cm, so tau_y = -0.24 N m, alpha_y = tau_y / I_yy."""
    sim, cw = _worlds()
    _set_state(sim, cw, np.zeros(3), np.r_[np.ones(4), np.zeros(4)])
    alpha_y = -4.0 * 0.06 / I_YY  # rad/s^2, about -174
    f_com = 4.0 / MASS  # m/s^2 along z
    (a_np, a_c), (b_np, b_c) = _accels(sim, cw)
    # alpha x r = (0, alpha_y, 0) x (x, 0, 0) = (0, 0, -alpha_y x)
    np.testing.assert_allclose(a_np, [0.0, 0.0, f_com - alpha_y * 0.06], rtol=1e-5)  # 25.3 m/s^2
    np.testing.assert_allclose(b_np, [0.0, 0.0, f_com + alpha_y * 0.06], rtol=1e-5, atol=1e-9)  # 4.4 m/s^2
    np.testing.assert_allclose(a_c, a_np, rtol=1e-6)
    np.testing.assert_allclose(b_c, b_np, rtol=1e-6, atol=1e-6)
    # the centre of mass between them reads the mean: the lever arm cancels there
    np.testing.assert_allclose((a_np[2] + b_np[2]) / 2, PAIR.A[2, :4].sum() / PAIR.mass, rtol=1e-7)


def test_the_two_worlds_agree_on_every_board_in_any_state() -> None:
    """rect6's four boards, random rates and thrusts: the numpy formula, the C one, and the rigid-body truth."""
    from hmodquad.presets import preset_structure

    s = build(preset_structure("rect6"))
    rng = np.random.default_rng(3)
    for _ in range(20):
        sim, cw = _worlds(s)
        omega, thrust = rng.normal(size=3) * 2.0, rng.uniform(0.0, 1.0, 16)
        _set_state(sim, cw, omega, thrust)
        p = sim.physics
        alpha = np.linalg.solve(s.inertia, s.A[3:] @ thrust - np.cross(omega, s.inertia @ omega))
        for i in range(4):
            r = sim.boards[i]
            truth_S = s.A[:3] @ thrust / s.mass + np.cross(alpha, r) + np.cross(omega, np.cross(omega, r))
            np.testing.assert_allclose(p.specific_force_at(r), truth_S, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(cw.sense(i)[1], sim.sensors(i, 0)[1], rtol=1e-6, atol=1e-6)


def test_held_or_resting_every_board_reads_gravity_alone() -> None:
    sim, cw = _worlds()
    for i in range(2):
        np.testing.assert_allclose(sim.sensors(i, 0)[1], [0.0, 0.0, 9.81], atol=1e-12)
        np.testing.assert_allclose(cw.sense(i)[1], [0.0, 0.0, 9.81], atol=1e-6)


def test_a_centre_of_mass_offset_moves_every_board_with_it() -> None:
    imp = replace(Imperfections.ideal(), com_offset_m=0.01)
    sim, cw = _worlds(imperfections=imp)
    offset = sim.true.com_offset
    assert np.linalg.norm(offset) == pytest.approx(0.01)
    np.testing.assert_allclose(sim.boards, [[0.06, 0.0, 0.0] - offset, [-0.06, 0.0, 0.0] - offset], atol=1e-7)
    np.testing.assert_allclose(np.array(cw._w.board_S)[:2], sim.boards, atol=1e-12)


# ---- vibration ----


def test_the_board_filter_is_the_firmwares_butterworth() -> None:
    """2nd order, 30 Hz at 1 kHz, bilinear: |H| = 1 / sqrt(1 + (tan(pi f / fs) / tan(pi fc / fs))^4)."""
    b0, b1, b2, a1, a2 = butterworth_lpf2(1000.0, BOARD_ACCEL_LPF_HZ)
    assert (b0 + b1 + b2) / (1 + a1 + a2) == pytest.approx(1.0)  # unity at DC
    for f in (1.0, 10.0, 30.0, 100.0, 277.0, 450.0):
        warped = math.tan(math.pi * f / 1000) / math.tan(math.pi * BOARD_ACCEL_LPF_HZ / 1000)
        assert lpf2_gain(f) == pytest.approx(1 / math.sqrt(1 + warped**4), rel=1e-9), f
    assert lpf2_gain(BOARD_ACCEL_LPF_HZ) == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    f = CWorld(PAIR, np.zeros(3), np.array([1.0, 0, 0, 0]))._w.vibration.lpf  # what hmq_world_init designs
    np.testing.assert_allclose([f.b0, f.b1, f.b2, f.a1, f.a2], [b0, b1, b2, a1, a2], rtol=1e-12)


@pytest.mark.parametrize("fraction", [0.1, 0.38, 1.0])
def test_one_rotors_vibration_reaches_its_board_filtered_at_its_shaft_rate(fraction: float) -> None:
    """A flat rotor at a steady thrust: a circle in the board's xy plane of radius A T/T_max |H(f)|, zero mean, no z."""
    amplitude = 10.0
    vib = BoardVibration(PAIR, amplitude, seed=4)
    thrust = np.zeros(8)
    thrust[2] = fraction * PAIR.max_thrust[2]  # module a's M3
    c_vib = _Vibration()
    c_vib.amplitude_m_s2, c_vib.rotor_hz = amplitude, ROTOR_HZ_AT_FULL_THRUST
    for c, disk in enumerate(rotor_disks(PAIR)):
        for k in range(3):
            c_vib.disk[c][0][k], c_vib.disk[c][1][k] = disk[0][k], disk[1][k]
        c_vib.phase[c] = float(vib.phase[c])
    f = c_vib.lpf
    f.b0, f.b1, f.b2, f.a1, f.a2 = butterworth_lpf2(1000.0, BOARD_ACCEL_LPF_HZ)
    t_arr, m_arr = (C.c_double * 32)(*thrust, *([0.0] * 24)), (C.c_double * 32)(*PAIR.max_thrust, *([1.0] * 24))
    out = []
    for k in range(2000):  # 2 s at 1 kHz
        vib.sample(thrust, 1e-3)
        _lib().hmq_vibration_sample(C.byref(c_vib), 8, t_arr, m_arr, 1e-3)
        np.testing.assert_allclose(np.array(c_vib.out[0][:]), vib.out[0], atol=1e-12)  # the twins agree
        if k >= 1000:  # the filter has settled
            out.append(vib.out[0].copy())
    out = np.array(out)
    expected = amplitude * fraction * lpf2_gain(ROTOR_HZ_AT_FULL_THRUST * math.sqrt(fraction))
    np.testing.assert_allclose(np.linalg.norm(out[:, :2], axis=1), expected, rtol=1e-3)
    np.testing.assert_allclose(out[:, 2], 0.0, atol=1e-12)  # a flat rotor shakes its board in its plane
    assert np.abs(out[:, :2].mean(axis=0)).max() < 0.05 * expected  # no bias
    np.testing.assert_array_equal(vib.out[1], 0.0)  # module b's board: its own rotors are off


def test_vibration_is_off_in_the_ideal_world_and_on_by_default() -> None:
    assert Imperfections.ideal().accel_vibration_m_s2 == 0.0
    assert Imperfections().accel_vibration_m_s2 > 0.0


def test_default_vibration_at_hover_is_what_the_docs_say() -> None:
    """The README/docs figure: rect6 hovering, about 0.05 m/s^2 RMS per horizontal axis reaches the controller."""
    from hmodquad.presets import preset_structure

    s = build(preset_structure("rect6"))
    vib = BoardVibration(s, Imperfections().accel_vibration_m_s2, seed=0)
    samples = []
    for k in range(3000):
        vib.sample(s.hover.thrusts, 1e-3)
        if k >= 1000:
            samples.append(vib.out.copy())
    rms = np.sqrt(np.mean(np.array(samples) ** 2, axis=0))  # modules x axes
    assert 0.02 < rms[:, :2].mean() < 0.08, rms

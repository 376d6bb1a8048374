"""The simulator's actuator chain (sim/csrc/hmq_actuator.c and its twin sim/actuators.py) against hand-computed values.

Every expected number below is worked out from the firmware's own steps (crazyflie-firmware 2a18fc29,
quoted in hmq_actuator.h) with the figures of hmodquad.boards, not by calling the code under test.
"""

from __future__ import annotations

import ctypes as C
import math

import numpy as np
import pytest

from hmodquad.boards import BOARDS
from hmodquad.sim.actuators import ActuatorChain, ModuleActuators, cf2_compensate, lipo_cell_voltage
from hmodquad.sim.cworld import _Actuator, _lib, fill_actuator

QUAD = np.array([[0.0, 0.25, 0.75]] * 4)  # a Bolt-like curve, 1 N at full throttle
BOLT, CF2 = BOARDS["bolt"], BOARDS["cf2"]


def setup(board: str | None, charge: float | None = None, true: np.ndarray = QUAD, idle: int | None = None) -> ModuleActuators:
    b = BOARDS[board] if board else None
    if idle is None:
        idle = b.idle_thrust if b is not None else 0
    cfg = np.array([[0.0, b.thrust_max, 0.0]] * 4) if b is not None and b.compensated else QUAD
    return ModuleActuators(b, cfg, true.copy(), idle, charge)


class Both:
    """The C chain and the Python twin side by side, fed the same inputs."""

    def __init__(self, s: ModuleActuators) -> None:
        self.c = _Actuator()
        fill_actuator(self.c, s)
        self.py = ActuatorChain(s)

    def targets(self, u: list[float], running: bool = True, armed: bool = True) -> tuple[np.ndarray, list[int]]:
        uf = (C.c_float * 4)(*u)
        out = (C.c_double * 4)()
        _lib().hmq_actuator_targets(C.byref(self.c), uf, running, armed, out)
        py = self.py.targets(np.array([float(v) for v in uf]), running, armed)
        got = np.array(out[:])
        assert np.all(np.abs(py - got) <= 1e-12 * np.abs(got) + 1e-15), (py, got)  # the twin agrees
        assert list(self.c.ratio) == self.py.ratio
        return got, list(self.c.ratio)

    def battery(self, thrust: list[float], dt: float, now_us: int) -> None:
        t = (C.c_double * 4)(*thrust)
        _lib().hmq_battery_step(C.byref(self.c), t, dt, now_us)
        self.py.battery_step(np.array(thrust), dt, now_us)
        assert abs(self.c.battery.voltage - self.py.voltage) <= 1e-12 * self.py.voltage
        assert self.c.battery.pm_state == self.py.pm_state

    def set_voltage(self, v: float) -> None:
        self.c.battery.voltage = v
        self.py.voltage = v


def quad(u: float) -> float:
    return 0.25 * u + 0.75 * u * u


# ---- the Bolt: 16 bits, clip, idle, the ESC's curve, the battery's voltage ----


def test_a_bolt_sends_u_times_65535_truncated_and_the_esc_gives_the_true_curve_there() -> None:
    b = Both(setup("bolt"))
    # float32(0.5) * 65535 = 32767.5 -> 32767; float32(0.3) = 0.30000001192..., * 65535 = 19660.50078 -> 19660
    thrust, ratio = b.targets([0.5, 0.3, 1.0, 0.75])
    assert ratio == [32767, 19660, 65535, 49151]
    np.testing.assert_allclose(thrust, [quad(32767 / 65535), quad(19660 / 65535), 1.0, quad(49151 / 65535)], rtol=1e-12)


def test_commands_within_one_16_bit_step_give_the_same_thrust() -> None:
    b = Both(setup("bolt"))
    step = 1 / 65535
    base = 0.4 + 0.2 * step  # 26214.2 steps: the same step for anything up to 0.8 of a step above
    t0, r0 = b.targets([base, base + 0.5 * step, base + 0.9 * step, base + 1.0 * step])
    assert r0 == [26214, 26214, 26215, 26215]
    assert t0[0] == t0[1] and t0[2] == t0[3] and t0[2] > t0[0]
    assert t0[2] - t0[0] == pytest.approx(quad(26215 / 65535) - quad(26214 / 65535), rel=1e-9)


def test_the_firmware_clips_to_0_1_and_an_armed_bolt_idles_at_7000() -> None:
    b = Both(setup("bolt"))
    thrust, ratio = b.targets([-0.3, 0.0, 1.7, 0.05])
    # armed: at least powerDist.idleThrust = 7000; 0.05 * 65535 = 3276.75 -> 3276, below idle too
    assert ratio == [7000, 7000, 65535, 7000]
    np.testing.assert_allclose(thrust, [quad(7000 / 65535)] * 2 + [1.0, quad(7000 / 65535)], rtol=1e-12)
    thrust, ratio = b.targets([-0.3, 0.0, 1.7, 0.05], armed=False)
    assert ratio == [0, 0, 65535, 3276]
    thrust, ratio = b.targets([0.5] * 4, running=False)  # the supervisor stops the motors
    assert ratio == [0] * 4 and not thrust.any()


def test_a_bolts_thrust_falls_with_the_square_of_the_battery_voltage() -> None:
    b = Both(setup("bolt", charge=1.0))
    b.set_voltage(7.0)
    thrust, _ = b.targets([1.0] * 4)
    np.testing.assert_allclose(thrust, (7.0 / 7.6) ** 2, rtol=1e-12)  # v_ref = 2 cells x 3.8 V


def test_the_ideal_board_is_the_true_curve_at_u_exactly() -> None:
    b = Both(setup(None))
    thrust, ratio = b.targets([0.123456, 0.0, 1.0, 1.5])
    np.testing.assert_allclose(thrust, [quad(float(np.float32(0.123456))), 0.0, 1.0, 1.0], rtol=1e-15)
    assert ratio == [0] * 4


# ---- the CF2: compensation, THRUST_MIN, the cap, 8-bit PWM ----


def cubic_inverse(k: tuple[float, ...], thrust: float) -> float:
    """The motor voltage whose thrust is `thrust` on the fit (float64 root in the motors' range)."""
    roots = np.roots([k[3], k[2], k[1], k[0] - thrust])
    real = [r.real for r in roots if abs(r.imag) < 1e-9 and 0.0 < r.real < 6.0]
    assert len(real) == 1
    return real[0]


def test_cf2_compensation_inverts_the_motor_fit_and_divides_by_the_filtered_voltage() -> None:
    k = CF2.vmotor2thrust
    assert k is not None
    for u, supply in ((0.5, 3.8), (0.2, 4.1), (0.9, 3.7), (0.11, 3.9)):
        value = int(np.float32(u) * np.float32(65535))
        wanted = value / 65535 * 0.12  # N: the value read as thrust
        expected = cubic_inverse(k, wanted) / supply * 65535
        c = _Actuator()
        fill_actuator(c, setup("cf2"))
        got = _lib().hmq_cf2_compensate(C.byref(c), float(value), supply)
        # the firmware's float32 closed form against the float64 root: within 1e-4 of the ratio
        assert got == pytest.approx(expected, rel=1e-4), (u, supply)
        assert float(cf2_compensate(CF2, np.float32(value), np.float32(supply))) == pytest.approx(got, rel=1e-6)


def test_cf2_thrust_is_linear_in_u_above_thrust_min_and_zero_below() -> None:
    b = Both(setup("cf2"))
    b.set_voltage(3.9)
    b.c.supply_filtered = b.py.supply_filtered = np.float32(3.9)  # settled on the battery
    # THRUST_MIN / THRUST_MAX = 0.10681: u = 0.105 reads 0.0126 N < THRUST_MIN -> the motor gets 0
    thrust, ratio = b.targets([0.105, 0.12, 0.5, 0.9])
    assert ratio[0] == 0 and thrust[0] == 0.0
    for j, u in ((1, 0.12), (2, 0.5), (3, 0.9)):
        # 8-bit PWM: duty = (ratio >> 8) / 256 of the battery; the thrust then within one PWM step of u * 0.12 N
        duty = (ratio[j] >> 8) / 256
        k = CF2.vmotor2thrust
        vm = duty * 3.9
        assert thrust[j] == pytest.approx(sum(float(np.float32(k[i])) * vm**i for i in range(4)), rel=1e-9)
        slope = k[1] + 2 * k[2] * vm + 3 * k[3] * vm**2  # N per V at the motor
        assert abs(thrust[j] - u * 0.12) <= slope * 3.9 / 256 + 1e-6, (u, thrust[j])


def test_a_cf2_on_a_low_battery_takes_the_excess_off_every_motor() -> None:
    b = Both(setup("cf2"))
    b.set_voltage(2.9)
    b.c.supply_filtered = b.py.supply_filtered = np.float32(2.9)
    k = CF2.vmotor2thrust
    v_full = cubic_inverse(k, 65535 / 65535 * 0.12)  # 0.12 N needs about 3.05 V at the motor: more than 2.9 V
    excess = v_full / 2.9 * 65535 - 65535
    assert excess > 0
    _, ratio = b.targets([1.0, 0.5, 0.5, 0.2])
    half = cubic_inverse(k, 32767 / 65535 * 0.12) / 2.9 * 65535
    assert ratio[0] == 65535
    assert ratio[1] == pytest.approx(half - excess, abs=3) and ratio[1] == ratio[2]  # powerDistributionCap()


def test_the_cf2_filter_follows_the_battery_at_b_001_per_tick_from_42_v() -> None:
    b = Both(setup("cf2"))
    b.set_voltage(3.7)
    for _ in range(100):
        b.targets([0.5] * 4)
    assert float(b.c.supply_filtered) == pytest.approx(3.7 + 0.5 * 0.99**100, rel=1e-5)


# ---- the battery ----


def test_the_lipo_curve_is_the_firmwares_table() -> None:
    for charge, v in ((0.0, 3.00), (0.1, 3.78), (0.55, 3.94), (0.9, 4.10), (1.0, 4.20), (0.95, 4.15), (-1, 3.0)):
        assert lipo_cell_voltage(charge) == pytest.approx(v)
        assert _lib().hmq_lipo_cell_voltage(charge) == pytest.approx(v)


def test_the_battery_sags_with_current_and_drains_with_charge() -> None:
    b = Both(setup("bolt", charge=0.9))
    thrust = [0.4] * 4
    b.battery(thrust, 0.001, 0)
    # P = 41 W/N^1.5 x 0.4^1.5 x 4; V = (h + sqrt(h^2 - 4 R P)) / 2, h = ocv - R i_av, ocv = 2 x 4.10 V
    power = 4 * 41.0 * 0.4**1.5
    h = 8.2 - 0.12 * 0.15
    v = (h + math.sqrt(h * h - 4 * 0.12 * power)) / 2
    assert b.c.battery.voltage == pytest.approx(v, rel=1e-12)
    current = 0.15 + power / v
    assert b.c.battery.current == pytest.approx(current, rel=1e-12)
    assert b.c.battery.charge == pytest.approx(0.9 - current * 0.001 / (450 * 3.6), rel=1e-12)
    assert v < 8.2 - 0.12 * current + 1e-9  # sagging


def test_pm_state_turns_low_power_after_5_s_below_the_low_voltage() -> None:
    b = Both(setup("bolt", charge=0.1))  # 2 x 3.78 V = 7.56 V open circuit
    heavy = [1.0] * 4  # 164 W: more than 0.12 ohm lets out of 7.56 V (118 W): it collapses to half, below 6.4 V
    b.battery([0.0] * 4, 0.001, 1_000_000)  # light: above 6.4 V at 1 s
    assert b.c.battery.voltage > 6.4
    b.battery(heavy, 0.001, 1_000_001)
    assert b.c.battery.voltage < 6.4 and b.c.battery.pm_state == 0
    b.battery(heavy, 0.001, 6_000_000)
    assert b.c.battery.pm_state == 0, "5 s exactly is not yet more than 5 s"
    b.battery(heavy, 0.001, 6_000_001)
    assert b.c.battery.pm_state == 3
    b.battery([0.0] * 4, 0.001, 6_000_002)  # light again: above low at once
    assert b.c.battery.pm_state == 0


def test_twin_chains_agree_over_random_commands_and_voltages() -> None:
    rng = np.random.default_rng(8)
    for board in ("bolt", "cf2", "cf2-upgrade", "cf2-legacy"):
        b = Both(setup(board, charge=0.8))
        for k in range(800):
            b.targets(list(rng.uniform(-0.1, 1.1, 4)), armed=bool(k % 5))
            b.battery(list(rng.uniform(0, 0.5 if board == "bolt" else 0.1, 4)), 0.001, 1000 * k)


# ---- the simulator and the bridge around the chain ----


BOLT_RECT6 = """\
name: rect6-bolt
defaults:
  board: bolt
  motor: {thrust_curve: [0.0, 0.25, 0.75]}
modules:
  - {name: m1, position: [0, 0], tilt: {pitch: 30}}
  - {name: m2, position: [-0.12, -0.12], tilt: {pitch: -30}}
  - {name: m3, position: [-0.12, 0], tilt: {roll: 30}}
  - {name: m4, position: [0, -0.12], tilt: {roll: -30}}
"""


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--true-thrust-curve", "0,0.5"], "not three numbers"),
        (["--true-thrust-curve", "0,a,1"], "not three numbers"),
        (["--true-thrust-curve", "0,1,-0.7"], "decreasing on [0, 1]"),
        (["--true-thrust-curve=-0.1,0.5,0.5"], "T(0)"),  # a leading minus needs the = form (argparse)
        (["--battery", "0"], "(0, 1]"),
        (["--battery", "1.5"], "(0, 1]"),
        (["--battery", "nan"], "(0, 1]"),
        (["--set", "battery_charge=0.5"], "unknown setting"),  # the actuator fields have their own options
        (["--set", "true_thrust_curve=1"], "unknown setting"),
    ],
)
def test_sim_refuses_bad_actuator_options_with_exit_2(tmp_path, capsys, extra: list[str], words: str) -> None:  # type: ignore[no-untyped-def]
    from hmodquad.cli import main

    path = tmp_path / "bolt.yaml"
    path.write_text(BOLT_RECT6)
    assert main(["sim", "--structure", str(path), "--trajectory", "hover:z=1", "--duration", "2", *extra]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_a_battery_needs_a_board_and_a_cf2_takes_no_true_curve(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from hmodquad.cli import main

    assert main(["sim", "rect6", "--duration", "2", "--battery", "0.9"]) == 2
    assert "has no board" in capsys.readouterr().err
    path = tmp_path / "cf2.yaml"
    path.write_text("defaults: {board: cf2, mass: 0.025}\nmodules:\n  - {position: [0, 0], tilt: {pitch: -30}}\n"
                    "  - {position: [-0.12, 0], tilt: {pitch: 30}}\n")  # fmt: skip
    assert main(["sim", "--structure", str(path), "--trajectory", "hover:z=1", "--true-thrust-curve", "0,0.1,0.02"]) == 2
    assert "motor-voltage fit" in capsys.readouterr().err


def test_log_csv_gains_each_modules_battery_voltage(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import csv

    from hmodquad.cli import main

    path = tmp_path / "bolt.yaml"
    path.write_text(BOLT_RECT6)
    out = tmp_path / "run"
    assert main(["sim", "--structure", str(path), "--trajectory", "hover:z=1", "--duration", "3", "--battery", "0.9",
                 "--out", str(out), "--json"]) == 0  # fmt: skip
    with open(out / "log.csv") as f:
        rows = list(csv.DictReader(f))
    v = np.array([[float(r[f"vbat{i}"]) for i in range(1, 5)] for r in rows])
    # 2 x 4.10 V open circuit at 90 %, less the sag of about 5 A through 0.12 ohm; falling as it drains
    assert np.all((v > 7.5) & (v < 8.2)) and np.all(v[-1] < v[0])
    assert sum(1 for k in rows[0] if k.startswith("u")) == 16, "the rotor columns are as they were"


def test_the_bridge_serves_pm_vbat_and_pm_state_from_the_battery(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import threading
    import time

    import yaml
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncLogger import SyncLogger

    from hmodquad.sim.bridge import Bridge
    from hmodquad.sim.bridge_session import free_port_base
    from hmodquad.sim.world import Imperfections
    from hmodquad.structure_file import parse_structure
    from test_bridge import _sync_cf

    from dataclasses import replace

    spec = parse_structure(yaml.safe_load(BOLT_RECT6), "bolt.yaml")
    b = Bridge(spec, port=free_port_base(4), imperfections=replace(Imperfections.ideal(), battery_charge=0.5))
    assert all(e.requires_arming for e in b.endpoints), "a Bolt needs arming"
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        with _sync_cf(b.uris[1], tmp_path / "cache") as scf:
            conf = LogConfig(name="pm", period_in_ms=100)
            conf.add_variable("pm.vbat", "float")
            conf.add_variable("pm.state", "int8_t")
            with SyncLogger(scf, conf) as logger:
                for k, (_, data, _) in enumerate(logger):
                    # on the floor, disarmed: only the avionics draw, 2 x 3.92 V at 50 % less 0.12 ohm x 0.15 A
                    assert data["pm.vbat"] == pytest.approx(b.world.battery_voltage(1), abs=2e-3)
                    assert data["pm.vbat"] == pytest.approx(7.84 - 0.018, abs=5e-3)
                    assert data["pm.state"] == b.world.pm_state(1) == 0
                    if k == 4:
                        break
    finally:
        stop.set()
        thread.join(5)
        b.close()
    time.sleep(0)


def test_a_cf2_bridge_needs_no_arming() -> None:
    import yaml

    from hmodquad.sim.bridge import Bridge
    from hmodquad.sim.bridge_session import free_port_base
    from hmodquad.structure_file import parse_structure

    spec = parse_structure(yaml.safe_load("defaults: {board: cf2, mass: 0.025}\nmodules:\n  - {position: [0, 0], tilt: {pitch: -30}}\n"
                                          "  - {position: [-0.12, 0], tilt: {pitch: 30}}\n"), "cf2.yaml")  # fmt: skip
    b = Bridge(spec, port=free_port_base(2))
    try:
        assert not any(e.requires_arming for e in b.endpoints)
        assert not any(b.world._w.motors_locked[i] for i in range(2))
    finally:
        b.close()

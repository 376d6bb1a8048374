"""Each module's board between its command and its rotors: the simulator's actuator chain.

The numpy twin of ``sim/csrc/hmq_actuator.c`` (that file's header says what the chain does, step by
step, as crazyflie-firmware 2a18fc29 does it); the tests hold the two together and both to
hand-computed values. :func:`module_actuators` decides, once per run, what each module's board is:
its kind (ideal, Bolt, CF2) from the structure file's ``board``, the true thrust curve (the configured
one unless ``Imperfections.true_thrust_curve`` says otherwise) and the battery
(``Imperfections.battery_charge``: None is an ideal supply at the board's reference voltage).
The firmware's float arithmetic is emulated with numpy float32 where the firmware computes in float.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from dataclasses import dataclass

import numpy as np

from hmodquad.boards import BAT_LOW_DURATION_S, BOARDS, PM_BATTERY, PM_LOW_POWER, UINT16_MAX, Board
from hmodquad.structure import Structure

IDEAL, BOLT, CF2 = 0, 1, 2  # HMQ_BOARD_*
VOLTAGE_EXPONENT = 2.0  # a Bolt's thrust at one throttle ~ (V / v_ref)^2: thrust ~ rpm^2, rpm ~ the motor's voltage
IDEAL_SUPPLY_V = 4.2  # what an ideal board reports as its battery: a full cell
LIPO_CURVE = (3.00, 3.78, 3.83, 3.87, 3.89, 3.92, 3.96, 4.00, 4.04, 4.10, 4.20)  # V per cell at 0, 10, ... 100 %
F32 = np.float32

# the C chain calls libm's cbrtf; numpy's float32 cbrt rounds differently in 40 % of cases, which moves a
# 16-bit ratio by one now and then: the twin calls the same cbrtf (a board's newlib differs again, by an ulp)
_libm = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
_libm.cbrtf.restype, _libm.cbrtf.argtypes = ctypes.c_float, [ctypes.c_float]


def _cbrtf(x: np.float32) -> np.float32:
    return F32(_libm.cbrtf(float(x)))


def lipo_cell_voltage(charge: float) -> float:
    """A LiPo cell's open-circuit voltage at a state of charge 0..1 (pm_stm32f4.c's curve, 4.20 V full)."""
    if not charge > 0.0:
        return LIPO_CURVE[0]
    if charge >= 1.0:
        return LIPO_CURVE[10]
    x = charge * 10.0
    k = int(x)
    return LIPO_CURVE[k] + (x - k) * (LIPO_CURVE[k + 1] - LIPO_CURVE[k])


@dataclass(frozen=True)
class ModuleActuators:
    """One module's board, as the world is set up with it (both worlds read this)."""

    board: Board | None  # None: the ideal actuator
    cfg_curves: np.ndarray  # 4 x 3, N at u: what the module was configured with
    true_curves: np.ndarray  # 4 x 3, N at the throttle (Bolt) or u (ideal), at v_ref
    idle_thrust: int  # of 65535, while armed
    battery_charge: float | None  # state of charge at the start; None: an ideal supply at v_ref

    @property
    def kind(self) -> int:
        if self.board is None:
            return IDEAL
        return CF2 if self.board.compensated else BOLT

    @property
    def v_ref(self) -> float:
        return IDEAL_SUPPLY_V if self.board is None else self.board.reference_voltage


def armed_idle(structure: Structure, module: int) -> int:
    """powerDist.idleThrust of the module's board (of 65535): what every motor gets at least while armed, where
    arming is required (a Bolt); 0 elsewhere (a CF2, no board)."""
    board = structure.spec.modules[module].params.board
    b = BOARDS[board] if board is not None else None
    return int(round(float(structure.idle[4 * module]) * UINT16_MAX)) if b is not None and b.requires_arming else 0


def module_actuators(structure: Structure, true_thrust_curve: tuple[float, float, float] | None,
                     battery_charge: float | None) -> list[ModuleActuators]:  # fmt: skip
    out = []
    for i, m in enumerate(structure.spec.modules):
        b = BOARDS[m.params.board] if m.params.board is not None else None
        cfg = structure.thrust_curves[4 * i : 4 * i + 4].copy()
        true = cfg.copy() if true_thrust_curve is None else np.array([true_thrust_curve] * 4, dtype=np.float64)
        out.append(ModuleActuators(b, cfg, true, armed_idle(structure, i), battery_charge if b is not None else None))
    return out


def cf2_compensate(board: Board, ithrust: np.float32, supply_voltage: np.float32) -> np.float32:
    """motors.c's motorsCompensateBatteryVoltage() in float32: the ratio (may exceed 65535)."""
    assert board.vmotor2thrust is not None and board.thrust_max is not None and board.thrust_min is not None
    k0, k1, k2, k3 = (F32(k) for k in board.vmotor2thrust)
    if supply_voltage < F32(2.0):
        return F32(0.0)
    thrust = (F32(ithrust) / F32(65535.0)) * F32(board.thrust_max)
    if thrust < F32(board.thrust_min):
        return F32(0.0)
    p = -k2 / (F32(3.0) * k3)
    q = p * p * p + (k2 * k1 - F32(3.0) * k3 * (k0 - thrust)) / (F32(6.0) * k3 * k3)
    r = k1 / (F32(3.0) * k3)
    rp = r - p * p
    qrp = np.sqrt(q * q + rp * rp * rp)
    motor_voltage = _cbrtf(q + qrp) + _cbrtf(q - qrp) + p
    return F32(65535.0) * (motor_voltage / supply_voltage)


def cap(value: list[int], idle: int) -> list[int]:
    """powerDistributionCap(): the excess over 65535 off all four, then each at least idle."""
    highest = max(0, *value)
    reduction = highest - UINT16_MAX if highest > UINT16_MAX else 0
    return [int(max(float(v - reduction), float(idle))) for v in value]


class ActuatorChain:
    """One module's board and battery, stepped at 1 kHz: the twin of struct hmq_actuator."""

    def __init__(self, setup: ModuleActuators, now_us: int = 0) -> None:
        self.setup = setup
        b = setup.board
        self.battery = setup.battery_charge is not None
        self.charge = 1.0 if setup.battery_charge is None else float(setup.battery_charge)
        self.cells = b.cells if b is not None else 1
        self.voltage = self.cells * lipo_cell_voltage(self.charge) if self.battery else setup.v_ref
        self.current = 0.0
        self.supply_filtered = F32(4.2)
        self.ratio = [0, 0, 0, 0]
        self.above_low_us = now_us
        self.pm_state = PM_BATTERY

    def targets(self, u: np.ndarray, running: bool, armed: bool) -> np.ndarray:
        """The rotors' target thrusts (N) this tick for the module's commands u (4)."""
        s, b = self.setup, self.setup.board
        if s.kind == IDEAL:
            uu = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0) if running else np.zeros(4)
            return s.true_curves[:, 0] + uu * (s.true_curves[:, 1] + uu * s.true_curves[:, 2])
        assert b is not None
        if not running:
            self.ratio = [0, 0, 0, 0]
            return np.zeros(4)
        if s.kind == CF2:
            self.supply_filtered = self.supply_filtered + F32(0.01) * (F32(self.voltage) - self.supply_filtered)
        value = []
        for j in range(4):
            f = min(max(F32(u[j]), F32(0.0)), F32(1.0))
            v = int(f * F32(65535.0))
            if s.kind == CF2:
                v = int(cf2_compensate(b, F32(v), self.supply_filtered))
            value.append(v)
        self.ratio = cap(value, s.idle_thrust if armed else 0)
        out = np.zeros(4)
        for j in range(4):
            if s.kind == CF2:
                assert b.vmotor2thrust is not None
                k = [float(F32(x)) for x in b.vmotor2thrust]
                vm = (self.ratio[j] >> 8) / 256.0 * self.voltage
                t = k[0] + vm * (k[1] + vm * (k[2] + vm * k[3]))
            else:
                c = s.true_curves[j]
                throttle = self.ratio[j] / UINT16_MAX
                t = (c[0] + throttle * (c[1] + throttle * c[2])) * (self.voltage / s.v_ref) ** VOLTAGE_EXPONENT
            out[j] = max(t, 0.0)
        return out

    def battery_step(self, thrust_n: np.ndarray, dt: float, now_us: int) -> None:
        s, b = self.setup, self.setup.board
        if s.kind == IDEAL or not self.battery:
            self.voltage, self.current = s.v_ref, 0.0
        else:
            assert b is not None
            power = sum(b.power_per_thrust * max(float(t), 0.0) ** 1.5 for t in thrust_n)
            ocv = self.cells * lipo_cell_voltage(self.charge)
            head = ocv - b.resistance_ohm * b.avionics_a
            disc = head * head - 4.0 * b.resistance_ohm * power
            self.voltage = 0.5 * (head + math.sqrt(disc)) if disc > 0.0 else 0.5 * head
            self.current = b.avionics_a + power / self.voltage
            self.charge = max(0.0, self.charge - self.current * dt / (b.capacity_mah * 3.6))
        low = s.board.low_voltage if s.board is not None else 3.2
        if self.voltage > low:
            self.above_low_us = now_us
        self.pm_state = PM_LOW_POWER if now_us - self.above_low_us > BAT_LOW_DURATION_S * 1e6 else PM_BATTERY

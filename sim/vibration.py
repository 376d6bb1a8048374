"""The rotors' vibration at each module's accelerometer, as the Crazyflie firmware hands it to the controller.

The numpy twin of ``sim/csrc/hmq_vibration.c`` (the model is described there
and in docs/simulator.md): each rotor's once-per-revolution imbalance, of peak
``amplitude x T / T_max`` at its own module's board, rotates in the rotor's
disk plane at ``ROTOR_HZ_AT_FULL_THRUST x sqrt(T / T_max)``; the board samples
it at 1 kHz and the firmware's 2nd-order 30 Hz Butterworth filters each axis.
"""

from __future__ import annotations

import math

import numpy as np

from hmodquad.structure import Structure

# Shaft rate at full thrust: 27,000 rpm. An assumption of the right order for a 1108-size motor
# with a 2-inch propeller on 2S (the paper's modules; no measured figure is published); Bitcraze
# measured 25,000 rpm at full throttle on the brushed CF2.0's 45 mm propellers.
ROTOR_HZ_AT_FULL_THRUST = 450.0
BOARD_ACCEL_LPF_HZ = 30.0  # the firmware's accelerometer low-pass in flight (sensors_bmi088_bmp3xx.c)
SAMPLE_HZ = 1000.0  # the firmware's sensor task; the simulator's physics step
SPIN = (1.0, -1.0, 1.0, -1.0)  # M1, M3 counter-clockwise about their axis, M2, M4 clockwise (README conventions)


def butterworth_lpf2(sample_hz: float, cutoff_hz: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the 2nd-order Butterworth low-pass, bilinear with prewarping (the firmware's lpf2p)."""
    k = math.tan(math.pi * cutoff_hz / sample_hz)
    n = 1.0 + math.sqrt(2.0) * k + k * k
    b0 = k * k / n
    return b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) / n, (1.0 - math.sqrt(2.0) * k + k * k) / n


def lpf2_gain(f_hz: float, sample_hz: float = SAMPLE_HZ, cutoff_hz: float = BOARD_ACCEL_LPF_HZ) -> float:
    """|H| of that filter for a tone at f_hz (z = exp(i 2 pi f / fs))."""
    b0, b1, b2, a1, a2 = butterworth_lpf2(sample_hz, cutoff_hz)
    z1 = np.exp(-2j * np.pi * f_hz / sample_hz)
    return float(abs((b0 + b1 * z1 + b2 * z1 * z1) / (1.0 + a1 * z1 + a2 * z1 * z1)))


def rotor_disks(structure: Structure) -> np.ndarray:
    """(4n, 2, 3): each rotor's disk plane in its module's frame, as the cos and sin directions of its imbalance."""
    out = np.zeros((len(structure.max_thrust), 2, 3))
    for c in range(len(out)):
        roll, pitch = structure.spec.modules[c // 4].tilts[c % 4]
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        R_MP = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]]) @ np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        out[c, 0] = R_MP[:, 0]
        out[c, 1] = SPIN[c % 4] * R_MP[:, 1]  # the imbalance turns with the rotor
    return out


def rotor_phases(n_rotors: int, seed: int) -> np.ndarray:
    """Each rotor's imbalance phase at the start (rad), from its own stream: the other draws do not move."""
    return np.random.default_rng((seed, 0x1B)).uniform(0.0, 2.0 * math.pi, n_rotors)


class BoardVibration:
    """The filtered vibration at each module's board (out: n x 3, m/s^2, module frame)."""

    def __init__(self, structure: Structure, amplitude_m_s2: float, seed: int) -> None:
        self.amplitude = amplitude_m_s2
        self.max_thrust = structure.max_thrust
        self.disk = rotor_disks(structure)
        self.phase = rotor_phases(len(self.max_thrust), seed)
        self.coef = butterworth_lpf2(SAMPLE_HZ, BOARD_ACCEL_LPF_HZ)
        n = len(structure.spec.modules)
        self.delay = np.zeros((n, 3, 2))
        self.out = np.zeros((n, 3))

    def sample(self, thrust: np.ndarray, dt: float) -> None:
        """One board sample, dt seconds after the last, with the rotors at thrust (N)."""
        if not self.amplitude > 0:
            return
        frac = np.where(thrust > 0, thrust / self.max_thrust, 0.0)
        phase = self.phase + 2 * math.pi * ROTOR_HZ_AT_FULL_THRUST * np.sqrt(frac) * dt
        while np.any(wrapped := phase >= 2 * math.pi):  # as the C: a subtraction, not fmod
            phase[wrapped] -= 2 * math.pi
        self.phase = phase
        a = self.amplitude * frac
        per_rotor = (a * np.cos(self.phase))[:, None] * self.disk[:, 0] + (a * np.sin(self.phase))[:, None] * self.disk[:, 1]
        raw = per_rotor.reshape(-1, 4, 3).sum(axis=1)
        b0, b1, b2, a1, a2 = self.coef
        d1, d2 = self.delay[:, :, 0], self.delay[:, :, 1]
        d0 = raw - a1 * d1 - a2 * d2
        self.out = b0 * d0 + b1 * d1 + b2 * d2
        self.delay = np.stack([d0, d1], axis=2)

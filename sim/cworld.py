"""The simulator's inner loop in C (``sim/csrc/hmq_world.h``): physics, sensors and every module's step.

Same model as :class:`hmodquad.sim.world.SimWorld` (the numpy reference the
tests hold it to), but the loopback hands it whole stretches of control steps
between radio events instead of calling Python at every step.
"""

from __future__ import annotations

import ctypes as C
import functools
from pathlib import Path

import numpy as np

from hmodquad import _native as N
from hmodquad.loopback import Link
from hmodquad.runtime import ModuleRuntime
from hmodquad.structure import Structure
from hmodquad.trajectory import Trajectory

from .vibration import ROTOR_HZ_AT_FULL_THRUST, rotor_disks, rotor_phases
from .world import Imperfections, MocapFrames, TrueModel, WithMocap, _rot_z

MAX_M, MAX_R, HISTORY = N.MAX_MODULES, N.MAX_ROTORS, 16384


class _Step(C.Structure):
    _fields_ = [
        ("t_us", C.c_uint64),
        ("pos", C.c_double * 3),
        ("quat", C.c_double * 4),
        ("command", C.c_float * MAX_R),
        ("att_ref", C.c_float * 4),
        ("ref_pos", C.c_float * 3),
        ("mode0", C.c_uint8),
    ]


_M3 = (C.c_double * 3) * 3

# the same record as numpy sees it, at the offsets ctypes computed
_STEP_DTYPE = np.dtype(
    {
        "names": ["t_us", "pos", "quat", "command", "att_ref", "ref_pos", "mode0"],
        "formats": ["<u8", ("<f8", 3), ("<f8", 4), ("<f4", MAX_R), ("<f4", 4), ("<f4", 3), "u1"],
        "offsets": [getattr(_Step, n).offset for n in ("t_us", "pos", "quat", "command", "att_ref", "ref_pos", "mode0")],
        "itemsize": C.sizeof(_Step),
    }
)


class _Packet(C.Structure):
    _fields_ = [("at_us", C.c_uint64), ("module", C.c_uint8), ("len", C.c_uint8), ("data", C.c_uint8 * 30)]


RADIO_QUEUE = 256


class _Radio(C.Structure):
    _fields_ = [
        ("latency_us", C.c_uint32 * MAX_M),
        ("jitter_us", C.c_uint32 * MAX_M),
        ("spread_us", C.c_uint32 * MAX_M),
        ("loss", C.c_double * MAX_M),
        ("down", _Packet * RADIO_QUEUE),
        ("up", _Packet * RADIO_QUEUE),
        ("n_down", C.c_uint32),
        ("n_up", C.c_uint32),
        ("sent", C.c_uint32),
        ("lost", C.c_uint32),
        ("overflow", C.c_uint32),
    ]


class _Lpf2(C.Structure):
    _fields_ = [("b0", C.c_double), ("b1", C.c_double), ("b2", C.c_double), ("a1", C.c_double), ("a2", C.c_double)]


class _Vibration(C.Structure):
    _fields_ = [
        ("amplitude_m_s2", C.c_double),
        ("rotor_hz", C.c_double),
        ("disk", ((C.c_double * 3) * 2) * MAX_R),
        ("phase", C.c_double * MAX_R),
        ("lpf", _Lpf2),
        ("delay", ((C.c_double * 2) * 3) * MAX_M),
        ("out", (C.c_double * 3) * MAX_M),
    ]


class _World(C.Structure):
    _fields_ = [
        ("n_modules", C.c_int),
        ("n_rotors", C.c_int),
        ("A", (C.c_double * MAX_R) * 6),
        ("mass", C.c_double),
        ("inertia", _M3),
        ("inertia_inv", _M3),
        ("max_thrust", C.c_double * MAX_R),
        ("thrust_gain", C.c_double * MAX_R),
        ("R_SM", _M3 * MAX_M),
        ("rotor_tau_s", C.c_double),
        ("gyro_noise", C.c_double),
        ("accel_noise", C.c_double),
        ("gyro_bias", (C.c_double * 3) * MAX_M),
        ("accel_bias", (C.c_double * 3) * MAX_M),
        ("boot_us", C.c_double * MAX_M),
        ("drift", C.c_double * MAX_M),
        ("rng", C.c_uint64 * 4),
        ("held", C.c_bool),
        ("pos", C.c_double * 3),
        ("vel", C.c_double * 3),
        ("quat", C.c_double * 4),
        ("omega", C.c_double * 3),
        ("thrust", C.c_double * MAX_R),
        ("now_us", C.c_uint64),
        ("next_step_us", C.c_uint64),
        ("hist", _Step * HISTORY),
        ("hist_head", C.c_uint32),
        ("hist_count", C.c_uint32),
        ("total_steps", C.c_uint64),
        ("radio", _Radio),
        ("has_ground", C.c_bool),
        ("on_ground", C.c_bool),
        ("ground_z", C.c_double),
        ("motors_locked", C.c_uint8 * MAX_M),
        ("impact_dv", C.c_double * 3),
        ("rotor_fail_us", C.c_uint64 * MAX_R),
        ("board_S", (C.c_double * 3) * MAX_M),
        ("vibration", _Vibration),
    ]


@functools.cache
def _lib() -> C.CDLL:
    path = Path(N.library_path()).with_name("libhmodquad_sim.so")
    if not path.exists():
        raise RuntimeError(f"the simulator's C loop is not built: {path} is missing (run `make setup`)")
    dll = C.CDLL(str(path))
    dll.hmq_world_init.argtypes = [C.POINTER(_World), C.c_uint64]
    dll.hmq_world_run.argtypes = [C.POINTER(_World), C.POINTER(C.c_void_p), C.c_uint64]
    dll.hmq_world_run.restype = C.c_int
    dll.hmq_world_at.argtypes = [C.POINTER(_World), C.c_uint64]
    dll.hmq_world_at.restype = C.POINTER(_Step)
    dll.hmq_world_sizeof.restype = C.c_ulong
    dll.hmq_traj_sample_positions.argtypes = [C.POINTER(N.Traj), C.POINTER(C.c_double), C.c_int, C.POINTER(C.c_double)]
    dll.hmq_world_send.argtypes = [C.POINTER(_World), C.c_int, C.c_char_p, C.c_size_t, C.c_uint64]
    dll.hmq_world_broadcast.argtypes = [C.POINTER(_World), C.c_char_p, C.c_size_t, C.c_uint64]
    dll.hmq_world_run_radio.argtypes = [C.POINTER(_World), C.POINTER(C.c_void_p), C.c_uint64]
    dll.hmq_world_run_radio.restype = C.c_int
    dll.hmq_world_host_pop.argtypes = [C.POINTER(_World), C.c_uint64, C.c_char_p, C.POINTER(C.c_int)]
    dll.hmq_world_host_pop.restype = C.c_size_t
    dll.hmq_world_sense.argtypes = [C.POINTER(_World), C.c_int, C.POINTER(C.c_double), C.POINTER(C.c_double)]
    dll.hmq_vibration_sample.argtypes = [C.POINTER(_Vibration), C.c_int, C.POINTER(C.c_double), C.POINTER(C.c_double),
                                         C.c_double]
    if dll.hmq_world_sizeof() != C.sizeof(_World):
        raise RuntimeError(f"{path}: struct hmq_world is {dll.hmq_world_sizeof()} bytes, the mirror {C.sizeof(_World)}")
    return dll


def reference_positions(trajectory: Trajectory, times: np.ndarray) -> np.ndarray:
    """The trajectory's position reference at the given times (s), n x 3, in one call into C."""
    t = np.ascontiguousarray(times, dtype=np.float64)
    out = np.empty((len(t), 3))
    c = trajectory.to_c()
    _lib().hmq_traj_sample_positions(C.byref(c), t.ctypes.data_as(C.POINTER(C.c_double)), len(t),
                                     out.ctypes.data_as(C.POINTER(C.c_double)))
    return out


def _set(array: C.Array, values: np.ndarray) -> None:  # type: ignore[type-arg]
    for i, v in enumerate(np.ravel(values)):
        array[i] = float(v)


class CWorld(WithMocap):
    """Physics, sensors and module stepping in C; the loopback calls run_until() between events."""

    def __init__(
        self,
        structure: Structure,
        start_pos: np.ndarray,
        start_quat: np.ndarray,
        *,
        imperfections: Imperfections | None = None,
        seed: int = 0,
    ) -> None:
        imp = Imperfections.ideal() if imperfections is None else imperfections
        self.imperfections = imp
        rng = np.random.default_rng(seed)
        n, nr = len(structure.spec.modules), len(structure.max_thrust)
        w = self._w = _World()
        self._lib = _lib()
        self._lib.hmq_world_init(C.byref(w), seed)
        w.n_modules, w.n_rotors = n, nr
        true = self.true = TrueModel.of(structure, imp, rng)
        for r in range(6):
            _set(w.A[r], true.A[r])
        w.mass = true.mass
        for r in range(3):
            _set(w.inertia[r], true.inertia[r])
            _set(w.inertia_inv[r], np.linalg.inv(true.inertia)[r])
        _set(w.max_thrust, structure.max_thrust)
        _set(w.thrust_gain, true.thrust_gain)
        for i, m in enumerate(structure.spec.modules):
            for r in range(3):
                _set(w.R_SM[i][r], _rot_z(m.yaw)[r])
            _set(w.gyro_bias[i], rng.uniform(-1, 1, 3) * imp.gyro_bias_rad_s)
            _set(w.accel_bias[i], rng.uniform(-1, 1, 3) * imp.accel_bias_m_s2)
        w.gyro_noise, w.accel_noise = imp.gyro_noise_rad_s, imp.accel_noise_m_s2
        for i, board in enumerate(true.boards(structure)):  # each IMU, from the true centre of mass
            _set(w.board_S[i], board)
        v = w.vibration
        v.amplitude_m_s2, v.rotor_hz = imp.accel_vibration_m_s2, ROTOR_HZ_AT_FULL_THRUST
        for c, (disk, phase) in enumerate(zip(rotor_disks(structure), rotor_phases(nr, seed))):
            _set(v.disk[c][0], disk[0])
            _set(v.disk[c][1], disk[1])
            v.phase[c] = float(phase)
        _set(w.pos, start_pos)
        _set(w.quat, start_quat)
        _set(w.thrust, np.clip(structure.hover.thrusts, 0.0, structure.max_thrust))
        self.max_thrust = structure.max_thrust
        self._modules: C.Array | None = None  # type: ignore[type-arg]
        self._mocap = MocapFrames(imp, rng, self.pose_at)
        self._read = 0  # log entries already handed out

    # ---- for the loopback ----

    def attach(self, modules: list[ModuleRuntime], links: list[Link]) -> None:
        """The modules it steps and their clocks (the loopback calls this)."""
        if len(modules) != self._w.n_modules:
            raise ValueError(f"{len(modules)} modules for a structure of {self._w.n_modules}")
        radio = self._w.radio
        for i, link in enumerate(links):
            self._w.boot_us[i] = float(link.boot_offset_us)
            self._w.drift[i] = link.drift_ppm * 1e-6
            radio.latency_us[i], radio.jitter_us[i] = link.latency_us, link.jitter_us
            radio.spread_us[i], radio.loss[i] = link.broadcast_spread_us, link.loss
        self._modules = (C.c_void_p * len(modules))(*[m._ptr.value for m in modules])

    @property
    def next_step_us(self) -> int:
        return int(self._w.next_step_us)

    def run_until(self, until_us: int) -> int:
        if self._modules is None:
            raise RuntimeError("CWorld.run_until before attach()")
        return int(self._lib.hmq_world_run(C.byref(self._w), self._modules, until_us))

    def sense(self, module: int) -> tuple[np.ndarray, np.ndarray]:
        """What module's gyro (rad/s) and accelerometer (m/s^2) read now, in its frame (float32, as the core gets them)."""
        g, a = (C.c_double * 3)(), (C.c_double * 3)()
        self._lib.hmq_world_sense(C.byref(self._w), module, g, a)
        return np.array(g[:]), np.array(a[:])

    def last_forces(self) -> np.ndarray:
        if self._w.hist_count == 0:
            return np.zeros((self._w.n_modules, 4))
        h = self._w.hist[(self._w.hist_head - 1) % HISTORY]
        return (np.array(h.command[: self._w.n_rotors]) / self.max_thrust).reshape(-1, 4)

    def fail_rotor(self, rotor: int, at_us: int) -> None:
        """Stop rotor 4 i + j for good from host time at_us on (it spins down with the rotor lag)."""
        if not 0 <= rotor < self._w.n_rotors:
            raise ValueError(f"rotor {rotor} outside 0..{self._w.n_rotors - 1}")
        if not 0 <= int(at_us) < 2**64:  # a uint64 would silently keep it modulo 2^64 (0: stopped at once)
            raise ValueError(f"rotor failure time {at_us} us outside the world's clock")
        self._w.rotor_fail_us[rotor] = max(1, int(at_us))

    # ---- for the motion capture and the log ----

    @property
    def held(self) -> bool:
        return bool(self._w.held)

    def pose_at(self, t_us: int) -> tuple[list[float], list[float]]:
        h = self._lib.hmq_world_at(C.byref(self._w), max(0, t_us))
        if not h:
            return self._w.pos[:], self._w.quat[:]
        return h.contents.pos[:], h.contents.quat[:]

    def drain_log(self) -> np.ndarray:
        """The steps logged since the last call, oldest first, as a structured array (fields of _Step)."""
        w = self._w
        new = int(w.total_steps) - self._read
        if new > HISTORY:
            raise RuntimeError("the simulation log overflowed between two drains")
        self._read = int(w.total_steps)
        ring = np.frombuffer((C.c_char * C.sizeof(w.hist)).from_address(C.addressof(w.hist)), dtype=_STEP_DTYPE)
        return ring[(int(w.hist_head) - np.arange(new, 0, -1)) % HISTORY].copy()

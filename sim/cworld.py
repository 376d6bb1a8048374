"""The simulator's inner loop in C (``sim/csrc/hmq_world.h``): physics, sensors and every module's step.

Same model as :class:`hmodquad.sim.world.SimWorld` (the numpy reference the
tests hold it to), but the loopback hands it whole stretches of control steps
between radio events instead of calling Python at every step.
"""

from __future__ import annotations

import ctypes as C
import functools
import mmap
from pathlib import Path

import numpy as np

from hmodquad import _native as N
from hmodquad.loopback import Link
from hmodquad.radio import RadioParams
from hmodquad.runtime import ModuleRuntime
from hmodquad.structure import Structure
from hmodquad.trajectory import Trajectory

from .vibration import ROTOR_HZ_AT_FULL_THRUST, rotor_disks, rotor_phases
from .actuators import VOLTAGE_EXPONENT, ModuleActuators, module_actuators
from . import cradio
from .cradio import RadioC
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
        ("vbat", C.c_float * MAX_M),
    ]


_M3 = (C.c_double * 3) * 3

# the same record as numpy sees it, at the offsets ctypes computed
_STEP_NAMES = ("t_us", "pos", "quat", "command", "att_ref", "ref_pos", "mode0", "vbat")
_STEP_DTYPE = np.dtype(
    {
        "names": list(_STEP_NAMES),
        "formats": ["<u8", ("<f8", 3), ("<f8", 4), ("<f4", MAX_R), ("<f4", 4), ("<f4", 3), "u1", ("<f4", MAX_M)],
        "offsets": [getattr(_Step, n).offset for n in _STEP_NAMES],
        "itemsize": C.sizeof(_Step),
    }
)


class _Battery(C.Structure):
    _fields_ = [
        ("enabled", C.c_bool),
        ("cells", C.c_uint8),
        ("pm_state", C.c_uint8),
        ("capacity_c", C.c_double),
        ("charge", C.c_double),
        ("r_ohm", C.c_double),
        ("avionics_a", C.c_double),
        ("v_ref", C.c_double),
        ("low_voltage", C.c_double),
        ("voltage", C.c_double),
        ("current", C.c_double),
        ("above_low_us", C.c_uint64),
    ]


class _Actuator(C.Structure):
    _fields_ = [
        ("board", C.c_uint8),
        ("idle_thrust", C.c_uint16),
        ("cfg_curve", (C.c_double * 3) * 4),
        ("true_curve", (C.c_double * 3) * 4),
        ("voltage_exponent", C.c_double),
        ("power_per_thrust", C.c_double),
        ("thrust_max", C.c_float),
        ("thrust_min", C.c_float),
        ("vmotor2thrust", C.c_float * 4),
        ("supply_filtered", C.c_float),
        ("battery", _Battery),
        ("ratio", C.c_uint16 * 4),
    ]


def fill_actuator(a: _Actuator, setup: ModuleActuators) -> None:
    """The C chain set up as the Python one is (sim/actuators.py); the state as a board starts."""
    a.board = setup.kind
    a.idle_thrust = setup.idle_thrust
    for j in range(4):
        _set(a.cfg_curve[j], setup.cfg_curves[j])
        _set(a.true_curve[j], setup.true_curves[j])
    a.voltage_exponent = VOLTAGE_EXPONENT
    b = setup.board
    bat = a.battery
    bat.enabled = setup.battery_charge is not None
    bat.cells = b.cells if b is not None else 1
    bat.v_ref = setup.v_ref
    bat.low_voltage = b.low_voltage if b is not None else 3.2
    if b is not None:
        a.power_per_thrust = b.power_per_thrust
        bat.capacity_c, bat.r_ohm, bat.avionics_a = b.capacity_mah * 3.6, b.resistance_ohm, b.avionics_a
        if b.compensated:
            assert b.thrust_max is not None and b.thrust_min is not None and b.vmotor2thrust is not None
            a.thrust_max, a.thrust_min = b.thrust_max, b.thrust_min
            _set(a.vmotor2thrust, b.vmotor2thrust)
    _lib().hmq_actuator_reset(C.byref(a), 1.0 if setup.battery_charge is None else setup.battery_charge, 0)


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
        ("raw", (C.c_double * 3) * MAX_M),
    ]


class HealthC(C.Structure):
    """struct hmq_health: one module's firmware propeller test (sim/csrc/hmq_health.h)."""

    _fields_ = [
        ("start_prop_test", C.c_uint8),
        ("prop_test_pwm_ratio", C.c_uint16),
        ("threshold", C.c_float),
        ("threshold_low", C.c_float),
        ("on_ms", C.c_uint16),
        ("off_ms", C.c_uint16),
        ("variance_start_ms", C.c_uint16),
        ("own_ratio", C.c_uint16),
        ("var_x", C.c_float * 4),
        ("var_y", C.c_float * 4),
        ("motor_pass", C.c_uint8),
        ("test_count", C.c_uint16),
        ("state", C.c_uint8),
        ("motor", C.c_uint8),
        ("tick", C.c_uint32),
        ("beep_ms", C.c_uint32),
        ("noise_x", C.c_float),
        ("noise_y", C.c_float),
        ("acc_x", C.c_float * 100),
        ("acc_y", C.c_float * 100),
        ("ratio", C.c_uint16 * 4),
        ("overrun", C.c_uint32),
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
        ("radio", RadioC),
        ("has_ground", C.c_bool),
        ("on_ground", C.c_bool),
        ("ground_z", C.c_double),
        ("motors_locked", C.c_uint8 * MAX_M),
        ("impact_dv", C.c_double * 3),
        ("rotor_fail_us", C.c_uint64 * MAX_R),
        ("board_S", (C.c_double * 3) * MAX_M),
        ("vibration", _Vibration),
        ("act", _Actuator * MAX_M),
        ("u", C.c_float * MAX_R),
        ("arm_with_mode", C.c_uint8),
        ("armed", C.c_uint8 * MAX_M),
        ("time_modules", C.c_uint8),
        ("module_step_ns", C.c_uint64),
        ("module_steps", C.c_uint64),
        ("module_rx_ns", C.c_uint64),
        ("module_rx", C.c_uint64),
        ("health", HealthC * MAX_M),
        ("testing", C.c_uint8 * MAX_M),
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
    dll.hmq_world_broadcast_on.argtypes = [C.POINTER(_World), C.c_int, C.c_char_p, C.c_size_t, C.c_uint64]
    P = C.POINTER(cradio.RadioParamsC)
    for name, args in (("hmq_radio_on_air_us", [P, C.c_uint]), ("hmq_radio_unicast_us", [P, C.c_uint, C.c_uint, C.c_uint]),
                       ("hmq_radio_retransmit_us", [P, C.c_uint]), ("hmq_radio_broadcast_us", [P, C.c_uint, C.c_uint])):
        getattr(dll, name).argtypes = args
        getattr(dll, name).restype = C.c_double
    dll.hmq_radio_params_default.argtypes = [P]
    R = C.POINTER(RadioC)
    dll.hmq_radio_broadcast_stamped.argtypes = [R, C.c_int, C.c_char_p, C.c_size_t, C.c_uint, C.c_uint64]
    dll.hmq_radio_init.argtypes = [R, C.c_uint32, C.c_uint64]
    dll.hmq_radio_send.argtypes = [R, C.c_int, C.c_char_p, C.c_size_t, C.c_uint64]
    dll.hmq_radio_module_send.argtypes = [R, C.c_int, C.c_char_p, C.c_size_t, C.c_uint64]
    dll.hmq_radio_next_start_us.argtypes = [R]
    dll.hmq_radio_next_start_us.restype = C.c_uint64
    dll.hmq_radio_start_next.argtypes = [R]
    dll.hmq_world_run_radio.argtypes = [C.POINTER(_World), C.POINTER(C.c_void_p), C.c_uint64]
    dll.hmq_world_run_radio.restype = C.c_int
    dll.hmq_world_host_pop.argtypes = [C.POINTER(_World), C.c_uint64, C.c_char_p, C.POINTER(C.c_int)]
    dll.hmq_world_host_pop.restype = C.c_size_t
    dll.hmq_world_sense.argtypes = [C.POINTER(_World), C.c_int, C.POINTER(C.c_double), C.POINTER(C.c_double)]
    dll.hmq_vibration_sample.argtypes = [C.POINTER(_Vibration), C.c_int, C.POINTER(C.c_double), C.POINTER(C.c_double),
                                         C.c_double]
    dll.hmq_actuator_reset.argtypes = [C.POINTER(_Actuator), C.c_double, C.c_uint64]
    dll.hmq_actuator_targets.argtypes = [C.POINTER(_Actuator), C.POINTER(C.c_float), C.c_bool, C.c_bool, C.POINTER(C.c_double)]
    dll.hmq_battery_step.argtypes = [C.POINTER(_Actuator), C.POINTER(C.c_double), C.c_double, C.c_uint64]
    dll.hmq_cf2_compensate.argtypes = [C.POINTER(_Actuator), C.c_float, C.c_float]
    dll.hmq_cf2_compensate.restype = C.c_float
    dll.hmq_lipo_cell_voltage.argtypes = [C.c_double]
    dll.hmq_lipo_cell_voltage.restype = C.c_double
    dll.hmq_health_init.argtypes = [C.POINTER(HealthC), C.c_bool]
    dll.hmq_health_sizeof.restype = C.c_ulong
    if dll.hmq_health_sizeof() != C.sizeof(HealthC):
        raise RuntimeError(f"{path}: struct hmq_health is {dll.hmq_health_sizeof()} bytes, the mirror {C.sizeof(HealthC)}")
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
        radios: int = 1,
        radio: RadioParams | None = None,
    ) -> None:
        """radios: how many radios serve the modules (contiguous blocks); each is the channel model
        (hmq_radio.h) with the Crazyradio's figures (radio, default RadioParams()) when
        imperfections.radio_airtime, else the ideal channel."""
        imp = Imperfections.ideal() if imperfections is None else imperfections
        self.imperfections = imp
        rng = np.random.default_rng(seed)
        n, nr = len(structure.spec.modules), len(structure.max_thrust)
        # anonymous memory, zero pages mapped as they are first touched: the 4 MB step log costs nothing
        # until steps are logged (ctypes' own zeroed buffer faulted it all in: 4 ms of every session's set-up).
        # Private, as ctypes' buffer was: mmap's default, MAP_SHARED, gave a forked process the parent's world
        w = self._w = _World.from_buffer(mmap.mmap(-1, C.sizeof(_World), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS))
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
        self.actuators = module_actuators(structure, imp.true_thrust_curve, imp.battery_charge)
        for i, setup in enumerate(self.actuators):
            fill_actuator(w.act[i], setup)
        w.arm_with_mode = 1  # hmodquad sim has no platform arming: the platform is armed with the module
        # the ideal board's limit: the true curve's T(1) (the configured max_thrust unless told otherwise)
        _set(w.max_thrust, np.concatenate([a.true_curves.sum(axis=1) for a in self.actuators]))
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
        self.radio_params: RadioParams | None = (radio or RadioParams()) if imp.radio_airtime else None
        self.radio_of = cradio.radio_of(n, radios)
        self._mocap = MocapFrames(imp, rng, self.pose_at)
        self._read = 0  # log entries already handed out
        self._kept: list[tuple[int, np.ndarray]] = []  # drain_log(keep=True)'s steps, each with its first entry's index

    # ---- for the loopback ----

    def attach(self, modules: list[ModuleRuntime], links: list[Link]) -> None:
        """The modules it steps and their clocks (the loopback calls this)."""
        if len(modules) != self._w.n_modules:
            raise ValueError(f"{len(modules)} modules for a structure of {self._w.n_modules}")
        for i, link in enumerate(links):
            self._w.boot_us[i] = float(link.boot_offset_us)
            self._w.drift[i] = link.drift_ppm * 1e-6
        cradio.configure(self._w.radio, links, self.radio_of, self.radio_params)
        self._modules = (C.c_void_p * len(modules))(*[m._ptr.value for m in modules])

    def channel_stats(self) -> list[cradio.ChannelStats]:
        """Each radio's statistics since the start."""
        return cradio.channel_stats(self._w.radio, int(self._w.now_us))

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
        """The modules' last commands u (n x 4), 0 for a module whose motors are locked."""
        w = self._w
        if w.hist_count == 0:
            return np.zeros((w.n_modules, 4))
        u = np.array(w.u[: w.n_rotors], dtype=np.float64).reshape(-1, 4)
        u[np.array(w.motors_locked[: w.n_modules], dtype=bool)] = 0.0
        return u

    def battery_voltage(self, module: int) -> float:
        """V at the module's battery terminals (pm.vbat)."""
        return float(self._w.act[module].battery.voltage)

    def pm_state(self, module: int) -> int:
        """The firmware's pm.state for the module: 0 battery, 3 low power."""
        return int(self._w.act[module].battery.pm_state)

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

    def drain_log(self, keep: bool = False) -> np.ndarray:
        """The steps logged since the last call, oldest first, as a structured array (fields of _Step). With
        `keep`, the world also keeps them for `kept_log`: a caller stopped by Ctrl-C after this returns and
        before it stores the steps loses nothing (the bridge, whose log and metrics are written after a Ctrl-C)."""
        w = self._w
        total = int(w.total_steps)
        new = total - self._read
        if new > HISTORY:
            raise RuntimeError("the simulation log overflowed between two drains")
        ring = np.frombuffer((C.c_char * C.sizeof(w.hist)).from_address(C.addressof(w.hist)), dtype=_STEP_DTYPE)
        steps = ring[(int(w.hist_head) - np.arange(new, 0, -1)) % HISTORY].copy()
        # kept, then marked read: a Ctrl-C before the mark reads them again at the next drain (kept_log takes each
        # entry once); marking first lost them (the bridge stopped at its first drain, 1 s in, wrote no log)
        if keep:
            self._kept.append((self._read, steps))
        self._read = total
        return steps

    def kept_log(self) -> np.ndarray | None:
        """Every step drain_log(keep=True) returned, oldest first, each once; None if there are none."""
        parts, upto = [], 0
        for first, steps in self._kept:
            fresh = steps[max(0, upto - first):]
            if len(fresh):
                parts.append(fresh)
            upto = max(upto, first + len(steps))
        return np.concatenate(parts) if parts else None

"""ctypes view of the C core (``firmware/core``), built as ``libhmodquad.so``.

The struct layouts below mirror the C headers field by field; at load time
their sizes are checked against the library's own ``sizeof`` so that a header
change without a matching change here fails loudly instead of reading garbage.
This module is private: the typed API lives in :mod:`hmodquad.structure`,
:mod:`hmodquad.control` and :mod:`hmodquad.trajectory`.
"""

from __future__ import annotations

import ctypes as C
import functools
import os
from pathlib import Path

MAX_MODULES = 8
ROTORS_PER_MODULE = 4
MAX_ROTORS = MAX_MODULES * ROTORS_PER_MODULE
LA_MAX_ROWS = 6
LA_MAX_COLS = 32
ABI_VERSION = 2


class CoreError(Exception):
    """An error code returned by the C core, with its description."""

    def __init__(self, code: int, message: str, module: int | None = None) -> None:
        self.code = code
        self.module = module
        where = f" (module {module + 1})" if module is not None and module >= 0 else ""
        super().__init__(f"{message}{where}")


class Vec(C.Structure):
    _fields_ = [("x", C.c_float), ("y", C.c_float), ("z", C.c_float)]


class Mat33(C.Structure):
    _fields_ = [("m", (C.c_float * 3) * 3)]


class Quat(C.Structure):
    _fields_ = [("w", C.c_float), ("x", C.c_float), ("y", C.c_float), ("z", C.c_float)]


class Tilt(C.Structure):
    _fields_ = [("roll", C.c_float), ("pitch", C.c_float)]


class Motor(C.Structure):
    _fields_ = [("curve", C.c_float * 3), ("idle", C.c_float)]


class ModuleParams(C.Structure):
    _fields_ = [
        ("mass", C.c_float),
        ("size", C.c_float * 3),
        ("rotor_offset", C.c_float),
        ("max_thrust", C.c_float * ROTORS_PER_MODULE),
        ("km_over_kf", C.c_float),
        ("has_inertia", C.c_bool),
        ("inertia", Mat33),
        ("has_motor", C.c_bool),
        ("motor", Motor * ROTORS_PER_MODULE),
    ]


class ModuleSpec(C.Structure):
    _fields_ = [
        ("x", C.c_float),
        ("y", C.c_float),
        ("yaw", C.c_float),
        ("tilt", Tilt * ROTORS_PER_MODULE),
        ("params", ModuleParams),
    ]


class StructureSpec(C.Structure):
    _fields_ = [("n_modules", C.c_uint8), ("modules", ModuleSpec * MAX_MODULES)]


class Structure(C.Structure):
    _fields_ = [
        ("n_modules", C.c_uint8),
        ("n_rotors", C.c_uint8),
        ("mass", C.c_float),
        ("com", Vec),
        ("inertia", Mat33),
        ("rotor_pos", Vec * MAX_ROTORS),
        ("rotor_axis", Vec * MAX_ROTORS),
        ("rotor_kappa", C.c_float * MAX_ROTORS),
        ("max_thrust", C.c_float * MAX_ROTORS),
        ("min_thrust", C.c_float * MAX_ROTORS),
        ("km_over_kf", C.c_float * MAX_ROTORS),
        ("A", (C.c_float * LA_MAX_COLS) * LA_MAX_ROWS),
        ("motor", Motor * MAX_ROTORS),
    ]


class Svd(C.Structure):
    _fields_ = [
        ("rows", C.c_uint8),
        ("cols", C.c_uint8),
        ("sigma", C.c_float * LA_MAX_ROWS),
        ("u", (C.c_float * LA_MAX_ROWS) * LA_MAX_ROWS),
        ("w", (C.c_float * LA_MAX_ROWS) * LA_MAX_COLS),
    ]


class FFrame(C.Structure):
    _fields_ = [("sigma", C.c_float * 3), ("rank_force", C.c_uint8), ("R_SF", Mat33)]


class Alloc(C.Structure):
    _fields_ = [
        ("dof", C.c_uint8),
        ("axis5", C.c_uint8),
        ("B", (C.c_float * LA_MAX_COLS) * LA_MAX_ROWS),
        ("pinv", (C.c_float * LA_MAX_ROWS) * LA_MAX_COLS),
        ("Bw", (C.c_float * LA_MAX_COLS) * LA_MAX_ROWS),
        ("Tw", (C.c_float * LA_MAX_ROWS) * LA_MAX_ROWS),
        ("weight", C.c_float * LA_MAX_ROWS),
        ("row_norm", C.c_float * LA_MAX_ROWS),
    ]


class WlsWork(C.Structure):
    _fields_ = [
        ("M", (C.c_float * LA_MAX_ROWS) * LA_MAX_ROWS),
        ("L", (C.c_float * LA_MAX_ROWS) * LA_MAX_ROWS),
        ("r", C.c_float * LA_MAX_ROWS),
        ("lambda_", C.c_float * LA_MAX_ROWS),
        ("xs", C.c_float * LA_MAX_COLS),
    ]


class WlsResult(C.Structure):
    _fields_ = [("iterations", C.c_uint8), ("converged", C.c_bool), ("residual", C.c_float * LA_MAX_ROWS)]


class AllocWork(C.Structure):
    _fields_ = [
        ("failed", C.c_uint32),
        ("max_iter", C.c_uint8),
        ("bounded", C.c_bool),
        ("converged", C.c_bool),
        ("iterations", C.c_uint8),
        ("shortfall", C.c_float),
        ("u", C.c_float * MAX_ROTORS),
        ("up", C.c_float * MAX_ROTORS),
        ("lo", C.c_float * MAX_ROTORS),
        ("hi", C.c_float * MAX_ROTORS),
        ("x", C.c_float * MAX_ROTORS),
        ("side", C.c_uint8 * MAX_ROTORS),
        ("warm", C.c_bool),
        ("wls", WlsWork),
        ("res", WlsResult),
    ]


class Hover(C.Structure):
    _fields_ = [
        ("feasible", C.c_bool),
        ("bounded", C.c_bool),
        ("max_rotor_fraction", C.c_float),
        ("min_rotor_fraction", C.c_float),
        ("pinv_max_fraction", C.c_float),
        ("pinv_min_fraction", C.c_float),
        ("shortfall", C.c_float),
        ("u", C.c_float * MAX_ROTORS),
    ]


class Config(C.Structure):
    _fields_ = [
        ("valid", C.c_bool),
        ("s", Structure),
        ("f", FFrame),
        ("sigma", C.c_float * LA_MAX_ROWS),
        ("rank", C.c_uint8),
        ("dof", C.c_uint8),
        ("alloc", Alloc),
        ("hover", Hover),
    ]


class Balance(C.Structure):
    _fields_ = [
        ("balanced", C.c_bool),
        ("torque", Vec),
        ("torque_thrust", Vec),
        ("torque_drag", Vec),
        ("force", Vec),
    ]


class Gains(C.Structure):
    _fields_ = [("kp", Vec), ("kv", Vec), ("kR", Vec), ("kw", Vec), ("ki", Vec), ("kiR", Vec), ("max_tilt", C.c_float)]


class State(C.Structure):
    _fields_ = [("pos", Vec), ("vel", Vec), ("quat", Quat), ("omega", Vec)]


class Reference(C.Structure):
    _fields_ = [
        ("pos", Vec),
        ("vel", Vec),
        ("acc", Vec),
        ("yaw", C.c_float),
        ("yaw_rate", C.c_float),
        ("pitch", C.c_float),
        ("roll", C.c_float),
        ("alpha", Vec),
    ]


class ControlOut(C.Structure):
    _fields_ = [
        ("rows", C.c_uint8),
        ("wrench", C.c_float * LA_MAX_ROWS),
        ("a_r", Vec),
        ("R_des", Mat33),
        ("e_R", Vec),
        ("e_w", Vec),
        ("torque", Vec),
    ]


class Traj(C.Structure):
    _fields_ = [
        ("kind", C.c_uint8),
        ("attitude", C.c_uint8),
        ("x", C.c_float),
        ("y", C.c_float),
        ("z", C.c_float),
        ("x0", C.c_float),
        ("y0", C.c_float),
        ("z0", C.c_float),
        ("radius", C.c_float),
        ("period", C.c_float),
        ("z_min", C.c_float),
        ("z_max", C.c_float),
        ("period_z", C.c_float),
        ("length", C.c_float),
        ("width", C.c_float),
        ("corner", C.c_float),
        ("ramp", C.c_float),
        ("yaw", C.c_float),
        ("yaw_rate", C.c_float),
        ("pitch", C.c_float),
        ("roll", C.c_float),
    ]


class Program(C.Structure):
    _fields_ = [("n", C.c_uint8), ("duration", C.c_float * 8), ("seg", Traj * 8)]


class Limits(C.Structure):
    _fields_ = [
        ("mocap_timeout_us", C.c_uint32),
        ("arm_mocap_age_us", C.c_uint32),
        ("failsafe_hold_us", C.c_uint32),
        ("blind_descent_us", C.c_uint32),
        ("blind_thrust", C.c_float),
        ("host_timeout_us", C.c_uint32),
        ("land_speed", C.c_float),
        ("land_z", C.c_float),
        ("status_period_us", C.c_uint32),
        ("max_att_error", C.c_float),
        ("max_pos_error", C.c_float),
        ("lost_control_us", C.c_uint32),
    ]


class ModuleStatus(C.Structure):
    _fields_ = [
        ("mode", C.c_uint8),
        ("last_error", C.c_int8),
        ("index", C.c_uint8),
        ("configured", C.c_bool),
        ("has_program", C.c_bool),
        ("synced", C.c_bool),
        ("mocap_fresh", C.c_bool),
        ("motors_allowed", C.c_bool),
        ("safety_reason", C.c_int8),
        ("failsafe_phase", C.c_uint8),
        ("dof", C.c_uint8),
        ("clock_spread_us", C.c_uint32),
        ("latency_us", C.c_uint32),
        ("mocap_age_us", C.c_uint32),
        ("rx_ok", C.c_uint32),
        ("rx_errors", C.c_uint32),
        ("saturated_steps", C.c_uint32),
        ("tx_dropped", C.c_uint32),
        ("mocap_dropped", C.c_uint32),
        ("mocap_gated", C.c_uint32),
        ("mocap_reacquired", C.c_uint32),
        ("clock_outliers", C.c_uint32),
        ("clock_resets", C.c_uint32),
        ("failsafes", C.c_uint32),
        ("emergencies", C.c_uint32),
        ("failed_rotors", C.c_uint32),
        ("rotors_detected", C.c_uint8),
        ("rotor_effectiveness", C.c_float * 4),
        ("bounded_steps", C.c_uint32),
        ("short_steps", C.c_uint32),
        ("imu_rejected", C.c_uint32),
        ("structure_time_us", C.c_uint64),
        ("pos", Vec),
        ("vel", Vec),
        ("quat", Quat),
        ("forces", C.c_float * 4),
        ("ref", Reference),
        ("att_ref", Quat),
        ("clock_offset_us", C.c_int64),
        ("clock_drift_ppm", C.c_float),
        ("poses_rx", C.c_uint32),
        ("pose_age_max_us", C.c_uint32),
        ("integral_acc", Vec),
        ("integral_alpha", Vec),
        ("clock_crowded", C.c_uint32),
    ]


# index in enum hmq_abi_struct -> the mirror
_ABI_STRUCTS: dict[int, type[C.Structure]] = {
    0: StructureSpec,
    1: Config,
    2: Gains,
    3: State,
    4: Reference,
    5: ControlOut,
    6: Traj,
    7: Balance,
    8: ModuleSpec,
    9: Svd,
    11: ModuleStatus,
    12: Limits,
    13: Program,
    15: AllocWork,
    16: Hover,
}

_P = C.POINTER

_SIGNATURES: dict[str, tuple[object, list[object]]] = {
    "hmq_abi_version": (C.c_int, []),
    "hmq_abi_sizeof": (C.c_size_t, [C.c_int]),
    "hmq_strerror": (C.c_char_p, [C.c_int]),
    "hmq_module_params_default": (None, [_P(ModuleParams)]),
    "hmq_svd": (C.c_int, [_P((C.c_float * LA_MAX_COLS) * LA_MAX_ROWS), C.c_int, C.c_int, _P(Svd)]),
    "hmq_svd_rank": (C.c_int, [_P(Svd), C.c_float]),
    "hmq_svd_pinv": (None, [_P(Svd), C.c_float, _P((C.c_float * LA_MAX_ROWS) * LA_MAX_COLS)]),
    "hmq_config_build": (C.c_int, [_P(StructureSpec), _P(Config), _P(C.c_int)]),
    "hmq_motor_linear": (None, [_P(Motor), C.c_float]),
    "hmq_motor_validate": (C.c_int, [_P(Motor)]),
    "hmq_motor_thrust": (C.c_float, [_P(Motor), C.c_float]),
    "hmq_motor_command": (C.c_float, [_P(Motor), C.c_float]),
    "hmq_module_balance": (C.c_int, [_P(ModuleSpec), _P(Balance)]),
    "hmq_rmodule_tilt": (C.c_int, [Vec, _P(Tilt)]),
    "hmq_gains_default": (None, [_P(Gains)]),
    "hmq_gains_validate": (C.c_int, [_P(Gains)]),
    "hmq_control_structure": (
        C.c_int,
        [_P(Config), _P(Gains), _P(State), _P(Reference), _P(ControlOut), _P(C.c_float)],
    ),
    "hmq_control_module": (
        C.c_int,
        [_P(Config), _P(Gains), _P(State), _P(Reference), C.c_int, _P(AllocWork), _P(ControlOut), _P(C.c_float),
         _P(C.c_uint8)],
    ),
    "hmq_wls_solve": (
        C.c_int,
        [_P((C.c_float * LA_MAX_COLS) * LA_MAX_ROWS), C.c_int, C.c_int, C.c_float, _P(C.c_float), _P(C.c_float),
         _P(C.c_float), C.c_int, _P(C.c_float), _P(C.c_uint8), _P(WlsWork), _P(WlsResult)],
    ),
    "hmq_alloc_work_init": (None, [_P(AllocWork)]),
    "hmq_alloc_bounded": (C.c_int, [_P(Alloc), _P(Structure), _P(C.c_float), _P(AllocWork)]),
    "hmq_alloc_hover_wrench": (None, [_P(Structure), Mat33, _P(Alloc), _P(C.c_float)]),
    "hmq_alloc_reach": (C.c_bool, [_P(Alloc), _P(Structure), _P(C.c_float), C.c_float, _P(AllocWork), _P(C.c_float)]),
    "hmq_alloc_margin": (C.c_float, [_P(Alloc), _P(Structure), _P(C.c_float), C.c_int, C.c_float, _P(AllocWork)]),
    "hmq_traj_default": (None, [_P(Traj), C.c_uint8]),
    "hmq_traj_validate": (C.c_int, [_P(Traj), C.c_int]),
    "hmq_traj_eval": (None, [_P(Traj), C.c_float, _P(Reference)]),
    "hmq_preset_name": (C.c_char_p, [C.c_int]),
    "hmq_crc32": (C.c_uint32, [C.c_uint32, C.c_char_p, C.c_size_t]),
    "hmq_quat_pack": (C.c_uint32, [Quat]),
    "hmq_quat_unpack": (Quat, [C.c_uint32]),
    "hmq_decode_config": (C.c_int, [C.c_char_p, C.c_size_t, _P(StructureSpec), _P(C.c_uint8)]),
    "hmq_decode_program": (C.c_int, [C.c_char_p, C.c_size_t, _P(Program)]),
    "hmq_config_digest": (C.c_uint32, [_P(Config)]),
    "hmq_limits_default": (None, [_P(Limits)]),
    "hmq_clock_init": (None, [C.c_void_p]),
    "hmq_clock_add_sample": (C.c_bool, [C.c_void_p, C.c_uint64, C.c_uint64]),
    "hmq_clock_add_rtt": (None, [C.c_void_p, C.c_uint32, C.c_uint64]),
    "hmq_clock_hold": (None, [C.c_void_p, C.c_bool, C.c_uint64]),
    "hmq_clock_synced": (C.c_bool, [C.c_void_p]),
    "hmq_clock_host_time": (C.c_uint64, [C.c_void_p, C.c_uint64]),
    "hmq_module_init": (None, [C.c_void_p]),
    "hmq_module_set_limits": (C.c_int, [C.c_void_p, _P(Limits)]),
    "hmq_module_set_gains": (C.c_int, [C.c_void_p, _P(Gains)]),
    "hmq_module_get_limits": (None, [C.c_void_p, _P(Limits)]),
    "hmq_module_get_gains": (None, [C.c_void_p, _P(Gains)]),
    "hmq_module_receive": (C.c_int, [C.c_void_p, C.c_char_p, C.c_size_t, C.c_uint64]),
    "hmq_module_step": (None, [C.c_void_p, C.c_uint64, Vec, Vec, _P(C.c_float)]),
    "hmq_module_pop_tx": (C.c_size_t, [C.c_void_p, C.c_char_p]),
    "hmq_module_get_status": (None, [C.c_void_p, _P(ModuleStatus)]),
    "hmq_module_set_motors_allowed": (None, [C.c_void_p, C.c_bool]),
    "hmq_module_set_rearm_grace": (C.c_int, [C.c_void_p, C.c_uint32]),
    "hmq_preset_structure": (C.c_int, [C.c_int, _P(StructureSpec)]),
    "hmq_preset_trajectory": (C.c_int, [C.c_int, C.c_float, _P(Traj)]),
}


def library_path() -> Path:
    """Where the shared library is: ``$HMODQUAD_LIB``, else the repository's build folder."""
    env = os.environ.get("HMODQUAD_LIB")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "build" / "lib" / "libhmodquad.so"


@functools.cache
def lib() -> C.CDLL:
    """Load the core once, declare its signatures and check the ABI."""
    path = library_path()
    if not path.exists():
        raise RuntimeError(f"the C core is not built: {path} is missing (run `make setup`)")
    dll = C.CDLL(str(path))
    for name, (restype, argtypes) in _SIGNATURES.items():
        fn = getattr(dll, name)
        fn.restype = restype
        fn.argtypes = argtypes
    if dll.hmq_abi_version() != ABI_VERSION:
        raise RuntimeError(f"{path} has ABI {dll.hmq_abi_version()}, this package expects {ABI_VERSION}")
    for index, mirror in _ABI_STRUCTS.items():
        native = dll.hmq_abi_sizeof(index)
        if native != C.sizeof(mirror):
            raise RuntimeError(
                f"{path}: struct layout mismatch for {mirror.__name__}: C has {native} bytes, Python {C.sizeof(mirror)}"
            )
    return dll


def clock_size() -> int:
    return int(lib().hmq_abi_sizeof(14))


def module_size() -> int:
    """sizeof(struct hmq_module): the runtime is opaque to Python, only its size matters."""
    return int(lib().hmq_abi_sizeof(10))


def strerror(code: int) -> str:
    return lib().hmq_strerror(code).decode()


def check(code: int, module: int | None = None) -> None:
    """Raise :class:`CoreError` for a non-zero return code."""
    if code != 0:
        raise CoreError(code, lib().hmq_strerror(code).decode(), module)

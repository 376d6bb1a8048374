"""Write the fuzz target's seed corpus: whole sessions with a module, in its operation format (fuzz_module.c)."""

from __future__ import annotations

import struct
import sys
from dataclasses import replace
from pathlib import Path

import hmodquad.protocol as P
from hmodquad.control import Gains
from hmodquad.motor import MotorModel
from hmodquad.presets import preset_structure
from hmodquad.runtime import Limits
from hmodquad.structure import StructureSpec
from hmodquad.trajectory import Trajectory

PACKET, UPLOAD, STEPS, JUMP, GAINS, LIMITS, MOTORS, BEACONS, POSE, START = range(10)
REST = struct.pack("<6h", 0, 0, 0, 0, 0, 981)  # gyro 0, specific force g up (0.01 units)


def packet(msg: P.Message) -> bytes:
    data = msg.encode()
    return bytes([PACKET, len(data)]) + data


def upload(kind: int, data: bytes) -> bytes:
    return bytes([UPLOAD, kind]) + struct.pack("<H", len(data)) + data


OP_MAX = 8  # the most steps or beacons one operation runs (fuzz_module.c: n % 8 + 1)


def _chunks(n: int) -> list[int]:
    return [min(OP_MAX, n - k) for k in range(0, n, OP_MAX)]


def steps(n: int, sensors: bytes = REST) -> bytes:
    return b"".join(bytes([STEPS, k - 1]) + sensors for k in _chunks(n))


def pose(x_mm: int, y_mm: int, z_mm: int, age_10us: int = 1000, quat: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)) -> bytes:
    return bytes([POSE]) + struct.pack("<hhhIH", x_mm, y_mm, z_mm, P.quat_pack(quat), age_10us)


def beacons(n: int, skew_us: int = 0, flags: int = P.BEACON_BROADCAST) -> bytes:
    return b"".join(bytes([BEACONS, k - 1]) + struct.pack("<hB", skew_us, flags) for k in _chunks(n))


def gains(g: Gains) -> bytes:
    return bytes([GAINS]) + struct.pack("<19f", *g.kp, *g.kv, *g.kR, *g.kw, *g.ki, *g.kiR, g.max_tilt)


def limits(lim: Limits) -> bytes:
    return bytes([LIMITS]) + struct.pack(
        "<IIIIfIffIffI", lim.mocap_timeout_us, lim.arm_mocap_age_us, lim.failsafe_hold_us, lim.blind_descent_us,
        lim.blind_thrust, lim.host_timeout_us, lim.land_speed, lim.land_z, lim.status_period_us, lim.max_att_error,
        lim.max_pos_error, lim.lost_control_us,
    )  # fmt: skip


def with_motors(spec: StructureSpec) -> StructureSpec:
    """The same structure with a motor model on every module: the upload's format 2 (hmq_motor.h)."""
    motor = MotorModel.uniform((0.0, 0.25, 0.75), 7000 / 65535)
    return replace(spec, modules=tuple(replace(m, params=replace(m.params, motor=motor)) for m in spec.modules))


def synced(preset: str, index: int, motors: bool = False) -> bytes:
    """Configured (format 2 with motor models when asked), a program loaded, synchronised."""
    spec = with_motors(preset_structure(preset)) if motors else preset_structure(preset)
    out = upload(P.UPLOAD_CONFIG, P.encode_config(spec, index))
    out += upload(P.UPLOAD_PROGRAM, P.encode_program([(2.0, Trajectory(kind="hover", z=1.0)),
                                                       (0.0, Trajectory(kind="circle", z=1.0, x=-0.5))]))  # fmt: skip
    return out + gains(Gains.default()) + limits(Limits.default()) + beacons(60) + beacons(10)


def armed(preset: str, index: int, motors: bool = False) -> bytes:
    return synced(preset, index, motors) + pose(0, 0, 1000) + steps(1) + packet(P.Arm()) + steps(1)


def flying(preset: str, index: int, motors: bool = False) -> bytes:
    out = armed(preset, index, motors) + bytes([START]) + struct.pack("<i", 20_000) + steps(15)  # 20 ms ahead of its clock
    for k in range(10):
        out += pose(0, k, 1000) + steps(4)
    return out


def session(preset: str, index: int, motors: bool = False) -> bytes:
    """From a fresh module: configure, upload, sync, arm, start, fly with poses, land: every mode on the way."""
    out = flying(preset, index, motors)
    for k in range(30):
        out += pose(0, 10 + k, 1000) + steps(4)
    return out + packet(P.Land()) + steps(64) * 3 + packet(P.Emergency()) + steps(2) + packet(P.Disarm())


PRELUDES = (synced("rect6", 1), armed("rect6", 1), flying("rect6", 1))  # the snapshots inputs may start from


def write_preludes(path: Path) -> None:
    """The C the fuzz target includes: each prelude as a byte array (fuzz_module.c, build_snapshots)."""
    lines = ["/* written by firmware/fuzz/make_seeds.py: the snapshots' preludes, in the target's operation format */"]
    for k, data in enumerate(PRELUDES):
        body = ",".join(str(b) for b in data)
        lines.append(f"static const uint8_t PRELUDE_{k}[{len(data)}] = {{{body}}};")
    lines.append(f"#define PRELUDE_COUNT {len(PRELUDES)}")
    lines.append("static const uint8_t *const PRELUDES[] = {" + ", ".join(f"PRELUDE_{k}" for k in range(len(PRELUDES))) + "};")
    lines.append("static const size_t PRELUDE_LENGTHS[] = {" + ", ".join(str(len(d)) for d in PRELUDES) + "};")
    path.write_text("\n".join(lines) + "\n")


def main(folder: str, preludes: str) -> None:
    """Seeds into folder; the preludes' C into the file `preludes`. A seed's first byte picks its start."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    fresh = bytes([0])
    for preset, n in (("helix4", 1), ("rect5", 2), ("rect6", 4)):
        for i in range(n):
            (d / f"{preset}-{i}").write_bytes(fresh + session(preset, i))
        (d / f"{preset}-motors-0").write_bytes(fresh + session(preset, 0, motors=True))
    (d / "jumps").write_bytes(fresh + flying("rect5", 0) + bytes([JUMP]) + struct.pack("<i", -500_000) + steps(64))
    (d / "status").write_bytes(fresh + packet(P.StatusRequest()))
    for k, name in enumerate(("synced", "armed", "flying"), start=1):  # short inputs from each snapshot
        (d / f"from-{name}").write_bytes(bytes([k]) + pose(0, 0, 1000) + steps(8) + packet(P.Land()) + steps(64))
    (d / "from-flying-glitch").write_bytes(bytes([3]) + pose(100, 0, 1000) + steps(4) + pose(0, 0, 1000) + steps(64))
    (d / "from-armed-late-start").write_bytes(bytes([2]) + bytes([START]) + struct.pack("<i", -1000) + steps(10))
    write_preludes(Path(preludes))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])

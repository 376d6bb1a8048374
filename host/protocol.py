"""The host <-> module wire protocol: the Python twin of ``firmware/core/hmq_proto.h``.

Every packet is at most 30 bytes, little-endian, ``[version, type, payload...]``.
Encoding and decoding are byte-identical with the C; the tests hold them so.
See ``firmware/PROTOCOL.md`` for the message table.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from .structure import StructureSpec
from .trajectory import KINDS, PITCH, ROLL, Trajectory

VERSION = 1
MTU = 30
HEADER = 2
CHUNK_DATA = 25
UPLOAD_FORMAT = 1  # the program's format, and the configuration's without motor models
CONFIG_FORMAT_LINEAR, CONFIG_FORMAT = 1, 2  # 2: a has_motor byte per module (hmq_upload.h)
UPLOAD_CONFIG, UPLOAD_PROGRAM = 1, 2
PROGRAM_MAX = 8
MOCAP_RANGE_M = 32.767  # int16 millimetres


class ProtocolError(ValueError):
    """A packet that does not follow the protocol."""


@dataclass(frozen=True)
class Message:
    TYPE: ClassVar[int]
    FORMAT: ClassVar[str]  # struct format of the payload after the header, without '<'

    def encode(self) -> bytes:
        cls = type(self)
        names = _FIELD_NAMES.get(cls)
        if names is None:  # dataclasses.fields() is slow for a 120 Hz stream: once per class
            names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(self))
        try:
            payload = struct.pack("<" + self.FORMAT, *(getattr(self, n) for n in names))
        except struct.error as e:
            raise ProtocolError(f"{cls.__name__}: {e}") from None
        return bytes((VERSION, self.TYPE)) + payload


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


# ---- host -> module ----


@dataclass(frozen=True)
class StatusRequest(Message):
    TYPE = 0x01
    FORMAT = ""


@dataclass(frozen=True)
class UploadBegin(Message):
    TYPE = 0x10
    FORMAT = "BHI"
    kind: int
    total: int
    crc: int


@dataclass(frozen=True)
class UploadChunk(Message):
    TYPE = 0x11
    FORMAT = "BH"
    kind: int
    seq: int
    data: bytes = b""

    def encode(self) -> bytes:
        if not 1 <= len(self.data) <= CHUNK_DATA:
            raise ProtocolError(f"UploadChunk: 1 to {CHUNK_DATA} data bytes, got {len(self.data)}")
        try:
            return bytes((VERSION, self.TYPE)) + struct.pack("<BH", self.kind, self.seq) + bytes(self.data)
        except struct.error as e:
            raise ProtocolError(f"UploadChunk: {e}") from None


@dataclass(frozen=True)
class UploadCommit(Message):
    TYPE = 0x12
    FORMAT = "B"
    kind: int


BEACON_BROADCAST = 1
BEACON_STAMP_AT = 4  # byte offset of SYNC_BEACON's host_us in the packet (a transport may stamp it as it leaves)


@dataclass(frozen=True)
class SyncBeacon(Message):
    TYPE = 0x20
    FORMAT = "HQB"
    seq: int
    host_us: int
    flags: int = 0  # BEACON_BROADCAST when sent to every module at once


@dataclass(frozen=True)
class SyncRequest(Message):
    TYPE = 0x21
    FORMAT = "HQ"
    seq: int
    host_us: int


@dataclass(frozen=True)
class SyncRtt(Message):
    TYPE = 0x22
    FORMAT = "HI"
    seq: int
    rtt_us: int


@dataclass(frozen=True)
class Mocap(Message):
    TYPE = 0x30
    FORMAT = "IhhhI"
    t_us: int  # low 32 bits of structure time
    x_mm: int
    y_mm: int
    z_mm: int
    quat: int  # smallest three

    @classmethod
    def from_pose(cls, t_us: int, pos_m: Sequence[float], quat_wxyz: Sequence[float]) -> Mocap:
        if any(not math.isfinite(v) or abs(v) > MOCAP_RANGE_M for v in pos_m):
            raise ProtocolError(f"mocap position {list(pos_m)} m outside +-{MOCAP_RANGE_M} m or not finite")
        mm = [int(_round_half_away(float(v) * 1000.0)) for v in pos_m]  # only the host encodes poses
        return cls(t_us & 0xFFFFFFFF, mm[0], mm[1], mm[2], quat_pack(quat_wxyz))


@dataclass(frozen=True)
class MocapBeacon(Message):
    """A sync beacon and a pose in one packet: one broadcast per pose carries both (docs/radio.md)."""

    TYPE = 0x60
    FORMAT = "HQBIhhhI"
    seq: int
    host_us: int  # as SYNC_BEACON's: stamped as it leaves
    flags: int
    t_us: int  # then MOCAP's fields
    x_mm: int
    y_mm: int
    z_mm: int
    quat: int

    @classmethod
    def of(cls, seq: int, host_us: int, flags: int, pose: Mocap) -> MocapBeacon:
        return cls(seq, host_us, flags, pose.t_us, pose.x_mm, pose.y_mm, pose.z_mm, pose.quat)


@dataclass(frozen=True)
class Arm(Message):
    TYPE = 0x40
    FORMAT = ""


@dataclass(frozen=True)
class Start(Message):
    TYPE = 0x41
    FORMAT = "Q"
    start_us: int


@dataclass(frozen=True)
class Land(Message):
    TYPE = 0x42
    FORMAT = ""


@dataclass(frozen=True)
class Disarm(Message):
    TYPE = 0x43
    FORMAT = ""


@dataclass(frozen=True)
class Emergency(Message):
    TYPE = 0x44
    FORMAT = ""


# ---- module -> host ----


@dataclass(frozen=True)
class Ack(Message):
    TYPE = 0x80
    FORMAT = "BbB"  # for_type u8, code i8, mode u8
    for_type: int
    code: int
    mode: int


@dataclass(frozen=True)
class ChunkAck(Message):
    TYPE = 0x81
    FORMAT = "BHb"
    kind: int
    seq: int
    code: int


@dataclass(frozen=True)
class CommitResult(Message):
    TYPE = 0x82
    FORMAT = "BbBBBI"
    kind: int
    code: int
    rank: int
    dof: int
    module: int
    digest: int


@dataclass(frozen=True)
class SyncReply(Message):
    TYPE = 0x83
    FORMAT = "HIQHQ"
    seq: int
    host_us_lo: int
    local_rx_us: int
    turnaround_us: int
    struct_rx_us: int  # 2^64 - 1 when the module is not synced


@dataclass(frozen=True)
class RotorFailed(Message):
    """The rotors every module's allocation leaves out (bit 4 i + j: module i's M(j+1)); ACK."""

    TYPE = 0x50
    FORMAT = "I"
    mask: int


@dataclass(frozen=True)
class Status(Message):
    TYPE = 0x84
    FORMAT = "BbBBHHHHHQbBHBB"
    mode: int
    last_error: int
    flags: int  # 1 configured, 2 program, 4 synced, 8 mocap fresh, 16 started, 32 motors allowed
    index: int
    clock_spread_us: int
    latency_us: int
    mocap_age_ms: int  # 0xFFFF: never
    saturated_steps: int
    rx_errors: int
    structure_time_us: int
    safety_reason: int = 0  # hmq_error code of the last failsafe, emergency or forced landing (0: none)
    poses_rx: int = 0  # byte 25: poses received, modulo 256 (issue 14)
    pose_age_max_100us: int = 0  # bytes 26-27: the oldest pose on arrival since the last STATUS, 0.1 ms
    rotors: int = 0  # low nibble: own rotors out of the allocation; high: own rotors found stopped
    rotors_out: int = 0  # how many rotors of the structure the module's allocation leaves out


@dataclass(frozen=True)
class RotorReport(Message):
    """A module found its own rotors stopped (bit j: M(j+1)); effectiveness per rotor in %."""

    TYPE = 0x88
    FORMAT = "BBBBBBI"
    module: int
    rotors: int
    effectiveness1: int
    effectiveness2: int
    effectiveness3: int
    effectiveness4: int
    t_ms: int  # structure time, ms (low 32 bits)


MESSAGES: dict[int, type[Message]] = {
    m.TYPE: m
    for m in (
        StatusRequest, UploadBegin, UploadChunk, UploadCommit, SyncBeacon, SyncRequest, SyncRtt, Mocap,
        Arm, Start, Land, Disarm, Emergency, RotorFailed, MocapBeacon, Ack, ChunkAck, CommitResult, SyncReply,
        Status, RotorReport,
    )
}

MODES = ("idle", "configured", "synced", "armed", "flying", "landing", "failsafe", "emergency")


def decode(packet: bytes) -> Message:
    """Parse one packet; raise ProtocolError for anything malformed."""
    if not HEADER <= len(packet) <= MTU:
        raise ProtocolError(f"packet of {len(packet)} bytes: {HEADER} to {MTU} expected")
    if packet[0] != VERSION:
        raise ProtocolError(f"protocol version {packet[0]}, this host speaks {VERSION}")
    cls = MESSAGES.get(packet[1])
    if cls is None:
        raise ProtocolError(f"unknown message type 0x{packet[1]:02x}")
    payload = packet[HEADER:]
    if cls is UploadChunk:
        if not 4 <= len(payload) <= 3 + CHUNK_DATA:
            raise ProtocolError(f"UploadChunk payload of {len(payload)} bytes")
        kind, seq = struct.unpack_from("<BH", payload)
        return UploadChunk(kind, seq, bytes(payload[3:]))
    size = struct.calcsize("<" + cls.FORMAT)
    if len(payload) != size:
        raise ProtocolError(f"{cls.__name__} payload of {len(payload)} bytes, {size} expected")
    return cls(*struct.unpack("<" + cls.FORMAT, payload))


# ---- quaternions: "smallest three" in 32 bits ----

_SCALE = np.float32(511.0)
_SQRT1_2 = np.float32(0.70710678118654752)


def _round_half_away(x: float) -> float:
    """C's lroundf: halves away from zero (Python's round() rounds them to even)."""
    return math.copysign(math.floor(abs(x) + 0.5), x)


_F32 = struct.Struct("<f")


def _round_f32(x: float) -> float:
    """Round to float32. One +, -, *, / or sqrt done in float64 and rounded once gives the float32
    result exactly (float64 carries more than twice float32's bits), so this emulates C's float."""
    return _F32.unpack(_F32.pack(x))[0]


_SCALE_F = 511.0
_SQRT1_2_F = _round_f32(0.70710678118654752)


def quat_pack(q: Sequence[float]) -> int:
    """(w, x, y, z) -> u32, exactly as hmq_quat_pack computes it in float32.

    A float64 pass decides unless a value lies within float32's error of a rounding boundary (a
    tie for the largest component, or a scaled component near k + 1/2); then the float32 pass runs.
    """
    fast = _quat_pack_float64(q)
    return fast if fast is not None else _quat_pack_float32(q)


def _quat_pack_float64(q: Sequence[float]) -> int | None:
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 1e-10 and math.isfinite(n)):
        return None
    c = (w / n, x / n, y / n, z / n)
    mags = sorted(abs(v) for v in c)
    if mags[3] - mags[2] < 1e-5:  # nearly tied for the largest: let float32 decide
        return None
    largest = max(range(4), key=lambda i: abs(c[i]))
    sign = -1.0 if c[largest] < 0 else 1.0
    packed = largest
    for i in range(4):
        if i == largest:
            continue
        v = sign * c[i] / math.sqrt(0.5) * 511.0
        if abs(abs(v) % 1.0 - 0.5) < 1e-3:  # float32's rounding could go either way here
            return None
        packed = (packed << 10) | (int(_round_half_away(v)) & 0x3FF)
    return packed


def _quat_pack_float32(q: Sequence[float]) -> int:
    c = [_round_f32(float(v)) for v in q]
    acc = _round_f32(c[0] * c[0])
    for v in c[1:]:
        acc = _round_f32(acc + _round_f32(v * v))  # C's order: left to right
    n = _round_f32(math.sqrt(acc)) if math.isfinite(acc) else math.nan
    if not n > 0 or not math.isfinite(n):
        c = [1.0, 0.0, 0.0, 0.0]
    else:
        inv = _round_f32(1.0 / n)
        c = [_round_f32(inv * v) for v in c]
    largest = 0
    for i in range(1, 4):
        if abs(c[i]) > abs(c[largest]):
            largest = i
    sign = -1.0 if c[largest] < 0 else 1.0
    packed = largest
    for i in range(4):
        if i == largest:
            continue
        v = min(max(_round_f32(_round_f32(sign * c[i]) / _SQRT1_2_F), -1.0), 1.0)
        packed = (packed << 10) | (int(_round_half_away(_round_f32(v * _SCALE_F))) & 0x3FF)
    return packed


def quat_unpack(packed: int) -> np.ndarray:
    """u32 -> (w, x, y, z), the inverse of quat_pack to within 0.1 deg."""
    largest = packed >> 30
    c = np.zeros(4)
    shift = 20
    for i in range(4):
        if i == largest:
            continue
        n = (packed >> shift) & 0x3FF
        if n >= 512:
            n -= 1024
        c[i] = n / 511.0 * math.sqrt(0.5)
        shift -= 10
    c[largest] = math.sqrt(max(0.0, 1.0 - float(np.sum(c**2))))
    return c / np.linalg.norm(c)


# ---- uploads ----


def crc32(data: bytes) -> int:
    """CRC-32 (IEEE, as zlib), the uploads' checksum."""
    return zlib.crc32(data) & 0xFFFFFFFF


def _f32(*values: float) -> bytes:
    for v in values:
        if not math.isfinite(v):
            raise ProtocolError(f"non-finite value {v} in an upload")
    return struct.pack(f"<{len(values)}f", *values)


def encode_config(spec: StructureSpec, module_index: int) -> bytes:
    """The configuration upload for one module (hmq_upload.h's layout).

    Format 1 when no module has a motor model (what modules without motor models take), else 2.
    """
    n = len(spec.modules)
    if not 1 <= n <= 8:
        raise ProtocolError(f"a structure has 1 to 8 modules, got {n}")
    if not 0 <= module_index < n:
        raise ProtocolError(f"module index {module_index} outside 0..{n - 1}")
    fmt = CONFIG_FORMAT if any(m.params.motor is not None for m in spec.modules) else CONFIG_FORMAT_LINEAR
    out = bytearray((fmt, module_index, n))
    for m in spec.modules:
        p = m.params
        out += _f32(m.position[0], m.position[1], m.yaw)
        for roll, pitch in m.tilts:
            out += _f32(roll, pitch)
        out += _f32(p.mass, *p.size, p.rotor_offset, *p.max_thrust, p.km_over_kf)
        if p.inertia is None:
            out.append(0)
        else:
            I = p.inertia
            out.append(1)
            out += _f32(I[0][0], I[1][1], I[2][2], I[0][1], I[0][2], I[1][2])
        if fmt == CONFIG_FORMAT:
            if p.motor is None:
                out.append(0)
            else:
                out.append(1)
                out += _f32(p.motor.idle)
                for curve in p.motor.curves:
                    out += _f32(*curve)
    return bytes(out)


_SEGMENT_FIELDS = (
    "x", "y", "z", "x0", "y0", "z0", "radius", "period", "z_min", "z_max", "period_z",
    "length", "width", "corner", "ramp", "yaw", "yaw_rate",
)


def encode_program(segments: Sequence[tuple[float, Trajectory]]) -> bytes:
    """The program upload: (duration s, trajectory) segments; 0 s = open-ended (last only)."""
    if not 1 <= len(segments) <= PROGRAM_MAX:
        raise ProtocolError(f"a program has 1 to {PROGRAM_MAX} segments, got {len(segments)}")
    out = bytearray((UPLOAD_FORMAT, len(segments)))
    for duration, t in segments:
        if t.kind not in KINDS:
            raise ProtocolError(f"unknown trajectory {t.kind!r}")
        mask = (PITCH if t.pitch is not None else 0) | (ROLL if t.roll is not None else 0)
        out += _f32(duration)
        out += bytes((KINDS.index(t.kind), mask))
        out += _f32(*(getattr(t, f) for f in _SEGMENT_FIELDS), t.pitch or 0.0, t.roll or 0.0)
    return bytes(out)


def chunks(kind: int, data: bytes) -> list[UploadChunk]:
    return [UploadChunk(kind, seq, data[i : i + CHUNK_DATA]) for seq, i in enumerate(range(0, len(data), CHUNK_DATA))]

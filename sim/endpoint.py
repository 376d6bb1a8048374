"""One simulated module as a Crazyflie endpoint: the CRTP services stock cflib talks to.

A datagram is one CRTP packet (header byte, 0..30 payload bytes), as cflib's
UDP driver sends it. The endpoint answers what ``Crazyflie.open_link()`` asks
(link source, protocol version, log and parameter TOCs in the v2 format,
memory list, parameter reads and writes, echo pings), streams log blocks,
takes arming requests (supervisor port, and the legacy platform command),
and hands app-channel packets to the module runtime through the simulated
radio. Anything it cannot parse is dropped and counted, never raised.

What it does not model: the commander and high-level commander ports (the
module runtime ignores setpoints, as the firmware app does), memories (the
list is empty), persistent parameters, the console.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

from hmodquad._native import CoreError
from hmodquad.runtime import ModuleRuntime

from .module_vars import (
    FIRMWARE_LOGS, LOG_TYPES, LOGS, PARAM_READ_ONLY, PARAM_TYPES, PARAMS, STRUCT_CODES, FirmwareLogVar, LogVar, Power,
)

ALL_LOGS: tuple[LogVar | FirmwareLogVar, ...] = LOGS + FIRMWARE_LOGS

PROTOCOL_VERSION = 12  # >= 12: cflib uses the supervisor port for arming
MAX_PAYLOAD = 30
LOG_BLOCKS_MAX = 16
LOG_PAYLOAD_MAX = MAX_PAYLOAD - 4  # block id and 24-bit timestamp come first

# ports and channels (cflib.crtp.crtpstack.CRTPPort)
CONSOLE, PARAM, COMMANDER, MEM, LOGGING, LOCALIZATION = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6
SETPOINT_GENERIC, SUPERVISOR, HL_COMMANDER, PLATFORM, LINKCTRL = 0x7, 0x9, 0x8, 0xD, 0xF
IGNORED_PORTS = {CONSOLE, COMMANDER, LOCALIZATION, SETPOINT_GENERIC, HL_COMMANDER}
ENOENT, E2BIG, ENOMEM, EEXIST = 2, 7, 12, 17


def header(port: int, channel: int) -> int:
    return (port & 0xF) << 4 | 0x3 << 2 | (channel & 0x3)


def packet(port: int, channel: int, payload: bytes) -> bytes:
    return bytes([header(port, channel)]) + payload


def _toc_crc(entries: list[tuple[int, str, str]]) -> int:
    return zlib.crc32(b"".join(bytes([t]) + f"{g}.{n}".encode() for t, g, n in entries))


@dataclass
class _LogBlock:
    period_ms: int = 100
    variables: list[tuple[LogVar | FirmwareLogVar, str]] = field(default_factory=list)  # with the type fetched as
    running: bool = False
    next_ms: float = 0.0

    def size(self) -> int:
        return sum(struct.calcsize("<" + STRUCT_CODES[fetch]) for _, fetch in self.variables)


@dataclass
class EndpointCounters:
    received: int = 0
    dropped: int = 0  # garbage, truncated, unknown: parsed and thrown away
    ignored: int = 0  # valid packets of services not modelled (setpoints, console)
    app_in: int = 0
    app_out: int = 0
    log_packets: int = 0


class CrazyflieEndpoint:
    """The CRTP side of one simulated module. handle() takes a datagram, returns the replies."""

    def __init__(
        self,
        runtime: ModuleRuntime,
        to_module: Callable[[bytes], None],
        *,
        requires_arming: bool = True,
        on_arming: Callable[[bool], None] | None = None,
        power: Callable[[], Power] | None = None,
    ) -> None:
        """power: the battery's readings for pm.vbat and pm.state (default: a full 1S cell)."""
        self.runtime = runtime
        self._power = power or Power
        self.to_module = to_module
        self.requires_arming = requires_arming
        self.platform_armed = not requires_arming
        self._on_arming = on_arming
        self.counters = EndpointCounters()
        self._blocks: dict[int, _LogBlock] = {}
        self._log_toc = [(LOG_TYPES[v.ctype], v.group, v.name) for v in ALL_LOGS]
        self._param_toc = [
            (PARAM_TYPES[p.ctype] | (PARAM_READ_ONLY if p.write is None else 0), p.group, p.name) for p in PARAMS
        ]
        self._log_crc, self._param_crc = _toc_crc(self._log_toc), _toc_crc(self._param_toc)

    # ---- in ----

    def handle(self, datagram: bytes, now_ms: float) -> list[bytes]:
        self.counters.received += 1
        try:
            replies = self._dispatch(datagram, now_ms)
        except (IndexError, struct.error, ValueError, KeyError, OverflowError):
            replies = None
        if replies is None:
            self.counters.dropped += 1
            return []
        return replies

    def _dispatch(self, d: bytes, now_ms: float) -> list[bytes] | None:
        if not d or len(d) > MAX_PAYLOAD + 1:
            return None
        port, channel, data = d[0] >> 4, d[0] & 0x3, d[1:]
        if d == b"\xff":  # cflib's scan probe: a null packet, answered with one
            return [b"\xff"]
        if port == LINKCTRL:
            return self._link(channel, data)
        if port == PLATFORM:
            return self._platform(channel, data)
        if port == SUPERVISOR:
            return self._supervisor(channel, data)
        if port == LOGGING:
            return self._log(channel, data, now_ms)
        if port == PARAM:
            return self._param(channel, data)
        if port == MEM:
            return [packet(MEM, 0, bytes([1, 0]))] if channel == 0 and data[:1] == b"\x01" else None
        if port in IGNORED_PORTS:
            self.counters.ignored += 1
            return []
        return None

    def _link(self, channel: int, data: bytes) -> list[bytes] | None:
        if channel == 0:  # echo: cflib's pings come back byte for byte
            return [packet(LINKCTRL, 0, data)]
        if channel == 1 and data[:1] == b"\x00":
            return [packet(LINKCTRL, 1, b"Bitcraze Crazyflie")]
        return None

    def _platform(self, channel: int, data: bytes) -> list[bytes] | None:
        if channel == 2:  # the app channel: into the module runtime, over the simulated radio
            if not data:
                return None
            self.counters.app_in += 1
            self.to_module(bytes(data))
            return []
        if channel == 1 and data[:1] == b"\x00":
            return [packet(PLATFORM, 1, bytes([0, PROTOCOL_VERSION]))]
        if channel == 1 and data[:1] == b"\x01":
            return [packet(PLATFORM, 1, b"\x01hmodquad-bridge")]
        if channel == 0 and data[:1] == b"\x01" and len(data) >= 2:  # legacy arming request
            self._arm(bool(data[1]))
            return []
        return None

    def _supervisor(self, channel: int, data: bytes) -> list[bytes] | None:
        if channel == 1 and data[:1] == b"\x01" and len(data) >= 2:
            self._arm(bool(data[1]))
            return [packet(SUPERVISOR, 1, bytes([0x81, 1, int(self.platform_armed)]))]
        if channel == 0 and data[:1] == b"\x0c":
            bits = (1 << 0) | (int(self.platform_armed) << 1) | (int(self.platform_armed) << 3)
            return [packet(SUPERVISOR, 0, bytes([0x8C]) + struct.pack("<H", bits))]
        return None

    def _arm(self, armed: bool) -> None:
        self.platform_armed = armed or not self.requires_arming
        if self._on_arming is not None:
            self._on_arming(self.platform_armed)

    # ---- TOCs ----

    @staticmethod
    def _toc(port: int, data: bytes, entries: list[tuple[int, str, str]], crc: int) -> list[bytes] | None:
        cmd = data[0]
        if cmd == 3:  # info v2: count, CRC (and for the log: block and operation capacity)
            extra = bytes([LOG_BLOCKS_MAX, 128]) if port == LOGGING else b""
            return [packet(port, 0, bytes([3]) + struct.pack("<HI", len(entries), crc) + extra)]
        if cmd == 2:  # item v2
            ident = struct.unpack("<H", data[1:3])[0]
            if ident >= len(entries):
                return None
            t, g, n = entries[ident]
            return [packet(port, 0, bytes([2]) + struct.pack("<H", ident) + bytes([t]) + f"{g}\0{n}\0".encode())]
        return None

    # ---- log ----

    def _log(self, channel: int, data: bytes, now_ms: float) -> list[bytes] | None:
        if channel == 0:
            return self._toc(LOGGING, data, self._log_toc, self._log_crc)
        if channel != 1:
            return None
        cmd = data[0]
        if cmd == 5:  # reset
            self._blocks.clear()
            return [packet(LOGGING, 1, bytes([5, 0, 0]))]
        block_id = data[1]
        if cmd in (6, 7):  # create / append, v2: (type, id lo, id hi) per variable
            return [packet(LOGGING, 1, bytes([cmd, block_id, self._log_add(cmd, block_id, data[2:])]))]
        if cmd == 2:  # delete
            status = 0 if self._blocks.pop(block_id, None) is not None else ENOENT
            return [packet(LOGGING, 1, bytes([2, block_id, status]))]
        if cmd == 3:  # start, period in 10 ms
            block = self._blocks.get(block_id)
            if block is None:
                return [packet(LOGGING, 1, bytes([3, block_id, ENOENT]))]
            block.period_ms, block.running, block.next_ms = max(10, 10 * data[2]), True, now_ms
            return [packet(LOGGING, 1, bytes([3, block_id, 0]))]
        if cmd == 4:  # stop
            block = self._blocks.get(block_id)
            if block is not None:
                block.running = False
            return [packet(LOGGING, 1, bytes([4, block_id, 0 if block else ENOENT]))]
        return None

    def _log_add(self, cmd: int, block_id: int, items: bytes) -> int:
        if len(items) % 3:
            raise ValueError("truncated log block")
        if cmd == 6:
            if block_id in self._blocks:
                return EEXIST
            if len(self._blocks) >= LOG_BLOCKS_MAX:
                return ENOMEM
            block = _LogBlock()
        else:
            existing = self._blocks.get(block_id)
            if existing is None:
                return ENOENT
            block = existing
        fetch_names = {code: name for name, code in LOG_TYPES.items()}
        added: list[tuple[LogVar | FirmwareLogVar, str]] = []
        for k in range(0, len(items), 3):
            type_byte, ident = items[k], struct.unpack("<H", items[k + 1 : k + 3])[0]
            if ident >= len(ALL_LOGS) or (type_byte & 0x0F) not in fetch_names:
                return ENOENT
            added.append((ALL_LOGS[ident], fetch_names[type_byte & 0x0F]))
        candidate = _LogBlock(block.period_ms, block.variables + added, block.running, block.next_ms)
        if candidate.size() > LOG_PAYLOAD_MAX:
            return E2BIG
        self._blocks[block_id] = candidate
        return 0

    def due_log_packets(self, now_ms: float, timestamp_ms: int) -> list[bytes]:
        """The log-data packets whose period has come; values from the module's status now."""
        due = [(i, b) for i, b in self._blocks.items() if b.running and now_ms >= b.next_ms]
        if not due:
            return []
        status, power = self.runtime.status(), self._power()
        out = []
        for block_id, block in due:
            block.next_ms = max(block.next_ms + block.period_ms, now_ms - block.period_ms)
            body = b"".join(
                _pack(fetch, var.read(status) if isinstance(var, LogVar) else var.read(power)) for var, fetch in block.variables
            )
            ts = timestamp_ms & 0xFFFFFF
            out.append(packet(LOGGING, 2, bytes([block_id, ts & 0xFF, ts >> 8 & 0xFF, ts >> 16]) + body))
        self.counters.log_packets += len(out)
        return out

    # ---- params ----

    def _param(self, channel: int, data: bytes) -> list[bytes] | None:
        if channel == 0:
            return self._toc(PARAM, data, self._param_toc, self._param_crc)
        ident = struct.unpack("<H", data[0:2])[0]
        if ident >= len(PARAMS):
            return None
        p = PARAMS[ident]
        code = "<" + STRUCT_CODES[p.ctype]
        if channel == 1:  # read: id, status, value
            return [packet(PARAM, 1, data[0:2] + b"\x00" + _pack(p.ctype, p.read(self.runtime)))]
        if channel == 2:  # write: id, value; the reply carries the value in effect
            (value,) = struct.unpack(code, data[2 : 2 + struct.calcsize(code)])
            if p.write is not None:
                try:
                    p.write(self.runtime, value)
                except (CoreError, ValueError):
                    pass  # the core refused (out of range, or flying): the old value stays and is echoed
            return [packet(PARAM, 2, data[0:2] + _pack(p.ctype, p.read(self.runtime)))]
        return None


def _pack(ctype: str, value: float | int) -> bytes:
    code = STRUCT_CODES[ctype]
    if code == "f":
        return struct.pack("<f", float(value))
    bits = 8 * struct.calcsize(code)
    v = int(value)
    if code.isupper():
        v = max(0, min(v, (1 << bits) - 1))
    else:
        v = max(-(1 << (bits - 1)), min(v, (1 << (bits - 1)) - 1))
    return struct.pack("<" + code, v)

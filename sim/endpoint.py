"""One simulated module as a Crazyflie endpoint: the CRTP services stock cflib talks to.

A datagram is one CRTP packet (header byte, 0..30 payload bytes), as cflib's
UDP driver sends it. The endpoint answers what ``Crazyflie.open_link()`` asks
(link source, protocol version, log and parameter TOCs in the v2 format,
memory list, parameter reads and writes, echo pings), streams log blocks,
takes arming requests (supervisor port, and the legacy platform command),
and hands app-channel packets to the module runtime through the simulated
radio. Anything it cannot parse is dropped and counted, never raised.

Besides the app's parameters and logs it serves the firmware's own groups that
clients read (``deck``, ``pm``, ``motor``, ``stabilizer.thrust``, ``sys``,
``supervisor.info``; see ``board.py``) and, given the module's propeller test,
the ``health`` group that runs it (``health.py``). Parameter writes answer as the
firmware's ``param_logic.c`` does: the written value is echoed before the value
is applied, so a write the module refuses (its callback puts the old value
back) looks accepted until the parameter is read again; a write to a
read-only parameter gets no answer; an unknown id gets ``PARAM_NOT_FOUND``.

What it does not model: the commander and high-level commander ports (the
module runtime ignores setpoints, as the firmware app does), memories (the
list is empty), persistent parameters, the console.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from hmodquad._native import CoreError
from hmodquad.runtime import ModuleRuntime, RuntimeStatus

from .board import (BOARD_LOGS, BOARD_PARAMS, REARM_GRACE_US, BoardLogVar, BoardParamVar, BoardState, EmulatedBoard,
                    board_param_type)  # fmt: skip
from .board import motor_ratios as _motor_ratios
from .cworld import HealthC
from .health import HEALTH_LOGS, HEALTH_PARAMS, HealthLogVar, HealthParamVar
from .module_vars import LOG_TYPES, LOGS, PARAM_READ_ONLY, PARAM_TYPES, PARAMS, STRUCT_CODES, LogVar, Number, ParamVar, Power

PROTOCOL_VERSION = 12  # >= 12: cflib uses the supervisor port for arming
MAX_PAYLOAD = 30
LOG_BLOCKS_MAX = 16
LOG_PAYLOAD_MAX = MAX_PAYLOAD - 4  # block id and 24-bit timestamp come first

# ports and channels (cflib.crtp.crtpstack.CRTPPort)
CONSOLE, PARAM, COMMANDER, MEM, LOGGING, LOCALIZATION = 0x0, 0x2, 0x3, 0x4, 0x5, 0x6
SETPOINT_GENERIC, SUPERVISOR, HL_COMMANDER, PLATFORM, LINKCTRL = 0x7, 0x9, 0x8, 0xD, 0xF
IGNORED_PORTS = {CONSOLE, COMMANDER, LOCALIZATION, SETPOINT_GENERIC, HL_COMMANDER}
ENOENT, E2BIG, ENOMEM, EEXIST = 2, 7, 12, 17
PARAM_NOT_FOUND = 2  # param.h: the answer to a write of an unknown id
BOARD_PERIOD_MS = 10.0  # how often the emulated supervisor looks; the firmware's at 25 Hz (RATE_SUPERVISOR, 40 ms):
# a timeout fires within 10 ms of its limit here, at the next 40 ms tick on a board


def header(port: int, channel: int) -> int:
    return (port & 0xF) << 4 | 0x3 << 2 | (channel & 0x3)


def packet(port: int, channel: int, payload: bytes) -> bytes:
    return bytes([header(port, channel)]) + payload


def _toc_crc(entries: list[tuple[int, str, str]]) -> int:
    return zlib.crc32(b"".join(bytes([t]) + f"{g}.{n}".encode() for t, g, n in entries))


@dataclass
class _LogBlock:
    period_ms: int = 100
    variables: list[tuple[LogVar | BoardLogVar | HealthLogVar, str]] = field(default_factory=list)  # with the type fetched as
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
    supervisor_disarms: int = 0  # the supervisor's preflight or landed timeout disarmed the platform
    supervisor_rearms: int = 0  # ... or, on a board that arms itself, withdrew the motors until it armed itself again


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
        motors: Callable[[], Sequence[int]] | None = None,
        health: HealthC | None = None,
        idle: int = 0,
    ) -> None:
        """power: the battery's readings for pm.vbat and pm.state (default: a full 1S cell); motors: the four
        16-bit motor ratios now (default: the module's commands, 0 while the platform is not armed); health: the
        module's propeller test in the world (its group served; default none: the group is absent); idle: the
        board's powerDist.idleThrust while armed (the supervisor's test of flying)."""
        self.runtime = runtime
        self.to_module = to_module
        self.requires_arming = requires_arming
        self.platform_armed = not requires_arming
        self._on_arming = on_arming
        self.board = EmulatedBoard(not requires_arming, power or Power, idle)
        self._rearming = False
        if not requires_arming:  # as the app does on a board built without CONFIG_MOTORS_REQUIRE_ARMING
            runtime.set_rearm_grace(REARM_GRACE_US)
        self._motors = motors
        self.counters = EndpointCounters()
        self._blocks: dict[int, _LogBlock] = {}
        self._health = health
        self._logs: tuple[LogVar | BoardLogVar | HealthLogVar, ...] = (*LOGS, *BOARD_LOGS,
                                                                       *(HEALTH_LOGS if health is not None else ()))
        self._params: tuple[ParamVar | BoardParamVar | HealthParamVar, ...] = (
            *PARAMS, *BOARD_PARAMS, *(HEALTH_PARAMS if health is not None else ()))
        self._log_toc = [(LOG_TYPES[v.ctype], v.group, v.name) for v in self._logs]
        self._param_toc = [(_param_type(p), p.group, p.name) for p in self._params]
        self._log_crc, self._param_crc = _toc_crc(self._log_toc), _toc_crc(self._param_toc)
        self._board_state: BoardState | None = None
        self._board_ms = 0.0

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
            return self._supervisor(channel, data, now_ms)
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

    def _supervisor(self, channel: int, data: bytes, now_ms: float) -> list[bytes] | None:
        if channel == 1 and data[:1] == b"\x01" and len(data) >= 2:
            self._arm(bool(data[1]))
            return [packet(SUPERVISOR, 1, bytes([0x81, 1, int(self.platform_armed)]))]
        if channel == 0 and data[:1] == b"\x0c":  # crtp_supervisor.c: supervisorGetInfoBitfield(), supervisor.info
            return [packet(SUPERVISOR, 0, bytes([0x8C]) + struct.pack("<H", self.board_state(now_ms).info))]
        return None

    def _arm(self, armed: bool) -> None:
        self.platform_armed = armed or not self.requires_arming
        if not self.platform_armed:  # the supervisor's timeouts start over at the next arming
            self.board.disarmed()
        self._board_state = None  # the next look sees the new arming
        if self._on_arming is not None:  # a board re-arming itself keeps its motors until it has
            self._on_arming(self.platform_armed and not self._rearming)

    def _read_param(self, p: ParamVar | BoardParamVar | HealthParamVar) -> Number:
        if isinstance(p, BoardParamVar):
            return p.value
        if isinstance(p, HealthParamVar):
            assert self._health is not None
            return p.read(self._health)
        return p.read(self.runtime)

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
        added: list[tuple[LogVar | BoardLogVar | HealthLogVar, str]] = []
        for k in range(0, len(items), 3):
            type_byte, ident = items[k], struct.unpack("<H", items[k + 1 : k + 3])[0]
            if ident >= len(self._logs) or (type_byte & 0x0F) not in fetch_names:
                return ENOENT
            added.append((self._logs[ident], fetch_names[type_byte & 0x0F]))
        candidate = _LogBlock(block.period_ms, block.variables + added, block.running, block.next_ms)
        if candidate.size() > LOG_PAYLOAD_MAX:
            return E2BIG
        self._blocks[block_id] = candidate
        return 0

    def board_state(self, now_ms: float) -> BoardState:
        """What the firmware around the app reports now, refreshed every BOARD_PERIOD_MS."""
        if self._board_state is None or now_ms - self._board_ms >= BOARD_PERIOD_MS or now_ms < self._board_ms:
            status = self.runtime.status()
            stopped = not self.platform_armed or self._rearming
            ratios = self._motors() if self._motors is not None else _motor_ratios(status.forces, stopped)
            state = self.board.update(now_ms, self.platform_armed, ratios, status)
            if state.timed_out:  # the supervisor's preflight or landed timeout: it disarms the platform
                self._arm(False)
                self.counters.supervisor_disarms += 1
                state = replace(state, armed=False, timed_out=False)  # what it says from now on
            if state.rearming != self._rearming:  # a board that arms itself: the motors withdrawn, or back
                self._rearming = state.rearming
                self.counters.supervisor_rearms += state.rearming
                if self._on_arming is not None:
                    self._on_arming(not state.rearming)
            self._board_state, self._board_ms = state, now_ms
        return self._board_state

    def supervise(self, now_ms: float) -> None:
        """What the firmware's supervisor does at its own pace, asked or not (its timeouts disarm or re-arm)."""
        self.board_state(now_ms)

    def due_log_packets(self, now_ms: float, timestamp_ms: int) -> list[bytes]:
        """The log-data packets whose period has come; values from the module's status now."""
        board = self.board_state(now_ms)
        due = [(i, b) for i, b in self._blocks.items() if b.running and now_ms >= b.next_ms]
        if not due:
            return []
        status = self.runtime.status()  # the app's variables fresh, the board's from its last look
        out = []
        for block_id, block in due:
            block.next_ms = max(block.next_ms + block.period_ms, now_ms - block.period_ms)
            body = b"".join(_pack(fetch, self._read_log(var, board, status)) for var, fetch in block.variables)
            ts = timestamp_ms & 0xFFFFFF
            out.append(packet(LOGGING, 2, bytes([block_id, ts & 0xFF, ts >> 8 & 0xFF, ts >> 16]) + body))
        self.counters.log_packets += len(out)
        return out

    def _read_log(self, var: LogVar | BoardLogVar | HealthLogVar, board: BoardState, status: RuntimeStatus) -> Number:
        if isinstance(var, BoardLogVar):
            return var.read(board)
        if isinstance(var, HealthLogVar):
            assert self._health is not None  # served only with it
            return var.read(self._health)
        return var.read(status)

    # ---- params ----

    def _param(self, channel: int, data: bytes) -> list[bytes] | None:
        if channel == 0:
            return self._toc(PARAM, data, self._param_toc, self._param_crc)
        if channel not in (1, 2):
            return None
        ident = struct.unpack("<H", data[0:2])[0]
        if ident >= len(self._params):  # paramReadProcess / paramWriteProcess: unknown id
            return [packet(PARAM, channel, data[0:2] + bytes([ENOENT if channel == 1 else PARAM_NOT_FOUND]))]
        p = self._params[ident]
        if channel == 1:  # read: id, status, value
            return [packet(PARAM, 1, data[0:2] + b"\x00" + _pack(p.ctype, self._read_param(p)))]
        # write: id, value. A read-only parameter gets no answer; otherwise the packet is echoed as it came
        # (the value written), then the value is applied: a refusal puts the old value back, unseen
        if isinstance(p, BoardParamVar) or p.write is None:
            return []
        code = "<" + STRUCT_CODES[p.ctype]
        (value,) = struct.unpack(code, data[2 : 2 + struct.calcsize(code)])
        if isinstance(p, HealthParamVar):  # the firmware's own variable: stored as written, read at its next step
            assert self._health is not None
            p.write(self._health, value)
            return [packet(PARAM, 2, bytes(data))]
        try:
            p.write(self.runtime, value)
        except (CoreError, ValueError):
            pass  # the core refused (out of range, or flying): the old value stays
        return [packet(PARAM, 2, bytes(data))]


def _param_type(p: ParamVar | BoardParamVar | HealthParamVar) -> int:
    """The TOC's type byte: the C type, and the read-only and core flags."""
    if isinstance(p, BoardParamVar):
        return board_param_type(p)
    if isinstance(p, HealthParamVar):
        return PARAM_TYPES[p.ctype] | p.flags
    return PARAM_TYPES[p.ctype] | (PARAM_READ_ONLY if p.write is None else 0)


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

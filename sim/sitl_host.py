"""A host in simulated time for the firmware in the loop: the commander and a minimal CRTP client, in process.

``hmodquad bridge --firmware`` serves the firmware processes on UDP paced to the wall clock, so stock cflib,
``hmodquad fly`` and cfclient can talk to them; a loaded machine that cannot keep four firmware processes in
real time then degrades the flight (a bridge that falls 100 ms behind starves every module of motion
capture). Here nothing waits for the wall clock: the host lives in the bridge's simulated time (as
``hmodquad sim``'s commander does), so a session is the same however slow the machine is, and as fast as it
allows. Used by the tests of the firmware in the loop.

- :class:`SimTimeTransport` is the commander's transport: app-channel packets (CRTP port 13, channel 2) to and
  from the firmware, in simulated time.
- :class:`CrtpHost` speaks the firmware's other services to one module, as cflib would: parameter TOC,
  reads and writes (the reply to a write is the firmware's echo), log blocks, the supervisor's arming, raw
  setpoints.
"""

from __future__ import annotations

import ctypes as C
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from .sitl import FirmwareBridge

PARAM, COMMANDER, LOGGING, COMMANDER_GENERIC, SUPERVISOR, PLATFORM, LINKCTRL = 0x2, 0x3, 0x5, 0x7, 0x9, 0xD, 0xF
APP_CHANNEL = 2
STRUCT = {0x08: "B", 0x09: "H", 0x0A: "I", 0x00: "b", 0x01: "h", 0x02: "i", 0x06: "f"}  # param types (low nibble)
LOG_STRUCT = {1: "B", 2: "H", 3: "I", 4: "b", 5: "h", 6: "i", 7: "f"}


def header(port: int, channel: int) -> int:
    return (port & 0xF) << 4 | 0x3 << 2 | (channel & 0x3)


class FirmwareTimeout(RuntimeError):
    """The firmware did not answer a CRTP request within the simulated time allowed."""


class SimTimeLink:
    """Every firmware process of a FirmwareBridge, driven by a host in this process, in simulated time.

    Like cflib's link statistics it pings each module every 100 ms (CRTP link echo): the firmware calls a
    link without a packet for CONFIG_RADIO_ACTIVITY_TIMEOUT_MS (1 s) disconnected, and then drops every log
    block and flushes its CRTP queues (log.c)."""

    PING_US = 100_000

    def __init__(self, bridge: FirmwareBridge) -> None:
        self.bridge = bridge
        self.n = len(bridge.spec.modules)
        self.app: deque[tuple[int, bytes]] = deque()  # (module, app-channel payload)
        self.crtp: list[deque[bytes]] = [deque() for _ in range(self.n)]  # every other CRTP packet, per module
        self._w = C.byref(bridge.world._w)
        self._buf = C.create_string_buffer(32)
        self._from = C.c_int(0)
        self.on_step: Callable[[], None] | None = None  # called after every run (e.g. to feed the battery)
        self.ping = True
        self._next_ping_us = 0

    def now_us(self) -> int:
        return int(self.bridge.world._w.now_us)

    def send(self, module: int, crtp: bytes) -> None:
        self.bridge._sitl_lib.hmq_sitl_send(self.bridge._sp, self._w, module, crtp, len(crtp), self.now_us())

    def run(self, until_us: int, stop: Callable[[], bool] | None = None) -> None:
        """Simulate to until_us (or until stop() says so after a packet reached the host)."""
        b = self.bridge
        b._set_batteries()
        while self.now_us() < until_us:
            if self.ping and self.now_us() >= self._next_ping_us:
                for i in range(self.n):
                    self.send(i, bytes([header(LINKCTRL, 0)]) + b"\x00")
                self._next_ping_us = self.now_us() + self.PING_US
            segment_end = min(until_us, self._next_ping_us) if self.ping else until_us
            if b._sitl_lib.hmq_sitl_run(b._sp, self._w, segment_end) < 0:
                b._raise_failure()
            got = False
            while (n := b._sitl_lib.hmq_sitl_host_pop(b._sp, self.now_us(), self._buf, C.byref(self._from))) > 0:
                data, i = self._buf.raw[:n], self._from.value
                if data[0] >> 4 == PLATFORM and data[0] & 0x3 == APP_CHANNEL:
                    self.app.append((i, data[1:]))
                elif data[0] >> 4 == LINKCTRL and data[0] & 0x3 == 0:
                    pass  # a ping's echo
                else:
                    self.crtp[i].append(data)
                got = True
            if self.on_step is not None:
                self.on_step()
            if got and stop is not None and stop():
                return

    def advance(self, seconds: float) -> None:
        self.run(self.now_us() + int(seconds * 1e6))


class SimTimeTransport:
    """The commander's transport over a SimTimeLink: unicast app-channel packets (no broadcast over CRTP)."""

    def __init__(self, link: SimTimeLink) -> None:
        self.link = link

    @property
    def n_modules(self) -> int:
        return self.link.n

    @property
    def supports_broadcast(self) -> bool:
        return False

    def now_us(self) -> int:
        return self.link.now_us()

    def send(self, module: int, packet: bytes) -> None:
        if not 0 <= module < self.link.n:
            raise IndexError(f"module {module} outside 0..{self.link.n - 1}")
        self.link.send(module, bytes([header(PLATFORM, APP_CHANNEL)]) + packet)

    def broadcast(self, packet: bytes) -> None:
        raise RuntimeError("CRTP has no broadcast: the commander unicasts")

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        if not self.link.app:
            self.link.run(self.now_us() + max(0, int(timeout_s * 1e6)), stop=lambda: bool(self.link.app))
        out = list(self.link.app)
        self.link.app.clear()
        return out

    def advance(self, seconds: float) -> None:
        self.link.advance(seconds)

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class TocEntry:
    ident: int
    type: int  # the firmware's type byte, with its flags

    @property
    def code(self) -> str:
        return STRUCT[self.type & 0x0F]

    @property
    def read_only(self) -> bool:
        return bool(self.type & 0x40)


class CrtpHost:
    """One module's CRTP services, as a client reaches them (parameters, logs, supervisor, setpoints)."""

    def __init__(self, link: SimTimeLink, module: int, timeout_s: float = 0.5) -> None:
        self.link, self.module, self.timeout_us = link, module, int(timeout_s * 1e6)
        self._params: dict[str, TocEntry] | None = None
        self._logs: dict[str, TocEntry] | None = None
        self._log_data: dict[int, deque[bytes]] = {}

    def request(self, port: int, channel: int, payload: bytes, want: Callable[[bytes], bool]) -> bytes:
        """Send one packet, wait (in simulated time) for the first reply want() accepts."""
        inbox = self.link.crtp[self.module]
        self.link.send(self.module, bytes([header(port, channel)]) + payload)
        found: list[bytes] = []

        def match() -> bool:
            for d in list(inbox):
                if d[0] >> 4 == LOGGING and d[0] & 0x3 == 2:  # log data: kept apart, never an answer
                    inbox.remove(d)
                    self._log_data.setdefault(d[1], deque(maxlen=4096)).append(d)
                elif d[0] >> 4 == port and d[0] & 0x3 == channel and want(d[1:]):
                    inbox.remove(d)
                    found.append(d[1:])
                    return True
            return False

        if not match():
            self.link.run(self.link.now_us() + self.timeout_us, stop=match)
        if not found:
            raise FirmwareTimeout(f"module {self.module + 1}: no answer on CRTP port {port} channel {channel}")
        return found[0]

    # ---- TOCs ----

    def _toc(self, port: int) -> dict[str, TocEntry]:
        info = self.request(port, 0, bytes([3]), lambda d: d[:1] == b"\x03")
        count = struct.unpack("<H", info[1:3])[0]
        toc = {}
        for ident in range(count):
            item = self.request(port, 0, bytes([2]) + struct.pack("<H", ident),
                                lambda d, i=ident: d[:1] == b"\x02" and struct.unpack("<H", d[1:3])[0] == i)  # fmt: skip
            group, name = item[4:].split(b"\0")[:2]
            toc[f"{group.decode()}.{name.decode()}"] = TocEntry(ident, item[3])
        return toc

    def params(self) -> dict[str, TocEntry]:
        if self._params is None:
            self._params = self._toc(PARAM)
        return self._params

    def logs(self) -> dict[str, TocEntry]:
        if self._logs is None:
            self._logs = self._toc(LOGGING)
        return self._logs

    # ---- parameters ----

    def get(self, name: str) -> float:
        e = self.params()[name]
        d = self.request(PARAM, 1, struct.pack("<H", e.ident), lambda r: struct.unpack("<H", r[:2])[0] == e.ident)
        return struct.unpack("<" + e.code, d[3 : 3 + struct.calcsize(e.code)])[0]

    def set(self, name: str, value: float) -> float:
        """Write; returns the value the firmware's answer carries (its echo of the written value)."""
        e = self.params()[name]
        d = self.request(PARAM, 2, struct.pack("<H", e.ident) + struct.pack("<" + e.code, value),
                         lambda r: struct.unpack("<H", r[:2])[0] == e.ident)  # fmt: skip
        return struct.unpack("<" + e.code, d[2 : 2 + struct.calcsize(e.code)])[0]

    # ---- logs ----

    def log_block(self, block_id: int, names: list[str], period_ms: int = 10) -> list[str]:
        """Create and start a log block; its data then comes with every request (see log_values)."""
        toc = self.logs()
        items = b"".join(bytes([toc[n].type & 0x0F]) + struct.pack("<H", toc[n].ident) for n in names)
        for cmd, payload in ((6, bytes([block_id]) + items), (3, bytes([block_id, max(1, period_ms // 10)]))):
            r = self.request(LOGGING, 1, bytes([cmd]) + payload, lambda d, c=cmd: d[:2] == bytes([c, block_id]))
            if r[2] != 0:
                raise RuntimeError(f"module {self.module + 1}: log block {block_id}: error {r[2]} (command {cmd})")
        self._log_names = getattr(self, "_log_names", {})
        self._log_names[block_id] = names
        return names

    def log_values(self, block_id: int) -> dict[str, float] | None:
        """The newest values of a running block, None before the first packet."""
        inbox = self.link.crtp[self.module]
        for d in list(inbox):
            if d[0] >> 4 == LOGGING and d[0] & 0x3 == 2:
                inbox.remove(d)
                self._log_data.setdefault(d[1], deque(maxlen=4096)).append(d)
        data = self._log_data.get(block_id)
        if not data:
            return None
        d, toc, out = data[-1], self.logs(), {}
        offset = 5
        for n in self._log_names[block_id]:
            code = LOG_STRUCT[toc[n].type & 0x0F]
            out[n] = struct.unpack_from("<" + code, d, offset)[0]
            offset += struct.calcsize(code)
        return out

    # ---- supervisor, setpoints ----

    def arm(self, armed: bool = True) -> bool:
        """The supervisor's arming request (cflib's send_arming_request); returns whether it answered armed."""
        r = self.request(SUPERVISOR, 1, bytes([0x01, int(armed)]), lambda d: d[:1] == b"\x81")
        return bool(r[2]) if len(r) > 2 else False

    def notify_setpoint_stop(self) -> None:
        """cflib's send_notify_setpoint_stop: the commander's priority relaxes, any source may set again."""
        self.link.send(self.module, bytes([header(COMMANDER_GENERIC, 1)]) + struct.pack("<BI", 0, 0))

    def send_setpoint(self, roll: float, pitch: float, yawrate: float, thrust: int) -> None:
        """A legacy RPYT setpoint (cflib's cf.commander.send_setpoint): CRTP priority, no answer."""
        self.link.send(self.module, bytes([header(COMMANDER, 0)]) + struct.pack("<fffH", roll, -pitch, yawrate, thrust))

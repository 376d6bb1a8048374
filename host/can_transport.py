"""The commander's transport over a CAN bus (python-can): every module on one wire.

``can://INTERFACE/CHANNEL[?bitrate=BPS&data_bitrate=BPS]`` names the whole structure's bus: INTERFACE is
a python-can interface (socketcan, pcan, kvaser, vector, ...; ``virtual`` in one process), CHANNEL its
channel (``can0``, ``PCAN_USBBUS1``, ...), the bit rates (plain numbers, or with k or M) are passed to
the interface where it sets them (socketcan takes them from ``ip link`` instead). The URI is the
whole configuration: python-can's config files are not read. Modules are addressed by index through
the identifiers of :mod:`hmodquad.can_frames`; a broadcast is one frame every module hears at the same
instant.

Errors of the medium: a bus-off (an error frame saying so, or the controller's state), an adapter
that cannot be opened, or sends (or reads) that keep failing for ``LINK_LOST_AFTER_S`` raise
:class:`CanBusError` (a ``TransportError``) from then on. A send or read that fails once (a transmit
queue full for a moment) loses that frame and is counted in ``errors``: the protocol's streams and
retries already live with a lost frame. Lesser bus errors (error warning or passive, frames nobody acknowledged, protocol errors) are
counted in ``errors``: the controller retransmits by itself, so nothing is lost at this level.

Time: the host's monotonic clock, unless a ``clock`` is given (the simulator's bus gives its own, and
lets simulated time pass while the commander waits).
"""

from __future__ import annotations

import collections
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol
from urllib.parse import parse_qsl, unquote, urlsplit

import can

from . import can_frames as F
from .mocap import host_clock_us
from .transport import TransportError

LOG_SUFFIXES = (".log", ".asc", ".blf")  # candump, Vector ASC, Vector BLF: python-can writes and reads them
NOMINAL_BITRATE_RANGE = (10_000, 1_000_000)  # bit/s, what CAN allows in the arbitration phase
MAX_DATA_BITRATE = 12_000_000  # bit/s, beyond any CAN FD transceiver sold
SEND_TIMEOUT_S = 0.1  # a transmit queue full this long: frames are not leaving (nobody acknowledges, bus-off)
# Sends (or reads) failing with none getting through for this long: the bus is lost, not busy. It is the
# modules' default mocap_timeout_us (docs/runtime.md): by then a flying module has no fresh pose and fails
# safe, whatever the bus does next. One failure alone is never fatal (its run spans 0 s).
LINK_LOST_AFTER_S = 0.1
# ... or this many in a row, whatever the clock says: a clock that stands still (a stalled simulator) or steps
# back never reaches the span. The host's heaviest stream (8 modules x 120 Hz poses, beacons) sends ~1,000
# frames/s, so on a running clock the span always comes first; a burst (an upload's chunks) is far shorter.
LINK_LOST_AFTER_FAILURES = 1000

# SocketCAN's error-frame classes (linux/can/error.h), the way python-can hands them on
CAN_ERR_TX_TIMEOUT, CAN_ERR_LOSTARB, CAN_ERR_CRTL, CAN_ERR_PROT = 0x001, 0x002, 0x004, 0x008
CAN_ERR_TRX, CAN_ERR_ACK, CAN_ERR_BUSOFF, CAN_ERR_BUSERROR, CAN_ERR_RESTARTED = 0x010, 0x020, 0x040, 0x080, 0x100
_CONTROLLER = {0x01: "receive overflow", 0x02: "transmit overflow", 0x04: "receive error warning",
               0x08: "transmit error warning", 0x10: "receive error passive", 0x20: "transmit error passive"}  # fmt: skip
_CLASSES = {CAN_ERR_TX_TIMEOUT: "transmit timeout", CAN_ERR_LOSTARB: "lost arbitration", CAN_ERR_PROT: "protocol violation",
            CAN_ERR_TRX: "transceiver fault", CAN_ERR_ACK: "no acknowledgement (is any module on the bus?)",
            CAN_ERR_BUSERROR: "bus error", CAN_ERR_RESTARTED: "controller restarted"}  # fmt: skip


@dataclass
class _FailureRun:
    """Consecutive failures of one direction (send or read), with no success in between."""

    first_us: int | None = None
    count: int = 0

    def failed(self, now_us: int) -> float:
        """One more failure; the seconds from the run's first to it."""
        if self.first_us is None:
            self.first_us = now_us
        self.count += 1
        return (now_us - self.first_us) / 1e6

    def ok(self) -> None:
        self.first_us, self.count = None, 0


class CanBusError(TransportError):
    """The CAN bus cannot be used: bus-off, an adapter that will not open or take frames, a bad URI."""


class CanUriError(CanBusError, ValueError):
    """A can:// URI that cannot be used; the message says which part."""


@dataclass(frozen=True)
class CanUri:
    interface: str
    channel: str
    bitrate: int | None = None  # bit/s, nominal (arbitration) phase
    data_bitrate: int | None = None  # bit/s, data phase (CAN FD bit rate switch)
    text: str = ""

    @property
    def bitrate_switch(self) -> bool:
        return self.data_bitrate is not None and self.data_bitrate != self.bitrate

    def __str__(self) -> str:
        return self.text or f"can://{self.interface}/{self.channel}"


def _rate(key: str, value: str, uri: str) -> int:
    m = re.fullmatch(r"(\d+(?:\.\d+)?)([kM]?)", value)
    if not m:
        raise CanUriError(f"{uri}: {key}={value!r} is not a bit rate (e.g. 1000000, 1M, 500k)")
    return round(float(m.group(1)) * {"": 1, "k": 1e3, "M": 1e6}[m.group(2)])


def parse_can_uri(text: str) -> CanUri:
    """can://INTERFACE/CHANNEL[?bitrate=..&data_bitrate=..]; CanUriError naming what is wrong."""
    parts = urlsplit(text)
    if parts.scheme != "can":
        raise CanUriError(f"{text!r} is not a can:// URI (can://INTERFACE/CHANNEL, e.g. can://socketcan/can0)")
    interface, channel = parts.netloc, unquote(parts.path[1:])
    if not interface or "@" in interface or ":" in interface:
        raise CanUriError(f"{text}: name a python-can interface after can:// (e.g. socketcan, pcan, kvaser, virtual)")
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise CanUriError(f"{text}: unknown python-can interface {interface!r} (one of {known})")
    if not channel:
        raise CanUriError(f"{text}: no channel (can://{interface}/CHANNEL, e.g. can0)")
    if parts.fragment:
        raise CanUriError(f"{text}: a fragment (#...) means nothing here")
    rates: dict[str, int] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True, strict_parsing=False):
        if key not in ("bitrate", "data_bitrate"):
            raise CanUriError(f"{text}: unknown parameter {key!r} (bitrate and data_bitrate are known)")
        if key in rates:
            raise CanUriError(f"{text}: {key} given twice")
        rates[key] = _rate(key, value, text)
    if parts.query and not rates:
        raise CanUriError(f"{text}: cannot read the parameters {parts.query!r}")
    bitrate, data_bitrate = rates.get("bitrate"), rates.get("data_bitrate")
    lo, hi = NOMINAL_BITRATE_RANGE
    if bitrate is not None and not lo <= bitrate <= hi:
        raise CanUriError(f"{text}: bitrate {bitrate} bit/s outside CAN's {lo} .. {hi}")
    if data_bitrate is not None and not (bitrate or lo) <= data_bitrate <= MAX_DATA_BITRATE:
        raise CanUriError(f"{text}: data_bitrate {data_bitrate} bit/s outside {bitrate or lo} .. {MAX_DATA_BITRATE}")
    return CanUri(interface, channel, bitrate, data_bitrate, text)


def check_log_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in LOG_SUFFIXES:
        raise CanUriError(f"{path}: a CAN log is {', '.join(LOG_SUFFIXES)} (candump, ASC, BLF), chosen by its suffix")
    return p


def open_log(path: str | Path) -> can.Listener:
    """python-can's writer for the suffix."""
    p = check_log_path(path)
    try:
        return can.Logger(str(p))
    except OSError as e:
        raise CanBusError(f"{path}: cannot write the CAN log: {e.strerror or e}") from e


def write_or_stop(log: can.Listener, msg: can.Message) -> str | None:
    """Write one frame to a log; a log that fails (a full disk) is stopped and the failure returned, so a log
    never stops a flight (the caller drops the log and keeps the reason)."""
    try:
        log.on_message_received(msg)
        return None
    except Exception as e:
        try:
            log.stop()
        except Exception:
            pass
        return f"{type(e).__name__}: {e}"


def describe_error_frame(msg: can.Message) -> tuple[str, bool]:
    """What an error frame says, and whether it is a bus-off (python-can passes SocketCAN's classes on)."""
    cls = msg.arbitration_id
    words = [name for bit, name in _CLASSES.items() if cls & bit]
    if cls & CAN_ERR_CRTL and len(msg.data) > 1:
        words += [name for bit, name in _CONTROLLER.items() if msg.data[1] & bit]
    busoff = bool(cls & CAN_ERR_BUSOFF)
    if busoff:
        words.insert(0, "bus-off")
    return (", ".join(words) or "error frame"), busoff


def _reason(e: BaseException) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


class BusClock(Protocol):
    """A clock that is not the wall's: the simulator's, which runs while the host waits."""

    def now_us(self) -> int: ...

    def wait(self, timeout_s: float) -> None:
        """Let up to timeout_s pass; return early once a frame for the host is on the bus."""
        ...


class CanTransport:
    """The Transport interface over one python-can bus for all of a structure's modules."""

    def __init__(
        self,
        bus: can.BusABC,
        n_modules: int,
        *,
        name: str = "can",
        bitrate_switch: bool = False,
        clock: BusClock | None = None,
        log: str | Path | None = None,
    ) -> None:
        if not 1 <= n_modules <= F.BROADCAST_NODE:
            raise ValueError(f"{n_modules} modules: a CAN bus addresses 1 to {F.BROADCAST_NODE}")
        self.bus = bus
        self.name = name
        self.bitrate_switch = bitrate_switch
        self._n = n_modules
        self._clock = clock
        self._log = open_log(log) if log is not None else None
        self._fatal: str | None = None
        self._send_failures, self._recv_failures = _FailureRun(), _FailureRun()
        self._closed = False
        self.log_error: str | None = None  # why the log stopped, if it did (the flight goes on without it)
        self.errors: collections.Counter[str] = collections.Counter()  # lesser bus errors, by what they said
        self.frames_sent = 0
        self.frames_received = 0  # modules' packets handed to the commander
        self.frames_ignored = 0  # other traffic on the bus: the host's own, other nodes, malformed
        try:
            state = bus.state
        except NotImplementedError:
            state = can.BusState.ACTIVE
        if state == can.BusState.ERROR:
            self._fail("bus-off when opened")
        elif state == can.BusState.PASSIVE:
            self.errors["error passive when opened"] += 1

    @classmethod
    def open(cls, uri: str | CanUri, n_modules: int, *, log: str | Path | None = None) -> CanTransport:
        """Open the bus a can:// URI names (CanBusError naming the URI when it cannot be used)."""
        u = parse_can_uri(uri) if isinstance(uri, str) else uri
        if log is not None:
            check_log_path(log)
        kwargs: dict[str, object] = {"interface": u.interface, "channel": u.channel, "fd": True, "ignore_config": True}
        if u.bitrate is not None:
            kwargs["bitrate"] = u.bitrate
        if u.data_bitrate is not None:
            kwargs["data_bitrate"] = u.data_bitrate
        try:
            bus = can.Bus(**kwargs)  # type: ignore[arg-type]
        except (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError) as e:
            raise CanBusError(f"{u}: cannot open the bus: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from e
        try:
            return cls(bus, n_modules, name=str(u), bitrate_switch=u.bitrate_switch, log=log)
        except BaseException:
            bus.shutdown()
            raise

    # ---- the Transport interface ----

    @property
    def n_modules(self) -> int:
        return self._n

    @property
    def supports_broadcast(self) -> bool:
        return True  # one frame reaches every node

    def now_us(self) -> int:
        return self._clock.now_us() if self._clock is not None else host_clock_us()

    def send(self, module: int, packet: bytes) -> None:
        if not 0 <= module < self._n:
            raise IndexError(f"module {module} outside 0..{self._n - 1}")
        self._transmit(packet, module)

    def broadcast(self, packet: bytes) -> None:
        self._transmit(packet, F.BROADCAST_NODE)

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        self._check()
        if self._clock is not None:  # frames reach the host only while its clock runs: after the wait
            if timeout_s > 0:
                self._clock.wait(timeout_s)
            return self._drain()
        out = self._drain()
        if out or timeout_s <= 0:
            return out
        deadline = time.monotonic() + timeout_s
        while not out and (left := deadline - time.monotonic()) > 0:
            msg = self._recv(left)
            if msg is None:
                break
            if (got := self._accept(msg)) is not None:
                out.append(got)
        return out + self._drain()

    def close(self) -> None:
        """Stop the log and shut the bus down. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._log is not None:
                self._log.stop()
        finally:
            try:
                self.bus.shutdown()
            except (can.CanError, OSError):  # an adapter that failed (unplugged) may not shut down cleanly
                pass

    # ---- frames ----

    def _stamp(self) -> float:
        """A log timestamp, s: the bus's own (simulated) time, else the wall clock as adapters stamp."""
        return self._clock.now_us() / 1e6 if self._clock is not None else time.time()

    def _transmit(self, packet: bytes, node: int) -> None:
        self._check()
        msg = F.to_message(packet, to_host=False, node=node, bitrate_switch=self.bitrate_switch, timestamp=self._stamp())
        try:
            self.bus.send(msg, timeout=SEND_TIMEOUT_S)
        except (can.CanError, OSError) as e:  # OSError: an adapter on a serial port or USB that went away
            self._failed(self._send_failures, f"cannot send: {_reason(e)}")
            return
        self._send_failures.ok()
        self.frames_sent += 1
        self._write_log(msg)

    def _recv(self, timeout_s: float) -> can.Message | None:
        """The next frame, or None: none came, or the read failed (counted; fatal once it keeps failing)."""
        try:
            msg = self.bus.recv(timeout_s)
        except (can.CanError, OSError) as e:
            self._failed(self._recv_failures, f"cannot receive: {_reason(e)}")
            return None
        self._recv_failures.ok()
        return msg

    def _drain(self) -> list[tuple[int, bytes]]:
        out = []
        while (msg := self._recv(0.0)) is not None:
            if (got := self._accept(msg)) is not None:
                out.append(got)
        return out

    def _accept(self, msg: can.Message) -> tuple[int, bytes] | None:
        """A module's packet, or None for anything else (errors are counted, a bus-off raises)."""
        self._write_log(msg)
        if msg.is_error_frame:
            what, busoff = describe_error_frame(msg)
            if busoff:
                self._fail(what)
            self.errors[what] += 1
            return None
        try:
            frame = F.from_message(msg)
        except F.FrameError:
            self.frames_ignored += 1
            return None
        if not frame.to_host or frame.node >= self._n:
            self.frames_ignored += 1
            return None
        self.frames_received += 1
        return frame.node, frame.packet

    def _write_log(self, msg: can.Message) -> None:
        """A log that fails (a full disk) stops, and says why in log_error: it never stops a flight."""
        if self._log is not None and (error := write_or_stop(self._log, msg)) is not None:
            self.log_error, self._log = error, None

    # ---- failure ----

    def _failed(self, run: _FailureRun, what: str) -> None:
        """A send or read that failed: counted, and the end of the bus once they have failed LINK_LOST_AFTER_S."""
        self.errors[what] += 1
        span_s = run.failed(self.now_us())
        if span_s >= LINK_LOST_AFTER_S or run.count >= LINK_LOST_AFTER_FAILURES:
            self._fail(f"{what} ({run.count} tries failed over {span_s * 1e3:.0f} ms)")

    def _fail(self, what: str) -> None:
        self._fatal = what
        raise CanBusError(f"{self.name}: {what}")

    def _check(self) -> None:
        if self._fatal is not None:
            raise CanBusError(f"{self.name}: {self._fatal}")
        if self._closed:
            raise CanBusError(f"{self.name}: the transport is closed")

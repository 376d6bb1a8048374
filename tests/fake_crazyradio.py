"""A fake Crazyradio at pyusb's boundary, and fake Crazyflies on its channels.

``FakeCrazyradio`` stands where ``usb.core.find`` would return the dongle:
``cflib.drivers.crazyradio.Crazyradio(device=...)`` drives it with the same
vendor setups and bulk transfers as a real one, and it records every one.
It behaves as the dongle's firmware does (crazyradio-firmware, ``main.c``
``legacyRun``): with acknowledgements on, a bulk OUT is one packet to the
address and channel set, answered on bulk IN with a status byte (bit 0: acked)
and the ack's payload; with them off, the packet is sent once and nothing
comes back on IN. A Crazyflie hears a packet on its channel at its own
address, or at the broadcast address 0xFFE7E7E7E7 (crazyflie2-nrf-firmware,
``esb.c``), and answers unicasts with the next of its queued packets on the
ack. Behind each Crazyflie is the bridge's CRTP endpoint and a module runtime.
"""

from __future__ import annotations

import array
import threading
from dataclasses import dataclass, field

import usb.core

from hmodquad.mocap import host_clock_us
from hmodquad.radio_broadcast import BROADCAST_ADDRESS
from hmodquad.runtime import ModuleRuntime
from hmodquad.sim.endpoint import CrazyflieEndpoint

SET_RADIO_CHANNEL, SET_RADIO_ADDRESS, SET_DATA_RATE, ACK_ENABLE = 0x01, 0x02, 0x03, 0x10


@dataclass
class Transfer:
    kind: str  # "setup", "out", "in"
    request: int = 0  # setup: bRequest
    value: int = 0  # setup: wValue
    data: bytes = b""
    channel: int = 0  # out: the dongle's state when it sent
    address: tuple[int, ...] = ()
    ack: bool = True


class FakeCrazyflie:
    """One Crazyflie on (channel, address): the bridge's endpoint, a module runtime, a queue for its acks."""

    def __init__(self, channel: int, address: tuple[int, ...], boot_us: int = 0) -> None:
        self.channel, self.address = channel, tuple(address)
        self.module = ModuleRuntime()
        self.unicast_app: list[bytes] = []  # app-channel packets heard at its own address
        self.broadcast_app: list[bytes] = []  # ... at the broadcast address
        self._acks: list[bytes] = []
        self._boot = boot_us
        self.endpoint = CrazyflieEndpoint(self.module, self._to_module, requires_arming=False)
        self._broadcast = False

    def _to_module(self, data: bytes) -> None:
        (self.broadcast_app if self._broadcast else self.unicast_app).append(bytes(data))
        self.module.receive(data, host_clock_us() + self._boot)
        self._acks += [bytes([0xDE]) + p for p in self.module.pop_tx()]  # app channel, port 13 ch 2

    def hear(self, packet: bytes, broadcast: bool) -> None:
        if packet and packet[0] & 0xF3 == 0xF3:  # a null packet (cflib's poll) or Safelink: the link's own
            return
        self._broadcast = broadcast
        self._acks += self.endpoint.handle(packet, host_clock_us() / 1e3)
        self._broadcast = False

    def ack_payload(self) -> bytes:
        self._acks += [bytes([0xDE]) + p for p in self.module.pop_tx()]
        return self._acks.pop(0) if self._acks else b""


class _Context:
    def dispose(self, _device: object) -> None:
        pass


@dataclass
class FakeCrazyradio:
    """A Crazyradio (PA firmware 99.55 by default) as pyusb shows it."""

    crazyflies: list[FakeCrazyflie] = field(default_factory=list)
    bcdDevice: int = 0x9955
    serial_number: str = "FAKE"
    log: list[Transfer] = field(default_factory=list)
    reads_without_answer: int = 0

    def __post_init__(self) -> None:
        self.channel, self.address, self.rate, self.ack = 2, (0xE7,) * 5, 2, True
        self._answer: bytes | None = None
        self._lock = threading.Lock()
        self._ctx = _Context()  # what usb.util.dispose_resources() reaches into

    # ---- pyusb's Device ----

    def set_configuration(self, _n: int) -> None:
        pass

    def reset(self) -> None:
        pass

    def ctrl_transfer(self, bmRequestType: int, bRequest: int, wValue: int = 0, wIndex: int = 0, timeout: int = 0,
                      data_or_wLength: object = None) -> object:  # fmt: skip
        data = bytes(data_or_wLength) if isinstance(data_or_wLength, (bytes, bytearray, tuple, list, array.array)) else b""
        with self._lock:
            self.log.append(Transfer("setup", bRequest, wValue, data))
            if bRequest == SET_RADIO_CHANNEL:
                self.channel = wValue
            elif bRequest == SET_RADIO_ADDRESS:
                self.address = tuple(data)
            elif bRequest == SET_DATA_RATE:
                self.rate = wValue
            elif bRequest == ACK_ENABLE:
                self.ack = bool(wValue)
        return array.array("B") if bmRequestType & 0x80 else len(data)

    def write(self, endpoint: int, data: object, timeout: int = 0) -> int:
        packet = bytes(data)  # type: ignore[arg-type]
        with self._lock:
            self.log.append(Transfer("out", data=packet, channel=self.channel, address=self.address, ack=self.ack))
            here = [cf for cf in self.crazyflies if cf.channel == self.channel]
            if not self.ack:  # sent once, nothing comes back
                if self.address == BROADCAST_ADDRESS:
                    for cf in here:
                        cf.hear(packet, broadcast=True)
                return len(packet)
            target = next((cf for cf in here if cf.address == self.address), None)
            if target is None:
                self._answer = bytes([0])  # no ack
            else:
                target.hear(packet, broadcast=False)
                self._answer = bytes([1]) + target.ack_payload()
        return len(packet)

    def read(self, endpoint: int, size: int, timeout: int = 0) -> array.array:  # type: ignore[type-arg]
        with self._lock:
            if self._answer is None:  # a read the firmware never answers: a real one would time out after 1 s
                self.reads_without_answer += 1
                raise usb.core.USBTimeoutError("no answer (acknowledgements off: the dongle sends nothing)")
            answer, self._answer = self._answer, None
            self.log.append(Transfer("in", data=answer))
        return array.array("B", answer)

    # ---- for the tests ----

    def outs(self) -> list[Transfer]:
        with self._lock:
            return [t for t in self.log if t.kind == "out"]

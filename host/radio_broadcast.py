"""Broadcast for the cflib transport: which modules share a channel, and one packet to all of them at once.

cflib 0.1.34 has no broadcast API (its issue 472). A Crazyradio broadcasts when
it sends without acknowledgement to the address 0xFFE7E7E7E7: the Crazyflie's
radio (nRF51) listens on it as well as on its own address and hands such
packets to the STM32 as ``SYSLINK_RADIO_RAW_BROADCAST``, which ``radiolink.c``
puts into the same CRTP queue as unicast ones; so an app-channel packet
broadcast on a channel reaches every module on it (crazyflie-link-cpp's
``radiobroadcast://`` does the same). Here that goes through cflib's own
low-level driver, ``cflib.drivers.crazyradio.Crazyradio``: the address, the
acknowledgements off, and the packet written to the dongle's bulk endpoint
(with acknowledgements off the dongle sends nothing back, so nothing is read).

cflib shares one ``Crazyradio`` between the links of a dongle through its
radio thread. The broadcaster takes that same object, behind a lock that
makes each broadcast whole (a broadcast waiting goes before cflib's next
packet) and that puts the dongle back to what cflib's thread set (its address,
acknowledgements on) before cflib sends again: the dongle is re-addressed only
when the traffic changes between unicast and broadcast, as in the simulator's
channel model.

Modules share a channel when their URIs name the same dongle, radio channel
and data rate (``radio://0/80/2M/E7E7E7E701`` and ``.../E7E7E7E702``); over the
bridge, ``udp://HOST:PORT?radio=R&broadcast=BPORT``: the bridge's radio R,
whose broadcast endpoint is UDP BPORT. Requests and replies stay unicast.
"""

from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol
from urllib.parse import parse_qs, urlparse

from .radio import RadioParams
from .transport import Channel

BROADCAST_ADDRESS = (0xFF, 0xE7, 0xE7, 0xE7, 0xE7)  # crazyflie-link-cpp's BROADCAST_ADDRESS, as cflib orders bytes
APP_HEADER = 0xD0 | 0x3 << 2 | 0x2  # CRTP port 13 (platform), channel 2 (app), link bits set as cflib sets them
BULK_OUT = 0x01
ACK_ENABLE = 0x10  # the dongle's vendor request (cflib.drivers.crazyradio)


class BroadcastError(RuntimeError):
    """A broadcast could not be set up; the message says why (the transport then unicasts)."""


@dataclass(frozen=True)
class LinkSpec:
    """One module's URI, as cflib takes it and as the transport groups it."""

    uri: str  # for cflib: without this project's query keys
    group: tuple[object, ...] | None  # modules with the same group share a radio channel; None: alone
    radio: RadioParams | None  # the figures its channel is budgeted with; None: no airtime to budget
    broadcast_port: int | None = None  # udp: the bridge's broadcast endpoint for its radio
    host: str = ""
    tuning: tuple[int, str] | None = None  # radio: the channel and data rate its dongle must be set to


def parse_link(uri: str) -> LinkSpec:
    """radio://DEV/CH[/RATE[/ADDR]], udp://HOST:PORT[?radio=R[&broadcast=BPORT][&rate=2M]], others alone."""
    u = urlparse(uri)
    if u.scheme == "radio":
        path = u.path.strip("/").split("/")
        dev = u.netloc
        channel = int(path[0]) if path and path[0] else 2
        rate = path[1] if len(path) > 1 and path[1] else "2M"
        # a dongle is one radio whatever channels its links use: it serves them one transaction at a time
        return LinkSpec(uri, ("radio", dev), RadioParams.for_rate(rate), None, "", (channel, rate))
    if u.scheme == "udp":
        q = parse_qs(u.query)
        unknown = set(q) - {"radio", "broadcast", "rate"}
        if unknown:
            raise ValueError(f"{uri}: unknown query key(s) {', '.join(sorted(unknown))} (radio, broadcast, rate)")
        base, host = uri.split("?", 1)[0], u.hostname or ""
        try:
            radio = int(q["radio"][0]) if "radio" in q else None
            port = int(q["broadcast"][0]) if "broadcast" in q else None
            params = RadioParams.for_rate(q.get("rate", ["2M"])[0]) if radio is not None else None
        except ValueError as e:
            raise ValueError(f"{uri}: {e if 'rate' in str(e) else 'radio and broadcast must be integers'}") from None
        if port is not None and not 1 <= port <= 65535:
            raise ValueError(f"{uri}: broadcast port {port} out of 1..65535")
        if radio is None and port is None:
            return LinkSpec(base, None, None, None, host)
        # the bridge's radio R (budgeted as a Crazyradio), or only its broadcast endpoint (an ideal channel)
        return LinkSpec(base, ("udp", host, radio, port), params, port, host)
    return LinkSpec(uri, None, None)


def group_links(links: Sequence[LinkSpec], broadcast: bool) -> tuple[list[Channel], list[str]]:
    """The channels the modules form (one per dongle, or per bridge radio), in the order of their first module,
    and why any of them does not broadcast. A channel broadcasts when broadcast is asked for, it has two modules
    or more, and (a dongle) they share its radio channel and data rate."""
    groups: dict[object, list[int]] = {}
    for i, link in enumerate(links):
        groups.setdefault(link.group if link.group is not None else ("alone", i), []).append(i)
    channels, notes = [], []
    for modules in groups.values():
        first = links[modules[0]]
        name = first.uri.split("?", 1)[0] if first.group is None else _group_name(first)
        can = broadcast and first.group is not None and len(modules) > 1
        if first.group is not None and first.group[0] == "udp":
            can = can and first.broadcast_port is not None
        elif can and len({links[i].tuning for i in modules}) > 1:
            notes.append(f"{name}: its modules use several radio channels or data rates: no broadcast")
            can = False
        channels.append(Channel(tuple(modules), can, first.radio, name))
    return channels, notes


def _group_name(link: LinkSpec) -> str:
    g = link.group
    assert g is not None
    if g[0] == "radio":
        assert link.tuning is not None
        return f"radio://{g[1]}/{link.tuning[0]}/{link.tuning[1]}"
    return f"bridge radio {g[2]} ({link.host})" if g[2] is not None else f"bridge broadcast {link.host}:{g[3]}"


def stamp(packet: bytes, at: int, now_us: int) -> bytes:
    """The packet with its u64 host time at byte `at` set to now_us (little-endian, as the protocol)."""
    return packet[:at] + struct.pack("<Q", now_us) + packet[at + 8 :]


class Broadcaster(Protocol):
    def send(self, packet: bytes) -> None: ...

    def send_stamped(self, packet: bytes, at: int) -> None: ...

    def close(self) -> None: ...


class UdpBroadcaster:
    """The bridge's broadcast endpoint: one datagram (CRTP header + packet) reaches every module of its radio."""

    def __init__(self, host: str, port: int, clock: Any) -> None:
        self.addr = (host, port)
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0

    def send(self, packet: bytes) -> None:
        try:
            self.sock.sendto(bytes([APP_HEADER]) + packet, self.addr)
            self.sent += 1
        except OSError:
            pass  # the bridge went away: the modules' own timeouts take over

    def send_stamped(self, packet: bytes, at: int) -> None:
        """Stamped now (the bridge stamps it again as its radio sends it, as a real one would)."""
        self.send(stamp(packet, at, self.clock()))

    def close(self) -> None:
        self.sock.close()


class LockedRadio:
    """cflib's Crazyradio for its radio thread, sharing the dongle with a broadcaster.

    Every call from cflib's thread waits while a broadcast is pending or under way; before any call but
    the address/channel/data-rate setters, the dongle gets back cflib's address, channel and data rate
    (Crazyradio caches them: nothing is sent when they did not change) and acknowledgements on.
    """

    def __init__(self, radio: Any) -> None:
        self.radio = radio
        self.cond = threading.Condition()
        self.waiting = 0  # broadcasts that want the dongle
        self.ack_on = True
        self.version = radio.version
        self._channel = radio.current_channel
        self._address = radio.current_address
        self._rate = radio.current_datarate

    # ---- cflib's side ----

    def _cflib(self) -> None:
        while self.waiting:
            self.cond.wait()
        if self.ack_on is False:
            self.radio.set_ack_enable(True)
            self.ack_on = True
        if self._channel is not None:
            self.radio.set_channel(self._channel)
        if self._address is not None:
            self.radio.set_address(self._address)
        if self._rate is not None:
            self.radio.set_data_rate(self._rate)

    def set_channel(self, channel: int) -> None:
        with self.cond:
            self._channel = channel

    def set_address(self, address: Sequence[int]) -> None:
        with self.cond:
            self._address = address

    def set_data_rate(self, rate: int) -> None:
        with self.cond:
            self._rate = rate

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.radio, name)
        if not callable(attr):
            return attr

        def call(*args: Any, **kwargs: Any) -> Any:
            with self.cond:
                self._cflib()
                return attr(*args, **kwargs)

        return call

    # ---- the broadcaster's side ----

    def broadcast(self, channel: int, rate: int, build: Any) -> None:
        """build() -> the CRTP packet, called once the dongle is ours (a beacon stamps itself there)."""
        with self.cond:
            self.waiting += 1
        try:
            with self.cond:
                r = self.radio
                r.set_channel(channel)
                r.set_data_rate(rate)
                r.set_address(BROADCAST_ADDRESS)
                if self.ack_on:
                    r.set_ack_enable(False)
                    self.ack_on = False
                # with acknowledgements off the dongle answers nothing: write, never read (the bytes: one ESB packet)
                r.handle.write(endpoint=BULK_OUT, data=build(), timeout=1000)
        finally:
            with self.cond:
                self.waiting -= 1
                self.cond.notify_all()


def supports_broadcast(version: float) -> bool:
    """Crazyradio PA firmware 99.55 or later, Crazyradio 2.0 3.2 or later (crazyflie-link-cpp's check)."""
    return version >= 99.55 or 3.2 <= version < 99


class RadioBroadcaster:
    """Broadcasts on one dongle's channel, through cflib's shared Crazyradio (made a LockedRadio)."""

    def __init__(self, devid: int, channel: int, rate: str, clock: Any) -> None:
        from cflib.crtp import radiodriver
        from cflib.drivers.crazyradio import Crazyradio

        self.clock = clock
        self.channel = channel
        self.rate = {"250K": Crazyradio.DR_250KPS, "1M": Crazyradio.DR_1MPS, "2M": Crazyradio.DR_2MPS}[rate]
        manager = getattr(radiodriver, "RadioManager", None)
        if manager is None or not hasattr(manager, "_radios"):
            raise BroadcastError("this cflib has no RadioManager._radios (tested with cflib 0.1.34)")
        try:
            self._instance = manager.open(devid)  # keeps cflib's shared radio open while we broadcast
        except Exception as e:  # no dongle: cflib raises a bare Exception
            raise BroadcastError(f"Crazyradio {devid}: {e}") from e
        shared = manager._radios[devid]
        radio = getattr(shared, "_radio", None)
        if isinstance(radio, LockedRadio):
            self.radio = radio
        elif radio is not None and hasattr(radio, "handle") and hasattr(radio, "set_ack_enable"):
            if not supports_broadcast(float(radio.version)):
                self._instance.close()
                raise BroadcastError(f"Crazyradio {devid}: firmware {radio.version} cannot broadcast "
                                     "(Crazyradio PA 99.55 or Crazyradio 2.0 3.2 and later can)")  # fmt: skip
            self.radio = shared._radio = LockedRadio(radio)  # before any link of cflib uses it
        else:
            self._instance.close()
            raise BroadcastError("cflib's shared radio is not a Crazyradio (tested with cflib 0.1.34)")
        self.sent = 0

    def send(self, packet: bytes) -> None:
        self.radio.broadcast(self.channel, self.rate, lambda: bytes([APP_HEADER]) + packet)
        self.sent += 1

    def send_stamped(self, packet: bytes, at: int) -> None:
        """Stamped when the dongle is ours, right before the packet goes out."""
        self.radio.broadcast(self.channel, self.rate, lambda: bytes([APP_HEADER]) + stamp(packet, at, self.clock()))
        self.sent += 1

    def close(self) -> None:
        try:
            self._instance.close()
        except Exception:
            pass


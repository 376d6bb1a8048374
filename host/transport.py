"""How the commander reaches modules: one interface, whatever carries the packets.

Real transports (cflib radio, UDP to the bridge) and the in-process loopback
implement it the same way; the commander never knows which it has.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from .radio import RadioParams


@dataclass(frozen=True)
class Channel:
    """Modules one radio serves: what one broadcast reaches, and the figures its airtime is budgeted with."""

    modules: tuple[int, ...]
    broadcast: bool = False  # one transmission reaches every module of it
    radio: RadioParams | None = None  # None: nothing to budget (UDP to a bridge without a radio model, a loopback)
    name: str = ""


class TransportError(RuntimeError):
    """The medium itself failed (a CAN bus-off, an adapter gone): no module can be reached through it.

    Raised by send, broadcast and receive; the message names the medium and what happened.
    """


class Transport(Protocol):
    """Packets to and from a structure's modules, indexed 0..n_modules-1."""

    @property
    def n_modules(self) -> int: ...

    @property
    def supports_broadcast(self) -> bool:
        """Whether one broadcast reaches every module (else the commander unicasts)."""
        ...

    def now_us(self) -> int:
        """The host's clock, microseconds: the structure time reference."""
        ...

    def send(self, module: int, packet: bytes) -> None: ...

    def broadcast(self, packet: bytes) -> None: ...

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        """Packets that arrived, waiting at most timeout_s for the first one."""
        ...

    def close(self) -> None: ...


def channels_of(transport: Transport) -> list[Channel]:
    """The transport's channels (``transport.channels`` when it has them): by default one, every module on it."""
    channels: Sequence[Channel] | None = getattr(transport, "channels", None)
    if channels:
        return list(channels)
    return [Channel(tuple(range(transport.n_modules)), transport.supports_broadcast, None, "all modules")]


def broadcast_on(transport: Transport, channel: int, packet: bytes) -> None:
    """One broadcast on one channel (``transport.broadcast_on`` when it has channels; else the one broadcast)."""
    send = getattr(transport, "broadcast_on", None)
    if send is not None:
        send(channel, packet)
    else:
        transport.broadcast(packet)

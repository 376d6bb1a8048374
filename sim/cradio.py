"""The ctypes mirror of the radio channel model (``sim/csrc/hmq_radio.h``) and what Python reads from it.

:mod:`hmodquad.radio` holds the figures (``RadioParams``); this module writes
them into the C model, assigns modules to radios and reads each radio's
statistics back. The structs are mirrored field for field; ``cworld`` checks
the whole world's size against the library's.
"""

from __future__ import annotations

import ctypes as C
from collections.abc import Sequence
from dataclasses import dataclass, fields

from hmodquad import _native as N
from hmodquad.loopback import Link
from hmodquad.radio import CHANNEL_FIGURES, RadioParams

MAX_RADIOS = 8
POOL = 256  # HMQ_RADIO_QUEUE
RING = 16  # HMQ_RADIO_RING
MTU = 30


class RadioParamsC(C.Structure):
    _fields_ = [(name, C.c_uint32) for name in ("airtime", *CHANNEL_FIGURES)]


class LinkC(C.Structure):
    _fields_ = [("radio", C.c_uint32), ("latency_us", C.c_uint32), ("jitter_us", C.c_uint32), ("spread_us", C.c_uint32),
                ("loss", C.c_double)]  # fmt: skip


class PacketC(C.Structure):
    _fields_ = [("at_us", C.c_uint64), ("module", C.c_uint8), ("len", C.c_uint8), ("stamp_at", C.c_uint8),
                ("link", C.c_uint8), ("data", C.c_uint8 * MTU), ("order", C.c_uint32)]  # fmt: skip


class RingC(C.Structure):
    _fields_ = [("p", PacketC * RING), ("head", C.c_uint8), ("count", C.c_uint8)]


_STAT_FIELDS = [
    ("busy_us", C.c_uint64), ("air_us", C.c_uint64), ("link_us", C.c_uint64), ("unicasts", C.c_uint32), ("broadcasts", C.c_uint32),
    ("polls", C.c_uint32), ("pings", C.c_uint32), ("attempts", C.c_uint32), ("retransmits", C.c_uint32), ("resends", C.c_uint32),
    ("failed", C.c_uint32), ("setups", C.c_uint32), ("uplinks", C.c_uint32), ("queue_drops", C.c_uint32),
    ("broadcast_misses", C.c_uint32), ("wait_max_us", C.c_uint32), ("cast_wait_max_us", C.c_uint32),
    ("up_wait_max_us", C.c_uint32), ("wait_sum_us", C.c_uint64), ("cast_wait_sum_us", C.c_uint64),
    ("up_wait_sum_us", C.c_uint64),
]  # fmt: skip


class StatsC(C.Structure):
    _fields_ = _STAT_FIELDS


class ChannelC(C.Structure):
    _fields_ = [("free_us", C.c_uint64), ("addressed", C.c_int32), ("ack_off", C.c_uint32), ("casts", RingC),
                ("stats", StatsC)]  # fmt: skip


class RadioC(C.Structure):
    _fields_ = [
        ("n_modules", C.c_uint32),
        ("n_radios", C.c_uint32),
        ("params", RadioParamsC * MAX_RADIOS),
        ("link", LinkC * N.MAX_MODULES),
        ("channel", ChannelC * MAX_RADIOS),
        ("host_q", RingC * N.MAX_MODULES),
        ("ack_q", RingC * N.MAX_MODULES),
        ("poll_due_us", C.c_uint64 * N.MAX_MODULES),
        ("ping_due_us", C.c_uint64 * N.MAX_MODULES),
        ("empty_polls", C.c_uint32 * N.MAX_MODULES),
        ("resend_due_us", C.c_uint64 * N.MAX_MODULES),
        ("sends", C.c_uint32 * N.MAX_MODULES),
        ("resend_kind", C.c_uint8 * N.MAX_MODULES),
        ("heard", C.c_uint8 * N.MAX_MODULES),
        ("down", PacketC * POOL),
        ("up", PacketC * POOL),
        ("n_down", C.c_uint32),
        ("n_up", C.c_uint32),
        ("sent", C.c_uint32),
        ("lost", C.c_uint32),
        ("overflow", C.c_uint32),
        ("order", C.c_uint32),
        ("rng", C.c_uint64 * 4),
    ]


def radio_of(n_modules: int, radios: int) -> list[int]:
    """Modules spread over radios in contiguous blocks, as equal as they come: 8 over 3 -> 0 0 0 1 1 1 2 2."""
    if not 1 <= radios <= min(MAX_RADIOS, max(1, n_modules)):
        raise ValueError(f"radios must be 1..{min(MAX_RADIOS, max(1, n_modules))} for {n_modules} modules, got {radios}")
    return [i * radios // n_modules for i in range(n_modules)]


def configure(
    radio: RadioC, links: Sequence[Link], assignment: Sequence[int], params: RadioParams | None
) -> None:
    """Write the links, which radio serves each module, and each radio's figures (None: the ideal channel)."""
    n = len(links)
    if len(assignment) != n:
        raise ValueError(f"{len(assignment)} radio assignments for {n} modules")
    if any(not 0 <= r < MAX_RADIOS for r in assignment):
        raise ValueError(f"radio assignment {list(assignment)}: radios are 0..{MAX_RADIOS - 1}")
    figures = params if params is not None else RadioParams()
    figures.validate()
    radio.n_modules = n
    radio.n_radios = max(assignment) + 1 if n else 1
    for k in range(MAX_RADIOS):
        p = radio.params[k]
        p.airtime = int(params is not None)
        for name in CHANNEL_FIGURES:
            setattr(p, name, getattr(figures, name))
    for i, (link, r) in enumerate(zip(links, assignment)):
        c = radio.link[i]
        c.radio, c.latency_us, c.jitter_us = r, link.latency_us, link.jitter_us
        c.spread_us, c.loss = link.broadcast_spread_us, link.loss


@dataclass(frozen=True)
class ChannelStats:
    """One radio's statistics over a stretch of time."""

    radio: int
    modules: list[int]
    elapsed_s: float
    utilisation: float  # busy time / elapsed
    traffic_utilisation: float  # ... without cflib's polls and pings, which fill what the traffic leaves
    air_fraction: float  # packets and acks on air / elapsed
    unicasts: int
    broadcasts: int
    polls: int
    pings: int
    attempts: int
    retransmits: int
    resends: int
    failed: int
    setups: int
    uplinks: int
    queue_drops: int
    broadcast_misses: int
    wait_mean_us: float  # a unicast for its transaction
    wait_max_us: int
    cast_wait_mean_us: float  # a broadcast for the radio
    cast_wait_max_us: int
    up_wait_mean_us: float  # a module's packet for an ack
    up_wait_max_us: int

    def to_json(self) -> dict[str, object]:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def channel_stats(radio: RadioC, elapsed_us: int) -> list[ChannelStats]:
    out = []
    for k in range(int(radio.n_radios)):
        s = radio.channel[k].stats
        out.append(
            ChannelStats(
                k, [i for i in range(int(radio.n_modules)) if radio.link[i].radio == k], elapsed_us / 1e6,
                s.busy_us / elapsed_us if elapsed_us else 0.0,
                (s.busy_us - s.link_us) / elapsed_us if elapsed_us else 0.0, s.air_us / elapsed_us if elapsed_us else 0.0,
                s.unicasts, s.broadcasts, s.polls, s.pings, s.attempts, s.retransmits, s.resends, s.failed, s.setups,
                s.uplinks, s.queue_drops, s.broadcast_misses,
                s.wait_sum_us / s.unicasts if s.unicasts else 0.0, s.wait_max_us,
                s.cast_wait_sum_us / s.broadcasts if s.broadcasts else 0.0, s.cast_wait_max_us,
                s.up_wait_sum_us / s.uplinks if s.uplinks else 0.0, s.up_wait_max_us,
            )
        )  # fmt: skip
    return out


class RadioModel:
    """The channel model on its own, without a world: what it does with packets, for tests and studies.

    Nothing steps the modules: packets past the channel wait in ``down`` (to the modules) and ``up`` (to
    the host) with their arrival times.
    """

    def __init__(self, links: Sequence[Link], assignment: Sequence[int], params: RadioParams | None,
                 seed: int = 0) -> None:  # fmt: skip
        from .cworld import _lib

        self.lib = _lib()
        self.c = RadioC()
        self.lib.hmq_radio_init(C.byref(self.c), len(links), seed)
        configure(self.c, links, assignment, params)

    def send(self, module: int, packet: bytes, now_us: int) -> None:
        self.lib.hmq_radio_send(C.byref(self.c), module, packet, len(packet), now_us)

    def broadcast(self, radio: int, packet: bytes, now_us: int, stamp_at: int = 0) -> None:
        self.lib.hmq_radio_broadcast_stamped(C.byref(self.c), radio, packet, len(packet), stamp_at, now_us)

    def module_send(self, module: int, packet: bytes, now_us: int) -> None:
        self.lib.hmq_radio_module_send(C.byref(self.c), module, packet, len(packet), now_us)

    def next_start_us(self) -> int:
        return int(self.lib.hmq_radio_next_start_us(C.byref(self.c)))

    def run_until(self, t_us: int) -> int:
        """Start every transaction due at or before t_us; returns how many."""
        n = 0
        while self.next_start_us() <= t_us:
            self.lib.hmq_radio_start_next(C.byref(self.c))
            n += 1
        return n

    @staticmethod
    def _pool(pool: C.Array, n: int) -> list[tuple[int, int, bytes]]:  # type: ignore[type-arg]
        return sorted((int(p.at_us), int(p.module), bytes(p.data[: p.len])) for p in pool[:n])

    def down(self) -> list[tuple[int, int, bytes]]:
        """(arrival us, module, packet) past the channel towards the modules, earliest first."""
        return self._pool(self.c.down, int(self.c.n_down))

    def up(self) -> list[tuple[int, int, bytes]]:
        return self._pool(self.c.up, int(self.c.n_up))

    def take_down(self) -> list[tuple[int, int, bytes]]:
        """down(), emptied (the pool holds 256)."""
        out = self.down()
        self.c.n_down = 0
        return out

    def stats(self, radio: int = 0) -> StatsC:
        return self.c.channel[radio].stats

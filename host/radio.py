"""A Crazyradio's channel: its figures and what each packet costs in time (docs/radio.md).

One radio (a Crazyradio dongle driven by cflib) is one channel carrying one
transaction at a time. These are the figures and formulas the simulator's
channel model (``sim/csrc/hmq_radio.h``) uses, kept here for the host: the
commander budgets its streams with them, and tests hold the two equal.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

# cflib's radio://.../RATE -> bit rate, the dongle's ARD for a 32-byte ack payload, and TIRQ
_RATES = {"2M": (2_000_000, 500, 6), "1M": (1_000_000, 500, 8), "250K": (250_000, 1500, 8)}


@dataclass(frozen=True)
class RadioParams:  # the fields up to ping_period_us are the C model's struct hmq_radio_params, in order
    """One radio's channel. Defaults: a Crazyradio at 2 Mbit/s as cflib drives it (sources in docs/radio.md)."""

    bit_rate_bps: int = 2_000_000
    address_bytes: int = 5
    crc_bytes: int = 2
    settle_us: int = 130  # standby to TX or RX, each way (nRF24LU1+ Tstby2a)
    irq_us: int = 6  # TIRQ at 2 Mbit/s
    ard_us: int = 500  # auto-retransmit delay: end of a packet to its retransmission
    arc: int = 3  # automatic retransmissions
    usb_bulk_us: int = 830  # one bulk transfer between host and dongle
    usb_setup_us: int = 1000  # one vendor setup: re-addressing, acknowledgements on or off
    resends: int = 100  # cflib sends an unacknowledged packet again this many times, then the link is lost
    poll_idle_us: int = 10_000  # cflib's wait between empty polls of a quiet link
    poll_burst: int = 10  # polls back to back after an ack that carried data
    ping_period_us: int = 100_000  # cflib's link-statistics ping on every link (0: none)
    # the host's estimate of a packet's way from the module's radio to its app (a 38-byte syslink frame at
    # 1 Mbaud is 0.38 ms, then the firmware's queues): the least beacon delay, with the radio's part above
    board_latency_us: int = 500

    @classmethod
    def for_rate(cls, rate: str) -> RadioParams:
        """The defaults at a cflib data rate ('2M', '1M' or '250K')."""
        if rate not in _RATES:
            raise ValueError(f"unknown radio data rate {rate!r} (cflib's are {', '.join(_RATES)})")
        bps, ard, irq = _RATES[rate]
        return cls(bit_rate_bps=bps, ard_us=ard, irq_us=irq)

    def validate(self) -> None:
        """ValueError naming the first figure out of range."""
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0 or v > 2**31:
                raise ValueError(f"radio {f.name}: must be an integer in [0, 2^31], got {v!r}")
        if self.bit_rate_bps < 1000:
            raise ValueError(f"radio bit_rate_bps: at least 1000, got {self.bit_rate_bps}")
        if not 3 <= self.address_bytes <= 5 or self.crc_bytes not in (1, 2) or self.arc > 15:
            raise ValueError("radio address_bytes must be 3..5, crc_bytes 1 or 2, arc 0..15 (the nRF24's ranges)")

    def with_(self, **changes: int) -> RadioParams:
        return replace(self, **changes)

    # ---- costs (microseconds) ----

    def on_air_us(self, payload_bytes: int) -> float:
        """One ESB packet on air: preamble, address, 9-bit packet control field, payload, CRC."""
        return (8 * (1 + self.address_bytes + payload_bytes + self.crc_bytes) + 9) * 1e6 / self.bit_rate_bps

    def unicast_us(self, payload_bytes: int, ack_payload_bytes: int = 0, setups: int = 0) -> float:
        """A packet acknowledged at the first attempt: bulk out, TX settle, packet, RX settle, ack, IRQ, bulk in."""
        return (setups * self.usb_setup_us + 2 * self.usb_bulk_us + 2 * self.settle_us + self.on_air_us(payload_bytes)
                + self.on_air_us(ack_payload_bytes) + self.irq_us)  # fmt: skip

    def retransmit_us(self, payload_bytes: int) -> float:
        """What each failed attempt adds: the packet on air, then the retransmit delay."""
        return self.on_air_us(payload_bytes) + self.ard_us

    def broadcast_us(self, payload_bytes: int, setups: int = 0) -> float:
        """A broadcast: bulk out (the dongle answers nothing), TX settle, the packet on air, IRQ."""
        return setups * self.usb_setup_us + self.usb_bulk_us + self.settle_us + self.on_air_us(payload_bytes) + self.irq_us

    def expected_attempts(self, loss: float) -> float:
        """Mean attempts per delivered unicast when packet and ack are each lost with probability loss."""
        ok = (1.0 - loss) ** 2
        return 1.0 / ok if ok > 0 else float("inf")


# the figures the channel model (struct hmq_radio_params, after its airtime switch) has, in its order
CHANNEL_FIGURES = tuple(f.name for f in fields(RadioParams) if f.name != "board_latency_us")

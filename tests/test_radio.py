"""The radio channel model (sim/csrc/hmq_radio.h) against hand-computed airtime, retries, queueing and polls.

Hand computations use the nRF24LU1+ timing equations (docs/radio.md): a packet of N payload bytes is
8 (1 + 5 + N + 2) + 9 bits on air, 2 Mbit/s; a unicast is bulk out, 130 us TX settling, the packet,
130 us RX settling, the ack, 6 us IRQ, bulk in; each failed attempt adds the packet and ARD.
"""

from __future__ import annotations

import ctypes as C
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hmodquad.loopback import Link
from hmodquad.radio import CHANNEL_FIGURES, RadioParams
from hmodquad.sim.cradio import RadioModel, RadioParamsC, radio_of
from hmodquad.sim.cworld import _lib

POSE = bytes([1, 0x30]) + bytes(14)  # a MOCAP packet: 16 bytes, 17 on air with the CRTP header
QUIET = 2**62  # no poll before this


def quiet(params: RadioParams | None, n: int = 2, loss: float = 0.0, latency: int = 0, radios: int = 1,
          **figures: int) -> RadioModel:  # fmt: skip
    """A channel whose links cflib neither polls nor pings until asked (their next times set far away)."""
    if params is not None:
        params = params.with_(**figures)
    m = RadioModel([Link(latency_us=latency, jitter_us=0, loss=loss) for _ in range(n)], radio_of(n, radios), params)
    for i in range(n):
        m.c.poll_due_us[i] = m.c.ping_due_us[i] = QUIET
    return m


def c_params(p: RadioParams) -> RadioParamsC:
    c = RadioParamsC()
    c.airtime = 1
    for name in CHANNEL_FIGURES:
        setattr(c, name, getattr(p, name))
    return c


def test_time_on_air_and_transaction_costs_are_the_hand_computed_ones() -> None:
    p = RadioParams()
    assert p.on_air_us(17) == 104.5  # 8 * (1 + 5 + 17 + 2) + 9 = 209 bits at 2 Mbit/s
    assert p.on_air_us(0) == 36.5  # an empty ack: 73 bits
    assert RadioParams.for_rate("250K").on_air_us(17) == 836.0
    assert p.unicast_us(17, 0, setups=1) == 1000 + 2 * 830 + 2 * 130 + 104.5 + 36.5 + 6 == 3067.0
    assert p.broadcast_us(17, setups=2) == 2000 + 830 + 130 + 104.5 + 6 == 3070.5
    assert p.retransmit_us(17) == 604.5
    lib, cp = _lib(), c_params(p)
    assert lib.hmq_radio_on_air_us(C.byref(cp), 17) == 104.5
    assert lib.hmq_radio_unicast_us(C.byref(cp), 17, 0, 1) == 3067.0
    assert lib.hmq_radio_broadcast_us(C.byref(cp), 17, 2) == 3070.5
    assert lib.hmq_radio_retransmit_us(C.byref(cp), 17) == 604.5


def test_the_c_defaults_are_the_python_figures() -> None:
    cp = RadioParamsC()
    _lib().hmq_radio_params_default(C.byref(cp))
    assert cp.airtime == 1
    assert {n: getattr(cp, n) for n in CHANNEL_FIGURES} == {n: getattr(RadioParams(), n) for n in CHANNEL_FIGURES}


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(["2M", "1M", "250K"]), st.integers(3, 5), st.integers(1, 2), st.integers(0, 400),
    st.integers(0, 2000), st.integers(0, 32), st.integers(0, 32), st.integers(0, 4),
)  # fmt: skip
def test_python_costs_equal_the_c_model(rate: str, addr: int, crc: int, settle: int, usb: int, n: int, ack: int,
                                        setups: int) -> None:  # fmt: skip
    p = RadioParams.for_rate(rate).with_(address_bytes=addr, crc_bytes=crc, settle_us=settle, usb_bulk_us=usb)
    lib, cp = _lib(), c_params(p)
    assert lib.hmq_radio_on_air_us(C.byref(cp), n) == pytest.approx(p.on_air_us(n), rel=1e-12)
    assert lib.hmq_radio_unicast_us(C.byref(cp), n, ack, setups) == pytest.approx(p.unicast_us(n, ack, setups), rel=1e-12)
    assert lib.hmq_radio_broadcast_us(C.byref(cp), n, setups) == pytest.approx(p.broadcast_us(n, setups), rel=1e-12)


def test_a_unicast_on_an_idle_radio_arrives_after_its_airtime_and_the_next_waits_for_it() -> None:
    m = quiet(RadioParams())
    m.send(0, POSE, 1000)
    m.send(1, POSE, 1000)  # another module: queued, then one re-addressing
    m.send(1, POSE, 1000)  # the same module again: no re-addressing
    assert m.run_until(9200) == 3  # (cflib's polls start at 9201, when the third ends)
    # 1000 + setup 1000 + bulk 830 + settle 130 + 104.5 on air = 3064.5, rounded half away from zero
    assert [(t, i) for t, i, _ in m.down()] == [(3065, 0), (6132, 1), (8199, 1)]
    s = m.stats()
    assert s.unicasts == 3 and s.attempts == 3 and s.setups == 2 and s.busy_us == 3067 + 3067 + 2067
    assert s.wait_max_us == 7134 - 1000 and s.queue_drops == 0


def test_a_lost_packet_is_retransmitted_arc_times_then_sent_again_by_cflib() -> None:
    m = quiet(RadioParams(), n=1, loss=1.0, resends=2)
    m.send(0, POSE, 0)
    starts = []
    while len(starts) < 3:  # cflib's three sends, each a transaction of its own (then it polls the link)
        starts.append(m.next_start_us())
        m.run_until(starts[-1])
    s = m.stats()
    assert (s.attempts, s.retransmits, s.resends, s.failed) == (12, 9, 2, 1)
    assert m.down() == [] and m.c.lost == 1
    # each send: bulk, settle + 4 (packet + ARD), bulk back with the failure; the first after the address's setup
    assert starts == [0, 1000 + 830 + 2548 + 830, 5208 + 830 + 2548 + 830]
    assert s.busy_us == 1000 + 830 + 3 * (130 + 4 * 604.5) + 2 * 1660 + 830 == 13624


def test_a_link_that_stopped_answering_holds_the_radio_one_send_at_a_time() -> None:
    """cflib's resends are separate requests on the shared radio's queue (radiodriver.py: the link's thread
    sends, gets the failure back, then sends the same packet again), and the broadcaster takes the radio between
    any two of them (radio_broadcast.LockedRadio): module 0 dead for good, its null packet failing every send,
    neither the broadcasts nor module 1's packet wait for more than one failed send."""
    m = quiet(RadioParams(), n=2)
    m.c.link[0].loss = 1.0
    m.c.poll_due_us[0] = 0  # cflib polls module 0 at 0: every attempt is lost
    m.send(1, POSE, 2000)
    for k in range(60):  # the poses, at 120 Hz for half a second
        m.broadcast(0, POSE, 1000 + k * 8333)
        m.run_until(1000 + k * 8333)
    m.run_until(600_000)
    s = m.stats()
    failed_send = 2000 + 830 + 130 + 4 * (40.5 + 500) + 830  # after a broadcast: address and acks back, 5952 us
    assert s.broadcasts == 60 and s.cast_wait_max_us <= failed_send
    # the first send: one setup (the address), bulk, settle, four attempts, bulk back: free at 4952; the pose
    # goes first (2 setups), then module 1's packet (2 setups), ready before module 0's second send
    down1 = [t for t, i, d in m.down() if i == 1]
    assert down1[0] == 4952 + 2000 + 830 + 130 + 104.5 + 0.5  # the first pose heard, 8017
    assert 11088 in down1  # module 1's packet: 8023 + 2 setups + 830 + 130 + 104.5
    assert s.wait_max_us == 8023 - 2000  # it waited for one failed send and one pose


def test_retries_follow_the_geometric_law_and_each_packet_arrives_once() -> None:
    """Packet and ack each lost with p: the first attempt heard is geometric in (1 - p); the number of attempts
    until an ack is geometric in (1 - p)^2. 5-sigma bounds from the binomial and geometric variances."""
    p, n = 0.3, 4000
    m = quiet(RadioParams(), n=1, loss=p, arc=15, resends=0)
    firsts = []
    for k in range(n):
        m.send(0, struct.pack("<BBI", 1, 0x30, k) + bytes(10), 0)
        start = m.next_start_us()
        m.run_until(start)
        got = m.take_down()
        if got:
            heard = [t for t, _, d in got if struct.unpack("<I", d[2:6])[0] == k]
            assert len(got) == len(heard) == 1  # Safelink: never twice
            setup = 1000 if k == 0 else 0
            j = (heard[0] - start - setup - 830 - 130 - 104.5) / 604.5
            assert abs(j - round(j)) * 604.5 <= 0.5 + 1e-9  # on the grid of attempts (rounded to the microsecond)
            firsts.append(round(j))
    s = m.stats()
    q = (1 - p) ** 2
    mean_attempts = s.attempts / n
    assert abs(mean_attempts - 1 / q) < 5 * math.sqrt((1 - q) / q**2 / n), mean_attempts
    counts = np.bincount(firsts, minlength=4)
    for j in range(3):
        expected = len(firsts) * p**j * (1 - p)
        assert abs(counts[j] - expected) < 5 * math.sqrt(len(firsts) * p**j * (1 - p) * (1 - p**j * (1 - p))), (j, counts)
    assert n - len(firsts) <= 2  # lost only when all 16 attempts fail: p = 0.3^16 each


def test_a_broadcast_is_one_transmission_each_module_hears_or_not() -> None:
    p, n_mod, n = 0.2, 8, 500
    m = quiet(RadioParams(), n=n_mod, loss=p)
    heard = []
    for k in range(n):  # one every 1200 us, each 1071 us long
        m.broadcast(0, POSE, 1200 * k)
        m.run_until(1200 * k)
        heard += m.take_down()
    s = m.stats()
    assert s.broadcasts == n and s.attempts == n and s.retransmits == 0 and s.uplinks == 0
    assert abs(len(heard) - n * n_mod * (1 - p)) < 5 * math.sqrt(n * n_mod * p * (1 - p))
    assert s.broadcast_misses == n * n_mod - len(heard)
    # the first: acks off and the broadcast address (2 setups), bulk out, settle, on air (3064.5); then each
    # 1070.5 us (bulk, settle, on air, IRQ), rounded half away from zero when scheduled, without setups
    assert {t for t, _, _ in heard if t < 3100} == {3065}
    assert s.busy_us == 3071 + (n - 1) * 1071 and s.setups == 2 and s.queue_drops == 0


def test_a_broadcast_takes_the_radio_first_and_re_addressing_costs_setups_both_ways() -> None:
    m = quiet(RadioParams())
    m.send(0, POSE, 0)  # the radio is busy until 3067
    m.send(1, POSE, 100)  # ready before the broadcast ...
    m.broadcast(0, POSE, 200)  # ... which still goes first
    m.run_until(10**6)
    arrivals = m.down()
    assert arrivals[0][:2] == (2065, 0)
    # broadcast at 3067: address + acks off (2 setups), bulk, settle, on air -> 6131.5; IRQ -> free at 6138
    assert [(t, i) for t, i, _ in arrivals[1:3]] == [(6132, 0), (6132, 1)]
    # then module 1: its address and acks on again (2 setups), bulk, settle, on air -> 9202.5
    assert arrivals[3][:2] == (9203, 1)


def test_a_stamped_beacon_carries_the_time_it_left_not_the_time_it_was_queued() -> None:
    m = quiet(RadioParams())
    m.send(0, POSE, 0)  # the radio is busy until 3067
    beacon = struct.pack("<BBHQB", 1, 0x20, 7, 200, 1)
    m.broadcast(0, beacon, 200, stamp_at=4)
    m.run_until(10**6)
    stamps = {struct.unpack("<Q", d[4:12])[0] for _, _, d in m.down() if d[1] == 0x20}
    assert stamps == {3067 + 2000}  # written to the dongle after the two setups


def test_a_module_packet_rides_on_the_next_ack_then_cflib_polls_in_a_burst_then_relaxes() -> None:
    m = quiet(RadioParams(), n=1, latency=0)
    status = bytes([1, 0x84]) + bytes(22)  # 24 bytes: 25 on the ack
    m.module_send(0, status, 0)
    m.c.poll_due_us[0] = 5000
    starts = []
    while len(starts) < 13:
        starts.append(m.next_start_us())
        m.run_until(starts[-1])
    # the poll that carries it: setup, bulk, settle, null packet 40.5, settle, ack 136.5, IRQ, bulk
    end = 5000 + 1000 + 830 + 130 + 40.5 + 130 + 136.5 + 6 + 830
    assert m.up() == [(end, 0, status)]
    empty = 830 + 130 + 40.5 + 130 + 36.5 + 6 + 830  # 2003
    assert starts[1:12] == [end + k * empty for k in range(11)]  # 11 back to back (cflib's emptyCtr <= 10)
    assert starts[12] == end + 11 * empty + 10_000  # then it waits 10 ms between polls
    assert m.stats().polls == 13 and m.stats().uplinks == 1


def test_cflib_pings_every_link_and_its_echo_rides_back_without_reaching_the_application() -> None:
    m = quiet(RadioParams(), n=2)
    m.c.ping_due_us[0] = m.c.ping_due_us[1] = 0
    m.run_until(1_000_000 - 1)
    s = m.stats()
    # 10 pings per link in a second, 10 echoes carried back on later acks (a ping's, or a poll's right after)
    assert s.pings == 2 * 10 + 2 * 10 and s.uplinks == 0 and m.up() == []
    assert m.down() == []  # the firmware answers them itself: nothing for the module runtime


def test_queues_are_bounded_and_overflow_is_counted() -> None:
    m = quiet(RadioParams(), n=1)
    for _ in range(20):
        m.send(0, POSE, 0)
    assert m.stats().queue_drops == 4  # 16 wait for the radio


def test_the_ideal_channel_is_the_simple_link_model() -> None:
    """airtime 0: arrival = sent + latency (+ jitter), nothing queued, nothing polled: hmodquad.loopback.Link."""
    m = quiet(None, n=3, latency=1000, radios=1)
    m.send(0, POSE, 100)
    m.send(0, POSE, 100)
    m.broadcast(0, POSE, 300)
    m.module_send(2, POSE, 400)
    assert [(t, i) for t, i, _ in m.down()] == [(1100, 0), (1100, 0), (1300, 0), (1300, 1), (1300, 2)]
    assert [(t, i) for t, i, _ in m.up()] == [(1400, 2)]
    assert m.next_start_us() == 2**64 - 1  # no transactions


def test_modules_are_spread_over_radios_in_blocks_and_each_radio_is_its_own_channel() -> None:
    assert radio_of(8, 3) == [0, 0, 0, 1, 1, 1, 2, 2] and radio_of(4, 1) == [0] * 4 and radio_of(8, 8) == list(range(8))
    with pytest.raises(ValueError):
        radio_of(4, 5)
    m = quiet(RadioParams(), n=4, radios=2)
    m.send(0, POSE, 0)
    m.send(2, POSE, 0)  # on the other radio
    m.broadcast(1, POSE, 0)  # modules 2 and 3 only, and first on its radio
    m.run_until(10**6)
    # radio 0 carries module 0's packet meanwhile; radio 1 the broadcast (2 setups), then module 2's (2 setups)
    assert [(t, i) for t, i, _ in m.down()] == [(2065, 0), (3065, 2), (3065, 3), (6136, 2)]
    assert m.stats(0).broadcasts == 0 and m.stats(1).broadcasts == 1


def test_the_simulators_transport_lets_time_pass_while_modules_talk() -> None:
    """advance() with replies reaching the host meanwhile: time passes (it used to stop at the first one) and
    they wait for the next receive()."""
    import hmodquad.protocol as P
    from hmodquad.presets import preset_structure
    from hmodquad.sim.cworld import CWorld
    from hmodquad.sim.transport import SimTransport
    from hmodquad.sim.world import Imperfections, radio_links
    from hmodquad.structure import build

    s = build(preset_structure("rect5"))
    imp = Imperfections(radio_loss=0.0)
    t = SimTransport(CWorld(s, np.zeros(3), np.array([1.0, 0, 0, 0]), imperfections=imp), radio_links(imp, 2, 0))
    for i in range(2):
        t.send(i, P.StatusRequest().encode())
    t.advance(0.5)
    assert t.now_us() >= 500_000
    got = t.receive(0.0)
    assert {i for i, p in got if P.decode(p).TYPE == P.Status.TYPE} == {0, 1}

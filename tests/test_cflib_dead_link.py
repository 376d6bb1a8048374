"""A module that stops answering over real cflib (tests/fake_crazyradio.py's dongle, cflib 0.1.34's own driver and
threads on top): the host's thread must not wait for its link (docs/radio.md, A link that stops answering).

cflib's radio link keeps one packet for its module (``RadioDriver.out_queue = Queue(1)``), taken only after an
acknowledged send, and ``RadioDriver.send_packet`` waits up to 2 s for room: the commander's thread sending
to a module that stopped answering blocked until cflib called the link lost (100 failed sends, here over 1 s),
and no other module got a pose meanwhile.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fake_crazyradio import FakeCrazyflie, FakeCrazyradio
from hmodquad import protocol as P

DEAD_SEND_S = 0.01  # what the fake dongle takes for a send nobody acknowledges (ARC + 1 attempts and more)


class SlowDeadRadio(FakeCrazyradio):
    """A send to a Crazyflie that is gone takes DEAD_SEND_S before the dongle reports it unacknowledged."""

    def write(self, endpoint: int, data: object, timeout: int = 0) -> int:
        n = super().write(endpoint, data, timeout)
        out = self.log[-1]
        if out.ack and not any(cf.address == out.address and cf.channel == out.channel for cf in self.crazyflies):
            time.sleep(DEAD_SEND_S)
        return n


@pytest.fixture
def dongle(monkeypatch: pytest.MonkeyPatch) -> Iterator[SlowDeadRadio]:
    import cflib.drivers.crazyradio as crazyradio
    from cflib.crtp.radiodriver import RadioManager

    d = SlowDeadRadio(serial_number="FAKE0")
    monkeypatch.setattr(crazyradio, "_find_devices", lambda serial=None: [d])
    RadioManager._radios = []
    yield d
    RadioManager._radios = []


def test_sending_to_a_module_that_stopped_answering_does_not_hold_the_host(dongle: SlowDeadRadio, tmp_path: Path) -> None:
    from hmodquad import cflib_transport
    from hmodquad.cflib_transport import CflibTransport

    STALL_S = getattr(cflib_transport, "STALL_S", 0.02)

    cfs = [FakeCrazyflie(80, (0xE7,) * 4 + (k,)) for k in (1, 2)]
    dongle.crazyflies += cfs
    transport = CflibTransport(["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"], cache_dir=tmp_path,
                               broadcast=False)  # fmt: skip
    try:
        status = P.StatusRequest().encode()
        dongle.crazyflies.remove(cfs[0])  # module 1 stops answering: every send to it fails from now on
        took = []
        for _ in range(5):  # its link's queue fills (ours or cflib's ping); then one waits STALL_S, the rest are dropped
            t = time.monotonic()
            transport.send(0, status)
            took.append(time.monotonic() - t)
        assert max(took) < STALL_S + 0.15, took  # before: until cflib lost the link, over 100 * DEAD_SEND_S
        assert transport.dropped[0] >= 3
        transport.send(1, status)  # module 2 still gets its packets, in its turns between module 1's sends
        deadline = time.monotonic() + 1.0
        while not cfs[1].unicast_app and time.monotonic() < deadline:
            time.sleep(0.005)
        assert len(cfs[1].unicast_app) == 1 and transport.dropped[1] == 0
        assert 0 not in transport.lost_links()  # cflib still resending (a live link would answer)
        dongle.crazyflies.insert(0, cfs[0])  # it answers again: its link takes what is queued, then ours again
        marker = P.SyncRequest(777, 1).encode()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            d = transport.dropped[0]
            transport.send(0, marker)
            if transport.dropped[0] == d:
                break
            time.sleep(0.01)
        assert transport.dropped[0] == d, "still dropped 2 s after module 1 answered again"
        while marker not in cfs[0].unicast_app and time.monotonic() < deadline + 1.0:
            time.sleep(0.01)
        assert marker in cfs[0].unicast_app
    finally:
        transport.close()


def _bare_transport(n: int = 1) -> tuple[object, list[object]]:
    """A CflibTransport over stub radio links, nothing connected and no thread: each link's one-packet queue is
    cflib's RadioDriver.out_queue, which the test fills and empties as the link's thread would."""
    import queue

    from cflib.crtp.radiodriver import RadioDriver
    from cflib.utils.callbacks import Caller

    from hmodquad.cflib_transport import CflibTransport

    class StubCf:
        def __init__(self) -> None:
            self.link = RadioDriver.__new__(RadioDriver)
            self.link.out_queue = queue.Queue(1)
            self.packet_sent = Caller()

    t = CflibTransport.__new__(CflibTransport)
    t.uris = [f"radio://0/80/2M/E7E7E7E70{k + 1}" for k in range(n)]
    t.cfs = [StubCf() for _ in range(n)]
    t.dropped, t._stalled, t._owed = [0] * n, {}, {}
    return t, [cf.link.out_queue for cf in t.cfs]


def test_a_module_whose_link_took_its_packet_is_sent_to_again_though_nothing_else_was_put() -> None:
    """The stall ends when the link takes the queued packet, whoever puts next: a module whose link was slow for a
    spell (a USB hiccup, a loaded laptop) and then emptied its queue must get the next packet. Keyed on the put
    count alone, it stayed dropped until cflib's ping thread (one ping per 100 ms) happened to put; with no other
    sender (cflib's link statistics stopped, or a cflib without that thread) for good."""
    t, (q,) = _bare_transport()
    q.put("cflib's packet")  # the slot is full: the link is busy resending
    t.send(0, b"\x01")  # waits STALL_S, dropped, the module stalled
    assert t.dropped == [1]
    q.get_nowait()  # the module answered: its link took the packet; nobody else put since
    t.send(0, b"\x02")
    assert t.dropped == [1], "dropped although the link's queue was empty"
    assert bytes(q.get_nowait().data) == b"\x02"


def test_without_cflibs_pings_a_module_that_answers_again_is_not_dropped_for_good(dongle: SlowDeadRadio,
                                                                                     tmp_path: Path) -> None:  # fmt: skip
    """Over real cflib, its link statistics (the 100 ms ping thread, the only other sender in flight) stopped: a
    module that stopped answering and answers again gets packets again."""
    from hmodquad.cflib_transport import CflibTransport

    cf = FakeCrazyflie(80, (0xE7,) * 4 + (1,))
    dongle.crazyflies.append(cf)
    transport = CflibTransport(["radio://0/80/2M/E7E7E7E701"], cache_dir=tmp_path, broadcast=False)
    try:
        transport.cfs[0].link_statistics.stop()
        status = P.StatusRequest().encode()
        dongle.crazyflies.remove(cf)
        for _ in range(3):  # the first fills the link's queue, the next waits STALL_S and stalls the module
            transport.send(0, status)
        assert transport.dropped[0] >= 1
        dongle.crazyflies.append(cf)  # it answers again; its link takes what it holds
        marker = P.SyncRequest(778, 1).encode()
        deadline = time.monotonic() + 1.0
        while marker not in cf.unicast_app and time.monotonic() < deadline:
            transport.send(0, marker)
            time.sleep(0.01)
        assert marker in cf.unicast_app, f"still dropped 1 s after the module answered again ({transport.dropped[0]})"
    finally:
        transport.close()


def test_an_emergency_reaches_a_module_whose_link_comes_back_just_after(dongle: SlowDeadRadio, tmp_path: Path) -> None:
    """Commander.emergency() is fire and forget, three repeats back to back: over cflib before the guard each put
    waited for the link (up to 2 s), so a module whose link was out for a spell got its EMERGENCY once it was back.
    A module stalled at that moment (its link's queue holding a pose) must still get it when its link comes back
    within a fraction of a second, not only the stale pose."""
    import threading
    from types import SimpleNamespace

    from hmodquad.cflib_transport import CflibTransport
    from hmodquad.commander import Commander

    cfs = [FakeCrazyflie(80, (0xE7,) * 4 + (k,)) for k in (1, 2)]
    dongle.crazyflies += cfs
    transport = CflibTransport(["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"], cache_dir=tmp_path,
                               broadcast=False)  # fmt: skip
    try:
        dongle.crazyflies.remove(cfs[0])  # module 1's link goes quiet (interference, a USB hiccup) for 150 ms
        threading.Timer(0.15, lambda: dongle.crazyflies.insert(0, cfs[0])).start()
        pose_like = P.SyncRequest(1, 2).encode()
        for _ in range(3):  # the commander's stream to it: the queue fills, then it stalls
            transport.send(0, pose_like)
            transport.send(1, pose_like)
            time.sleep(0.01)
        def pump(seconds: float) -> None:  # the commander's: collecting replies
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                transport.receive(0.005)

        commander = SimpleNamespace(transport=transport, n=2, reply_timeout_s=0.05, pump=pump)
        Commander.emergency(commander)  # type: ignore[arg-type]
        transport.close()  # fly, after its cut, on the way out (it disarms first: more sends, more pumping)
        emergency = P.Emergency().encode()
        assert emergency in cfs[1].unicast_app
        assert emergency in cfs[0].unicast_app, (f"module 1 never got the EMERGENCY; it heard {cfs[0].unicast_app}, "
                                                 f"dropped {transport.dropped}, lost {transport.lost_links()}")
    finally:
        transport.close()

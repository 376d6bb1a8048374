"""The CAN transport over python-can's virtual bus: addressing, broadcast, errors, URIs, logs, and the CLI.

A fake module is another virtual bus on the same channel with a module's filters; every test has its
own channel (never udp_multicast, which leaves the loopback).
"""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import can
import pytest
from can.interfaces.virtual import VirtualBus

import hmodquad.protocol as P
from hmodquad import can_frames as F
from hmodquad.can_log import read_log
from hmodquad.can_transport import (
    CAN_ERR_BUSOFF, CAN_ERR_CRTL, LINK_LOST_AFTER_S, CanBusError, CanTransport, CanUriError, parse_can_uri,
)  # fmt: skip
from hmodquad.cli import main

_n = itertools.count()


def channel() -> str:
    return f"test-can-transport-{next(_n)}"


def virtual(ch: str, **kwargs: object) -> can.BusABC:
    return can.Bus(interface="virtual", channel=ch, ignore_config=True, **kwargs)


def test_unicast_reaches_only_its_module_and_broadcast_reaches_all() -> None:
    ch = channel()
    modules = [virtual(ch, can_filters=F.module_filters(i)) for i in range(3)]
    t = CanTransport(virtual(ch), 3, bitrate_switch=True)
    try:
        t.send(1, P.Arm().encode())
        t.broadcast(P.SyncBeacon(7, 123, P.BEACON_BROADCAST).encode())
        got = [[m.recv(0.05) for _ in range(3)] for m in modules]
    finally:
        t.close()
        for m in modules:
            m.shutdown()
    for i, msgs in enumerate(got):
        frames = [F.from_message(m) for m in msgs if m is not None]
        assert all(m.is_fd and m.bitrate_switch for m in msgs if m is not None)
        kinds = [type(P.decode(f.packet)).__name__ for f in frames]
        assert kinds == (["Arm", "SyncBeacon"] if i == 1 else ["SyncBeacon"]), (i, kinds)
    assert t.frames_sent == 2 and t.supports_broadcast
    with pytest.raises(IndexError):
        t.send(3, P.Arm().encode())


def test_modules_packets_come_back_by_index_and_other_traffic_is_ignored() -> None:
    ch = channel()
    node = virtual(ch)
    t = CanTransport(virtual(ch), 4)
    try:
        status = P.Status(4, 0, 5, 2, 10, 300, 12, 0, 0, 999).encode()
        node.send(F.to_message(status, to_host=True, node=2))
        node.send(F.to_message(P.Arm().encode(), to_host=False, node=1))  # another host's frame
        node.send(F.to_message(status, to_host=True, node=9))  # not a module of this structure
        node.send(can.Message(arbitration_id=F.TO_HOST_BIT, data=b"\x10\x01\x02", is_extended_id=False))  # not a single frame
        node.send(can.Message(arbitration_id=0x1234567, data=b"\x02\x01\x01", is_extended_id=True))
        assert t.receive(0.5) == [(2, status)]
        assert t.receive(0.0) == []
    finally:
        t.close()
        node.shutdown()
    assert t.frames_received == 1 and t.frames_ignored == 4


def test_lesser_bus_errors_are_counted_and_a_bus_off_stops_the_transport() -> None:
    ch = channel()
    node = virtual(ch)
    t = CanTransport(virtual(ch), 2, name="can://virtual/x")
    try:
        node.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_CRTL, data=bytes((0, 0x20, 0, 0, 0, 0, 0, 0))))
        node.send(can.Message(is_error_frame=True, arbitration_id=0x020, data=bytes(8)))
        assert t.receive(0.2) == []
        assert t.errors == {"transmit error passive": 1, "no acknowledgement (is any module on the bus?)": 1}
        t.send(0, P.Arm().encode())  # still usable
        node.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))
        with pytest.raises(CanBusError, match=r"can://virtual/x: bus-off"):
            t.receive(0.5)
        with pytest.raises(CanBusError, match="bus-off"):  # and from then on
            t.send(0, P.Land().encode())
    finally:
        t.close()
        node.shutdown()
    t.close()  # twice is fine


class _BusOffBus(VirtualBus):  # type: ignore[misc]
    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR


class _FullQueueBus(VirtualBus):  # type: ignore[misc]
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full")


class _Clock:
    """A transport clock a test moves by hand (no wall clock in the threshold's tests)."""

    def __init__(self) -> None:
        self.t_us = 1_000_000

    def now_us(self) -> int:
        return self.t_us

    def wait(self, timeout_s: float) -> None:
        self.t_us += int(timeout_s * 1e6)


class _FlakyBus(VirtualBus):  # type: ignore[misc]
    """Sends and reads fail while .failing says so, as python-can's interfaces raise."""

    failing = False
    error: Exception = can.CanOperationError("Transmit buffer full")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing:
            raise self.error
        super().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.failing:
            raise self.error
        return super()._recv_internal(timeout)


def test_a_bus_off_controller_and_a_transmit_queue_full_for_good_are_named() -> None:
    with pytest.raises(CanBusError, match="bus-off when opened"):
        CanTransport(_BusOffBus(channel()), 1, name="can://virtual/a")
    clock = _Clock()
    t = CanTransport(_FullQueueBus(channel()), 1, name="can://virtual/b", clock=clock)
    t.send(0, P.Arm().encode())  # one frame lost, counted
    assert t.errors == {"cannot send: Transmit buffer full": 1} and t.frames_sent == 0
    clock.t_us += int(LINK_LOST_AFTER_S * 1e6)
    with pytest.raises(CanBusError, match=r"can://virtual/b: cannot send: Transmit buffer full \(2 tries failed over 100 ms\)"):
        t.send(0, P.Arm().encode())
    with pytest.raises(CanBusError, match="Transmit buffer full"):  # and from then on
        t.receive(0.0)
    t.close()


@pytest.mark.parametrize("error", [can.CanOperationError("Transmit buffer full"), OSError(5, "Input/output error")])
def test_sends_failing_for_less_than_the_limit_lose_their_frames_and_a_success_starts_over(error: Exception) -> None:
    """The threshold is time with nothing getting through: just under it, any number of failures is not fatal."""
    ch, clock = channel(), _Clock()
    node = virtual(ch, can_filters=F.module_filters(0))
    bus = _FlakyBus(ch)
    bus.error = error
    t = CanTransport(bus, 1, name="can://virtual/c", clock=clock)
    try:
        for _ in range(2):
            bus.failing = True
            for _ in range(50):  # 50 failures over 98 ms
                t.send(0, P.Arm().encode())
                clock.t_us += 2_000
            clock.t_us -= 2_000
            bus.failing = False
            t.send(0, P.Land().encode())  # got through: the run starts over
            clock.t_us += 50_000
        assert t.errors[f"cannot send: {error}"] == 100 and t.frames_sent == 2
        assert [type(P.decode(F.from_message(node.recv(0.1)).packet)).__name__ for _ in range(2)] == ["Land", "Land"]
        bus.failing = True
        t.send(0, P.Arm().encode())
        clock.t_us += int(LINK_LOST_AFTER_S * 1e6) - 1
        t.send(0, P.Arm().encode())  # 1 us short
        clock.t_us += 1
        with pytest.raises(CanBusError, match=r"cannot send: .*\(3 tries failed over 100 ms\)"):
            t.send(0, P.Arm().encode())
    finally:
        t.close()
        node.shutdown()


def test_reads_failing_briefly_are_counted_and_for_good_end_the_bus() -> None:
    ch, clock = channel(), _Clock()
    node = virtual(ch)
    bus = _FlakyBus(ch)
    bus.error = can.CanOperationError("Failed to receive: Network is down")
    t = CanTransport(bus, 1, name="can://virtual/d", clock=clock)
    try:
        bus.failing = True
        assert t.receive(0.05) == []  # the wait passes; the read that followed failed once
        bus.failing = False
        status = P.Status(4, 0, 5, 2, 10, 300, 12, 0, 0, 999).encode()
        node.send(F.to_message(status, to_host=True, node=0))
        assert t.receive(0.0) == [(0, status)]
        assert t.errors == {"cannot receive: Failed to receive: Network is down": 1}
        bus.failing = True
        t.receive(0.0)
        with pytest.raises(CanBusError, match=r"can://virtual/d: cannot receive: Failed to receive: Network is down \(2 tries"):
            t.receive(0.1)
    finally:
        t.close()
        node.shutdown()


def test_a_transport_whose_bus_was_closed_under_it_closes_quietly() -> None:
    t = CanTransport(virtual(channel()), 1, name="can://virtual/e", clock=_Clock())
    t.bus.shutdown()
    t.send(0, P.Arm().encode())
    assert t.errors == {"cannot send: Cannot operate on a closed bus": 1}
    t.close()


@pytest.mark.parametrize(
    ("uri", "words"),
    [
        ("udp://127.0.0.1:9", "not a can:// URI"),
        ("can:///can0", "name a python-can interface"),
        ("can://nosuch/can0", "unknown python-can interface 'nosuch'"),
        ("can://socketcan", "no channel"),
        ("can://socketcan/", "no channel"),
        ("can://socketcan/can0?speed=1M", "unknown parameter 'speed'"),
        ("can://socketcan/can0?bitrate=fast", "is not a bit rate"),
        ("can://socketcan/can0?bitrate=2M", "outside CAN's"),
        ("can://socketcan/can0?bitrate=1M&data_bitrate=500k", "data_bitrate 500000"),
        ("can://socketcan/can0?bitrate=1M&bitrate=500k", "given twice"),
        ("can://socketcan/can0#x", "fragment"),
    ],
)
def test_bad_uris_are_refused_naming_the_part(uri: str, words: str) -> None:
    with pytest.raises(CanUriError, match=words):
        parse_can_uri(uri)


def test_good_uris() -> None:
    u = parse_can_uri("can://pcan/PCAN_USBBUS1?bitrate=500k&data_bitrate=2M")
    assert (u.interface, u.channel, u.bitrate, u.data_bitrate, u.bitrate_switch) == ("pcan", "PCAN_USBBUS1", 500_000, 2_000_000, True)
    assert parse_can_uri("can://slcan//dev/ttyACM0").channel == "/dev/ttyACM0"
    assert not parse_can_uri("can://socketcan/can0").bitrate_switch


def test_open_writes_every_frame_both_ways_to_the_log(tmp_path: Path) -> None:
    ch = channel()
    node = virtual(ch)
    t = CanTransport.open(f"can://virtual/{ch}?bitrate=1M&data_bitrate=5M", 2, log=tmp_path / "bus.log")
    try:
        t.broadcast(P.SyncBeacon(1, 5, 1).encode())
        node.send(F.to_message(P.Ack(0x40, 0, 3).encode(), to_host=True, node=1))
        node.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_CRTL, data=bytes((0, 0x10, 0, 0, 0, 0, 0, 0))))
        assert t.receive(0.5) == [(1, P.Ack(0x40, 0, 3).encode())]
    finally:
        t.close()
        node.shutdown()
    logged = list(read_log(tmp_path / "bus.log"))
    assert [f.message for f in logged if f.message] == [P.SyncBeacon(1, 5, 1), P.Ack(0x40, 0, 3)]
    assert [f.route for f in logged[:2]] == ["host -> all", "m2 -> host"]
    assert logged[2].note.startswith("error frame")  # candump's format keeps that it happened, not what it said


def test_a_log_that_fails_stops_and_says_why_but_the_transport_goes_on(tmp_path: Path) -> None:
    ch = channel()
    node = virtual(ch, can_filters=F.module_filters(0))
    t = CanTransport(virtual(ch), 1, log=tmp_path / "bus.log")
    try:
        def full_disk(msg: can.Message) -> None:
            raise OSError(28, "No space left on device")

        t._log.on_message_received = full_disk  # type: ignore[union-attr]
        t.send(0, P.Arm().encode())
        t.send(0, P.Land().encode())
        assert node.recv(0.1) is not None and node.recv(0.1) is not None
        assert t.log_error == "OSError: [Errno 28] No space left on device"
    finally:
        t.close()
        node.shutdown()


def test_a_log_that_cannot_be_written_is_refused_before_anything_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(CanBusError, match="cannot write the CAN log"):
        CanTransport.open(f"can://virtual/{channel()}", 1, log=tmp_path / "no" / "such" / "dir.log")
    assert main(["sim", "rect6", "--link", "can", "--duration", "2", "--can-log", str(tmp_path / "no" / "x.blf")]) == 2
    assert "cannot write the CAN log" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("uris", "extra", "words"),
    [
        ("can://nosuch/x", [], "unknown python-can interface"),
        ("can://virtual/", [], "no channel"),
        ("can://virtual/x?bitrate=fast", [], "not a bit rate"),
        ("can://virtual/x,can://virtual/y", [], "one URI for the whole structure"),
        ("can://virtual/x", ["--can-log", "bus.txt"], "a CAN log is .log, .asc, .blf"),
        ("udp://127.0.0.1:9,udp://127.0.0.1:10", ["--can-log", "bus.log"], "--can-log needs a can:// URI"),
    ],
)
def test_fly_refuses_bad_can_uris_with_exit_2(uris: str, extra: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["fly", "rect5", "--uris", uris, "--mocap", "mavlink:udpin:127.0.0.1:9", *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("hmodquad: error:") and words in err and "Traceback" not in err, err


def test_fly_names_a_bus_off_with_exit_2_and_logs_the_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The first frame the host sends meets a controller that went bus-off (as SocketCAN reports it)."""
    ch = channel()
    node = virtual(ch)
    stop = threading.Event()

    def controller() -> None:
        while not stop.is_set():
            if node.recv(0.05) is not None:
                node.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))
                return

    thread = threading.Thread(target=controller, daemon=True)
    thread.start()
    log = tmp_path / "flight.blf"  # BLF keeps an error frame's class
    try:
        code = main(["fly", "rect5", "--uris", f"can://virtual/{ch}", "--can-log", str(log),
                     "--mocap", "motioncapture:mock:rigid_bodies=s(0,0,0.05,1,0,0,0),frequency=100:s"])  # fmt: skip
    finally:
        stop.set()
        thread.join(5)
        node.shutdown()
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"hmodquad: error: can://virtual/{ch}: bus-off" in err and "Traceback" not in err
    assert "note: over CAN fly watches no battery, sets no tumble check and reads no gains" in err, err  # said at once
    logged = list(read_log(log))
    assert isinstance(logged[0].message, P.UploadBegin) and logged[0].route == "host -> m1"  # configure's first frame
    assert logged[-1].note == "error frame: bus-off"


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_the_log_marks_the_hosts_frames_sent_and_the_modules_received(tmp_path: Path, suffix: str) -> None:
    """The log is the host adapter's view (as candump, CANalyzer and SavvyCAN show it): what the host sent
    is Tx, what it read is Rx. (to_message() marked the host's frames received and the modules' sent.)"""
    ch = channel()
    node = virtual(ch)
    log = tmp_path / f"bus{suffix}"
    t = CanTransport(virtual(ch), 2, log=log)
    try:
        t.send(0, P.Arm().encode())
        node.send(F.to_message(P.Ack(0x40, 0, 3).encode(), to_host=True, node=1))
        assert t.receive(0.5) == [(1, P.Ack(0x40, 0, 3).encode())]
    finally:
        t.close()
        node.shutdown()
    with can.LogReader(str(log)) as reader:
        directions = [(F.from_message(m).to_host, m.is_rx) for m in reader]
    assert directions == [(False, False), (True, True)]


def test_on_the_wall_clock_a_bus_closed_under_the_transport_is_lost_within_its_reads() -> None:
    """No simulated clock: reads that fail at once do not spin for ever, the bus is lost after 100 ms of them."""
    t = CanTransport(virtual(channel()), 1, name="can://virtual/f")
    t.bus.shutdown()
    calls = 0
    with pytest.raises(CanBusError, match=r"can://virtual/f: cannot receive: Cannot operate on a closed bus \(\d+ tries"):
        while calls < 10_000:  # a commander's pump calls receive in a loop; 10,000 at 50 ms would be 500 s
            calls += 1
            t.receive(0.05)
    assert t.errors["cannot receive: Cannot operate on a closed bus"] >= 2
    t.close()

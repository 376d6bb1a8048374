"""The CAN frame layout: identifiers, ISO-TP single frames, padding, filters.

References: can-isotp (an independent ISO 15765-2 stack) encodes and decodes the same bytes, and
python-can's own filter matching agrees with the filters we give the modules.
"""

from __future__ import annotations

import itertools

import can
import isotp
import pytest
from hypothesis import given, strategies as st

import hmodquad.protocol as P
from hmodquad import can_frames as F
from test_protocol import messages

packets = st.binary(min_size=1, max_size=F.MAX_PACKET)
nodes = st.integers(0, F.BROADCAST_NODE - 1)


@given(packets, st.booleans(), nodes, st.booleans())
def test_a_packet_round_trips_through_identifier_and_data(packet: bytes, to_host: bool, node: int, broadcast: bool) -> None:
    node = F.BROADCAST_NODE if broadcast and not to_host else node
    arbitration_id, data = F.encode(packet, to_host=to_host, node=node)
    assert 0 <= arbitration_id <= F.MAX_ID
    assert len(data) in F.FD_LENGTHS and len(data) == F.fd_length(len(packet) + (1 if len(packet) <= 7 else 2))
    frame = F.decode(arbitration_id, data)
    assert frame == F.Frame(to_host, node, packet, F.priority_of(packet))
    assert frame.broadcast == (node == F.BROADCAST_NODE and not to_host)
    header = 1 if len(packet) <= 7 else 2
    assert set(data[header + len(packet):]) <= {F.PADDING}  # the rest is padding, 0xCC


@given(messages, st.booleans(), nodes)
def test_every_protocol_message_round_trips_through_a_python_can_fd_message(msg: P.Message, to_host: bool, node: int) -> None:
    packet = msg.encode()
    m = F.to_message(packet, to_host=to_host, node=node, bitrate_switch=True)
    assert m.is_fd and m.bitrate_switch and not m.is_extended_id and len(m.data) <= 32  # the 30-byte MTU fits 32
    frame = F.from_message(m)
    assert P.decode(frame.packet) == msg and frame.to_host == to_host and frame.node == node


def _isotp_layer(sent: list, inbox: list) -> isotp.TransportLayerLogic:
    address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x123, rxid=0x456)
    return isotp.TransportLayerLogic(
        rxfn=lambda _t: inbox.pop(0) if inbox else None, txfn=sent.append, address=address,
        params={"can_fd": True, "tx_data_length": 64, "tx_padding": F.PADDING, "blocking_send": False},
    )  # fmt: skip


def test_every_length_is_byte_identical_to_can_isotp_both_ways() -> None:
    sent: list = []
    inbox: list = []
    layer = _isotp_layer(sent, inbox)
    for n in range(1, F.MAX_PACKET + 1):
        payload = bytes((7 * i + n) & 0xFF for i in range(n))
        layer.send(payload)
        for _ in range(3):
            layer.process()
        assert len(sent) == 1, f"{n} bytes: can-isotp sent {len(sent)} frames (a single frame expected)"
        assert bytes(sent.pop().data) == F.encode_data(payload), f"{n} bytes"
        inbox.append(isotp.CanMessage(arbitration_id=0x456, data=F.encode_data(payload), is_fd=True))
        layer.process()
        assert layer.recv() == payload, f"{n} bytes"


def test_a_classical_sender_padding_to_8_bytes_is_read() -> None:
    assert F.decode_data(bytes((3, 1, 0x84, 9)) + bytes(4)) == bytes((1, 0x84, 9))


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"", "empty"),
        (bytes((0x10, 20)) + bytes(30), "not an ISO-TP single frame"),  # a first frame of a longer message
        (bytes((0x30, 0, 0)), "not an ISO-TP single frame"),  # flow control
        (bytes((0,)), "without its length byte"),
        (bytes((0, 5, 1, 2, 3, 4, 5)), "the escape is for 8 or more"),
        (bytes((0, 0)) + bytes(10), "of 0 bytes"),
        (bytes((7, 1, 2)), "of 7 bytes in 3"),
        (bytes((0, 40)) + bytes(30), "of 40 bytes in 32"),
    ],
)
def test_malformed_frames_are_refused_with_the_reason(data: bytes, words: str) -> None:
    with pytest.raises(F.FrameError, match=words):
        F.decode_data(data)


def test_other_frames_are_refused() -> None:
    with pytest.raises(F.FrameError, match="error frame"):
        F.from_message(can.Message(is_error_frame=True, arbitration_id=0x40))
    with pytest.raises(F.FrameError, match="remote"):
        F.from_message(can.Message(is_remote_frame=True, arbitration_id=0x100, is_extended_id=False))
    with pytest.raises(F.FrameError, match="extended"):
        F.from_message(can.Message(arbitration_id=0x100, data=b"\x01\x01", is_extended_id=True))
    with pytest.raises(F.FrameError, match="broadcast node"):
        F.decode(F.TO_HOST_BIT | F.BROADCAST_NODE, F.encode_data(b"\x01\x84"))
    with pytest.raises(F.FrameError):
        F.encode_data(bytes(F.MAX_PACKET + 1))
    with pytest.raises(F.FrameError):
        F.encode(b"\x01\x80", to_host=True, node=F.BROADCAST_NODE)


def test_the_emergency_stop_wins_every_arbitration_then_the_beacons() -> None:
    """Lower identifiers win: an E-stop to any module beats everything else anyone sends, then beacons."""
    def lowest_id(packet: bytes) -> int:
        return min(F.encode(packet, to_host=False, node=n)[0] for n in (0, F.BROADCAST_NODE))

    def highest_id(packet: bytes) -> int:
        return max(F.encode(packet, to_host=to_host, node=n)[0] for to_host in (False, True) for n in (0, 7, F.BROADCAST_NODE)
                   if not (to_host and n == F.BROADCAST_NODE))  # fmt: skip

    estop, beacon = P.Emergency().encode(), P.SyncBeacon(1, 2, 1).encode()
    others = [m.encode() for m in (P.Mocap(0, 0, 0, 0, 0), P.Arm(), P.Land(), P.Ack(0x44, 0, 7), P.Status(*[0] * 10),
                                   P.UploadChunk(1, 0, b"x"), P.SyncReply(0, 0, 0, 0, 0), P.StatusRequest())]  # fmt: skip
    assert highest_id(estop) < lowest_id(beacon)
    for packet in others:
        assert highest_id(beacon) < lowest_id(packet), packet.hex()
    assert F.priority_of(bytes((1, 0x7E))) == F.LOWEST_PRIORITY  # a type this table does not know goes last


def test_identifiers_are_unique_per_sender() -> None:
    """CAN requires that two nodes never send the same identifier: the host's and each module's are disjoint."""
    owners: dict[int, str] = {}
    for prio, node in itertools.product(range(8), range(F.BROADCAST_NODE + 1)):
        owners[F.identifier(prio, False, node)] = "host"
        if node != F.BROADCAST_NODE:
            i = F.identifier(prio, True, node)
            assert i not in owners
            owners[i] = f"module {node}"
    assert len(owners) == 2048 - 8  # every 11-bit identifier but the modules' "broadcast node" ones


@pytest.mark.parametrize("index", [0, 3, 7])
def test_module_filters_agree_with_python_cans_own_matching(index: int) -> None:
    """Every 11-bit identifier through python-can's filter on a virtual bus, against accepts()."""
    channel = f"test-can-frames-filter-{index}"
    module = can.Bus(interface="virtual", channel=channel, can_filters=F.module_filters(index), ignore_config=True)
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        for i in range(F.MAX_ID + 1):
            host.send(can.Message(arbitration_id=i, data=b"\x02\x01\x01", is_extended_id=False, is_fd=True))
        got = set()
        while (m := module.recv(0.05)) is not None:  # (recv(0) gives up at the first frame its filter drops)
            got.add(m.arbitration_id)
    finally:
        module.shutdown()
        host.shutdown()
    want = {i for i in range(F.MAX_ID + 1) if F.accepts(F.module_filters(index), i)}
    assert got == want
    assert want == {F.identifier(p, False, n) for p in range(8) for n in (index, F.BROADCAST_NODE)}


def test_every_message_of_the_protocol_has_a_named_priority_class() -> None:
    """Class 7 is for types a board does not know yet; a message of this protocol that falls there was
    added without anyone deciding how urgent it is (ROTOR_FAILED and ROTOR_REPORT, the rotor-failure
    announcement every module's allocation waits for, fell behind uploads and status)."""
    unnamed = sorted(f"{cls.__name__} (0x{t:02x})" for t, cls in P.MESSAGES.items() if t not in F.PRIORITY)
    assert unnamed == []
    assert F.PRIORITY[P.RotorFailed.TYPE] < F.PRIORITY[P.Status.TYPE] and F.PRIORITY[P.RotorReport.TYPE] < F.PRIORITY[P.Status.TYPE]

"""The protocol's packets on a CAN bus: one packet per CAN FD frame.

Identifier (11-bit, standard): the lower wins arbitration.

    bits 10..8  priority class, 0 first (see PRIORITY: emergency stop, then sync beacons, ...)
    bit  7      direction: 0 host -> module(s), 1 module -> host
    bits 6..0   node: the module's index (0..126), or 127 = every module (host -> modules only)

Data: an ISO 15765-2 (ISO-TP) single frame, so any ISO-TP stack reads it:

    packet of 1..7 bytes:   [0x0L, packet]                L = its length
    packet of 8..62 bytes:  [0x00, L, packet]             (the CAN FD escape)

in the smallest CAN FD data length that holds it (0..8, 12, 16, 20, 24, 32, 48, 64), the rest filled
with 0xCC. The protocol's 30-byte MTU fits a 32-byte frame. A receiver ignores the padding's value, as
ISO-TP says, and accepts longer frames than needed (a classical ISO-TP sender pads to 8).

Every sender uses its own identifiers (the host direction 0, each module its own node), so two nodes
never arbitrate with the same identifier, which CAN requires.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from . import protocol as P

NODE_BITS = 7
NODE_MASK = (1 << NODE_BITS) - 1
BROADCAST_NODE = NODE_MASK  # every module
TO_HOST_BIT = 1 << NODE_BITS
PRIORITY_SHIFT = NODE_BITS + 1
MAX_ID = 0x7FF
PADDING = 0xCC
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
MAX_PACKET = 62  # a 64-byte frame less the two-byte header

# Priority class by message type, 0 first. A type not named here (one a newer board knows) goes last;
# every message of this protocol is named (tests/test_can_frames.py holds that).
PRIORITY: dict[int, int] = {
    P.Emergency.TYPE: 0,  # the stop wins every arbitration
    P.SyncBeacon.TYPE: 1,  # waits least: its stamp ages while it waits for the bus
    P.SyncRequest.TYPE: 2, P.SyncRtt.TYPE: 2, P.SyncReply.TYPE: 2,  # round trips: the least one counts
    P.Mocap.TYPE: 3,
    P.Arm.TYPE: 4, P.Start.TYPE: 4, P.Land.TYPE: 4, P.Disarm.TYPE: 4, P.Ack.TYPE: 4,
    P.RotorFailed.TYPE: 4, P.RotorReport.TYPE: 4,  # a rotor lost: commands and their ACKs, before status
    P.StatusRequest.TYPE: 5, P.Status.TYPE: 5,
    P.UploadBegin.TYPE: 6, P.UploadChunk.TYPE: 6, P.UploadCommit.TYPE: 6, P.ChunkAck.TYPE: 6, P.CommitResult.TYPE: 6,
}  # fmt: skip
LOWEST_PRIORITY = 7


class FrameError(ValueError):
    """A frame that does not carry a packet in this layout."""


@dataclass(frozen=True)
class Frame:
    """One packet on the bus: who it is for or from, and how urgent."""

    to_host: bool  # a module's packet to the host (else the host's to `node`)
    node: int  # module index, or BROADCAST_NODE (host -> every module)
    packet: bytes
    priority: int

    @property
    def broadcast(self) -> bool:
        return not self.to_host and self.node == BROADCAST_NODE


def priority_of(packet: bytes) -> int:
    """The priority class of a packet, from its type byte."""
    return PRIORITY.get(packet[1], LOWEST_PRIORITY) if len(packet) >= 2 else LOWEST_PRIORITY


def identifier(priority: int, to_host: bool, node: int) -> int:
    if not 0 <= priority <= LOWEST_PRIORITY:
        raise FrameError(f"priority {priority} outside 0..{LOWEST_PRIORITY}")
    if not 0 <= node <= NODE_MASK:
        raise FrameError(f"node {node} outside 0..{NODE_MASK}")
    if to_host and node == BROADCAST_NODE:
        raise FrameError("a module's packet names its own node, never the broadcast node")
    return priority << PRIORITY_SHIFT | (TO_HOST_BIT if to_host else 0) | node


def split_identifier(arbitration_id: int) -> tuple[int, bool, int]:
    """(priority, to_host, node) of an identifier."""
    if not 0 <= arbitration_id <= MAX_ID:
        raise FrameError(f"identifier 0x{arbitration_id:x} is not an 11-bit identifier")
    return arbitration_id >> PRIORITY_SHIFT, bool(arbitration_id & TO_HOST_BIT), arbitration_id & NODE_MASK


def fd_length(n: int) -> int:
    """The smallest CAN FD data length that holds n bytes."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise FrameError(f"{n} bytes do not fit a CAN FD frame (64 at most)")


def encode_data(packet: bytes) -> bytes:
    """A packet as an ISO-TP single frame, padded to a CAN FD length."""
    n = len(packet)
    if not 1 <= n <= MAX_PACKET:
        raise FrameError(f"a packet of {n} bytes: 1 to {MAX_PACKET} fit one frame")
    header = bytes((n,)) if n <= 7 else bytes((0, n))
    body = header + bytes(packet)
    return body + bytes((PADDING,)) * (fd_length(len(body)) - len(body))


def decode_data(data: bytes) -> bytes:
    """The packet an ISO-TP single frame carries."""
    if not data:
        raise FrameError("an empty frame")
    if data[0] >> 4 != 0:
        raise FrameError(f"not an ISO-TP single frame (PCI 0x{data[0]:02x})")
    if data[0] != 0:
        n, start = data[0], 1
    else:
        if len(data) < 2:
            raise FrameError("an escaped single frame without its length byte")
        n, start = data[1], 2
        if n < 8:
            raise FrameError(f"an escaped single frame of {n} bytes (the escape is for 8 or more)")
    if n == 0 or start + n > len(data):
        raise FrameError(f"a single frame of {n} bytes in {len(data)} data bytes")
    return bytes(data[start : start + n])


def encode(packet: bytes, *, to_host: bool, node: int) -> tuple[int, bytes]:
    """(identifier, data) of a packet from the host to `node` (or every module), or from module `node`."""
    return identifier(priority_of(packet), to_host, node), encode_data(packet)


def decode(arbitration_id: int, data: bytes) -> Frame:
    priority, to_host, node = split_identifier(arbitration_id)
    if to_host and node == BROADCAST_NODE:
        raise FrameError("a module frame from the broadcast node")
    return Frame(to_host, node, decode_data(data), priority)


def to_message(packet: bytes, *, to_host: bool, node: int, bitrate_switch: bool = True,
               timestamp: float = 0.0) -> can.Message:  # fmt: skip
    """A python-can CAN FD message carrying the packet, its direction as the host's adapter sees it (what a
    host log records): the host's frames sent (Tx), the modules' received (Rx)."""
    arbitration_id, data = encode(packet, to_host=to_host, node=node)
    return can.Message(
        timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=False, data=data,
        is_fd=True, bitrate_switch=bitrate_switch, is_rx=to_host,
    )  # fmt: skip


def from_message(msg: can.Message) -> Frame:
    """The packet a python-can message carries; FrameError for anything else (error, remote, extended frames)."""
    if msg.is_error_frame:
        raise FrameError("an error frame")
    if msg.is_remote_frame:
        raise FrameError("a remote frame")
    if msg.is_extended_id:
        raise FrameError(f"an extended identifier 0x{msg.arbitration_id:08x}")
    return decode(msg.arbitration_id, bytes(msg.data))


def module_filters(index: int) -> list[dict[str, int | bool]]:
    """python-can filters for module `index`: the host's frames to it and to every module."""
    mask = TO_HOST_BIT | NODE_MASK  # any priority
    return [
        {"can_id": index, "can_mask": mask, "extended": False},
        {"can_id": BROADCAST_NODE, "can_mask": mask, "extended": False},
    ]


def accepts(filters: list[dict[str, int | bool]], arbitration_id: int, is_extended_id: bool = False) -> bool:
    """Whether a frame passes a filter list (python-can's own rule: any filter matches)."""
    return any(
        (arbitration_id & int(f["can_mask"])) == (int(f["can_id"]) & int(f["can_mask"]))
        and bool(f.get("extended", is_extended_id)) == is_extended_id
        for f in filters
    )

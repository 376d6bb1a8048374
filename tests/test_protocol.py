"""The Python codec against itself (round trips, refusals) and against the C decoder, byte for byte."""

import ctypes as C
import json
import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

import hmodquad.protocol as P
from hmodquad import _native as N
from hmodquad.presets import preset_structure
from hmodquad.runtime import ModuleRuntime
from hmodquad.structure import ModuleParams, ModuleSpec, StructureSpec
from hmodquad.trajectory import Trajectory
from strategies import structures

VECTORS = json.loads((Path(__file__).resolve().parent.parent / "firmware" / "protocol-vectors.json").read_text())

u8, i8, u16, u32, u64 = (
    st.integers(0, 255), st.integers(-128, 127), st.integers(0, 2**16 - 1), st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1),
)
i16 = st.integers(-(2**15), 2**15 - 1)

messages = st.one_of(
    st.builds(P.StatusRequest),
    st.builds(P.UploadBegin, u8, u16, u32),
    st.builds(P.UploadChunk, u8, u16, st.binary(min_size=1, max_size=P.CHUNK_DATA)),
    st.builds(P.UploadCommit, u8),
    st.builds(P.SyncBeacon, u16, u64, u8),
    st.builds(P.SyncRequest, u16, u64),
    st.builds(P.SyncRtt, u16, u32),
    st.builds(P.Mocap, u32, i16, i16, i16, u32),
    st.builds(P.Arm), st.builds(P.Start, u64), st.builds(P.Land), st.builds(P.Disarm), st.builds(P.Emergency),
    st.builds(P.MocapBeacon, u16, u64, u8, u32, i16, i16, i16, u32),
    st.builds(P.Ack, u8, i8, u8),
    st.builds(P.ChunkAck, u8, u16, i8),
    st.builds(P.CommitResult, u8, i8, u8, u8, u8, u32),
    st.builds(P.SyncReply, u16, u32, u64, u16, u64),
    st.builds(P.Status, u8, i8, u8, u8, u16, u16, u16, u16, u16, u64, i8, u8, u16),
)


@given(messages)
def test_every_message_round_trips_within_the_mtu(msg: P.Message) -> None:
    packet = msg.encode()
    assert P.HEADER < len(packet) + 1 <= P.MTU + 1
    assert packet[0] == P.VERSION and packet[1] == msg.TYPE
    assert P.decode(packet) == msg


@given(messages, st.data())
def test_malformed_packets_are_refused(msg: P.Message, data: st.DataObject) -> None:
    packet = msg.encode()
    cut = data.draw(st.integers(0, len(packet) - 1))
    if isinstance(msg, P.UploadChunk) and cut >= P.HEADER + 4:
        # a chunk's data has no length field: a shorter packet with a byte of data left is a shorter chunk
        # (the upload's CRC catches it), not a malformed one
        assert P.decode(packet[:cut]) == P.UploadChunk(msg.kind, msg.seq, msg.data[: cut - P.HEADER - 3])
    else:
        with pytest.raises(P.ProtocolError):
            P.decode(packet[:cut])
    if isinstance(msg, P.UploadChunk) and len(msg.data) < P.CHUNK_DATA:
        assert P.decode(packet + b"\x00") == P.UploadChunk(msg.kind, msg.seq, msg.data + b"\x00")  # likewise
    else:
        with pytest.raises(P.ProtocolError):
            P.decode(packet + b"\x00")
    with pytest.raises(P.ProtocolError, match="version"):
        P.decode(bytes([P.VERSION + 1]) + packet[1:])


@given(st.integers(0, 255).filter(lambda t: t not in P.MESSAGES), st.binary(max_size=28))
def test_unknown_types_are_refused(t: int, payload: bytes) -> None:
    with pytest.raises(P.ProtocolError, match="unknown message type"):
        P.decode(bytes([P.VERSION, t]) + payload)


def test_out_of_range_fields_do_not_encode() -> None:
    with pytest.raises(P.ProtocolError):
        P.UploadBegin(1, 70000, 0).encode()
    with pytest.raises(P.ProtocolError):
        P.UploadChunk(1, 0, b"x" * 26).encode()
    with pytest.raises(P.ProtocolError, match="outside"):
        P.Mocap.from_pose(0, (40.0, 0.0, 0.0), (1, 0, 0, 0))
    with pytest.raises(P.ProtocolError, match="not finite"):
        P.Mocap.from_pose(0, (float("nan"), 0.0, 0.0), (1, 0, 0, 0))


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"] for v in VECTORS])
def test_shared_vectors(vector: dict) -> None:
    cls = P.MESSAGES[int(vector["type"], 16)]
    fields = dict(vector["fields"])
    if "data" in fields:
        fields["data"] = bytes.fromhex(fields["data"])
    msg = cls(**fields)
    assert msg.encode().hex() == vector["hex"]
    assert P.decode(bytes.fromhex(vector["hex"])) == msg


def test_the_c_module_answers_the_shared_status_request_with_a_packet_python_reencodes_identically() -> None:
    m = ModuleRuntime()
    request = next(v for v in VECTORS if v["name"] == "status request")
    assert m.receive(bytes.fromhex(request["hex"]), 1000) == 0
    (reply,) = m.pop_tx()
    assert P.decode(reply).encode() == reply


# ---- primitives against the C ----


@given(st.binary(max_size=1000))
def test_crc32_matches_zlib_and_the_c(data: bytes) -> None:
    assert P.crc32(data) == zlib.crc32(data) == N.lib().hmq_crc32(0, data, len(data))


quaternions = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1)


@given(quaternions)
def test_quaternion_packing_is_byte_identical_and_accurate(q: tuple[float, ...]) -> None:
    packed = P.quat_pack(q)
    assert packed == N.lib().hmq_quat_pack(N.Quat(*q))
    back = P.quat_unpack(packed)
    c = N.lib().hmq_quat_unpack(packed)
    np.testing.assert_allclose(back, [c.w, c.x, c.y, c.z], atol=1e-6)
    qn = np.array(q) / np.linalg.norm(q)
    angle = 2 * math.degrees(math.acos(min(1.0, abs(float(qn @ back)))))
    assert angle < 0.3  # hmq_proto.h states it


# ---- uploads against the C decoder ----


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


@given(structures(), st.data())
def test_config_upload_decodes_in_c_to_the_same_structure(spec: StructureSpec, data: st.DataObject) -> None:
    index = data.draw(st.integers(0, len(spec.modules) - 1))
    blob = P.encode_config(spec, index)
    out = N.StructureSpec()
    got_index = C.c_uint8(255)
    assert N.lib().hmq_decode_config(blob, len(blob), C.byref(out), C.byref(got_index)) == 0
    assert got_index.value == index and out.n_modules == len(spec.modules)
    for i, m in enumerate(spec.modules):
        back = ModuleSpec.from_c(m.name, out.modules[i])
        assert back.position == tuple(f32(v) for v in m.position)
        assert back.tilts == tuple((f32(r), f32(p)) for r, p in m.tilts)
        assert back.params.mass == f32(m.params.mass) and back.params.max_thrust == tuple(f32(v) for v in m.params.max_thrust)


def test_config_with_inertia_decodes_symmetric() -> None:
    inertia = ((2e-4, 1e-6, 2e-6), (1e-6, 3e-4, 3e-6), (2e-6, 3e-6, 4e-4))
    p = ModuleParams.default()
    spec = StructureSpec((ModuleSpec("a", (0.0, 0.0), 0.0, ((0.0, 0.1),) * 4, ModuleParams(**{**p.__dict__, "inertia": inertia})),))
    blob = P.encode_config(spec, 0)
    out = N.StructureSpec()
    idx = C.c_uint8()
    assert N.lib().hmq_decode_config(blob, len(blob), C.byref(out), C.byref(idx)) == 0
    got = np.array([[out.modules[0].params.inertia.m[r][c] for c in range(3)] for r in range(3)])
    np.testing.assert_allclose(got, inertia, rtol=1e-6)


def test_c_refuses_truncated_extended_and_nonfinite_uploads() -> None:
    blob = P.encode_config(preset_structure("rect6"), 2)
    out, idx = N.StructureSpec(), C.c_uint8()
    for bad in (blob[:-1], blob + b"\x00", blob[:3], b"\x02" + blob[1:], blob[:1] + b"\x09" + blob[2:]):
        assert N.lib().hmq_decode_config(bad, len(bad), C.byref(out), C.byref(idx)) == -47
    nan = bytearray(blob)
    nan[3:7] = struct.pack("<f", float("nan"))
    assert N.lib().hmq_decode_config(bytes(nan), len(nan), C.byref(out), C.byref(idx)) == -47


program_segments = st.lists(
    st.tuples(
        st.floats(0.1, 60.0),
        st.builds(
            Trajectory,
            kind=st.sampled_from(["hover", "circle", "helix", "rectangle", "goto"]),
            x=st.floats(-2, 2), y=st.floats(-2, 2), z=st.floats(0, 2),
            yaw_rate=st.floats(-1, 1), pitch=st.none() | st.floats(-0.3, 0.3), roll=st.none() | st.floats(-0.3, 0.3),
        ),
    ),
    min_size=1, max_size=8,
)


@given(program_segments)
def test_program_upload_decodes_in_c_to_the_same_segments(segments: list) -> None:
    blob = P.encode_program(segments)
    out = N.Program()
    assert N.lib().hmq_decode_program(blob, len(blob), C.byref(out)) == 0
    assert out.n == len(segments)
    for k, (duration, traj) in enumerate(segments):
        back = Trajectory.from_c(out.seg[k])
        assert out.duration[k] == f32(duration)
        assert back.kind == traj.kind and back.x == f32(traj.x) and back.yaw_rate == f32(traj.yaw_rate)
        assert (back.pitch is None) == (traj.pitch is None) and (back.roll is None) == (traj.roll is None)
    for bad in (blob[:-1], blob + b"\x00", b"\x01\x00", b"\x01\x09" + blob[2:]):
        assert N.lib().hmq_decode_program(bad, len(bad), C.byref(out)) == -47


def test_encoders_refuse_what_the_c_would() -> None:
    spec = preset_structure("rect5")
    with pytest.raises(P.ProtocolError, match="index"):
        P.encode_config(spec, 2)
    with pytest.raises(P.ProtocolError, match="1 to 8 segments"):
        P.encode_program([])
    with pytest.raises(P.ProtocolError, match="non-finite"):
        P.encode_program([(float("inf"), Trajectory())])


def test_chunks_cover_the_upload_in_order() -> None:
    blob = P.encode_config(preset_structure("rect6"), 0)
    parts = P.chunks(P.UPLOAD_CONFIG, blob)
    assert [c.seq for c in parts] == list(range(len(parts)))
    assert b"".join(c.data for c in parts) == blob
    assert all(len(c.encode()) <= P.MTU for c in parts)


def test_the_c_module_reads_a_mocap_beacon_as_a_beacon_then_a_pose() -> None:
    """MOCAP_BEACON (0x60): the beacon's sample goes into the clock first, then the pose is read on it."""
    m = ModuleRuntime()
    shared = next(v for v in VECTORS if v["name"] == "mocap beacon")
    assert m.receive(bytes.fromhex(shared["hex"]), 5000) != 0  # not synchronised: the pose cannot be read yet
    assert m.status().mocap_dropped == 1 and m.status().rx_errors == 0
    for k in range(80):  # beacons alone would synchronise it (16 spanning 0.5 s, a round trip); these carry poses too
        host = 1_000_000 + k * 10_000
        pose = P.Mocap.from_pose(host - 5000, (0.1, -0.2, 0.3), (1, 0, 0, 0))
        m.receive(P.MocapBeacon.of(k + 1, host, P.BEACON_BROADCAST, pose).encode(), 7_000_000 + k * 10_000)
        if k == 60:
            m.receive(P.SyncRtt(1, 2000).encode(), 7_000_000 + k * 10_000 + 100)
    s = m.status()
    assert s.synced and s.rx_errors == 0 and s.poses_rx >= 8
    np.testing.assert_allclose(s.pos, [0.1, -0.2, 0.3], atol=1e-3)
    assert m.receive(P.MocapBeacon(1, 2, 0, 0, 0, 0, 0, 0).encode()[:-1], 8_000_000) != 0  # one byte short: refused
    assert m.status().rx_errors == 1

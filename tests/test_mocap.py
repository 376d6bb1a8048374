"""Motion-capture input: frame conversion, the MAVLink and motioncapture sources, the stream's watch."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hmodquad.commander import Commander
from hmodquad.frames import enu_to_ned, matrix_to_quat, ned_to_enu, quat_to_matrix
from hmodquad.loopback import Link, LoopbackTransport
from hmodquad.mocap import MocapError, PoseStream, _parse_config, open_source
from hmodquad.presets import preset_structure
from hmodquad.structure import StructureSpec

unit = st.floats(-1.0, 1.0, allow_nan=False)


def _quat(w: float, x: float, y: float, z: float) -> np.ndarray:
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def test_ned_position_swaps_north_east_and_flips_up() -> None:
    pos, _ = enu_to_ned(np.array([1.0, 2.0, 3.0]), np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(pos, [2.0, 1.0, -3.0])


def test_level_body_facing_east_is_yaw_90_in_ned() -> None:
    # ENU identity: the body's x (forward) points east; in NED, facing east is yaw +90 deg about down
    _, q = enu_to_ned(np.zeros(3), np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)


def test_facing_north_nose_up_in_enu_is_pitch_up_in_ned() -> None:
    # ENU yaw +90 deg (facing north), then nose up 10 deg about the body's y (left): pitch -10 about FLU y
    yaw = quat_to_matrix(_quat(np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)))
    a = np.radians(10)
    pitch = np.array([[np.cos(a), 0, np.sin(-a)], [0, 1, 0], [-np.sin(-a), 0, np.cos(a)]])  # rot_y(-10 deg)
    _, q = enu_to_ned(np.zeros(3), matrix_to_quat(yaw @ pitch))
    R = quat_to_matrix(q)
    forward_ned = R[:, 0]
    np.testing.assert_allclose(forward_ned, [np.cos(a), 0.0, -np.sin(a)], atol=1e-12)  # north and up (NED z < 0)


@given(unit, unit, unit, unit, st.tuples(unit, unit, unit))
def test_ned_enu_round_trip(w: float, x: float, y: float, z: float, p: tuple[float, float, float]) -> None:
    if np.linalg.norm([w, x, y, z]) < 0.1:
        return
    q = _quat(w, x, y, z)
    q = -q if q[0] < 0 else q
    pos2, q2 = ned_to_enu(*enu_to_ned(np.array(p), q))
    np.testing.assert_allclose(pos2, p, atol=1e-12)
    assert abs(abs(np.dot(q2, q)) - 1.0) < 1e-9  # the same rotation (q and -q are one)
    # and the conversion really is T R B: a world vector and a body vector map as the matrices say
    R_ned = quat_to_matrix(enu_to_ned(np.zeros(3), q)[1])
    v_flu = np.array([0.3, -0.2, 0.9])
    v_frd = v_flu * [1, -1, -1]
    v_enu = quat_to_matrix(q) @ v_flu
    np.testing.assert_allclose(R_ned @ v_frd, [v_enu[1], v_enu[0], -v_enu[2]], atol=1e-12)


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_mavlink_att_pos_mocap_arrives_in_enu_and_out_of_order_frames_are_dropped() -> None:
    from pymavlink import mavutil

    port = _free_udp_port()
    source = open_source(f"mavlink:udpin:127.0.0.1:{port}")
    out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, dialect="common")
    try:
        enu_pos, enu_q = np.array([0.5, -1.0, 1.2]), _quat(0.9, 0.1, -0.2, 0.3)
        ned_pos, ned_q = enu_to_ned(enu_pos, enu_q)
        t0 = 5_000_000
        for k in range(1, 40):
            out.mav.att_pos_mocap_send(t0 + k * 10_000, list(ned_q), *ned_pos)
            time.sleep(0.005)
        out.mav.att_pos_mocap_send(t0 + 5_000, [1.0, 0, 0, 0], 9.0, 9.0, 9.0)  # older than the rest
        time.sleep(0.2)
        pose = source.stream(0)
        assert pose is not None
        np.testing.assert_allclose(pose.pos, enu_pos, atol=1e-6)
        assert abs(abs(np.dot(pose.quat, enu_q)) - 1) < 1e-6
        stats = source.stream.stats()
        assert stats.frames >= 35 and stats.rejected == 1
        out.mav.att_pos_mocap_send(1_000, [1.0, 0, 0, 0], 2.0, 1.0, -0.5)  # the sender restarted: its clock is back at 0
        time.sleep(0.2)
        pose = source.stream(0)
        assert pose is not None
        np.testing.assert_allclose(pose.pos, [1.0, 2.0, 0.5], atol=1e-6)
    finally:
        source.close()
        out.close()


def test_a_stalled_stream_is_reported() -> None:
    clock = [0]
    stream = PoseStream(clock=lambda: clock[0])
    for k in range(50):
        clock[0] = k * 10_000
        stream.push(np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert stream.stats().rate_hz == 50 and stream.stats().age_s == 0
    clock[0] += 2_000_000
    s = stream.stats()
    assert s.rate_hz == 0 and s.age_s == pytest.approx(2.0, abs=0.011)
    with pytest.raises(MocapError, match="not healthy"):
        stream.wait_healthy(timeout_s=0.1)


def test_latency_is_subtracted_from_the_arrival_time() -> None:
    stream = PoseStream(clock=lambda: 1_000_000, latency_us=12_000)
    stream.push(np.ones(3), np.array([1.0, 0, 0, 0]))
    pose = stream(0)
    assert pose is not None and pose.t_us == 988_000


@pytest.mark.parametrize(
    "spec, message",
    [
        ("vicon:1.2.3.4", "unknown mocap source"),
        ("mavlink:", "needs a connection"),
        ("motioncapture:vicon", "motioncapture:TYPE"),
        ("motioncapture:kinect::body", "unknown motioncapture type"),
        ("motioncapture:mock:oops:cf1", "not key=value"),
    ],
)
def test_bad_sources_are_named(spec: str, message: str) -> None:
    with pytest.raises(MocapError, match=message):
        open_source(spec)


def test_options_keep_commas_inside_values() -> None:
    assert _parse_config("rigid_bodies=a(1,2,3,1,0,0,0);b(0,0,0,1,0,0,0),frequency=100") == {
        "rigid_bodies": "a(1,2,3,1,0,0,0);b(0,0,0,1,0,0,0)",
        "frequency": "100",
    }


def test_motioncapture_mock_drives_the_commanders_mocap_path() -> None:
    """The mock rigid body's pose reaches a module's estimator through the commander's packets."""
    spec: StructureSpec = preset_structure("helix4")
    transport = LoopbackTransport([Link(latency_us=1000, jitter_us=500) for _ in spec.modules], seed=3)
    q = _quat(np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8))  # 45 deg of yaw
    body = f"s({0.4},{-0.3},{0.05},{q[0]},{q[1]},{q[2]},{q[3]})"
    source = open_source(f"motioncapture:mock:rigid_bodies={body};other(5,5,5,1,0,0,0),frequency=100:s",
                         clock=transport.now_us)  # fmt: skip
    try:
        source.stream.wait_healthy(min_rate_hz=20, timeout_s=5)
        commander = Commander(transport, spec, mocap=source.stream)
        commander.configure()
        commander.sync(2.0)
        for _ in range(50):  # the loopback's time runs as fast as it can: pace it to the mock's
            commander.pump(0.01)
            time.sleep(0.01)
        for m in transport.modules:
            s = m.status()
            assert s.mocap_fresh
            np.testing.assert_allclose(s.pos, [0.4, -0.3, 0.05], atol=2e-3)
            assert abs(abs(np.dot(s.quat, q)) - 1) < 1e-4
    finally:
        source.close()

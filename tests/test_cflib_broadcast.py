"""Broadcast through cflib's low-level Crazyradio driver, checked at the USB boundary: what bytes reach the radio.

The dongle is tests/fake_crazyradio.py's FakeCrazyradio (pyusb's side of it); cflib's own driver, link
threads and Crazyflie objects run unchanged on top. The Crazyflies behind it are the bridge's endpoints.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from fake_crazyradio import ACK_ENABLE, SET_RADIO_ADDRESS, FakeCrazyflie, FakeCrazyradio
from hmodquad import protocol as P
from hmodquad.commander import Commander, Pose
from hmodquad.mocap import host_clock_us
from hmodquad.radio_broadcast import APP_HEADER, BROADCAST_ADDRESS, LockedRadio, RadioBroadcaster, supports_broadcast
from hmodquad.commander import CommanderError
from hmodquad.streams import StreamRates
from hmodquad.structure import ModuleSpec, StructureSpec


@pytest.fixture
def dongles(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[FakeCrazyradio]]:
    """Two fake dongles where pyusb would find Crazyradios; cflib's shared-radio registry emptied around."""
    import cflib.drivers.crazyradio as crazyradio
    from cflib.crtp.radiodriver import RadioManager

    found = [FakeCrazyradio(serial_number="FAKE0"), FakeCrazyradio(serial_number="FAKE1")]
    monkeypatch.setattr(crazyradio, "_find_devices", lambda serial=None: list(found))
    RadioManager._radios = []
    yield found
    RadioManager._radios = []


def test_a_broadcast_is_the_broadcast_address_acks_off_and_one_bulk_write_never_read(dongles: list[FakeCrazyradio]) -> None:
    from cflib.drivers.crazyradio import Crazyradio

    fake = dongles[0]
    cf1, cf2 = FakeCrazyflie(80, (0xE7, 0xE7, 0xE7, 0xE7, 0x01)), FakeCrazyflie(80, (0xE7, 0xE7, 0xE7, 0xE7, 0x02))
    other = FakeCrazyflie(90, (0xE7, 0xE7, 0xE7, 0xE7, 0x03))  # another channel: must not hear it
    fake.crazyflies += [cf1, cf2, other]
    radio = LockedRadio(Crazyradio(device=fake))
    radio.set_channel(80)  # what cflib's thread asks for its link to cf1
    radio.set_address((0xE7, 0xE7, 0xE7, 0xE7, 0x01))
    fake.log.clear()
    pose = P.Mocap(123, 100, -200, 300, 0x12345678).encode()
    radio.broadcast(80, Crazyradio.DR_2MPS, lambda: bytes([APP_HEADER]) + pose)
    setups = [(t.request, t.value, t.data) for t in fake.log if t.kind == "setup"]
    assert (SET_RADIO_ADDRESS, 0, bytes(BROADCAST_ADDRESS)) in setups and (ACK_ENABLE, 0, b"") in setups
    outs = fake.outs()
    assert [(o.data, o.address, o.ack, o.channel) for o in outs] == [(bytes([0xDE]) + pose, BROADCAST_ADDRESS, False, 80)]
    assert not [t for t in fake.log if t.kind == "in"] and fake.reads_without_answer == 0
    assert cf1.broadcast_app == cf2.broadcast_app == [pose] and other.broadcast_app == []
    # a second broadcast re-addresses nothing: one bulk write
    fake.log.clear()
    radio.broadcast(80, Crazyradio.DR_2MPS, lambda: bytes([APP_HEADER]) + pose)
    assert [t.kind for t in fake.log] == ["out"]
    # cflib's next packet gets its address and acks back first, then its write and read
    fake.log.clear()
    ack = radio.send_packet((0xFF,))
    assert ack is not None and ack.ack
    kinds = [(t.kind, t.request, t.value) for t in fake.log]
    assert kinds[:2] == [("setup", ACK_ENABLE, 1), ("setup", SET_RADIO_ADDRESS, 0)] and [k[0] for k in kinds[2:]] == ["out", "in"]
    assert fake.log[1].data == bytes((0xE7, 0xE7, 0xE7, 0xE7, 0x01)) and fake.outs()[0].ack


def test_only_firmware_that_can_broadcast_is_used() -> None:
    assert supports_broadcast(99.55) and supports_broadcast(99.56) and supports_broadcast(3.2) and supports_broadcast(5.1)
    assert not supports_broadcast(0.53) and not supports_broadcast(99.53) and not supports_broadcast(3.1)


def test_a_radio_broadcaster_wraps_cflibs_shared_radio_and_stamps_as_it_sends(dongles: list[FakeCrazyradio]) -> None:
    from cflib.crtp.radiodriver import RadioManager

    b = RadioBroadcaster(0, 80, "2M", host_clock_us)
    try:
        assert isinstance(RadioManager._radios[0]._radio, LockedRadio)  # cflib's links will use the same one
        t0 = host_clock_us()
        b.send_stamped(P.SyncBeacon(7, 0, P.BEACON_BROADCAST).encode(), P.BEACON_STAMP_AT)
        (out,) = dongles[0].outs()
        stamp = struct.unpack("<Q", out.data[1 + P.BEACON_STAMP_AT : 9 + P.BEACON_STAMP_AT])[0]
        assert t0 <= stamp <= host_clock_us() and out.address == BROADCAST_ADDRESS and not out.ack
    finally:
        b.close()


def test_old_dongle_firmware_means_unicast_with_a_warning(dongles: list[FakeCrazyradio], tmp_path: Path) -> None:
    from hmodquad.cflib_transport import CflibTransport

    dongles[0].bcdDevice = 0x0053  # Crazyradio 0.53: acknowledgements cannot be turned off reliably
    dongles[0].crazyflies += [FakeCrazyflie(80, (0xE7,) * 4 + (k,)) for k in (1, 2)]
    t = CflibTransport(["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"], cache_dir=tmp_path, connect_timeout_s=10)
    try:
        assert not t.supports_broadcast and "cannot broadcast" in t.warnings[0]
    finally:
        t.close()


def _flown(dongles: list[FakeCrazyradio], tmp_path: Path, broadcast: bool,
           pose_hz: float = 120.0) -> tuple[list[FakeCrazyflie], Commander]:  # fmt: skip
    """Three modules: two on dongle 0 (channel 80, two addresses), one alone on dongle 1; configured, synced,
    then 0.5 s of poses."""
    from hmodquad.cflib_transport import CflibTransport

    cfs = [FakeCrazyflie(80, (0xE7,) * 4 + (1,), 1000), FakeCrazyflie(80, (0xE7,) * 4 + (2,), 5_000_000),
           FakeCrazyflie(80, (0xE7,) * 4 + (3,), 77)]  # fmt: skip
    dongles[0].crazyflies += cfs[:2]
    dongles[1].crazyflies += cfs[2:]
    uris = ["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702", "radio://1/80/2M/E7E7E7E703"]
    spec = StructureSpec(tuple(ModuleSpec.r_module(f"m{i}", (-0.12 * i, 0.0)) for i in range(3)))
    transport = CflibTransport(uris, cache_dir=tmp_path, connect_timeout_s=20, broadcast=broadcast)
    try:
        pose = lambda now: Pose(now - 10_000, np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))  # noqa: E731
        c = Commander(transport, spec, mocap=pose, rates=StreamRates(pose_hz=pose_hz))
        c.plan_streams(probes=True)
        c.configure()
        c.sync(1.5)
        c.probe_in_flight()
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            c.pump(0.05)
    finally:
        transport.close()
    return cfs, c


def _types(packets: list[bytes]) -> set[int]:
    return {p[1] for p in packets if len(p) > 1}


def test_the_transport_broadcasts_beacons_and_poses_where_modules_share_a_dongle_and_unicasts_the_rest(
    dongles: list[FakeCrazyradio], tmp_path: Path
) -> None:
    cfs, c = _flown(dongles, tmp_path, broadcast=True)
    shared, alone = cfs[:2], cfs[2]
    streamed = {P.SyncBeacon.TYPE, P.MocapBeacon.TYPE}  # beacons, and poses each with a beacon
    for cf in shared:  # beacons, poses and clock probes came as broadcasts; requests and configuration unicast
        assert _types(cf.broadcast_app) == streamed | {P.SyncRequest.TYPE}
        assert not _types(cf.unicast_app) & (streamed | {P.Mocap.TYPE})
        assert {P.UploadBegin.TYPE, P.UploadChunk.TYPE, P.SyncRequest.TYPE, P.StatusRequest.TYPE} <= _types(cf.unicast_app)
        beacons = [P.decode(p) for p in cf.broadcast_app if p[1] in streamed]
        assert all(b.flags == P.BEACON_BROADCAST for b in beacons)  # type: ignore[attr-defined]
    assert shared[0].broadcast_app == shared[1].broadcast_app  # one transmission: the same packets, in order
    assert alone.broadcast_app == [] and streamed <= _types(alone.unicast_app)
    # what the dongles carried: dongle 0 broadcast each of them once, for both modules; dongle 1 never broadcast
    casts = [o for o in dongles[0].outs() if not o.ack]
    assert casts and all(o.address == BROADCAST_ADDRESS and o.data[0] == APP_HEADER for o in casts)
    assert [o.data[1:] for o in casts] == shared[0].broadcast_app
    assert all(o.ack for o in dongles[1].outs()) and dongles[0].reads_without_answer == dongles[1].reads_without_answer == 0
    for cf in cfs:  # and it worked: every module synced, and its estimator took the poses (nobody steps it here)
        s = cf.module.status()
        assert s.synced and np.allclose(s.pos, [0.1, 0.2, 0.3], atol=2e-3)
    assert c.sync_report().skew_method == "round trips"  # module 3 has no broadcast probes


def test_unicast_asked_for_broadcasts_nothing_and_its_budget_refuses_poses_it_cannot_carry(
    dongles: list[FakeCrazyradio], tmp_path: Path
) -> None:
    with pytest.raises(CommanderError, match=r"budget: .*radio://0/80/2M \(2 modules, unicast\): \d+% of its time"):
        _flown(dongles, tmp_path, broadcast=False, pose_hz=200.0)  # 200 Hz poses to each: more than the dongle has
    for d in dongles:
        d.crazyflies.clear()
    cfs, _ = _flown(dongles, tmp_path, broadcast=False, pose_hz=50.0)
    assert all(o.ack for d in dongles for o in d.outs())
    for cf in cfs:
        assert cf.broadcast_app == [] and {P.SyncBeacon.TYPE, P.MocapBeacon.TYPE} <= _types(cf.unicast_app)
        assert all(P.decode(p).flags == 0 for p in cf.unicast_app if p[1] in (P.SyncBeacon.TYPE, P.MocapBeacon.TYPE))  # type: ignore[attr-defined]
        assert cf.module.status().synced

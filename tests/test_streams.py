"""The commander's traffic budget (host/streams.py): each channel's load priced by hand, and what cannot fit refused."""

from __future__ import annotations

import pytest

from hmodquad.commander import Commander, CommanderError
from hmodquad.loopback import Link, LoopbackTransport
from hmodquad.radio import RadioParams
from hmodquad.streams import BEACON_B, MAX_UTILISATION, POSE_BEACON_B, STATUS_B, StreamRates, TrafficError, load, plan
from hmodquad.structure import ModuleSpec, StructureSpec
from hmodquad.transport import Channel

R = RadioParams()


def channel(n: int, broadcast: bool, radio: RadioParams | None = R) -> Channel:
    return Channel(tuple(range(n)), broadcast, radio, f"radio ({n})")


def test_a_unicast_channels_flight_load_is_the_sum_of_its_transactions() -> None:
    rates = StreamRates(pose_hz=100.0, probe_hz=0.0, status_hz=5.0)
    got = load(channel(2, False), rates, "flight")
    per = R.usb_setup_us  # two modules: every transaction re-addresses the dongle
    assert got.us_per_s["poses"] == pytest.approx(2 * 100 * (R.unicast_us(POSE_BEACON_B) + per))
    assert got.us_per_s["beacons"] == 0  # each pose carries one (100 Hz, more than the 50 Hz asked)
    # STATUS (5 Hz) rides on the poses' acks: only its bytes on air
    assert got.us_per_s["replies"] == pytest.approx(2 * 5 * R.on_air_us(STATUS_B))
    assert got.utilisation == pytest.approx(sum(got.us_per_s.values()) / 1e6)
    # by hand: 200 pose-beacons of 2 x 830 + 2 x 130 + 148.5 (28 bytes) + 36.5 + 6 = 2111 us plus a 1000 us
    # setup each, and 10 STATUS of 160.5 us on air (31 bytes: 8 x 39 + 9 bits)
    assert got.utilisation == pytest.approx((200 * 3111 + 10 * 160.5) / 1e6, rel=1e-9)
    slow = load(channel(2, False), StreamRates(pose_hz=30.0, probe_hz=0.0), "flight")  # 20 plain beacons a second
    assert slow.us_per_s["beacons"] == pytest.approx(2 * 20 * (R.unicast_us(BEACON_B) + per))


def test_a_broadcast_channel_pays_once_per_pose_and_its_re_addressing() -> None:
    rates = StreamRates(pose_hz=120.0, probe_hz=0.0)
    one, eight = load(channel(1, True), rates, "flight"), load(channel(8, True), rates, "flight")
    assert one.us_per_s["poses"] == eight.us_per_s["poses"] == pytest.approx(120 * R.broadcast_us(POSE_BEACON_B))
    assert eight.us_per_s["beacons"] == 0
    assert eight.us_per_s["re-addressing"] == pytest.approx(120 * 4 * 1000)  # 2 setups in, 2 back, per broadcast
    # replies: nothing unicast to carry them: cflib's polls, one each, with re-addressing
    assert eight.us_per_s["replies"] == pytest.approx(8 * 5 * (R.unicast_us(1, STATUS_B) + 1000))
    assert load(channel(8, True), rates, "flight", mocap=False).us_per_s["beacons"] == pytest.approx(20 * R.broadcast_us(BEACON_B))


def test_the_budget_refuses_a_flight_that_cannot_fit_and_says_where() -> None:
    with pytest.raises(TrafficError, match=r"radio \(8\) \(8 modules, unicast\): \d+% of its time"):
        plan([channel(8, False)], StreamRates())
    with pytest.raises(TrafficError, match="poses"):
        plan([channel(3, False)], StreamRates(pose_hz=120.0))  # 3 x 120 x 3.1 ms
    rates, loads = plan([channel(2, False)], StreamRates(pose_hz=60.0))  # 2 x 60 x 3.1 ms: fits
    assert all(x.fits for x in loads) and max(x.utilisation for x in loads) <= MAX_UTILISATION
    rates, loads = plan([channel(4, True), channel(4, True)], StreamRates())  # 8 modules on 2 radios, broadcast
    assert all(x.fits for x in loads)


def test_the_sync_phase_and_probes_give_way_before_poses_do() -> None:
    rates, loads = plan([channel(8, True)], StreamRates(probe_hz=10.0))
    # eight round trips per exchange give way; the one broadcast beacon feeding every clock stays at 100 Hz
    assert rates.sync_exchange_hz == 5.0 and rates.sync_beacon_hz == 100 and rates.probe_hz < 10 and rates.pose_hz == 120
    assert all(x.fits for x in loads)
    rates, _ = plan([channel(4, False)], StreamRates(pose_hz=10.0))  # unicast: beacons to each give way too
    assert rates.sync_exchange_hz == 5.0 and rates.sync_beacon_hz < 100
    assert plan([channel(2, True, None)], StreamRates())[0] == StreamRates()  # nothing to budget: as asked
    with pytest.raises(TrafficError, match="must be within"):
        plan([channel(2, True)], StreamRates(pose_hz=float("nan")))


def test_the_commander_refuses_before_anything_flies_and_waits_longer_on_a_busy_radio() -> None:
    class Radio(LoopbackTransport):  # a loopback that says it is one Crazyradio
        @property
        def channels(self) -> list[Channel]:
            return [Channel(tuple(range(self.n_modules)), self.supports_broadcast, R, "radio://0/80/2M")]

    spec = StructureSpec(tuple(ModuleSpec.r_module(f"m{i}", (-0.12 * i, 0.0)) for i in range(8)))
    unicast = Commander(Radio([Link() for _ in range(8)], broadcast=False), spec, mocap=lambda now: None)
    with pytest.raises(CommanderError, match=r"budget: .*radio://0/80/2M \(8 modules, unicast\)"):
        unicast.plan_streams()
    broadcast = Commander(Radio([Link() for _ in range(8)]), spec, mocap=lambda now: None)
    loads = broadcast.plan_streams(probes=True)
    assert {x.phase for x in loads} == {"sync", "flight"} and broadcast.reply_timeout_s > 0.05
    assert broadcast.reply_timeout_s == pytest.approx(2.5 * max(x.round_trip_us for x in loads) / 1e6)

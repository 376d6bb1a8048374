"""The simulator on a CAN bus: the paper's experiments, the clocks, the logs and hmodquad decode.

Same 8 s flights and bounds as tests/test_sim.py, with the modules on a simulated CAN FD bus (1 / 5
Mbit/s) instead of the radio, and the host's commander on python-can's virtual interface.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import hmodquad.protocol as P
from hmodquad import can_frames as F
from hmodquad.can_log import read_log, summary
from hmodquad.cli import main
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.can_bus import BusTiming
from hmodquad.sim.can_network import CanLink, CanNetwork
from hmodquad.sim.cworld import CWorld
from hmodquad.sim.runner import run
from hmodquad.sim.world import Imperfections, radio_links
from hmodquad.structure import build
from hmodquad.trajectory_spec import parse_trajectory_spec
from test_sim import SECONDS, euler_after

CAN = CanLink()


def test_helix4_over_can() -> None:
    r = run(preset_structure("helix4"), preset_trajectory("helix4"), SECONDS, can=CAN)
    assert r.metrics["pos_rmse_m"] <= 0.03
    pitch = euler_after(r.columns)[:, 1]
    assert abs(np.mean(pitch) + 10.0) < 2.0, f"mean S pitch {np.mean(pitch):.2f} deg"


def test_rect5_over_can_holds_its_pitch() -> None:
    r = run(preset_structure("rect5"), preset_trajectory("rect5", -5.0), SECONDS, can=CAN)
    assert r.metrics["pos_rmse_m"] <= 0.03
    pitch = euler_after(r.columns)[:, 1]
    assert math.sqrt(np.mean((pitch + 5.0) ** 2)) <= 1.0
    assert np.ptp(r.columns["x"]) + np.ptp(r.columns["y"]) > 0.2, "it did translate"


def test_rect6_over_can_keeps_level_and_its_clocks_closer_than_over_the_radio() -> None:
    spec, traj = preset_structure("rect6"), preset_trajectory("rect6")
    can_run = run(spec, traj, SECONDS, can=CAN)
    radio_run = run(spec, traj, SECONDS)
    assert can_run.metrics["pos_rmse_m"] <= 0.03
    e = euler_after(can_run.columns)
    assert np.abs(e[:, 0]).max() <= 2.0 and np.abs(e[:, 1]).max() <= 2.0
    assert all(m == "flying" for m in can_run.modes)
    m = can_run.metrics
    # a broadcast reaches every module at its EOF: only the crystals and the filters' noise remain
    assert m["clock_skew_p99_us"] < 50 < radio_run.metrics["clock_skew_p99_us"], (m, radio_run.metrics)
    assert m["can_bus_load"] < 0.05 and m["can_frames"] > 1000
    # adapter 125 us + [0, 875] us, then arbitration and at most a few 32-byte frames at 1 / 5 Mbit/s
    assert 125 <= m["can_host_to_module_p50_us"] and m["can_host_to_module_max_us"] < 1000 + 875 + 125


def test_a_unicast_reaches_only_its_module_and_the_module_answers_over_the_bus() -> None:
    spec = preset_structure("rect6")
    structure = build(spec)
    world = CWorld(structure, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), seed=1)
    network = CanNetwork(world, radio_links(Imperfections.ideal(), 4, 1), CanLink.ideal())
    t = network.transport()
    try:
        t.send(2, P.StatusRequest().encode())
        replies, answered_us = [], None
        while t.now_us() < 20_000:
            got = t.receive(0.01)
            if got and answered_us is None:
                answered_us = t.now_us()
            replies += got
        index = [(i, P.decode(p)) for i, p in replies]
        assert [i for i, msg in index if isinstance(msg, P.Status)] == [2]  # (modules are silent until asked)
        assert [m.status().rx_ok for m in network.modules] == [0, 0, 1, 0]
        # the reply left as the request's EOF passed (the board's receive handler answers at once), then
        # crossed the wire: both frames' times from the bit rates, to the microsecond the simulation keeps
        timing = network.link.timing
        request_eof, request_free = timing.frame_ns(*F.encode(P.StatusRequest().encode(), to_host=False, node=2))
        status = next(p for i, p in replies if i == 2)
        reply_eof, _ = timing.frame_ns(*F.encode(status, to_host=True, node=2))
        start = max(math.ceil(request_eof / 1000) * 1000, request_free)
        assert network.wire.frames == 2 and answered_us == math.ceil((start + reply_eof) / 1000)
    finally:
        network.close()


def test_the_bus_log_in_two_formats_decodes_to_the_same_messages(tmp_path: Path) -> None:
    spec, traj = preset_structure("rect5"), parse_trajectory_spec("hover:z=1")
    runs = {}
    for suffix in (".asc", ".blf"):
        runs[suffix] = run(spec, traj, 2.0, seed=4, can=CAN, can_log=tmp_path / f"bus{suffix}")
    assert runs[".asc"].metrics["pos_rmse_m"] == runs[".blf"].metrics["pos_rmse_m"]  # the same session twice
    decoded = {s: list(read_log(tmp_path / f"bus{s}")) for s in runs}
    messages = {s: [(f.route, f.message) for f in frames] for s, frames in decoded.items()}
    assert messages[".asc"] == messages[".blf"]
    frames = decoded[".blf"]
    assert all(f.message is not None for f in frames), [f.note for f in frames if f.message is None][:3]
    assert len(frames) == runs[".blf"].metrics["can_frames"]  # every frame on the wire, once
    t = np.array([f.t_s for f in frames])
    assert np.all(np.diff(t) > 0)  # one at a time
    t_asc = np.array([f.t_s for f in decoded[".asc"]])
    np.testing.assert_allclose(t_asc - t_asc[0], t - t[0], atol=2e-6)  # ASC keeps times relative, to the us
    kinds = summary(frames)["messages"]
    for name in ("UploadBegin", "UploadChunk", "CommitResult", "SyncBeacon", "SyncReply", "MocapBeacon", "Arm", "Start", "Status"):
        assert kinds.get(name, 0) > 0, name  # type: ignore[union-attr]
    beacons = [f for f in frames if isinstance(f.message, P.SyncBeacon)]
    assert all(f.route == "host -> all" and f.message.flags == P.BEACON_BROADCAST for f in beacons)


def test_sim_cli_over_can_writes_a_log_that_decode_prints(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "bus.log"
    assert main(["sim", "rect6", "--link", "can", "--duration", "2", "--can-bitrate", "500k", "--can-data-bitrate", "2M",
                 "--can-log", str(log), "--json"]) == 0  # fmt: skip
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["pos_rmse_m"] < 0.03 and 0 < metrics["can_bus_load"] < 0.1
    assert main(["decode", str(log)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == metrics["can_frames"] + 1
    assert "host -> all" in out[0] and "SyncBeacon(seq=1" in out[0]
    assert out[-1].startswith(f"{log}: {metrics['can_frames']:.0f} frames") and "0 not decoded" in out[-1]
    assert main(["decode", str(log), "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["summary"]["frames"] == metrics["can_frames"] and j["frames"][0]["type"] == "SyncBeacon"


def test_sim_and_decode_refusals_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "junk.blf").write_bytes(b"LOGG" + bytes(200))
    (tmp_path / "short.blf").write_bytes(b"LOGG\0\0\0\0junk")
    (tmp_path / "random.blf").write_bytes(bytes(range(256)) * 2)
    (tmp_path / "junk.log").write_text("(1.0) can0 12G#zz\n")
    (tmp_path / "junk.txt").write_text("x")
    cases = [
        (["sim", "rect6", "--can-bitrate", "1M"], "--can-bitrate needs --link can"),
        (["sim", "rect6", "--link", "can", "--can-data-bitrate", "100k"], "--link can: data_bitrate 100000"),
        (["sim", "rect6", "--link", "can", "--can-bitrate", "3M"], "outside CAN's"),
        (["sim", "rect6", "--link", "can", "--can-log", "x.csv"], "a CAN log is .log, .asc, .blf"),
        (["decode", str(tmp_path / "none.log")], "no such file"),
        (["decode", str(tmp_path / "junk.txt")], "a CAN log is"),
        (["decode", str(tmp_path / "junk.blf")], "junk.blf"),
        (["decode", str(tmp_path / "short.blf")], "short.blf: cannot read it"),
        (["decode", str(tmp_path / "random.blf")], "random.blf: cannot read it"),
        (["decode", str(tmp_path / "junk.log")], "junk.log: damaged"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("hmodquad: error:") and words in err and "Traceback" not in err, (argv, err)


def test_slower_bit_rates_take_longer_on_the_wire() -> None:
    spec, traj = preset_structure("rect6"), parse_trajectory_spec("hover:z=1")
    fast = run(spec, traj, 2.0, can=CanLink.ideal(BusTiming(1_000_000, 5_000_000)))
    slow = run(spec, traj, 2.0, can=CanLink.ideal(BusTiming(125_000, None)))
    assert slow.metrics["can_bus_load"] > 5 * fast.metrics["can_bus_load"]
    assert slow.metrics["can_host_to_module_p50_us"] > 4 * fast.metrics["can_host_to_module_p50_us"]
    assert slow.metrics["pos_rmse_m"] < 0.03  # 125 kbit/s still carries the streams


def test_a_packet_too_long_for_the_protocol_is_refused_by_the_module_and_changes_nothing() -> None:
    """A 62-byte packet fits one frame but not the protocol's 30-byte MTU: the module counts it and goes on."""
    structure = build(preset_structure("rect5"))
    world = CWorld(structure, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), seed=2)
    network = CanNetwork(world, radio_links(Imperfections.ideal(), 2, 2), CanLink.ideal())
    t = network.transport()
    try:
        t.send(0, bytes((P.VERSION, P.Arm.TYPE)) + bytes(60))
        t.broadcast(P.StatusRequest().encode())
        replies = []
        while t.now_us() < 10_000:
            replies += [(i, P.decode(p)) for i, p in t.receive(0.01)]
        statuses = {i: m for i, m in replies if isinstance(m, P.Status)}
        assert set(statuses) == {0, 1} and statuses[0].rx_errors == 1 and statuses[1].rx_errors == 0
        assert all(P.MODES[s.mode] == "idle" for s in statuses.values())
    finally:
        network.close()


def test_eight_modules_the_most_a_structure_has_fly_over_can_at_500k_2m() -> None:
    from hmodquad.structure import ModuleSpec, StructureSpec

    spec = StructureSpec(tuple(ModuleSpec.r_module(f"m{i}", (-0.12 * (i // 2), -0.12 * (i % 2))) for i in range(8)), name="grid8")
    r = run(spec, parse_trajectory_spec("circle:z=1,radius=0.3,period=8"), 4.0, can=CanLink(BusTiming(500_000, 2_000_000)))
    assert r.metrics["pos_rmse_m"] <= 0.05 and all(m == "flying" for m in r.modes), r.metrics
    assert r.metrics["clock_skew_p99_us"] < 50 and r.metrics["can_bus_load"] < 0.1, r.metrics


def _network(n_modules: int, seed: int, log: Path | None = None) -> CanNetwork:
    spec = preset_structure("rect6") if n_modules == 4 else preset_structure("rect5")
    world = CWorld(build(spec), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), seed=seed)
    return CanNetwork(world, radio_links(Imperfections.ideal(), n_modules, seed), CanLink(), seed=seed, log=log)


@pytest.mark.parametrize("seed", range(5))
def test_the_host_adapter_keeps_the_hosts_frames_in_the_order_sent(tmp_path: Path, seed: int) -> None:
    """A USB adapter is a FIFO: frames the host sends back to back, with one identifier, reach the wire in
    that order (CAN sends one identifier's frames in order, and the module's upload relies on it). The
    adapter's jitter is a delay of the queue, not a shuffle of it."""
    log = tmp_path / "bus.blf"
    network = _network(4, seed, log)
    t = network.transport()
    try:
        for seq in range(20):
            t.send(2, P.UploadChunk(1, seq, b"x").encode())
        while t.now_us() < 50_000:
            t.receive(0.01)
    finally:
        network.close()
    sent = [f.message.seq for f in read_log(log) if isinstance(f.message, P.UploadChunk)]
    assert sent == list(range(20))


@pytest.mark.parametrize("seed", range(5))
def test_the_host_adapter_hands_the_modules_frames_on_in_the_order_the_wire_carried_them(seed: int) -> None:
    """Every module answers one broadcast at the same EOF; the wire carries the answers by identifier (module
    0 first); the host's adapter hands them on in that order, as any adapter does."""
    network = _network(4, seed)
    t = network.transport()
    try:
        t.broadcast(P.StatusRequest().encode())
        replies: list[int] = []
        while t.now_us() < 20_000:
            replies += [i for i, p in t.receive(0.01) if isinstance(P.decode(p), P.Status)]
    finally:
        network.close()
    assert replies == [0, 1, 2, 3]


def test_a_simulated_bus_log_that_fails_stops_and_says_why_but_the_flight_goes_on(tmp_path: Path) -> None:
    """As with fly --can-log (the transport's log): a full disk stops the log, never the simulated flight."""
    network = _network(4, 1, tmp_path / "bus.log")
    t = network.transport()
    try:
        def full_disk(msg: object) -> None:
            raise OSError(28, "No space left on device")

        network._log.on_message_received = full_disk  # type: ignore[union-attr]
        t.broadcast(P.StatusRequest().encode())
        replies = []
        while t.now_us() < 20_000:
            replies += t.receive(0.01)
        assert sorted(i for i, _ in replies) == [0, 1, 2, 3]
        assert network.log_error == "OSError: [Errno 28] No space left on device"
    finally:
        network.close()

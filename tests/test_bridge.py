"""The bridge: simulated modules as Crazyflie endpoints that stock cflib connects to, and a whole flight through it."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from bridge_thread import served

from hmodquad.presets import preset_structure
from hmodquad.runtime import ModuleRuntime
from hmodquad.sim.bridge import Bridge
from hmodquad.sim.bridge_session import free_port_base, run_session
from hmodquad.sim.endpoint import PARAM, CrazyflieEndpoint, packet
from hmodquad.sim.module_vars import LOGS, NAME_LIMIT, PARAMS
from hmodquad.sim.world import Imperfections


@pytest.fixture
def bridge(tmp_path: Path) -> Iterator[Bridge]:
    b = Bridge(preset_structure("rect5"), port=free_port_base(4), imperfections=Imperfections.ideal())
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    yield b
    stop.set()
    thread.join(5)
    b.close()


def _sync_cf(uri: str, cache: Path):  # type: ignore[no-untyped-def]
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from hmodquad.cflib_transport import _init_drivers

    _init_drivers()
    return SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(cache)))


def _check_endpoint(uri: str, module: ModuleRuntime, cache: Path) -> None:
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncLogger import SyncLogger

    with _sync_cf(uri, cache) as scf:
        cf = scf.cf
        deadline = time.monotonic() + 5
        while not scf.is_params_updated() and time.monotonic() < deadline:  # fully_connected: all values read
            time.sleep(0.01)
        assert scf.is_params_updated()
        assert float(cf.param.get_value("hmqGain.kp_z")) == pytest.approx(module.gains().kp[2])
        cf.param.set_value("hmqGain.kp_z", 9.25)
        deadline = time.monotonic() + 2
        while module.gains().kp[2] != pytest.approx(9.25) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert module.gains().kp[2] == pytest.approx(9.25)
        assert int(cf.param.get_value("hmq.index")) == module.status().index
        conf = LogConfig("t", 20)
        for name in ("hmq.mode", "hmq.t_ms", "hmqEst.z", "hmqMot.f1"):
            conf.add_variable(name)
        with SyncLogger(scf, conf) as logger:
            rows = [entry for _, entry in zip(range(5), logger)]
        assert len(rows) == 5
        stamps = [r[0] for r in rows]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))  # the firmware-style ms timestamps advance
        assert all(r[1]["hmq.mode"] == 0 for r in rows)  # idle: nobody configured it


def test_stock_cflib_connects_reads_writes_and_logs_on_every_endpoint(bridge: Bridge, tmp_path: Path) -> None:
    for uri, module in zip(bridge.uris, bridge.modules):
        _check_endpoint(uri, module, tmp_path / "cache")


def test_garbage_datagrams_are_dropped_and_counted_and_the_endpoint_still_serves(bridge: Bridge, tmp_path: Path) -> None:
    rng = random.Random(5)
    host, port = bridge.uris[0][len("udp://") :].split("?")[0].split(":")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(2000):
        s.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 64))), (host, int(port)))
    for d in (b"", b"\x5c\x06", b"\x2c\x03", b"\x2e\xff\xff\x00", b"\x5d\x07\x01"):  # empty, truncated, bad ids
        s.sendto(d, (host, int(port)))
    s.close()
    time.sleep(0.3)
    counters = bridge.endpoints[0].counters
    assert counters.received >= 1500 and counters.dropped > 500
    _check_endpoint(bridge.uris[0], bridge.modules[0], tmp_path / "cache")


def test_names_fit_the_firmware_limit_and_are_unique() -> None:
    names = [v.full_name for v in (*PARAMS, *LOGS)]
    assert len(set(names)) == len(names)
    for v in (*PARAMS, *LOGS):
        assert len(v.group) + len(v.name) + 1 <= NAME_LIMIT, v.full_name


def test_a_port_in_use_is_named_in_one_line_with_exit_2() -> None:
    """The second module's port taken: the bridge says which and exits 2 (close() after a failed bind once
    raised AttributeError on the MAVLink socket not made yet)."""
    base = free_port_base(2)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", base + 1))
    try:
        with pytest.raises(OSError, match=f"cannot bind UDP 127.0.0.1:{base + 1} for module 2"):
            Bridge(preset_structure("rect5"), port=base)
        proc = subprocess.run([sys.executable, "-m", "hmodquad.cli", "bridge", "rect5", "--port", str(base)],
                              capture_output=True, text=True, timeout=60)  # fmt: skip
    finally:
        taken.close()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"127.0.0.1:{base + 1}" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_platform_arming_gates_the_motors_and_the_floor_holds_the_structure() -> None:
    b = Bridge(preset_structure("rect5"), port=free_port_base(2), imperfections=Imperfections.ideal())
    try:
        w = b.world._w
        assert all(w.motors_locked[i] for i in range(len(b.modules)))  # like a Bolt: locked until armed
        b.endpoints[0].handle(packet(0x9, 1, bytes([0x01, 1])), 0.0)
        assert not w.motors_locked[0] and all(w.motors_locked[i] for i in range(1, len(b.modules)))
        b.serve(duration_s=0.3)  # nobody flies it: it rests on the floor, still
        assert w.on_ground and abs(w.pos[2]) < 1e-12 and np.allclose(w.vel[:], 0)
    finally:
        b.close()


def test_fly_rect6_through_the_bridge_over_udp_with_mavlink_mocap(tmp_path: Path) -> None:
    """The done-when test: hmodquad bridge rect6 + hmodquad fly rect6, two processes, stock cflib in between."""
    env = {**os.environ, "HOME": str(tmp_path)}  # a fresh TOC cache
    # ends with SIGTERM to the bridge, as a process manager stops it: it writes its log, metrics and plots
    session = run_session("rect6", 4, 10.0, out=tmp_path, env=env, stop_signal=signal.SIGTERM)
    assert session.fly_returncode == 0, session.fly_stderr
    report = session.flight
    assert report["outcome"] == "landed"
    assert report["pos_rmse_m"] < 0.05, report
    assert report["clock_skew_ms"] < 1.0, report
    assert report["poses"] > 800  # 9 s of the trajectory at 120 Hz, give or take the dropouts
    assert all(m["mode"] in ("synced", "configured") and m["last_error"] == 0 for m in report["modules"])
    assert session.bridge_returncode == 0, session.bridge_stderr
    summary = session.bridge
    assert summary["datagrams_dropped"] == 0 and summary["mocap_sent"] > 1000
    # the modules' clocks as the simulator knows them, through the flight: measured p99 0.15-0.28 ms;
    # stamping beacons late had made it 0.6-1.4 ms while fly still reported less
    assert summary["flight_clock_skew_us_p99"] < 600, summary
    assert "Traceback" not in session.bridge_stderr, session.bridge_stderr
    for name in ("log.csv", "metrics.json", "path3d.png", "position_error.png", "attitude.png", "thrusts.png"):
        assert (tmp_path / "bridge" / name).exists(), name
    metrics = json.loads((tmp_path / "bridge" / "metrics.json").read_text())
    assert metrics["pos_rmse_m"] < 0.05 and metrics["simulated_s"] == pytest.approx(summary["simulated_s"]), metrics
    track = np.loadtxt(tmp_path / "flight" / "flight.csv", delimiter=",", skiprows=1)
    assert track.shape[1] == 7 and len(track) > 800 and (tmp_path / "flight" / "position_error.png").exists()


def test_a_mocap_stall_in_flight_brings_every_module_down_and_disarms(tmp_path: Path) -> None:
    """The modules fail safe on their own; fly reports the stall, waits them down, disarms them and the platform."""
    from hmodquad.cflib_transport import CflibTransport
    from hmodquad.commander import Commander
    from hmodquad.fly import FlyOptions, fly
    from hmodquad.mocap import open_source
    from hmodquad.presets import preset_trajectory

    mav = free_port_base(1)
    b = Bridge(preset_structure("rect5"), port=free_port_base(2), mocap_out=f"udpout:127.0.0.1:{mav}")
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    source = open_source(f"mavlink:udpin:127.0.0.1:{mav}", latency_us=10_000)
    transport = CflibTransport(b.uris, cache_dir=tmp_path / "cache")
    seen_flying: list[bool] = []

    def status(text: str) -> None:  # the live line; two seconds into the flight the mocap goes dark
        if text.startswith("t ") and float(text.split()[1]) > 2.0 and b.world.mocap_on:
            seen_flying.append(all(m.status().mode == "flying" for m in b.modules))
            b.world.mocap_on = False

    try:
        commander = Commander(transport, b.spec, mocap=source.stream)
        report = fly(commander, source.stream, preset_trajectory("rect5"), FlyOptions(duration_s=8, takeoff_s=2),
                     platform_arm=transport.platform_arm, lost_links=transport.lost_links, status=status)  # fmt: skip
    finally:
        transport.close()
        source.close()
        time.sleep(0.2)
        stop.set()
        thread.join(5)
        b.close()
    assert seen_flying == [True]
    assert report.outcome.startswith("motion capture stalled"), report.outcome
    assert all(m.mode in ("synced", "configured", "emergency") for m in report.modules), report.modules
    assert not any(e.platform_armed for e in b.endpoints)  # the transport disarmed every platform
    assert all(b.world._w.motors_locked[i] for i in range(len(b.modules)))
    assert b.world._w.on_ground  # it came down (failsafe hold, blind descent, motors off)


@pytest.mark.parametrize(
    ("stop", "code", "name"),
    [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")],
)
def test_ctrl_c_or_sigterm_in_flight_lands_disarms_and_exits(tmp_path: Path, stop: signal.Signals, code: int, name: str) -> None:
    """A process manager's SIGTERM lands the structure as Ctrl-C does; a second SIGTERM does not cut the motors."""
    mav = free_port_base(1)
    b = Bridge(preset_structure("rect5"), port=free_port_base(2), mocap_out=f"udpout:127.0.0.1:{mav}")
    stop_bridge = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop_bridge}, daemon=True)
    thread.start()
    env = {**os.environ, "HOME": str(tmp_path)}
    cmd = [sys.executable, "-m", "hmodquad.cli", "fly", "rect5", "--uris", ",".join(b.uris),
           "--mocap", f"mavlink:udpin:127.0.0.1:{mav}", "--duration", "20", "--takeoff", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stderr is not None
        seen = []
        for line in proc.stderr:  # not a terminal: the status comes a line at a time
            seen.append(line)
            if line.startswith("t ") and float(line.split()[1]) > 3.0:
                break
        modes = [m.status().mode for m in b.modules]
        assert modes == ["flying"] * len(modes), (modes, "".join(seen))
        proc.send_signal(stop)
        if stop == signal.SIGTERM:  # a launch file or a process manager repeating itself while it lands
            for line in proc.stderr:
                seen.append(line)
                if "landing" in line:
                    break
            proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        err = "".join(seen) + err
    finally:
        if proc.poll() is None:
            proc.kill()
        stop_bridge.set()
        thread.join(5)
        b.close()
    assert proc.returncode == code, err
    assert f"interrupted ({name})" in out and "Traceback" not in err, (out, err)
    assert "cutting the motors" not in err, err
    assert all(m.status().mode in ("synced", "configured") for m in b.modules)  # landed, then disarmed
    assert not any(e.platform_armed for e in b.endpoints)
    assert b.world._w.on_ground
    if stop == signal.SIGTERM:
        assert "SIGTERM again: already stopping" in err, err


@pytest.mark.parametrize("structure", ["rect5", "examples/rect5-bolt.yaml"])
def test_fly_killed_in_flight_leaves_every_module_to_come_down_on_its_own_level(tmp_path: Path, structure: str) -> None:
    """SIGKILL (the laptop crashing, the OOM killer): nothing lands the structure and nothing disarms it. Every
    module loses its poses at once and fails safe at its mocap timeout (0.1 s), holds 1 s on its own estimate,
    descends blind and stops its motors (runtime.md); together, so the structure stays level: rect5 from 1 m
    was down and its motors off about 4 s after the kill (the blind descent's 3 s may end a few cm up or just
    after the touch-down), 0.1 deg at most. rect5's default boards arm themselves (as a CF2): they stay armed.
    Bolts idle their motors on the floor until the supervisor's landed timeout disarms them, 3 s after 2 s
    without a motor above the idle: 9.1 s after the host's last packet through the firmware in the loop
    (tests/test_sitl.py), 9.1 s here (sim/board.py models the timeout)."""
    import math

    from hmodquad.cli import resolve_structure

    root = Path(__file__).resolve().parents[1]
    path = str(root / structure) if structure.endswith(".yaml") else structure
    spec, _ = resolve_structure(path)
    bolt = structure.endswith("bolt.yaml")
    mav = free_port_base(1)
    b = Bridge(spec, port=free_port_base(2), mocap_out=f"udpout:127.0.0.1:{mav}")
    with served(b):
        cmd = [sys.executable, "-m", "hmodquad.cli", "fly", path, "--uris", ",".join(b.uris),
               "--mocap", f"mavlink:udpin:127.0.0.1:{mav}", "--trajectory", "hover:z=1", "--duration", "20",
               "--takeoff", "2"]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "HOME": str(tmp_path)})  # fmt: skip
        try:
            assert proc.stderr is not None
            said = []
            for line in proc.stderr:
                said.append(line)
                if line.startswith("t ") and float(line.split()[1]) > 3.0:
                    break
            assert [m.status().mode for m in b.modules] == ["flying"] * 2, "".join(said)
            proc.kill()
            proc.wait(10)
            killed = time.monotonic()
            tilt, down_s, off_s, disarmed_s = 0.0, None, None, None
            while time.monotonic() - killed < 13.0 and (off_s is None or down_s is None or (bolt and disarmed_s is None)):
                w = b.world._w
                _, (_, qx, qy, _) = b.world.pose_at(int(w.now_us))
                tilt = max(tilt, math.degrees(math.acos(min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))))
                st = [m.status() for m in b.modules]
                if down_s is None and w.on_ground:
                    down_s = time.monotonic() - killed
                if off_s is None and all(x.mode == "failsafe" and x.failsafe_phase == 2 for x in st):
                    off_s = time.monotonic() - killed
                    idle = [tuple(int(r) for r in w.act[i].ratio) for i in range(2)]  # what the ESCs get
                if disarmed_s is None and not any(e.platform_armed for e in b.endpoints):
                    disarmed_s = time.monotonic() - killed
                time.sleep(0.02)
            reasons = {m.status().safety_reason for m in b.modules}
            forces = b.world.last_forces()
            after = [tuple(int(r) for r in b.world._w.act[i].ratio) for i in range(2)]
        finally:
            if proc.poll() is None:
                proc.kill()
    assert off_s is not None and down_s is not None, ("not down and stopped within 13 s", down_s, off_s)
    assert 3.0 < down_s < 6.0 and abs(off_s - down_s) < 1.0, (down_s, off_s)  # 1 s hold + the descent, then off
    assert tilt < 5.0, tilt  # measured 0.1
    assert reasons == {-51}, reasons  # HMQ_ERR_NO_MOCAP (firmware/core/hmq_error.h), every module
    assert not np.any(forces), forces
    if bolt:
        assert idle == [(7000,) * 4] * 2, idle  # the module stopped, the armed board idles
        assert disarmed_s is not None and 7.5 < disarmed_s < 10.5, (off_s, disarmed_s)
        assert after == [(0,) * 4] * 2 and all(e.counters.supervisor_disarms == 1 for e in b.endpoints), after
        print(f"{structure}: off {off_s:.1f} s after the kill, disarmed by the landed timeout {disarmed_s:.1f} s after")
    else:
        assert disarmed_s is None and all(e.counters.supervisor_disarms == 0 for e in b.endpoints)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_the_bridge_stopped_by_ctrl_c_or_sigterm_writes_its_log_and_metrics(tmp_path: Path, stop: signal.Signals) -> None:
    """No flight (so no plots: see the end-to-end test for those); the log of every step and the summary."""
    cmd = [sys.executable, "-m", "hmodquad.cli", "bridge", "rect5", "--port", str(free_port_base(2)),
           "--out", str(tmp_path / "out"), "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("hmodquad bridge:")  # its sockets are bound
        time.sleep(1.0)
        proc.send_signal(stop)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0 and "Traceback" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["simulated_s"] > 0.5
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["simulated_s"] == pytest.approx(summary["simulated_s"])
    with open(tmp_path / "out" / "log.csv") as f:
        rows = sum(1 for _ in f) - 1
    assert abs(rows - 500 * summary["simulated_s"]) <= 3, (rows, summary["simulated_s"])  # every 2 ms step


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--uris", "udp://127.0.0.1:1", "--mocap", "mavlink:udpin:127.0.0.1:9"], "gives 1 URIs; the structure has 4"),
        (["--uris", "a,b,c,d", "--mocap", "mavlink:udpin:127.0.0.1:9"], "'a' is not a cflib URI"),
        (["--uris", ",".join(["udp://127.0.0.1:9"] * 4), "--mocap", "optitrack:1.2.3.4"], "unknown mocap source"),
        (["--uris", ",".join(["udp://127.0.0.1:9"] * 4), "--mocap", "mavlink:udpin:127.0.0.1:9",
          "--trajectory", "hover:z=1,speed=3"], "speed"),
        (["--uris", ",".join(["udp://127.0.0.1:9"] * 4), "--mocap", "mavlink:udpin:127.0.0.1:9", "--gain", "kq=3"],
         "--gain: unknown setting 'kq'"),
        (["--uris", ",".join(["udp://127.0.0.1:9"] * 4), "--mocap", "mavlink:udpin:127.0.0.1:9", "--gain", "kp=500"],
         "--gain: kp: must be in (0, 400] 1/s^2, got 500"),
        (["--uris", "can://virtual/hmq", "--mocap", "mavlink:udpin:127.0.0.1:9", "--gain", "kiR_x=400"],
         "--gain: the gains are the app's hmqGain parameters, which only cflib's links carry"),
        (["--uris", ",".join(["udp://127.0.0.1:9"] * 4), "--mocap", "mavlink:udpin:127.0.0.1:9", "--silence", "0.1"],
         "--silence must be within 0.25..5 s, got 0.1"),
        (["--uris", "can://virtual/hmq", "--mocap", "mavlink:udpin:127.0.0.1:9", "--trajectory", "hover:z=1,roll=70",
          "--force"],
         "over CAN fly cannot turn the boards' tumble check off"),
    ],
)
def test_fly_refuses_bad_arguments_with_exit_2(extra: list[str], message: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "hmodquad.cli", "fly", "rect6", *extra], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.startswith("hmodquad: error:") and message in proc.stderr, proc.stderr


def test_fly_sets_the_gains_on_the_modules_and_says_which_are_not_the_defaults(tmp_path: Path) -> None:
    """--gain through stock cflib to the bridge's modules, read back; the report names them. A set the core
    would refuse (an integral at its loop's bound) is one line, exit 2, before anything is armed."""
    env = {**os.environ, "HOME": str(tmp_path)}
    kir = ("--gain", "kiR_x=400", "--gain", "kiR_y=400", "--gain", "kiR_z=100")
    session = run_session("helix4", 1, 5.0, env=env, fly_args=kir)
    assert session.fly_returncode == 0, session.fly_stderr
    assert session.flight["outcome"] == "landed"
    assert session.flight["gains_not_default"] == {"kiR_x": 400.0, "kiR_y": 400.0, "kiR_z": 100.0}
    refused = run_session("helix4", 1, 5.0, env=env, fly_args=("--gain", "kiR=400"))
    assert refused.fly_returncode == 2, refused.fly_stderr
    assert "kiR_z = 400 must be below kR_z x kw_z = 400" in refused.fly_stderr and "Traceback" not in refused.fly_stderr


def test_a_board_whose_status_period_fly_cannot_watch_is_not_flown_and_nothing_is_written(tmp_path: Path) -> None:
    """hmqLimit.status_us at 1 s on the board: fly stops a flight on a module unheard for 0.5 s, so it refuses,
    exit 1, naming the fix, before the --gain it was given is written or anything configured."""
    from dataclasses import replace

    mav = free_port_base(1)
    b = Bridge(preset_structure("helix4"), port=free_port_base(2), mocap_out=f"udpout:127.0.0.1:{mav}")
    m = b.modules[0]
    m.set_limits(replace(m.limits(), status_period_us=1_000_000))
    kp = m.gains().kp
    with served(b):
        proc = subprocess.run([sys.executable, "-m", "hmodquad.cli", "fly", "helix4", "--uris", ",".join(b.uris),
                               "--mocap", f"mavlink:udpin:127.0.0.1:{mav}", "--gain", "kp=5", "--json"],
                              capture_output=True, text=True, timeout=120, env={**os.environ, "HOME": str(tmp_path)})  # fmt: skip
        gains, mode = m.gains(), m.status().mode
    assert proc.returncode == 1, proc.stderr
    line = ("module 1 (m1): hmqLimit.status_us is 1000000, a STATUS every 1 s: fly stops a flight on a module unheard "
            "for 0.5 s, 2.5 periods of at most 0.2 s; set it to 200000 (the default) or give fly --silence 2.5")
    assert proc.stderr.strip().endswith(f"hmodquad: {line}: not flown"), proc.stderr
    assert json.loads(proc.stdout)["outcome"] == f"not flown: {line}"
    assert gains.kp == kp and mode == "idle"  # nothing written, nothing configured


def test_fly_names_the_module_that_does_not_answer(tmp_path: Path) -> None:
    base, mav = free_port_base(2), free_port_base(1)
    b = Bridge(preset_structure("rect5"), port=base)  # only module 1 is served: module 2's port is silent
    b.sockets[1].close()
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    b.sockets = b.sockets[:1]
    thread.start()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "hmodquad.cli", "fly", "rect5", "--uris", f"udp://127.0.0.1:{base},udp://127.0.0.1:{base + 1}",
             "--mocap", f"mavlink:udpin:127.0.0.1:{mav}", "--connect-timeout", "1"],
            capture_output=True, text=True, timeout=60, env={**os.environ, "HOME": str(tmp_path)},
        )  # fmt: skip
    finally:
        stop.set()
        thread.join(5)
        b.close()
    assert proc.returncode == 2, proc.stderr
    assert f"m2 (udp://127.0.0.1:{base + 1}): cannot connect" in proc.stderr and "m1" not in proc.stderr


def _served(b: Bridge, seconds: float) -> None:
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    time.sleep(seconds)
    stop.set()
    thread.join(5)


def test_the_bridge_names_each_modules_radio_and_its_broadcast_endpoint_in_the_uris() -> None:
    b = Bridge(preset_structure("rect6"), port=(base := free_port_base(6)), radios=2)
    try:
        assert b.uris == [f"udp://127.0.0.1:{base + i}?radio={r}&broadcast={base + 4 + r}" for i, r in enumerate((0, 0, 1, 1))]
    finally:
        b.close()
    ideal = Bridge(preset_structure("rect5"), port=(base := free_port_base(3)), imperfections=Imperfections.ideal())
    try:  # the ideal channel: a broadcast endpoint, no radio to budget
        assert ideal.uris == [f"udp://127.0.0.1:{base + i}?broadcast={base + 2}" for i in range(2)]
    finally:
        ideal.close()


def test_one_datagram_on_a_broadcast_endpoint_is_one_broadcast_to_that_radios_modules() -> None:
    import hmodquad.protocol as P

    imp = Imperfections(radio_loss=0.0)
    b = Bridge(preset_structure("rect6"), port=(base := free_port_base(6)), radios=2, imperfections=imp)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(bytes([0xDE]) + P.StatusRequest().encode(), ("127.0.0.1", base + 4 + 1))  # radio 1: modules 3 and 4
        s.sendto(b"\x5c\x06", ("127.0.0.1", base + 4 + 0))  # not the app channel: dropped, counted
        s.sendto(bytes([0xDE]), ("127.0.0.1", base + 4 + 0))  # no packet: dropped
        _served(b, 0.5)
        assert [m.status().rx_ok for m in b.modules] == [0, 0, 1, 1]
        radios = b.world.channel_stats()
        assert (radios[0].broadcasts, radios[1].broadcasts) == (0, 1) and radios[1].unicasts == 0
        assert b.stats.broadcasts_in == 1 and b.stats.broadcasts_dropped == 2
    finally:
        s.close()
        b.close()


def test_unicast_datagrams_go_through_the_channel_model_too() -> None:
    import hmodquad.protocol as P

    b = Bridge(preset_structure("rect5"), port=(base := free_port_base(3)), imperfections=Imperfections(radio_loss=0.0))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(5):
            s.sendto(bytes([0xDE]) + P.StatusRequest().encode(), ("127.0.0.1", base + 1))
        _served(b, 0.5)
        (radio,) = b.world.channel_stats()
        assert radio.unicasts == 5 and radio.uplinks >= 5 and radio.polls > 0 and radio.pings > 0
        assert [m.status().rx_ok for m in b.modules] == [0, 5]
        reply = s.recv(64)  # the module's STATUS came back, on the ack of a transaction to it
        assert reply[0] == 0xDE and P.decode(reply[1:]).TYPE == P.Status.TYPE
    finally:
        s.close()
        b.close()


def test_a_datagram_read_late_is_stamped_when_it_arrived() -> None:
    b = Bridge(preset_structure("rect5"), port=(base := free_port_base(3)))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # Linux turns receive stamps on for the system lazily (a deferred static key): until then a datagram
        # is stamped when read. Once one was, the next are stamped on arrival.
        for _ in range(20):
            s.sendto(b"\xff", ("127.0.0.1", base))
            time.sleep(0.02)
            _data, _addr, arrived = b._recv(b.sockets[0])
            if b._sim_now_us() - arrived > 10_000:
                break
        sent = b._sim_now_us()
        s.sendto(b"\xff", ("127.0.0.1", base))
        time.sleep(0.2)  # the bridge is busy elsewhere
        _data, _addr, arrived = b._recv(b.sockets[0])
        assert abs(arrived - sent) < 20_000 < b._sim_now_us() - arrived  # the kernel's stamp, not the read
    finally:
        s.close()
        b.close()


def test_fly_eight_modules_through_one_simulated_crazyradio_with_broadcast(tmp_path: Path) -> None:
    """grid8 (8 modules, 6 DOF) flown by hmodquad fly through hmodquad bridge, the channel model on, one radio:
    beacons, poses and probes as broadcasts. It lands, tracks within 3 cm, and the modules' clocks (as the
    simulator knows them, through the flight) agree within 0.1 ms p99."""
    env = {**os.environ, "HOME": str(tmp_path)}
    session = run_session("examples/grid8.yaml", 8, 6.0, env=env, radios=1,
                          trajectory="rectangle:z=1,length=0.8,width=0.6,period=20,corner=0.5,ramp=2")  # fmt: skip
    report, summary = session.flight, session.bridge
    print("grid8 broadcast, 1 radio:", {k: report.get(k) for k in ("outcome", "pos_rmse_m", "clock_skew_ms", "pose_gap_max_ms")},
          {k: v for k, v in summary.items() if k.startswith(("flight_", "late_", "headroom", "mocap_gap"))}, summary.get("radios"))  # fmt: skip
    assert session.fly_returncode == 0, session.fly_stderr
    assert report["outcome"] == "landed" and report["pos_rmse_m"] < 0.03, report
    assert report["clock_skew_method"] == "broadcast probes"
    assert summary["flight_clock_skew_us_p99"] <= 100, summary
    assert summary["broadcasts_in"] > 1000 and summary["broadcasts_dropped"] == 0
    (radio,) = summary["radios"]
    assert radio["broadcasts"] == summary["broadcasts_in"] and radio["queue_drops"] == 0 and radio["failed"] == 0
    assert all(m["poses_delivered"] > 0.9 for m in report["modules"]), report["modules"]

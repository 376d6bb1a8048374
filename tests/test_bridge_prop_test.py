"""The firmware's propeller test on the Python bridge (``hmodquad bridge`` without ``--firmware``).

Each simulated module runs health.c of crazyflie-firmware 2a18fc29 as ``sim/csrc/hmq_health.h`` emulates it,
on the simulator's own models: a motor spun alone shakes its board through the vibration model
(sim/vibration.py's twin in C), a dead one leaves the accelerometer's noise. Through stock cflib over UDP,
as a lab rehearses: ``hmodquad prop-test`` and ``hmodquad fly --prop-test`` against the bridge, and what
breaks it (a start or a ratio written while a test runs, the host stopped part way, an armed module). The
firmware in the loop runs the firmware's own code on the same models (tests/test_sitl.py, with
CRAZYFLIE_BASE): the figures here are compared with that one's in docs/flying.md.

Paced to the wall clock: a Bolt's test takes 12.1 s, a CF2's 4.1 s. A few tests at the end step the
bridge's world directly, as fast as it computes.
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from bridge_thread import served

from hmodquad.cli import resolve_structure
from hmodquad.presets import preset_structure
from hmodquad.sim.bridge import Bridge
from hmodquad.sim.bridge_session import free_port_base, run_session
from hmodquad.sim.endpoint import LOGGING, PARAM, CrazyflieEndpoint, packet
from hmodquad.sim.health import HEALTH_LOGS, HEALTH_PARAMS
from hmodquad.sim.module_vars import NAME_LIMIT
from hmodquad.structure import StructureSpec

CLI = [sys.executable, "-m", "hmodquad.cli"]
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PAIR_CF2, RECT5_BOLT = str(EXAMPLES / "pair-cf2.yaml"), str(EXAMPLES / "rect5-bolt.yaml")
SPIN_XY = (20.0, 23.0)  # X + Y of a motor spun at 30000 on the ideal board: 21.4-21.5 in the firmware in the loop
NOISE_XY = 0.01  # the firmware's low threshold; the noise floor is about half of it


@contextmanager
def serving(spec: StructureSpec, prepare: Callable[[Bridge], None] | None = None, **kw: object) -> Iterator[Bridge]:
    """A Bridge served from a thread, paced to the wall clock, after prepare(bridge); closed after."""
    b = Bridge(spec, port=free_port_base(2 * len(spec.modules)), **kw)  # type: ignore[arg-type]
    if prepare is not None:
        prepare(b)
    with served(b):
        yield b


def uris(b: Bridge) -> str:
    return ",".join(b.uris)


def prop_test(structure: str, b: Bridge, tmp_path: Path, *extra: str, json_out: bool = True) -> tuple[int, dict]:
    cmd = [*CLI, "prop-test", structure, "--uris", uris(b), "--cache", str(tmp_path / "cache"),
           *(["--json"] if json_out else []), *extra]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=150)
    out = json.loads(proc.stdout) if json_out and proc.stdout.strip() else {"stdout": proc.stdout}
    out["stderr"] = proc.stderr
    return proc.returncode, out


def xy(module: dict) -> dict[int, float]:
    return {m["motor"]: m["var_x"] + m["var_y"] for m in module["motors"]}


def wait_for(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        time.sleep(0.01)


# ---- hmodquad prop-test ----


def test_prop_test_passes_every_good_motor_and_puts_the_ratio_back(tmp_path: Path) -> None:
    with serving(preset_structure("helix4")) as b:
        t0 = time.monotonic()
        code, out = prop_test("helix4", b, tmp_path, "--ratio", "30000")
        took = time.monotonic() - t0
        again, refused = prop_test("helix4", b, tmp_path)  # the board's ratio is 0 again: a Bolt spins nothing
        h = b.world._w.health[0]
        board_ratio, count = int(h.prop_test_pwm_ratio), int(h.test_count)
    assert code == 0, out
    (module,) = out["modules"]
    assert module["failed"] == [] and module["ratio"] == 30000 and module["motor_pass"] == 0x80, module
    assert module["low"] == pytest.approx(0.01) and module["high"] == 0.0  # the firmware's defaults
    assert all(SPIN_XY[0] < v < SPIN_XY[1] for v in xy(module).values()), xy(module)
    assert 12.1 < took < 30.0, took  # 4 x (2 s on + 1 s off) + the noise floor, then the host's reads
    assert again == 2 and "module 1 (m1): health.propTestPWMRatio is 0" in refused["stderr"], refused
    assert board_ratio == 0 and count == 1  # put back; the refused run started nothing
    print(f"prop-test helix4 on the bridge: X+Y {', '.join(f'M{k} {v:.4g}' for k, v in xy(module).items())}, {took:.1f} s")


def test_a_dead_rotor_fails_naming_its_module_and_motor(tmp_path: Path) -> None:
    with serving(preset_structure("rect5"), fail_rotors=[(1, 2, 0.0)]) as b:  # --fail-rotor 2:3@0
        code, out = prop_test("rect5", b, tmp_path, "--ratio", "30000", json_out=False)
    assert code == 1, out
    lines = out["stdout"].splitlines()
    assert lines[-1] == "rect5: FAILED: module 2 (m2) M3", lines
    m1 = next(ln for ln in lines if ln.startswith("  module 1 (m1):"))
    m2 = next(ln for ln in lines if ln.startswith("  module 2 (m2):"))
    assert m1.endswith(") pass") and "FAIL" not in m1, m1
    assert m2.endswith("FAILED: M3") and m2.count("FAIL") == 2, m2  # M3's mark and the verdict
    dead = float(m2.split("M3")[1].split()[0])
    assert dead < NOISE_XY, m2
    print(f"prop-test rect5 with module 2's M3 dead: {m2.strip()}")


def test_a_brushed_board_spins_each_motor_at_full_power_for_50_ms_without_a_ratio(tmp_path: Path) -> None:
    """A CF2's test needs no ratio (0: full power, 50 ms on, 950 off): not refused, 4.1 s a module."""
    spec, _ = resolve_structure(PAIR_CF2)
    with serving(spec, fail_rotors=[(0, 1, 0.0)]) as b:
        t0 = time.monotonic()
        code, out = prop_test(PAIR_CF2, b, tmp_path)
        took = time.monotonic() - t0
    assert code == 1, out
    a, bb = out["modules"]
    assert a["ratio"] == 0 and bb["ratio"] == 0 and a["failed"] == [2] and bb["failed"] == [], out
    assert xy(a)[2] < NOISE_XY and min(xy(bb).values()) > 10 * NOISE_XY, out
    assert 8.2 < took < 25.0, took
    print(f"prop-test pair-cf2, a's M2 dead: a {xy(a)}, b {xy(bb)}, {took:.1f} s")


# ---- hmodquad fly --prop-test ----


def test_fly_with_the_propeller_test_does_not_take_off_on_a_dead_rotor(tmp_path: Path) -> None:
    s = run_session("helix4", 1, 6.0, env=None, bridge_args=("--fail-rotor", "1:2@0"),
                    fly_args=("--prop-test", "--prop-test-ratio", "30000", "--cache", str(tmp_path / "cache")))  # fmt: skip
    assert s.fly_returncode == 1, s.fly_stderr[-2000:]
    assert "hmodquad: propeller test failed: module 1 (m1) M2: not flown" in s.fly_stderr, s.fly_stderr
    assert "configuring" not in s.fly_stderr and "Traceback" not in s.fly_stderr, s.fly_stderr
    assert s.flight["outcome"] == "not flown: propeller test failed: module 1 (m1) M2", s.flight
    assert s.bridge_returncode == 0, s.bridge_stderr[-2000:]


def test_fly_with_the_propeller_test_passed_flies_and_lands(tmp_path: Path) -> None:
    """The test has the module's loop for 12 s (its runtime not stepped, as on a board): it then flies as ever."""
    s = run_session("helix4", 1, 6.0, env=None,
                    fly_args=("--prop-test", "--prop-test-ratio", "30000", "--cache", str(tmp_path / "cache")))  # fmt: skip
    assert s.fly_returncode == 0, s.fly_stderr[-2000:]
    assert s.flight["outcome"] == "landed", s.flight
    (module,) = s.flight["prop_test"]
    assert module["failed"] == [] and module["ratio"] == 30000, module
    assert s.flight["pos_rmse_m"] < 0.05, s.flight
    line = next(ln for ln in s.fly_stderr.splitlines() if ln.startswith("  module 1 (m1):"))
    assert line.endswith("pass") and "ratio 30000" in line, line


# ---- breaking it ----


def _transport(b: Bridge, tmp_path: Path):  # type: ignore[no-untyped-def]
    from hmodquad.cflib_transport import CflibTransport

    return CflibTransport(b.uris, cache_dir=tmp_path / "cache", broadcast=False)


def test_a_start_while_a_test_runs_restarts_it_as_the_firmware_does(tmp_path: Path) -> None:
    """health.c's restart: motorPass back to 0, the motors stopped, the motor under test and the sample index
    kept (one noise-floor sample lands past the 100-sample buffer: on a board in other RAM, here dropped and
    counted), then that motor's period over again from its start; one test finishes, not two. And the host
    does not start one over a running test, once a test has finished since power-on (the first one, still
    running, reads as none: docs/flying.md), so a first test is run before, as fast as the world computes."""

    def first_test(b: Bridge) -> None:
        h = b.world._w.health[0]
        h.prop_test_pwm_ratio, h.start_prop_test = 30000, 1
        _run(b, 12.2)
        assert h.motor_pass == 0x80 and h.test_count == 1
        h.prop_test_pwm_ratio = 0

    with serving(preset_structure("helix4"), prepare=first_test) as b:
        h = b.world._w.health[0]
        t = _transport(b, tmp_path)
        try:
            t.set_param(0, "health.propTestPWMRatio", 30000)
            t.write_param(0, "health.startPropTest", 1)
            wait_for(lambda: h.motor == 0 and h.tick > 100, 2.0, "M1 spinning")
            code, out = prop_test("helix4", b, tmp_path, "--ratio", "30000")  # the host's own check
            assert code == 2 and "a propeller test is running on it" in out["stderr"], out
            wait_for(lambda: h.motor == 1 and h.tick > 1700, 8.0, "M2 spinning, past its samples")  # t ~ 4.9 s
            t.write_param(0, "health.startPropTest", 1)  # the restart
            restarted = time.monotonic()
            wait_for(lambda: h.overrun == 1, 2.0, "the restart's noise sample past the buffer")
            assert t.read_log(0, ["health.motorPass"])["health.motorPass"] == 0
            assert h.motor == 1 and h.tick < 100 and h.state == 2, (h.motor, h.tick, h.state)  # M2 from its start
            wait_for(lambda: h.motor_pass & 0x80, 15.0, "the restarted test's end")
            took = time.monotonic() - restarted
            got = t.read_log(0, ["health.motorTestCount", "health.motorPass"])
            values = t.read_log(0, [f"health.motorVar{a}M{m}" for m in (1, 2) for a in "XY"])
            t.set_param(0, "health.propTestPWMRatio", 0)
        finally:
            t.close()
    assert 8.5 < took < 10.5, took  # M2..M4 again: 3 x 3 s, and the one noise sample
    assert got == {"health.motorTestCount": 2, "health.motorPass": 0x80}, got
    m1 = values["health.motorVarXM1"] + values["health.motorVarYM1"]  # from before the restart, kept
    m2 = values["health.motorVarXM2"] + values["health.motorVarYM2"]
    assert SPIN_XY[0] < m1 < SPIN_XY[1] and SPIN_XY[0] < m2 < SPIN_XY[1], values


def test_a_ratio_written_while_a_test_runs_spins_the_motors_not_yet_started(tmp_path: Path) -> None:
    """propTestPWMRatio is read as each motor starts: M1 keeps 30000, M2..M4 spin at 15000 (the ideal board's
    thrust is linear in the ratio, the vibration's peak in the thrust: X + Y a quarter of M1's)."""
    with serving(preset_structure("helix4")) as b:
        h = b.world._w.health[0]
        t = _transport(b, tmp_path)
        try:
            t.set_param(0, "health.propTestPWMRatio", 30000)
            t.write_param(0, "health.startPropTest", 1)
            wait_for(lambda: h.motor == 0 and 200 < h.tick < 1000, 4.0, "M1 spinning")
            assert t.set_param(0, "health.propTestPWMRatio", 15000) == 15000
            m1_now = t.read_log(0, ["motor.m1", "motor.m2"])
            wait_for(lambda: h.motor == 1 and 200 < h.tick < 1500, 5.0, "M2 spinning")
            m2_now = t.read_log(0, ["motor.m1", "motor.m2"])
            wait_for(lambda: h.motor_pass & 0x80, 12.0, "the test's end")
            v = t.read_log(0, [f"health.motorVar{a}M{m}" for m in (1, 2, 3, 4) for a in "XY"][:4])
            v |= t.read_log(0, [f"health.motorVar{a}M{m}" for m in (1, 2, 3, 4) for a in "XY"][4:])
            t.set_param(0, "health.propTestPWMRatio", 0)
        finally:
            t.close()
    assert m1_now == {"motor.m1": 30000, "motor.m2": 0} and m2_now == {"motor.m1": 0, "motor.m2": 15000}, (m1_now, m2_now)
    spun = {m: v[f"health.motorVarXM{m}"] + v[f"health.motorVarYM{m}"] for m in (1, 2, 3, 4)}
    assert SPIN_XY[0] < spun[1] < SPIN_XY[1], spun
    assert all(0.2 < spun[m] / spun[1] < 0.3 for m in (2, 3, 4)), spun


def test_the_host_stopped_part_way_leaves_the_bridge_serving(tmp_path: Path) -> None:
    """Ctrl-C during M1: exit 130, the ratio put back at once, so M2..M4 spin at the board's 0 (a Bolt: not at
    all) while the module's test runs on; a --timeout shorter than the test: exit 2; the bridge serves on and
    the next full test passes."""
    with serving(preset_structure("helix4")) as b:
        h = b.world._w.health[0]
        cmd = [*CLI, "prop-test", "helix4", "--uris", uris(b), "--ratio", "30000", "--cache", str(tmp_path / "cache")]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None
        seen = []
        for line in proc.stderr:
            seen.append(line)
            if "each motor alone" in line:
                break
        wait_for(lambda: h.motor == 0 and h.tick > 500, 5.0, "M1 spinning")
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=30)
        err = "".join(seen) + err
        assert proc.returncode == 130, err
        assert "its propeller test may run on to its end" in err and "Traceback" not in err, err
        assert h.prop_test_pwm_ratio == 0 and h.state != 0  # put back; the module's test runs on
        wait_for(lambda: h.motor_pass & 0x80, 13.0, "the interrupted test's end")
        stopped = [float(h.var_x[m] + h.var_y[m]) for m in range(4)]
        code, timed_out = prop_test("helix4", b, tmp_path, "--ratio", "30000", "--timeout", "3")
        assert code == 2 and "did not finish within 3 s" in timed_out["stderr"], timed_out
        assert h.prop_test_pwm_ratio == 0 and h.state != 0
        wait_for(lambda: h.motor_pass & 0x80, 13.0, "the timed-out test's end")
        code, out = prop_test("helix4", b, tmp_path, "--ratio", "30000")
    assert SPIN_XY[0] < stopped[0] < SPIN_XY[1] and max(stopped[1:]) < NOISE_XY, stopped  # M1 spun, then nothing
    assert code == 0 and out["modules"][0]["failed"] == [], out


def test_an_armed_module_runs_the_test_as_the_firmware_does(tmp_path: Path) -> None:
    """health.c and stabilizer.c (2a18fc29) do not look at the arming: the test comes before the supervisor at
    every stabilizer step and takes it over whatever the state. So here: armed, the test runs, the motor under
    test alone spins (no idle on the others: power distribution does not run), and the platform is still
    armed after it."""
    with serving(resolve_structure(RECT5_BOLT)[0]) as b:
        t = _transport(b, tmp_path)
        try:
            t.platform_arm(True)
            wait_for(lambda: all(e.platform_armed for e in b.endpoints), 3.0, "the platforms armed")
            w = b.world._w
            ratios = lambda: tuple(int(r) for r in w.act[0].ratio)  # noqa: E731 - what the ESCs get
            wait_for(lambda: ratios() == (7000,) * 4, 3.0, "module 1 at the Bolt's idle")
            h = w.health[0]
            t.set_param(0, "health.propTestPWMRatio", 20000)
            t.write_param(0, "health.startPropTest", 1)
            wait_for(lambda: h.motor == 2 and 500 < h.tick < 1500, 10.0, "M3 spinning")
            during, logged = ratios(), t.read_log(0, [f"motor.m{j}" for j in range(1, 5)])
            wait_for(lambda: h.motor_pass & 0x80, 10.0, "the test's end")
            time.sleep(0.1)
            after = ratios()
            armed = b.endpoints[0].platform_armed
            spun = [float(h.var_x[m] + h.var_y[m]) for m in range(4)]
            t.set_param(0, "health.propTestPWMRatio", 0)
            t.platform_arm(False)
        finally:
            t.close()
    assert during == (0, 0, 20000, 0) and list(logged.values()) == [0, 0, 20000, 0], (during, logged)
    assert armed and after == (7000,) * 4, (armed, after)
    assert min(spun) > 10 * NOISE_XY, spun


# ---- the emulation itself, stepped as fast as it computes ----


def test_the_health_group_has_the_firmwares_names_and_types() -> None:
    """param.h / log.h type bytes: startPropTest uint8, the thresholds float, the ratio uint16, all core (the
    firmware's persistent flag not served); the logs float, motorPass uint8, motorTestCount uint16."""
    b = Bridge(preset_structure("helix4"), port=free_port_base(2))
    try:
        e: CrazyflieEndpoint = b.endpoints[0]
        params = {f"{g}.{n}": t for t, g, n in e._param_toc if g == "health"}
        logs = {f"{g}.{n}": t for t, g, n in e._log_toc if g == "health"}
        assert params == {"health.startPropTest": 0x28, "health.propTestThreshold": 0x26,
                          "health.propTestThresholdL": 0x26, "health.propTestPWMRatio": 0x29}  # fmt: skip
        assert logs == {**{f"health.motorVar{a}M{m}": 7 for m in range(1, 5) for a in "XY"},
                        "health.motorPass": 1, "health.motorTestCount": 2}  # fmt: skip
        assert all(len(v.full_name) <= NAME_LIMIT for v in (*HEALTH_PARAMS, *HEALTH_LOGS))
        ident = [n for _, g, n in e._param_toc].index("propTestPWMRatio")
        written = struct.pack("<HH", ident, 30000)
        assert e.handle(packet(PARAM, 2, written), 0.0) == [packet(PARAM, 2, written)]  # echoed, stored
        assert b.world._w.health[0].prop_test_pwm_ratio == 30000
        assert e.handle(packet(LOGGING, 0, bytes([3])), 0.0)  # the log TOC answers with the group in it
    finally:
        b.close()


def _run(b: Bridge, seconds: float) -> None:
    w = b.world._w
    b._advance(int(w.now_us) + int(seconds * 1e6))


def test_an_upper_threshold_sets_the_pass_bits_and_each_failure_beeps() -> None:
    """With propTestThreshold > 0 the firmware judges: a bit per passing motor; each failed motor beeps three
    times (3 x 150 ms, the loop blocked) before the finished bit: a dead M3 gives 0x8b 0.45 s late."""
    b = Bridge(preset_structure("helix4"), port=free_port_base(2), fail_rotors=[(0, 2, 0.0)])
    try:
        h = b.world._w.health[0]
        h.prop_test_pwm_ratio, h.threshold, h.start_prop_test = 30000, 50.0, 1
        _run(b, 12.1)
        assert h.motor_pass & 0x80 == 0 and h.state == 4 and h.motor_pass == 0x0B, hex(h.motor_pass)  # beeping
        _run(b, 0.45)
        assert h.motor_pass == 0x8B and h.test_count == 1 and h.state == 0
    finally:
        b.close()


def test_a_ratio_of_0_on_a_bolt_spins_nothing_and_the_runtime_waits_out_the_test() -> None:
    """The firmware's own default on a brushless board: the test runs its 12.1 s and every motor reads the
    noise floor. Meanwhile the module's runtime is not stepped (its loop is the test's), then steps again."""
    b = Bridge(preset_structure("helix4"), port=free_port_base(2))
    try:
        w, h = b.world._w, b.world._w.health[0]
        w.time_modules = 1  # counts the runtime's steps
        _run(b, 1.0)
        before = int(w.module_steps)
        h.start_prop_test = 1
        _run(b, 12.0)
        during = int(w.module_steps) - before
        _run(b, 1.0)
        after = int(w.module_steps) - before - during
        assert h.motor_pass == 0x80 and h.test_count == 1 and w.testing[0] == 0
        assert all(h.var_x[m] + h.var_y[m] < NOISE_XY for m in range(4)), [h.var_x[m] + h.var_y[m] for m in range(4)]
        assert during == 0 and 440 <= after <= 460, (during, after)  # the test ends at 12.1 s: 0.9 s at 500 Hz
    finally:
        b.close()


@pytest.mark.parametrize("structure, ratio, spinning", [
    ("helix4", 30000, (21.2, 21.7)),  # the model: 100 x a^2 / 2 x (1 + cos^2 10 deg), a = 10 x 30000 / 65535 / 9.81 g
    ("rect5", 30000, (18.8, 19.3)),
    (RECT5_BOLT, 30000, (6.5, 6.9)),  # the Bolt's quadratic curve: less thrust at 30000
    (PAIR_CF2, 0, (60.0, 72.0)),  # full power for 49 ms, sampled from the start of the period
])  # fmt: skip
def test_the_figures_come_from_the_vibration_model_and_the_noise(structure: str, ratio: int, spinning: tuple) -> None:
    """Over seeds 0-19, module 1's M3 dead from the start: the spinning motors' X + Y is the vibration model's,
    the dead one's the accelerometer noise's, 2 x 99 x (0.05 / 9.81)^2 = 0.0051 expected (docs/flying.md's
    table is this test's output, -s)."""
    spin, dead = [], []
    for seed in range(20):
        spec, _ = resolve_structure(structure)
        b = Bridge(spec, port=free_port_base(2 * len(spec.modules)), seed=seed, fail_rotors=[(0, 2, 0.0)])
        try:
            h = b.world._w.health[0]
            h.prop_test_pwm_ratio, h.start_prop_test = ratio, 1
            _run(b, 13.0)
            assert h.motor_pass == 0x80
            v = [float(h.var_x[m] + h.var_y[m]) for m in range(4)]
            spin += [v[0], v[1], v[3]]
            dead.append(v[2])
        finally:
            b.close()
    print(f"{Path(structure).stem} ratio {ratio}, seeds 0-19: spinning X+Y {min(spin):.4g}-{max(spin):.4g} (mean "
          f"{sum(spin) / len(spin):.4g}), dead {min(dead):.2g}-{max(dead):.2g} (mean {sum(dead) / len(dead):.2g})")
    assert spinning[0] < min(spin) and max(spin) < spinning[1], spin
    assert 0.003 < min(dead) and max(dead) < 0.0075 and abs(sum(dead) / len(dead) - 0.0051) < 0.0005, dead

"""hmodquad.prop_test: the procedure and the judging, against a stand-in for each module's firmware.

The stand-in keeps health.c's interface (firmware 2a18fc29): startPropTest starts the test, which takes
4 x (on + off) + 0.1 s, resets motorPass, leaves bit 7 and steps motorTestCount when done; a pass bit is set
only where an upper threshold is. The real firmware runs the same procedure in tests/test_sitl.py (a motor
dead on the floor found through stock cflib; skipped without CRAZYFLIE_BASE). Here: what the real firmware
in the loop cannot easily show (thresholds, a disagreement, a test that never ends, restoring the ratio on
every path, one module at a time). The Python bridge's emulation of it (sim/csrc/hmq_health.h) is
tested through stock cflib in tests/test_bridge_prop_test.py."""

from __future__ import annotations

import subprocess
import time
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

import pytest

from hmodquad.prop_test import FINISHED_BIT, PropTestError, format_results, judge, run_prop_test

SPIN_XY = 21.4  # X + Y of a motor spun at ratio 30000 in the firmware in the loop (tests/test_sitl.py)
DEAD_XY = 0.0045  # of a dead one there


@dataclass
class Board:
    """One module's firmware, as far as the test goes."""

    var_xy: Sequence[float] = (SPIN_XY,) * 4
    low: float = 0.01
    high: float = 0.0
    ratio: int = 0
    test_s: float = 12.1  # a brushless board's: 4 x (2 + 1) s + the noise floor's 0.1 s
    brushed: bool = False
    hangs: bool = False  # the test never finishes (a firmware without the stabilizer running it)
    missing: str = ""
    count: int = 0
    motor_pass: int = 0
    started_at: float | None = None
    ratio_during: list[int] = field(default_factory=list)
    ratio_writes: list[int] = field(default_factory=list)  # every write of health.propTestPWMRatio


class Firmware:
    """Every module's board, on one clock (the test's sleep advances it)."""

    def __init__(self, boards: list[Board]) -> None:
        self.boards = boards
        self.now = 0.0
        self.running_together: list[tuple[int, int]] = []
        self.ended: list[int] = []  # end_log_reads(module) calls

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s

    def _update(self, i: int) -> None:
        b = self.boards[i]
        if b.started_at is not None and not b.hangs and self.now - b.started_at >= b.test_s:
            b.started_at = None
            spun = b.ratio > 0 or b.brushed  # a brushless board's ratio 0 spins nothing
            bits = sum(1 << m for m, v in enumerate(b.var_xy) if b.high > 0 and b.low <= (v if spun else DEAD_XY) <= b.high)
            b.motor_pass = bits | FINISHED_BIT
            b.count = (b.count + 1) & 0xFFFF

    def has_param(self, i: int, name: str) -> bool:
        return name != self.boards[i].missing

    def has_log(self, i: int, name: str) -> bool:
        return name != self.boards[i].missing

    def get_param(self, i: int, name: str) -> float:
        b = self.boards[i]
        return {"health.propTestThresholdL": b.low, "health.propTestThreshold": b.high, "health.propTestPWMRatio": b.ratio}[name]

    def set_param(self, i: int, name: str, value: float) -> float:
        assert name == "health.propTestPWMRatio"
        self.boards[i].ratio = int(value)
        self.boards[i].ratio_writes.append(int(value))
        return value

    def write_param(self, i: int, name: str, value: float) -> None:
        assert name == "health.startPropTest" and value == 1
        b = self.boards[i]
        others = [j for j, o in enumerate(self.boards) if j != i and o.started_at is not None]
        self.running_together += [(i, j) for j in others]
        b.started_at, b.motor_pass = self.now, 0
        b.ratio_during.append(b.ratio)

    def end_log_reads(self, i: int) -> None:
        self.ended.append(i)

    def read_log(self, i: int, names: Sequence[str]) -> dict[str, float]:
        self._update(i)
        b = self.boards[i]
        spun = b.ratio_during[-1] > 0 or b.brushed if b.ratio_during else True
        values: dict[str, float] = {"health.motorTestCount": b.count, "health.motorPass": b.motor_pass}
        for m in range(4):
            v = b.var_xy[m] if spun else DEAD_XY
            values[f"health.motorVarXM{m + 1}"], values[f"health.motorVarYM{m + 1}"] = v / 2, v / 2
        return {n: values[n] for n in names}


def run(fw: Firmware, ratio: int | None = 30000, **kw) -> list:
    names = [f"m{i + 1}" for i in range(len(fw.boards))]
    return run_prop_test(fw, names, [b.brushed for b in fw.boards], ratio=ratio, clock=fw.clock, sleep=fw.sleep, **kw)


def test_every_motor_spinning_passes_and_a_dead_one_fails_by_the_low_threshold() -> None:
    fw = Firmware([Board(), Board(var_xy=(SPIN_XY, DEAD_XY, SPIN_XY, SPIN_XY)), Board()])
    results = run(fw)
    assert [r.failed for r in results] == [[], [2], []]
    assert all(r.motor_pass == FINISHED_BIT and r.ratio == 30000 for r in results)  # no pass bits: no high threshold
    assert fw.running_together == []  # one module at a time: docked, each shakes the others' boards
    assert [b.ratio for b in fw.boards] == [0, 0, 0] and all(b.ratio_during == [30000] for b in fw.boards)  # put back
    assert fw.ended == [0, 1, 2]  # each module's log blocks deleted after its test: nothing streams in flight
    line = format_results(results)[1]
    assert "M2   0.0045 FAIL" in line and line.endswith("FAILED: M2"), line


def test_with_an_upper_threshold_the_firmwares_bits_are_the_verdict() -> None:
    fw = Firmware([Board(var_xy=(SPIN_XY, 60.0, SPIN_XY, DEAD_XY), high=50.0)])
    (r,) = run(fw)
    assert r.failed == [2, 4] and r.motor_pass == FINISHED_BIT | 0b0101 and r.disagreement == ""


def test_a_firmware_whose_bits_disagree_with_its_rule_is_reported() -> None:
    fw = Firmware([Board(high=50.0)])
    fw.boards[0].var_xy = (SPIN_XY,) * 4
    original = fw._update

    def wrong_bit(i: int) -> None:  # a firmware that judged M1 on something else
        original(i)
        fw.boards[i].motor_pass &= ~1

    fw._update = wrong_bit  # type: ignore[method-assign]
    (r,) = run(fw)
    assert r.failed == [1] and r.disagreement == "M1: the firmware says fail", r


@pytest.mark.parametrize("value, low, high, passed", [
    (0.0099, 0.01, 0.0, False), (0.01, 0.01, 0.0, True), (1e6, 0.01, 0.0, True),
    (50.0, 0.01, 50.0, True), (50.1, 0.01, 50.0, False), (float("nan"), 0.01, 0.0, False),
])  # fmt: skip
def test_judge_is_the_firmwares_rule(value: float, low: float, high: float, passed: bool) -> None:
    assert judge(value, low, high) is passed


def test_a_brushless_board_left_at_ratio_0_is_refused_and_a_brushed_one_is_not() -> None:
    with pytest.raises(PropTestError, match=r"module 1 \(m1\): health.propTestPWMRatio is 0"):
        run(Firmware([Board()]), ratio=None)
    (r,) = run(Firmware([Board(brushed=True, test_s=4.1)]), ratio=None)
    assert r.failed == [] and r.ratio == 0  # the firmware's full power for 50 ms on a brushed board


def test_a_test_that_never_finishes_names_the_module_and_the_ratio_is_put_back() -> None:
    fw = Firmware([Board(), Board(hangs=True)])
    with pytest.raises(PropTestError, match=r"module 2 \(m2\): the propeller test did not finish within 30 s"):
        run(fw)
    assert [b.ratio for b in fw.boards] == [0, 0]


@pytest.mark.parametrize("missing", ["health.startPropTest", "health.motorVarYM4", "health.propTestPWMRatio"])
def test_a_firmware_without_the_test_is_one_line(missing: str) -> None:
    with pytest.raises(PropTestError, match=rf"module 1 \(m1\) has no {missing}"):
        run(Firmware([Board(missing=missing)]))


@pytest.mark.parametrize("high", [0.0, 50.0])
def test_a_low_threshold_of_0_is_refused_it_would_pass_a_dead_motor(high: float) -> None:
    """Review: low 0 with high 50 passed a dead motor (X + Y 0.0045) without a word."""
    with pytest.raises(PropTestError, match=r"health.propTestThresholdL = 0: a motor that does not spin would pass"):
        run(Firmware([Board(low=0.0, high=high, var_xy=(SPIN_XY, DEAD_XY, SPIN_XY, SPIN_XY))]))


@pytest.mark.parametrize("count, bits", [(3, 0x00), (0, 0x05), (7, 0x01)])
def test_a_test_running_already_is_not_started_over(count: int, bits: int) -> None:
    """Review: health.c's restart resets its state, not its sample index (tick), which then runs past its
    100-sample buffers; motorPass without its finished bit after a finished test (or with pass bits being set)
    is a test running."""
    fw = Firmware([Board(count=count, motor_pass=bits)])
    with pytest.raises(PropTestError, match=r"module 1 \(m1\): a propeller test is running on it"):
        run(fw)
    assert fw.boards[0].ratio_during == [] and fw.boards[0].ratio == 0 and fw.ended == [0]
    # review: the running test reads health.propTestPWMRatio as each motor starts (health.c, tick 1): a ratio
    # written before the check would spin that test's next motor at it for its whole on-period
    assert fw.boards[0].ratio_writes == []


def test_thresholds_that_judge_nothing_and_a_bad_ratio_are_refused() -> None:
    with pytest.raises(PropTestError, match="would pass"):
        run(Firmware([Board(low=0.0, high=0.0)]))
    for bad in (0, 65536, -1):
        with pytest.raises(PropTestError, match="1..65535"):
            run(Firmware([Board()]), ratio=bad)


def test_a_test_counter_that_wraps_still_counts_as_a_new_test() -> None:
    fw = Firmware([Board(count=0xFFFF, motor_pass=FINISHED_BIT)])  # a finished test before: bit 7 already set
    (r,) = run(fw)
    assert fw.boards[0].count == 0 and r.failed == [] and fw.now >= 12.1  # it waited for this test, not the last


@pytest.mark.parametrize("extra, message", [
    (["--prop-test-ratio", "20000"], "--prop-test-ratio is given without --prop-test"),
    (["--prop-test", "--prop-test-ratio", "70000"], "--prop-test-ratio must be within 1..65535, got 70000"),
    (["--prop-test", "--prop-test-timeout", "0"], "--prop-test-timeout must be within (0, 600] s, got 0"),
    (["--prop-test-timeout", "60"], "--prop-test-timeout is given without --prop-test"),
    (["--prop-test-timeout", "30"], "--prop-test-timeout is given without --prop-test"),  # the default, given
    (["--prop-test", "--prop-test-timeout", "nan"], "--prop-test-timeout must be within (0, 600] s, got nan"),
])  # fmt: skip
def test_fly_refuses_bad_prop_test_options(extra: list[str], message: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "hmodquad.cli", "fly", "helix4", "--uris", "udp://127.0.0.1:9",
                           "--mocap", "mavlink:udpin:127.0.0.1:9", *extra], capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2 and proc.stderr == f"hmodquad: error: {message}\n", proc.stderr


def test_a_ratio_written_whose_read_back_is_lost_is_put_back() -> None:
    """set_param writes, then its read-back gets no answer (ParamError): the board holds --ratio all the same."""
    from hmodquad.cflib_transport import ParamError

    fw = Firmware([Board()])
    original = fw.set_param
    calls: list[float] = []

    def lost_read_back(i: int, name: str, value: float) -> float:
        calls.append(value)
        original(i, name, value)
        if len(calls) == 1:
            raise ParamError(f"m{i + 1}: no answer to the read-back of {name}")
        return value

    fw.set_param = lost_read_back  # type: ignore[method-assign]
    with pytest.raises(ParamError, match="read-back"):
        run(fw)
    assert fw.boards[0].ratio == 0 and calls == [30000, 0], calls


@pytest.mark.parametrize("stop", [KeyboardInterrupt, ConnectionError])
def test_the_ratio_is_put_back_when_the_test_is_stopped_midway(stop: type[BaseException]) -> None:
    fw = Firmware([Board()])
    original = fw.read_log

    def stopped(i: int, names: Sequence[str]) -> dict[str, float]:
        if fw.now > 3.0:
            raise stop()
        return original(i, names)

    fw.read_log = stopped  # type: ignore[method-assign]
    with pytest.raises(stop):
        run(fw)
    assert fw.boards[0].ratio == 0


def test_a_restore_that_fails_does_not_hide_why_the_test_stopped() -> None:
    from hmodquad.cflib_transport import ParamError

    fw = Firmware([Board(hangs=True)])
    original = fw.set_param

    def restore_fails(i: int, name: str, value: float) -> float:
        if value == 0:
            raise ParamError(f"m{i + 1}: no answer to the write of {name}")
        return original(i, name, value)

    fw.set_param = restore_fails  # type: ignore[method-assign]
    said: list[str] = []
    with pytest.raises(PropTestError, match="did not finish within 30 s"):
        run(fw, say=said.append)
    assert any("could not be put back to 0" in s for s in said), said


def test_the_transports_log_reads_make_one_block_each_and_delete_them(tmp_path) -> None:
    """CflibTransport.read_log through stock cflib against the bridge's endpoint (its log service is the
    firmware's protocol): one block per set of names however many reads (one per read ran cflib's ids round
    at 255 onto the battery's block), each read a sample that arrived after it was asked for, and
    end_log_reads leaves the module with no block of them streaming."""
    import threading

    from hmodquad.cflib_transport import CflibTransport
    from hmodquad.presets import preset_structure
    from hmodquad.sim.bridge import Bridge
    from hmodquad.sim.bridge_session import free_port_base

    b = Bridge(preset_structure("helix4"), port=free_port_base(2))
    stop = threading.Event()
    thread = threading.Thread(target=b.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        transport = CflibTransport(b.uris, cache_dir=tmp_path / "cache")
        try:
            endpoint = b.endpoints[0]
            deadline = time.monotonic() + 5.0
            while not endpoint._blocks and time.monotonic() < deadline:  # the transport's battery watch (pm.vbat, 1 Hz)
                time.sleep(0.02)
            blocks_before = set(endpoint._blocks)
            assert len(blocks_before) == 1, endpoint._blocks
            for _ in range(260):  # more than cflib's 255 block ids
                got = transport.read_log(0, ["hmq.mode", "pm.vbat"])
                assert set(got) == {"hmq.mode", "pm.vbat"} and got["pm.vbat"] > 3.0, got
            assert len(transport._log_reads) == 1 and len(set(endpoint._blocks) - blocks_before) == 1
            transport.end_log_reads(0)
            deadline = time.monotonic() + 2.0
            while set(endpoint._blocks) != blocks_before and time.monotonic() < deadline:
                time.sleep(0.02)
            assert set(endpoint._blocks) == blocks_before and transport._log_reads == {}
            assert transport.read_log(0, ["hmq.mode"])["hmq.mode"] >= 0  # a new block after the end: reads go on
            transport.end_log_reads(0)
        finally:
            transport.close()
    finally:
        stop.set()
        thread.join(5)
        b.close()

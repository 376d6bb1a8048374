"""fly's gains on the boards (host/board_gains.py): read, checked alike, written in an order the app takes,
against the compiled runtime's own refusals (the bridge's parameter plumbing, sim/module_vars.py)."""

from __future__ import annotations

import math
import os
import signal
import struct
import time
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hmodquad.cflib_transport import ParamError
from hmodquad.board_gains import PARAMS, BoardGainsError, not_default, set_board_gains, write_plan
from hmodquad.control import Gains
from hmodquad.runtime import ModuleRuntime
from hmodquad.sim.module_vars import PARAMS as BRIDGE_PARAMS
from hmodquad.sim.overrides import OverrideError, apply_gains


class Boards:
    """Compiled runtimes behind the bridge's hmqGain parameters: a write the core refuses keeps the old value."""

    def __init__(self, n: int) -> None:
        self.rt = [ModuleRuntime() for _ in range(n)]
        self.vars = {p.full_name: p for p in BRIDGE_PARAMS}
        self.writes: list[tuple[int, str, float]] = []

    def has_param(self, module: int, name: str) -> bool:
        return name in self.vars

    def get_param(self, module: int, name: str) -> float:
        return float(struct.unpack("<f", struct.pack("<f", self.vars[name].read(self.rt[module])))[0])

    def set_param(self, module: int, name: str, value: float) -> float:
        self.writes.append((module, name, value))
        write = self.vars[name].write
        assert write is not None
        try:
            write(self.rt[module], value)
        except Exception:  # noqa: BLE001 - refused by the core: the old value stays, as the app's callback does
            pass
        kept = self.get_param(module, name)
        if kept != struct.unpack("<f", struct.pack("<f", value))[0]:
            raise ParamError(f"module {module + 1} kept {name} = {kept:g}, not {value:g}")  # as CflibTransport's
        return kept


def test_every_gain_is_a_parameter_of_the_app() -> None:
    assert {name for name, _, _ in PARAMS} == {p.full_name for p in BRIDGE_PARAMS if p.group == "hmqGain"}


def test_overrides_are_written_to_every_module_and_read_back() -> None:
    b = Boards(3)
    g = set_board_gains(b, 3, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains)
    assert g.kiR == (400.0, 400.0, 100.0)
    assert all(rt.gains() == g for rt in b.rt)
    assert not_default(g) == {"kiR_x": 400.0, "kiR_y": 400.0, "kiR_z": 100.0}
    assert len(b.writes) == 3 * 3  # only what changes
    b.writes.clear()
    assert set_board_gains(b, 3, {}, apply_gains) == g and b.writes == []  # nothing asked: read, nothing written


def test_modules_flying_different_gains_are_refused_naming_the_module_and_the_parameter() -> None:
    b = Boards(2)
    b.rt[1].set_gains(replace(Gains.default(), kiR=(0.0, 50.0, 0.0)))  # set on one module alone (cfclient)
    with pytest.raises(BoardGainsError, match=r"module 2 flies hmqGain.kiR_y = 50, module 1 0"):
        set_board_gains(b, 2, {}, apply_gains)
    assert b.writes == []
    g = set_board_gains(b, 2, {"kiR_y": 0}, apply_gains)  # said for the whole structure: alike again
    assert b.rt[0].gains() == b.rt[1].gains() == g == Gains.default()


def test_a_set_the_core_would_refuse_is_refused_whole_before_any_write() -> None:
    b = Boards(2)
    with pytest.raises(OverrideError, match="kiR_z = 400 must be below"):
        set_board_gains(b, 2, {"kiR_x": 300, "kiR_z": 400}, apply_gains)
    assert b.writes == [] and all(rt.gains() == Gains.default() for rt in b.rt)


def test_a_board_without_the_parameters_is_named() -> None:
    b = Boards(1)
    b.vars.pop("hmqGain.kiR_x")
    with pytest.raises(BoardGainsError, match="module 1 has no parameter hmqGain.kiR_x"):
        set_board_gains(b, 1, {}, apply_gains)


# every integral below its bound: kp kv > ki and kR kw > kiR on each axis (the gains' generator keeps it so)
pd = st.floats(0.5, 50.0)
axis_gains = st.tuples(pd, pd, pd, pd, st.floats(0.0, 0.95), st.floats(0.0, 0.95))


@st.composite
def valid_gains(draw: st.DrawFn) -> Gains:
    axes = [draw(axis_gains) for _ in range(3)]
    kp, kv, kR, kw = ([a[k] for a in axes] for k in range(4))
    ki = [min(draw(st.sampled_from([0.0, a[4]])) * a[0] * a[1], 100.0) for a in axes]  # ki's range [0, 100]
    kiR = [min(draw(st.sampled_from([0.0, a[5]])) * a[2] * a[3], 2000.0) for a in axes]  # kiR's [0, 2000]
    tilt = math.radians(draw(st.floats(5.0, 80.0)))
    return Gains(tuple(kp), tuple(kv), tuple(kR), tuple(kw), tuple(ki), tilt, tuple(kiR))  # type: ignore[arg-type]


@settings(max_examples=200)
@given(valid_gains(), valid_gains())
def test_the_write_order_keeps_every_intermediate_set_within_the_apps_rules(a: Gains, b: Gains) -> None:
    """From any valid set to any other, one parameter at a time, the core refuses none of the writes."""
    boards = Boards(1)
    boards.rt[0].set_gains(a)
    start = Gains.from_c(a.to_c())  # as the core holds it (float32)
    for name, value in write_plan(start, b):
        boards.set_param(0, name, value)  # raises where the core kept the old value
    assert boards.rt[0].gains() == Gains.from_c(b.to_c())


class BusyBoards(Boards):
    """Boards some of which are armed (the core refuses every gain write: HMQ_ERR_BUSY) or whose link is lost."""

    def __init__(self, n: int, busy: tuple[int, ...] = (), silent_after: int | None = None) -> None:
        super().__init__(n)
        self.busy, self.silent_after = busy, silent_after

    def get_param(self, module: int, name: str) -> float:
        if self.silent_after is not None and len(self.writes) > self.silent_after:
            raise ParamError(f"m{module + 1}: no answer to the read of {name}")
        return super().get_param(module, name)

    def set_param(self, module: int, name: str, value: float) -> float:
        if self.silent_after is not None and len(self.writes) >= self.silent_after:
            self.writes.append((module, name, value))
            raise ParamError(f"m{module + 1}: no answer to the write of {name}")  # a lost link
        if module in self.busy:
            self.writes.append((module, name, value))
            kept = self.get_param(module, name)
            raise ParamError(f"m{module + 1}: {name} = {value:g} was refused; the module keeps {kept:g}")
        return super().set_param(module, name, value)


def test_a_module_that_refuses_a_write_half_way_leaves_every_module_as_it_was_and_is_named() -> None:
    """Module 3 armed: modules 1 and 2 are already written when it refuses; they are put back, and the error
    says which module refused, why it likely did, and that nothing is left changed."""
    b = BusyBoards(4, busy=(2,))
    with pytest.raises(BoardGainsError) as e:
        set_board_gains(b, 4, {"kiR_x": 400, "kp": 3}, apply_gains)
    assert all(rt.gains() == Gains.default() for rt in b.rt), [rt.gains() for rt in b.rt]
    msg = str(e.value)
    assert "module 3" in msg and "hmqGain.kp_x = 3 was refused" in msg and "armed or flying" in msg, msg
    assert "modules 1, 2 put back" in msg and "\n" not in msg, msg


def test_a_link_lost_half_way_names_the_modules_left_changed() -> None:
    """The second module's link goes silent mid-plan: it and what could not be put back are named."""
    b = BusyBoards(2, silent_after=4)  # module 1's 3 writes, then module 2's first (the link goes)
    with pytest.raises(BoardGainsError) as e:
        set_board_gains(b, 2, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains)
    msg = str(e.value)
    assert "module 2" in msg and "no answer to the write of hmqGain.kiR_y" in msg, msg
    assert "armed or flying" not in msg, msg  # not the app's refusal: the link's silence
    assert "could not put back every module: module 1 now holds kiR_x=400, kiR_y=400, kiR_z=100 (m1: no answer" in msg, msg
    assert "module 2 now holds kiR_x=400, perhaps kiR_y=400 (m2: no answer" in msg and "reboot those" in msg and "\n" not in msg, msg


def test_a_lost_link_while_reading_is_a_board_gains_error() -> None:
    class Silent(Boards):
        def get_param(self, module: int, name: str) -> float:
            if module == 1:
                raise ParamError(f"m2: no answer to the read of {name}")
            return super().get_param(module, name)

    with pytest.raises(BoardGainsError, match=r"module 2: reading the gains: m2: no answer to the read of hmqGain.kp_x"):
        set_board_gains(Silent(2), 2, {}, apply_gains)


def fly_rect6(monkeypatch: pytest.MonkeyPatch, boards: Boards, *args: str) -> int:
    """hmodquad fly rect6 (4 modules) with boards behind cflib's transport (they have the hmqGain parameters
    and nothing else: no propeller test, nothing to fly with)."""
    import hmodquad.cflib_transport as cflib_transport
    from hmodquad import cli
    from hmodquad.sim.bridge_session import free_port_base

    class Transport:
        def __init__(self, uris: list[str], **_: object) -> None:
            self.warnings: list[str] = []

        def __getattr__(self, name: str) -> object:
            if name not in ("has_param", "get_param", "set_param"):
                raise AssertionError(f"fly used the transport's {name} before the gains were refused")
            return getattr(boards, name)

        def close(self) -> None:
            pass

    monkeypatch.setattr(cflib_transport, "CflibTransport", Transport)
    uris = ",".join(f"udp://127.0.0.1:{9000 + i}" for i in range(4))
    return cli.main(["fly", "rect6", "--uris", uris, "--mocap", f"mavlink:udpin:127.0.0.1:{free_port_base(1)}", *args])


def test_fly_with_a_module_armed_is_one_line_exit_2_and_leaves_the_others_as_they_were(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """hmodquad fly --gain over cflib with module 3 of 4 armed: its writes are refused after modules 1 and 2
    took theirs; one line (no traceback), exit 2, and modules 1 and 2 fly what they flew before."""
    boards = BusyBoards(4, busy=(2,))
    rc = fly_rect6(monkeypatch, boards, "--gain", "kiR_x=400", "--gain", "kp=3")
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    assert "hmodquad: error: module 3: m3: hmqGain.kp_x = 3 was refused" in err and "modules 1, 2 put back" in err, err
    assert all(rt.gains() == Gains.default() for rt in boards.rt)


def test_max_tilt_is_not_a_gain_option_and_a_boards_own_is_kept() -> None:
    """docs/flying.md: neither sim nor fly takes --gain max_tilt (no unit to guess); a board's own (rad, set
    with cfclient) is kept under --gain and reported in rad."""
    from hmodquad.sim.overrides import parse_assignments

    with pytest.raises(OverrideError, match="unknown setting 'max_tilt'"):
        parse_assignments(["max_tilt=30"], gains=True)
    b = Boards(2)
    tilt = math.radians(40.0)
    for rt in b.rt:
        rt.set_gains(replace(Gains.default(), max_tilt=tilt))
    g = set_board_gains(b, 2, {"kiR_x": 400}, apply_gains)
    assert g.max_tilt == pytest.approx(tilt) and not_default(g) == {"kiR_x": 400.0, "max_tilt": pytest.approx(tilt)}
    assert [w[1] for w in b.writes] == ["hmqGain.kiR_x"] * 2


@pytest.mark.parametrize(("text", "message"), [
    ("kp=500", "kp: must be in (0, 400] 1/s^2, got 500"),
    ("kw_z=300", "kw_z: must be in (0, 250] 1/s, got 300"),
    ("ki=101", "ki: must be in [0, 100] 1/s^3, got 101"),
    ("kiR_y=2500", "kiR_y: must be in [0, 2000] 1/s^3, got 2500"),
    ("kR=1e9", "kR: must be in (0, 4000] 1/s^2, got 1e+09"),
])  # fmt: skip
def test_a_gain_outside_the_cores_range_is_named_with_its_range_when_parsed(text: str, message: str) -> None:
    """Before anything connects (fly) or runs (sim): the core's own refusal named neither gain nor range."""
    from hmodquad.sim.overrides import GAIN_RANGES, parse_assignments

    with pytest.raises(OverrideError) as e:
        parse_assignments([text], gains=True)
    assert str(e.value) == message
    for vector, (high, _) in GAIN_RANGES.items():  # the ranges are the core's: its top is accepted, past it refused
        at = {v: h / 2 for v, (h, _) in GAIN_RANGES.items() if v not in ("ki", "kiR")} | {vector: high}
        if vector in ("ki", "kiR"):  # within the loop's bound: kp kv > ki, kR kw > kiR
            at.update(kp=400.0, kv=100.0, kR=4000.0, kw=250.0)
        apply_gains(Gains.default(), at)


def test_fly_refuses_modules_that_disagree_before_the_propeller_test_spins_a_motor(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The gains are read and checked before --prop-test (written after it passed): a refusal costs no motor run."""
    boards = Boards(4)
    boards.rt[3].set_gains(replace(Gains.default(), kiR=(0.0, 50.0, 0.0)))
    touched: list[str] = []
    has_param = boards.has_param
    boards.has_param = lambda m, n: touched.append(n) or has_param(m, n)  # type: ignore[method-assign]
    assert fly_rect6(monkeypatch, boards, "--prop-test") == 2
    err = capsys.readouterr().err
    assert "module 4 flies hmqGain.kiR_y = 50, module 1 0" in err and "propeller" not in err, err
    # the gains and, first, each board's STATUS period (fly's silence watch); nothing of the propeller test's
    assert all(n.startswith("hmqGain.") or n == "hmqLimit.status_us" for n in touched), touched
    assert touched[:4] == ["hmqLimit.status_us"] * 4 and any(n.startswith("hmqGain.") for n in touched), touched


def test_an_integral_is_written_only_where_its_loops_gains_would_reach_it() -> None:
    """kiR held at 400/400/100: a new kp leaves it alone (3 writes, not 3 + 6); a kR_x that brings roll's bound
    below 400 lowers kiR_x first, to its target when that is below the bound on the way."""
    held = replace(Gains.default(), kiR=(400.0, 400.0, 100.0))
    assert write_plan(held, replace(held, kp=(3.0, 3.0, 3.0))) == [(f"hmqGain.kp_{a}", 3.0) for a in "xyz"]
    lower = replace(held, kR=(10.0, *held.kR[1:]), kiR=(100.0, 400.0, 100.0))  # roll's bound 10 x 21 = 210
    assert write_plan(held, lower) == [("hmqGain.kiR_x", 100.0), ("hmqGain.kR_x", 10.0)]
    # kR_x down then kw_x up: roll's bound 5 x 21 = 105 on the way, below both kiR_x = 200 and its target 300
    start = replace(held, kiR=(200.0, 400.0, 100.0))
    up = replace(start, kR=(5.0, *held.kR[1:]), kw=(100.0, *held.kw[1:]), kiR=(300.0, 400.0, 100.0))
    assert write_plan(start, up) == [("hmqGain.kiR_x", 0.0), ("hmqGain.kR_x", 5.0), ("hmqGain.kw_x", 100.0), ("hmqGain.kiR_x", 300.0)]
    b = Boards(1)
    b.rt[0].set_gains(held)
    set_board_gains(b, 1, {"kR_x": 10, "kiR_x": 100}, apply_gains)
    assert b.rt[0].gains() == Gains.from_c(lower.to_c())


def test_a_gain_refused_on_one_modules_own_gains_names_that_module() -> None:
    """kiR_x = 1500 is within module 1's roll bound (2100) but not module 2's, whose kw_x was lowered to 10."""
    b = Boards(2)
    kw = Gains.default().kw
    b.rt[1].set_gains(replace(Gains.default(), kw=(10.0, *kw[1:])))
    with pytest.raises(BoardGainsError, match=r"module 2 \(its gains are not module 1's: hmqGain.kw_x = 10, module 1 .*\): "
                                              r"gains refused: kiR_x = 1500 must be below kR_x x kw_x"):  # fmt: skip
        set_board_gains(b, 2, {"kiR_x": 1500}, apply_gains)
    assert b.writes == []


class InterruptedBoards(Boards):
    """A real signal (os.kill: Python raises it as a person's Ctrl-C would be) at the given writes, counted from
    1; landed: the write reaches the module before the signal (it came as the read-back was awaited)."""

    def __init__(self, n: int, at: tuple[int, ...], sig: int = signal.SIGINT, landed: bool = True) -> None:
        super().__init__(n)
        self.at, self.sig, self.landed = at, sig, landed

    def set_param(self, module: int, name: str, value: float) -> float:
        if len(self.writes) + 1 in self.at:
            if self.landed:
                super().set_param(module, name, value)
            else:
                self.writes.append((module, name, value))
            os.kill(os.getpid(), self.sig)
            time.sleep(1.0)  # the handler runs at the next bytecode: the sleep is interrupted
            raise AssertionError("the signal was not raised")
        return super().set_param(module, name, value)


@pytest.mark.parametrize("landed", [True, False])
def test_ctrl_c_while_writing_puts_every_module_back_and_says_so(landed: bool) -> None:
    """Ctrl-C at module 2's second write (3 writes each): module 1 is written, module 2 half-written (perhaps
    its interrupted write too); both are put back, and the interrupt, still a KeyboardInterrupt, says so."""
    b = InterruptedBoards(3, at=(5,), landed=landed)
    with pytest.raises(KeyboardInterrupt) as e:
        set_board_gains(b, 3, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains)
    assert all(rt.gains() == Gains.default() for rt in b.rt), [rt.gains() for rt in b.rt]
    assert str(e.value) == "while writing the gains: modules 1, 2 put back to the gains they held: no module's gains changed"
    assert [m for m, _, _ in b.writes[5:]] == [0, 0, 0, 1, 1]  # module 3 untouched; module 2's interrupted write undone too


def test_a_second_ctrl_c_while_putting_back_stops_it_and_names_what_each_module_may_hold() -> None:
    """Ctrl-C at module 2's first write, again at the put-back's second write (module 1's kiR_y): a person
    who will not wait; the interrupt names what modules 1 and 2 may now hold (module 1's kiR_y as written: the
    put-back's interrupted write may or may not have landed)."""
    b = InterruptedBoards(2, at=(4, 6))
    with pytest.raises(KeyboardInterrupt) as e:
        set_board_gains(b, 2, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains)
    assert b.rt[0].gains().kiR == (0.0, 0.0, 100.0) and b.rt[1].gains().kiR == (400.0, 0.0, 0.0)  # kiR_y's put-back landed
    assert str(e.value) == ("while putting back the gains: module 1 may hold kiR_y=400, kiR_z=100; module 2 may hold "
                            "kiR_x=400: the modules may not fly the same gains; the next fly names any that differ "
                            "(reboot them for the defaults)")  # fmt: skip
    b.at = ()
    with pytest.raises(BoardGainsError, match="module 2 flies hmqGain.kiR_x = 400, module 1 0"):
        set_board_gains(b, 2, {}, apply_gains)  # the next fly, as the message says


def test_ctrl_c_while_putting_back_after_a_refusal_names_the_refusal() -> None:
    class Both(BusyBoards, InterruptedBoards):
        def __init__(self) -> None:
            InterruptedBoards.__init__(self, 3, at=(9,))  # write 7, module 3's first, refused; 9: module 1's second put-back
            self.busy, self.silent_after = (2,), None

    with pytest.raises(KeyboardInterrupt) as e:
        set_board_gains(Both(), 3, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains)
    msg = str(e.value)
    assert msg.startswith("while putting back the gains after module 3's write failed (m3: hmqGain.kiR_x = 400 was refused"), msg
    assert "module 1 may hold kiR_y=400, kiR_z=100; module 2 may hold kiR_x=400, kiR_y=400, kiR_z=100: " in msg, msg


@pytest.mark.parametrize("sig, rc, said", [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")])
def test_fly_stopped_while_writing_the_gains_is_one_line_and_leaves_the_modules_as_they_were(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], sig: int, rc: int, said: str
) -> None:
    """hmodquad fly --gain, Ctrl-C or a process manager's SIGTERM at module 2's first write (4 each): exit 130 /
    143, one line saying where it stopped and that modules 1 and 2 are back to what they flew."""
    boards = InterruptedBoards(4, at=(5,), sig=sig)
    assert fly_rect6(monkeypatch, boards, "--gain", "kiR_x=400", "--gain", "kp=3") == rc
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"hmodquad: interrupted ({said}) while writing the gains: modules 1, 2 put back to the gains they held: no module's gains changed", err
    assert not any("Traceback" in line for line in err), err
    assert all(rt.gains() == Gains.default() for rt in boards.rt)


def test_ctrl_c_between_two_modules_writes_puts_the_written_ones_back() -> None:
    """The signal comes as module 2's writes are announced (the status line: `say`), after module 1's last
    write was read back and before module 2's first: outside set_param's try, so module 1 kept the new gains,
    modules 2 and 3 the old ones, and the interrupt said nothing of it."""
    b = Boards(3)

    def say(text: str) -> None:
        if text.startswith("module 2: writing"):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs at the next bytecode

    with pytest.raises(KeyboardInterrupt) as e:
        set_board_gains(b, 3, {"kiR_x": 400, "kiR_y": 400, "kiR_z": 100}, apply_gains, say)
    held = [rt.gains() for rt in b.rt]
    assert held[0] == held[1] == held[2], [g.kiR for g in held]  # module 1 put back: the modules fly alike
    assert "put back" in str(e.value), str(e.value)

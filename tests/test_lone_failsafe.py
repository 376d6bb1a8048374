"""One module failing safe, landing or stopping on its own while the others fly: fly() in simulated time.

Each module decides its failsafe alone; only the host can bring the others with it. Found in the take-off
review (tests/test_takeoff_late_host.py, docs/flying.md's Known problems): module 1 alone went through its
failsafe, a landing and the stop at the floor between two of its STATUS packets, so fly saw it `synced`, a
mode it did not judge, while the other three flew on and tipped the structure to 50 deg on the floor. Now a
module sends a STATUS at once on every mode change, fly takes any module disarmed or still armed after the
start as stopped, lands every module at once (not one round trip apart) and, near the floor, cuts every
module's motors instead of landing them (a landing there stops each module as its own estimate reaches
land_z, while a module in its failsafe hold still pushes: 44 deg).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from can_flight import SimPoses

import hmodquad.protocol as P
from hmodquad.commander import Commander
from hmodquad.fly import STATUS_PARAM, FlightAborted, FlightReport, FlyOptions, check_status_periods, fly
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.cworld import CWorld
from hmodquad.sim.transport import SimTransport
from hmodquad.sim.world import Imperfections, radio_links
from hmodquad.structure import StructureSpec, build


def _tilt_deg(q: np.ndarray) -> float:
    _, qx, qy, _ = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))))


class _Hiding(SimTransport):
    """The simulator's radio, with the STATUS packets `hide` says are lost on their way to the host."""

    hide: Callable[[int, P.Status], bool] = staticmethod(lambda i, s: False)  # type: ignore[assignment]

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        out = []
        for i, packet in super().receive(timeout_s):
            msg = P.decode(packet) if packet[:1] else None
            if not (isinstance(msg, P.Status) and self.hide(i, msg)):
                out.append((i, packet))
        return out


class _Session:
    """rect6 standing on the floor (as the bridge starts it), fly()'s take-off and rectangle, in simulated
    time; `fault_s` after every module flies, module 1's board clock steps back 50 ms (a clock fault: it fails
    safe alone, HMQ_ERR_NOT_SYNCED, for good) or, with `pose_gap_s`, its radio link loses every packet for that
    long (out of range; a radio per module: it fails safe alone, HMQ_ERR_NO_MOCAP, and lands under control
    once the poses are back)."""

    def __init__(self, fault_s: float, seed: int = 1, hide: Callable[[int, P.Status], bool] | None = None,
                 pose_gap_s: float | None = None) -> None:  # fmt: skip
        spec = preset_structure("rect6")
        s = build(spec)
        imp = Imperfections()
        radios = 1 if pose_gap_s is None else len(spec.modules)  # unicast poses at 120 Hz: a radio each (docs/radio.md)
        self.world = world = CWorld(s, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), imperfections=imp, seed=seed,
                                    radios=radios)  # fmt: skip
        w = world._w
        w.held, w.has_ground, w.on_ground, w.ground_z = False, True, True, 0.0
        for c in range(len(s.max_thrust)):
            w.thrust[c] = 0.0
        self.transport = transport = _Hiding(world, radio_links(imp, len(spec.modules), seed), broadcast=pose_gap_s is None)
        if hide is not None:
            transport.hide = hide  # type: ignore[method-assign]
        self.pose_gap_s, self.loss = pose_gap_s, w.radio.link[0].loss
        poses = SimPoses(world, transport)
        poses.during = self._during
        self.commander = Commander(transport, spec, mocap=poses)
        self.poses, self.fault_s = poses, fault_s
        self.flying_us: int | None = None
        self.fault_us: int | None = None
        self.max_tilt_deg = 0.0
        self.modes: list[tuple[int, list[str]]] = []  # (us, every module's mode as it is) at each change
        self.seen: list[tuple[int, list[str]]] = []  # (us, the modes as the host knows them) at each change

    def _during(self, now_us: int) -> None:
        modes = [m.status().mode for m in self.transport.modules]
        if self.flying_us is None and all(m == "flying" for m in modes):
            self.flying_us = now_us
        if self.flying_us is not None and self.fault_us is None and now_us - self.flying_us >= self.fault_s * 1e6:
            if self.pose_gap_s is None:
                self.world._w.boot_us[0] -= 50_000.0
            self.fault_us = now_us
        if self.pose_gap_s is not None and self.fault_us is not None:
            gone = now_us - self.fault_us < self.pose_gap_s * 1e6
            self.world._w.radio.link[0].loss = 1.0 if gone else self.loss
        self.max_tilt_deg = max(self.max_tilt_deg, _tilt_deg(self.world.pose_at(now_us)[1]))
        if not self.modes or self.modes[-1][1] != modes:
            self.modes.append((now_us, modes))
        seen = self.commander.modes()
        if not self.seen or self.seen[-1][1] != seen:
            self.seen.append((now_us, seen))

    def fly(self) -> FlightReport:
        return fly(self.commander, self.poses, preset_trajectory("rect6"), FlyOptions(duration_s=4.0, takeoff_s=3.0))

    def first(self, log: list[tuple[int, list[str]]], module: int, mode: str) -> int:
        return next(t for t, m in log if m[module] == mode)


def test_a_module_failing_safe_on_the_floor_cuts_every_modules_motors_at_once() -> None:
    """Module 1 fails safe 0.4 s into the take-off, 2 cm up: the host hears it at once (its STATUS does not
    wait for its period) and cuts all four; the structure stays level (before: landed one module at a time,
    9.5 deg; landed at once, 44 deg as module 1's failsafe hold pushed on)."""
    s = _Session(fault_s=0.4)
    report = s.fly()
    assert report.outcome.startswith("module 1 (m1) went to failsafe (clock not synchronised); motors cut"), report.outcome
    assert s.first(s.seen, 0, "failsafe") - s.first(s.modes, 0, "failsafe") < 20_000  # heard within a radio's delay
    assert s.max_tilt_deg < 5.0, s.max_tilt_deg  # measured 2.9 (landed at once: 44; one module at a time: 9.5)
    cut = [s.first(s.modes, i, "emergency") for i in range(4)]
    assert max(cut) - min(cut) < 30_000, cut  # one after another on the radio, within a few ms


def test_in_the_air_every_module_lands_at_once() -> None:
    """Module 1 fails safe 2 s in (at about 0.4 m, above CUT_BELOW_M): the other three get the LAND together,
    one exchange on the shared radio (before: one round trip after another, 0.11 s apart)."""
    s = _Session(fault_s=2.0)
    report = s.fly()
    assert report.outcome == "module 1 (m1) went to failsafe (clock not synchronised)", report.outcome
    landing = [s.first(s.modes, i, "landing") for i in (1, 2, 3)]
    assert max(landing) - min(landing) < 30_000, landing
    assert s.world.pose_at(s.transport.now_us())[0][2] < 0.05  # all down
    assert [m.mode for m in report.modules] == ["synced"] * 4, report.modules  # down and disarmed


def test_a_module_seen_only_after_it_stopped_stops_the_flight() -> None:
    """Module 1's link is out for 0.13 s right after the start: it fails safe, lands under control once the
    poses are back and, still on the floor, stops; the STATUS packets that carried its failsafe and its
    landing are lost (the host hears only the `synced` after them): fly takes a module disarmed in flight as
    stopped and cuts the others (before: it flew on with module 1's motors off)."""
    s = _Session(fault_s=0.05, pose_gap_s=0.13, hide=lambda i, st: i == 0 and P.MODES[st.mode] in ("failsafe", "landing"))
    report = s.fly()
    path = [m[0] for _, m in s.modes]
    path = [m for k, m in enumerate(path) if k == 0 or path[k - 1] != m]  # module 1's modes, each once in turn
    after = path[path.index("flying"):]
    assert after[:2] == ["flying", "failsafe"] and "synced" in after[2:4], path  # its landing shorter than a sample
    assert "failsafe" not in [m[0] for _, m in s.seen] and "landing" not in [m[0] for _, m in s.seen], s.seen
    assert report.outcome.startswith("module 1 (m1) went to synced (no fresh motion-capture pose); motors cut"), report.outcome
    assert s.max_tilt_deg < 25.0, s.max_tilt_deg  # measured 16.6 (before: 56, module 2 lost control)


# the review of these changes (2026-12-22): one lost STATUS, a mocap glitch at the failure


def _drop_first(module: int, mode: str):
    dropped = []

    def hide(i: int, st: P.Status) -> bool:
        if i == module and P.MODES[st.mode] == mode and not dropped:
            dropped.append(st)
            return True
        return False

    return hide, dropped


def test_the_armed_status_lost_does_not_abort_the_flight() -> None:
    """Module 1's STATUS saying `armed` (the one sent at once on the mode change) is lost on the radio, a 1 %
    chance per module at the simulator's default loss: the host still holds its `synced` from before ARM,
    which the rest-mode rule took as a module stopped in flight (seeds 0, 2, 3: `module 1 (m1) went to synced;
    motors cut -0 cm above where it took off`, nothing flown)."""
    for seed in (0, 3):
        hide, dropped = _drop_first(0, "armed")
        s = _Session(fault_s=1e9, seed=seed, hide=hide)
        report = s.fly()
        assert dropped, "the STATUS was not dropped"
        assert report.outcome == "landed", (seed, report.outcome)


def test_a_module_that_disarms_itself_before_the_start_still_stops_the_flight() -> None:
    """The fix's other side: a module's own `synced` after its `armed` (it disarmed itself) is news, judged."""
    s = _Session(fault_s=1e9, seed=0)
    orig = s.commander.start

    def start(delay_s: float) -> int:
        t = orig(delay_s)
        s.world._w.boot_us[0] -= 50_000.0  # module 1's clock steps back: it leaves `armed` for rest (NOT_SYNCED)
        return t

    s.commander.start = start  # type: ignore[method-assign]
    report = s.fly()
    assert report.outcome.startswith("module 1 (m1) went to synced"), report.outcome
    assert report.flown_s < 1.0, report.flown_s


class _GlitchSession(_Session):
    """_Session whose motion capture reports the structure on the floor (z = 0, a swapped marker, a system
    that reports the origin while the body is occluded) for `glitch_s` from the fault on."""

    def __init__(self, fault_s: float, glitch_s: float, seed: int = 1, glitch_after_s: float = 0.0) -> None:
        super().__init__(fault_s=fault_s, seed=seed)
        self.glitch_s, self.glitch_after_s = glitch_s, glitch_after_s
        poses = self.poses
        world = self.world
        session = self

        def take(now_us: int) -> None:
            if poses.during is not None:
                poses.during(now_us)
            pose = world.mocap(now_us)
            if pose is not None and pose.t_us != poses._last_t_us:
                poses._last_t_us = pose.t_us
                pos = np.array(pose.pos, dtype=float)
                since = now_us - session.fault_us - session.glitch_after_s * 1e6 if session.fault_us is not None else -1
                if 0 <= since < session.glitch_s * 1e6:
                    pos[2] = 0.0
                poses.push(pos, pose.quat)

        poses._take = take  # type: ignore[method-assign]


def test_a_mocap_glitch_at_the_failure_does_not_cut_the_motors_in_the_air() -> None:
    """Module 1 fails safe 2 s in, 0.81 m up (tests/test_lone_failsafe's in-the-air case: the others land at
    once); 60-80 ms later, as fly's loop judges it, the motion capture reports z = 0 for 20 ms (two frames).
    fly decided the cut on the newest pose alone: `motors cut 0 cm above where it took off`, every module's
    motors off 0.81 m up."""
    for after_s in (0.06, 0.07):
        s = _GlitchSession(fault_s=2.0, glitch_s=0.02, glitch_after_s=after_s)
        report = s.fly()
        assert report.outcome == "module 1 (m1) went to failsafe (clock not synchronised)", (after_s, report.outcome)


def test_low_for_the_whole_window_still_cuts() -> None:
    """The cut's own case stays: tests/test_lone_failsafe's failure 2 cm up, every pose of the window low."""
    s = _GlitchSession(fault_s=0.4, glitch_s=0.0)
    report = s.fly()
    assert "motors cut" in report.outcome, report.outcome


# a module the host no longer hears (its link gone for good): nothing tells fly it failed safe but the silence


def _dead_link(fault_s: float, silent_s: float = FlyOptions.silent_s) -> tuple[_Session, FlightReport]:
    s = _Session(fault_s, pose_gap_s=1e3)  # module 1's link loses every packet from fault_s on
    report = fly(s.commander, s.poses, preset_trajectory("rect6"),
                 FlyOptions(duration_s=4.0, takeoff_s=3.0, silent_s=silent_s))  # fmt: skip
    return s, report


def _others_stop_after_s(s: _Session) -> float:
    return (next(t for t, m in s.modes if m[1] in ("landing", "emergency")) - s.fault_us) / 1e6  # type: ignore[operator]


def test_a_module_whose_link_dies_in_the_air_is_missed_within_half_a_second_and_the_others_land() -> None:
    """Module 1's link dies for good 1 s and 5 s into the flight (0.5 m and 1 m up; a radio each, unicast): it
    fails safe alone at its mocap timeout and says nothing more. fly stops the flight once it has not heard it
    for 0.5 s (FlyOptions.silent_s): the others land 0.41 s after the link died, the structure within 9 deg.
    Without the watch (silent_s = 1e9, as before) they flew on until module 2 lost control 3.5-4.8 s later and
    landed itself, at 60-62 deg; cflib would have called the link lost only after its 100 failed sends, about
    3 s on a shared dongle (docs/radio.md), and the simulated radio never does."""
    for fault_s in (1.0, 5.0):
        s, report = _dead_link(fault_s)
        assert report.outcome.startswith("module 1 (m1) not heard for 0."), (fault_s, report.outcome)
        assert "motors cut" not in report.outcome, report.outcome
        assert _others_stop_after_s(s) < 0.6, _others_stop_after_s(s)  # measured 0.405
        assert s.max_tilt_deg < 15.0, (fault_s, s.max_tilt_deg)  # measured 9.0, 8.7
        assert report.modules[0].silent_max_ms > 500.0
        assert all(m.silent_max_ms < 300.0 for m in report.modules[1:]), [m.silent_max_ms for m in report.modules]
        assert report.modules[0].mode == "unknown"  # it answered no last status request: never reported as down
        # fly neither asks it nor waits for it once it is unheard (before: 15 s more, then every motor cut)
        assert (s.transport.now_us() - s.fault_us) / 1e6 < 6.0, (s.transport.now_us() - s.fault_us) / 1e6  # type: ignore[operator]
        tilt = s.max_tilt_deg
        for _ in range(600):  # fly has returned; 6 s more with no host: module 1 comes down and stops on its own
            s.transport.receive(0.01)
            tilt = max(tilt, _tilt_deg(s.world.pose_at(s.transport.now_us())[1]))
        m1 = s.transport.modules[0].status()
        assert m1.mode == "failsafe" and m1.failsafe_phase == 2 and tilt < 15.0, (m1.mode, m1.failsafe_phase, tilt)
    s, report = _dead_link(1.0, silent_s=1e9)
    assert "lost control" in report.outcome and s.max_tilt_deg > 45.0, (report.outcome, s.max_tilt_deg)  # 59.6


def test_a_module_whose_link_dies_at_the_take_off_is_missed_and_every_motor_cut() -> None:
    """The same 0.3 s into the take-off, a few cm up: missed within 0.5 s, every module's motors cut. The
    others climbing while module 1 holds in its failsafe for those 0.4 s tip the structure 38 deg before the
    cut (a lone failsafe heard at once: 2.9 deg, above); without the watch, 62 deg and module 2 losing control."""
    s, report = _dead_link(0.3)
    assert report.outcome.startswith("module 1 (m1) not heard for 0."), report.outcome
    assert "motors cut" in report.outcome, report.outcome
    assert _others_stop_after_s(s) < 0.6, _others_stop_after_s(s)
    assert s.max_tilt_deg < 45.0, s.max_tilt_deg  # measured 38.2


def test_a_lossy_radio_is_not_taken_for_a_silent_module() -> None:
    """One radio for all four, poses broadcast, 20 % of every packet and acknowledgement lost: the longest a
    module went unheard was 349 ms over 40 seeds (a STATUS every 200 ms, sent again on the acks until one gets
    through); four seeds here, every flight landed."""
    for seed in range(4):
        spec = preset_structure("rect6")
        imp = replace(Imperfections(), radio_loss=0.2)
        world = CWorld(build(spec), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), imperfections=imp, seed=seed)
        w = world._w
        w.held, w.has_ground, w.on_ground, w.ground_z = False, True, True, 0.0
        transport = SimTransport(world, radio_links(imp, len(spec.modules), seed))
        poses = SimPoses(world, transport)
        report = fly(Commander(transport, spec, mocap=poses), poses, preset_trajectory("rect6"),
                     FlyOptions(duration_s=10.0, takeoff_s=3.0))  # fmt: skip
        assert report.outcome == "landed", (seed, report.outcome)
        quiet = [m.silent_max_ms for m in report.modules]
        assert 200.0 <= max(quiet) < 400.0, (seed, quiet)  # at least one STATUS period: the figure is measured


class _StatusPeriods:
    """Boards with the app's hmqLimit.status_us (and nothing else), as cflib's parameters would read."""

    def __init__(self, periods_us: list[int | None]) -> None:
        self.periods_us = periods_us

    def has_param(self, module: int, name: str) -> bool:
        return name == STATUS_PARAM and self.periods_us[module] is not None

    def set_param(self, module: int, name: str, value: float) -> float:
        raise AssertionError("nothing is written")

    def get_param(self, module: int, name: str) -> float:
        assert self.has_param(module, name)
        return float(self.periods_us[module])  # type: ignore[arg-type]


def test_a_board_whose_status_period_would_loosen_the_watch_is_refused_naming_the_fix() -> None:
    """The review's case: a board sending a STATUS every 1 s made the limit 2.5 s, and a link that died 1 s into
    the flight tipped the structure 58.5 deg (every 1.5 s: never noticed). Now silent_s is the limit for every
    module, and a board whose period does not fit 2.5 times into it is not flown; without the parameter (CAN,
    the simulator's modules, a board without the app) it is not read."""
    spec = preset_structure("rect6")
    check_status_periods(spec, _StatusPeriods([200_000, 20_000, None, 200_000]), 0.5)  # fits
    with pytest.raises(FlightAborted) as e:
        check_status_periods(spec, _StatusPeriods([200_000, 1_000_000, None, 200_000]), 0.5)
    assert str(e.value) == ("module 2 (m2): hmqLimit.status_us is 1000000, a STATUS every 1 s: fly stops a flight on a "
                            "module unheard for 0.5 s, 2.5 periods of at most 0.2 s; set it to 200000 (the default) or "
                            "give fly --silence 2.5"), str(e.value)
    check_status_periods(spec, _StatusPeriods([200_000, 1_000_000, None, 200_000]), 2.5)  # --silence 2.5
    with pytest.raises(FlightAborted) as e:
        check_status_periods(spec, _StatusPeriods([3_000_000] * 4), 0.5)
    assert str(e.value).endswith("set it to 200000 (the default)"), str(e.value)  # 7.5 s: beyond --silence's 5 s


def test_the_silence_fly_suggests_is_taken() -> None:
    """The review's case: the suggestion was rounded to 6 figures and the check a strict float >, so a period of
    204986 us got `--silence 0.512465`, refused again (757 of the periods 200001..2100000 us). Now the limit is
    rounded up to the ms; every period the range allows is checked here with the limit it is told to give."""
    spec = StructureSpec((preset_structure("rect6").modules[0],), name="one")
    periods = [*range(200_001, 2_000_001, 1_009), 204_986, 1_999_999, 2_000_000]  # 2 s: --silence's 5 s
    told = 0
    for period_us in periods:
        with pytest.raises(FlightAborted) as e:
            check_status_periods(spec, _StatusPeriods([period_us]), 0.5)
        suggested = float(str(e.value).rsplit("--silence ", 1)[1])
        assert suggested <= 5.0 and suggested * 1e6 - 2.5 * period_us < 1e3, (period_us, suggested)
        check_status_periods(spec, _StatusPeriods([period_us]), suggested)  # taken: no raise
        told += 1
    assert told == len(periods) == 1787


def test_a_board_that_sends_no_status_unasked_is_not_flown() -> None:
    """hmqLimit.status_us = 0 turns a module's unsolicited STATUS off, the one on a mode change too: fly could
    tell neither its failsafe nor its silence, so it does not arm (one line naming the module and the fix)."""
    s = _Session(fault_s=1e9)
    report = fly(s.commander, s.poses, preset_trajectory("rect6"), FlyOptions(duration_s=4.0, takeoff_s=3.0),
                 params=_StatusPeriods([200_000, 200_000, 0, 200_000]))  # fmt: skip
    assert report.outcome == ("module 3 (m3): hmqLimit.status_us is 0, it sends no STATUS unasked and fly could not "
                              "tell it failed or went silent; set it to 200000 (the default)"), report.outcome
    assert [m.status().mode for m in s.transport.modules] == ["idle"] * 4  # refused before anything was written
    assert s.max_tilt_deg < 1.0


def test_a_module_whose_link_dies_as_the_structure_lands_is_named_and_the_rest_comes_down() -> None:
    """The review's case: module 1's link dies 0.1 s before the trajectory's end, so the silence outlasts the
    flight's loop into fly's landing. Before, fly waited its 15 s for module 1's landing and said only
    `land: not all modules landed within 15 s`; now the landing's wait is watched too and the outcome names it."""
    s, report = _dead_link(6.9)  # the take-off 3 s and the rectangle 4 s: its end 7 s after the start
    assert report.outcome.startswith("module 1 (m1) not heard for 0."), report.outcome
    assert " while landing: its radio link or its board is gone" in report.outcome, report.outcome
    assert all(m.status().mode in ("synced", "emergency", "failsafe") for m in s.transport.modules[1:])
    assert s.world.pose_at(s.transport.now_us())[0][2] < 0.05  # all down
    assert s.max_tilt_deg < 30.0, s.max_tilt_deg

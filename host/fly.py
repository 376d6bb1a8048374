"""One real flight, start to finish: what ``hmodquad fly`` does, as a library call.

connect -> wait for healthy motion capture -> configure and verify every module
-> upload the program (a take-off from where the structure stands to the
trajectory's start, then the trajectory) -> set each board's tumble check to
what the program's attitude envelope needs (``tumble.py``), read back ->
synchronise clocks -> arm (platform and module) -> start every module at one
structure time -> fly (a live status line) -> land -> disarm. On any failure (a refusal, a dropped link, stalled
motion capture, Ctrl-C or SIGTERM) it lands, or cuts the motors when landing
cannot be commanded (or on a second Ctrl-C while it lands), then disarms; the transport's close() disarms the platform on every
path. A transport whose medium fails once the modules are armed (a CAN bus-off: ``TransportError``) reaches no
module any more: the flight ends as a lost link (``FlightReport.link_lost`` says what the modules do on
their own), with what was flown kept; before that the error goes to the caller (nothing is armed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from . import _native as N
from . import tumble
from .battery_guard import BatteryGuard, BatteryLow
from .cflib_transport import ParamError
from .commander import Commander, CommanderError
from .mocap import MocapError, PoseStream
from .runtime import Limits
from .structure import StructureSpec, build
from .trajectory import Trajectory
from .termination import stopped_by
from .transport import TransportError

METRICS_AFTER_S = 1.0  # as in hmodquad sim: the trajectory's first second is left out


class FlightAborted(RuntimeError):
    """The flight stopped early; the message says why."""


class BoardParams(Protocol):
    """The firmware's parameters on each module (the cflib transport): written, then read back."""

    def has_param(self, module: int, name: str) -> bool: ...

    def set_param(self, module: int, name: str, value: float) -> float: ...

    def get_param(self, module: int, name: str) -> float: ...


@dataclass(frozen=True)
class FlyOptions:
    duration_s: float = 20.0  # of the trajectory, after the take-off
    takeoff_s: float = 3.0  # from where the structure stands to the trajectory's start
    sync_s: float | None = None  # None: 2 s with broadcast, 4 s unicast (docs/benchmarks.md, clock figures)
    start_delay_s: float = 0.5
    land_wait_s: float = 15.0
    mocap_stall_s: float = 0.5  # no pose for this long in flight: abort (the modules fail safe at 0.1 s)
    min_mocap_hz: float = 30.0
    check: bool = True  # evaluate the program against what the rotors can give before uploading it
    platform_arm_wait_s: float = 3.0  # for every platform to let its motors run after the arming request
    # a module not heard from for this long in flight or landing (no STATUS, no reply): its link or its board is
    # gone, and the others are landed (or cut near the floor). 2.5 STATUS periods of 200 ms; a board whose
    # status_us is longer than silent_s / SILENT_PERIODS is not flown
    silent_s: float = 0.5


@dataclass
class ModuleReport:
    name: str
    mode: str
    last_error: int
    rx_errors: int  # packets the module refused
    saturated_steps: int  # control steps with a rotor at a limit
    clock_spread_us: int  # the module's clock-filter jitter
    mocap_age_ms: int  # of its newest pose when it reported (65535: never)
    safety_reason: str = ""  # why its last failsafe, emergency or forced landing began ("" for none)
    rotors_out: int = 0  # rotors of the structure its allocation leaves out (failed, docs/allocation.md)
    poses_delivered: float = float("nan")  # the fraction of the poses sent that it counted (its STATUS)
    pose_age_max_ms: float = float("nan")  # the oldest pose on arrival it reported
    vbat_min_v: float = float("nan")  # the lowest pm.vbat it logged while fly watched (the battery guard)
    silent_max_ms: float = float("nan")  # the longest the host went without a packet from it, from the ARM on


@dataclass
class FlightReport:
    outcome: str  # "landed", or why it stopped
    pos_rmse_m: float = float("nan")
    pos_max_m: float = float("nan")
    clock_skew_ms: float = float("nan")
    tumble_check: str = ""  # what was set on the boards and why ("" when no board has the check)
    clock_skew_method: str = ""  # "broadcast probes" or "round trips" (commander.SyncReport)
    pose_gap_max_ms: float = float("nan")  # the longest the commander went without sending a pose, in flight
    flown_s: float = 0.0
    poses: int = 0
    link_lost: str = ""  # the transport failed in flight: what the modules do on their own ("" when it held)
    modules: list[ModuleReport] = field(default_factory=list)
    track: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))  # t, x, y, z, x_ref, y_ref, z_ref

    def to_json(self) -> dict[str, object]:
        def num(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "outcome": self.outcome,
            "pos_rmse_m": num(self.pos_rmse_m),
            "pos_max_m": num(self.pos_max_m),
            "clock_skew_ms": num(self.clock_skew_ms),
            "tumble_check": self.tumble_check,
            "clock_skew_method": self.clock_skew_method,
            "pose_gap_max_ms": num(self.pose_gap_max_ms),
            "flown_s": self.flown_s,
            "poses": self.poses,
            "link_lost": self.link_lost,
            "modules": [{k: (num(v) if isinstance(v, float) else v) for k, v in m.__dict__.items()} for m in self.modules],
        }


StatusLine = Callable[[str], None]


def takeoff_segment(start_pos: np.ndarray, trajectory: Trajectory, seconds: float) -> Trajectory:
    """A minimum-jerk goto from where the structure stands to the trajectory's start."""
    r0 = trajectory.evaluate(0.0)
    return Trajectory(
        kind="goto", x0=float(start_pos[0]), y0=float(start_pos[1]), z0=float(start_pos[2]),
        x=float(r0.pos[0]), y=float(r0.pos[1]), z=float(r0.pos[2]), period=seconds, yaw=r0.yaw,
    )  # fmt: skip


@dataclass
class _Tracking:
    """Position errors of the mocap poses against the program, over the trajectory after its first second."""

    trajectory: Trajectory
    traj_start_us: int
    duration_s: float
    errors: list[float] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)  # t (s from the trajectory's start), pos, ref
    last_t_us: int = 0
    latest_error_m: float = float("nan")

    def add(self, poses: list) -> None:
        for pose in poses:
            self.last_t_us = pose.t_us
            tau = (pose.t_us - self.traj_start_us) / 1e6
            if not 0.0 <= tau <= self.duration_s:  # the take-off before, the landing after
                continue
            ref = self.trajectory.evaluate(tau).pos
            e = float(np.linalg.norm(pose.pos - ref))
            self.latest_error_m = e
            self.rows.append((tau, *pose.pos, *ref))
            if tau >= METRICS_AFTER_S:
                self.errors.append(e)


def fly(
    commander: Commander,
    mocap: PoseStream,
    trajectory: Trajectory,
    options: FlyOptions,
    *,
    platform_arm: Callable[[bool], None] | None = None,
    lost_links: Callable[[], dict[int, str]] | None = None,
    battery: Callable[[], list[float | None]] | None = None,
    status: StatusLine | None = None,
    params: BoardParams | None = None,
    battery_guard: BatteryGuard | None = None,
) -> FlightReport:
    """Fly the structure the commander drives. Never returns with motors armed."""
    spec: StructureSpec = commander.structure
    report = FlightReport(outcome="not started")
    tracking: _Tracking | None = None
    flying = False
    armed = False  # the modules were (or may have been) armed: a failing medium from then on is a lost link
    t_flight0 = 0.0
    start_us = 0  # the structure time every module starts at, once commanded
    before_arm: dict[int, object] = {}  # each module's last STATUS before ARM: its mode is no news of the flight
    floor_z = math.nan  # m, where the structure stood when fly began (mocap)

    def say(text: str) -> None:
        if status is not None:
            status(text)

    def unheard(i: int) -> bool:  # a module out of reach: the landing neither asks it nor waits for it
        return commander.silent_us(i) > options.silent_s * 1e6

    def check_heard(landing: bool = False) -> None:
        for i in range(len(spec.modules)):
            if unheard(i):
                quiet = commander.silent_us(i)
                raise FlightAborted(f"module {i + 1} ({spec.modules[i].name}) not heard for {quiet / 1e6:.2f} s"
                                    f"{' while landing' if landing else ''}: its radio link or its board is gone "
                                    "(it fails safe on its own)")  # fmt: skip

    def check_health() -> None:
        if lost_links is not None and (lost := lost_links()):
            i, why = next(iter(lost.items()))
            raise FlightAborted(f"module {i + 1} ({spec.modules[i].name}): link lost: {why}")
        age = mocap.stats().age_s
        modes = commander.modes()
        bad = [(i, m) for i, m in enumerate(modes) if m in ("failsafe", "emergency")]
        # a module that chose to land by itself (lost control, host lost) says why: the flight is over
        bad += [(i, m) for i, m in enumerate(modes)
                if m == "landing" and (st := commander.statuses.get(i)) is not None and st.safety_reason]  # fmt: skip
        # a module whose motors are off while the others fly: it went through its failsafe or landing and
        # stopped between two of its STATUS packets (a landing started on the floor stops at once), or
        # disarmed itself before the start; armed is the start delay, until a STATUS after the start says more
        # A STATUS from before the ARM (the one the module sent at once as it armed was lost, the next periodic one
        # not yet come) says `synced` of a module that is armed: judged only once the start's slack is over
        late = commander.transport.now_us() > start_us + START_SLACK_US
        fresh = [late or commander.statuses.get(i) is not before_arm.get(i) for i in range(len(modes))]
        bad += [(i, m) for i, m in enumerate(modes) if (m in REST_MODES and fresh[i]) or (m == "armed" and late)]
        gone = ""
        if bad:
            i, mode = bad[0]
            st = commander.statuses.get(i)
            why = f" ({N.strerror(st.safety_reason)})" if st is not None and st.safety_reason else ""
            gone = f"; module {i + 1} ({spec.modules[i].name}) went to {mode}{why}"
        # the modules' own timeout is 0.1 s of a pose's age, the relay's latency included: a module that failed
        # safe for want of poses while the host's own are 0.05 s old or more is the motion capture's stall, heard
        # at once (its STATUS on the mode change), not a radio that lost one module's poses
        no_mocap = bad and (st := commander.statuses.get(bad[0][0])) is not None and st.safety_reason == NO_MOCAP
        if age > options.mocap_stall_s or (bad and age > (0.05 if no_mocap else 0.1)):
            raise FlightAborted(f"motion capture stalled: no pose for {age:.2f} s{gone}")
        if bad:
            raise FlightAborted(gone[2:])
        check_heard()
        if battery_guard is not None:
            battery_guard.check_in_flight()

    try:
        say("waiting for motion capture")
        mocap.wait_healthy(options.min_mocap_hz)
        if params is not None:  # before anything is written: a board fly could not watch is not flown
            check_status_periods(spec, params, options.silent_s)
        say("configuring")
        commander.configure()
        here = mocap(commander.transport.now_us())
        assert here is not None  # wait_healthy saw poses
        floor_z = float(here.pos[2])
        trajectory.validate()
        program = [(options.takeoff_s, takeoff_segment(here.pos, trajectory, options.takeoff_s)),
                   (options.duration_s, trajectory)]  # fmt: skip
        commander.upload_program(program, check=options.check)
        if params is not None:
            report.tumble_check = _set_tumble_check(spec, program, params, say)
        sync_s = options.sync_s or (2.0 if commander.transport.supports_broadcast else 4.0)
        say(f"synchronising clocks ({sync_s:g} s)")
        commander.sync(sync_s)
        if battery_guard is not None:  # the newest readings, a second old at most: no take-off on a low battery
            battery_guard.check_before_arming()
        if platform_arm is not None:
            platform_arm(True)
            _wait_motors_allowed(commander, options.platform_arm_wait_s, say)
        flying = armed = True  # from here a failure lands (LAND disarms a module still waiting to start)
        before_arm = dict(commander.statuses)
        commander.watch_silence()
        commander.arm()
        start_us = commander.start(options.start_delay_s)
        tracking = _Tracking(trajectory, start_us + int(options.takeoff_s * 1e6), options.duration_s)
        end_us = tracking.traj_start_us + int(options.duration_s * 1e6)
        t_flight0 = time.monotonic()
        commander.probe_in_flight()  # keeps the skew measurement current, at the rate the channels carry
        while (now := commander.transport.now_us()) < end_us:
            commander.pump(0.1)
            tracking.add(mocap.since(tracking.last_t_us))
            check_health()
            t = (now - start_us) / 1e6
            vbat = battery() if battery is not None else []
            bat = " ".join(f"{v:.2f}V" for v in vbat if v is not None)
            say(f"t {t:6.1f} s  |e| {tracking.latest_error_m * 100:5.1f} cm  modes {' '.join(commander.modes())}"
                + _poses_line(commander) + (f"  battery {bat}" if bat else ""))  # fmt: skip
        sent = [t for t in commander.streams.pose_times if t >= start_us]
        if len(sent) > 1:  # a gap here is the host's (its mocap stream or its own process), not the radio's
            report.pose_gap_max_ms = float(np.diff(sent).max()) / 1e3
        # over the flight (up to 10 s): broadcast probes' least delays converge as they accumulate
        sync = commander.sync_report(window_s=min(10.0, max(2.0, (commander.transport.now_us() - start_us) / 1e6)))
        report.clock_skew_ms, report.clock_skew_method = sync.skew_us / 1e3, sync.skew_method
        say("landing")
        commander.land(wait_s=options.land_wait_s, watch=lambda: check_heard(landing=True), gone=unheard)
        flying = False
        report.outcome = "landed"
    except TransportError as e:
        if not flying:
            raise  # nothing is armed: the medium cannot be used, as a module that does not connect
        report.outcome, report.link_lost = f"link lost: {e}", modules_alone(Limits.default())
        say(f"{report.outcome}: {report.link_lost}")
    except (CommanderError, FlightAborted, BatteryLow, MocapError, ParamError, KeyboardInterrupt) as e:
        report.outcome = f"interrupted ({stopped_by(e)})" if isinstance(e, KeyboardInterrupt) else str(e)
        height = _height(mocap, commander, floor_z) if flying else None
        cut = height is not None and height < CUT_BELOW_M
        if cut:
            report.outcome += f"; motors cut {max(0.0, 100 * height):.0f} cm above where it took off"  # type: ignore[operator]
        if flying and (lost := _stop_safely(commander, options.land_wait_s, say, cut=cut, gone=unheard)) is not None:
            report.outcome += f"; then link lost while stopping: {lost}"
            report.link_lost = modules_alone(Limits.default())
    finally:
        try:
            commander.disarm(strict=False)
        except TransportError as e:  # nothing reaches the modules: each disarms on its own (link_lost says how)
            if armed and not report.link_lost:  # it failed after the landing, as fly disarms
                report.outcome += f"; then link lost while disarming: {e}"
                report.link_lost = modules_alone(Limits.default())
        finally:
            if platform_arm is not None:
                platform_arm(False)
            if params is not None and report.tumble_check.startswith("tumble check off"):
                _restore_tumble_check(spec, params, say)
    report.flown_s = time.monotonic() - t_flight0 if t_flight0 else 0.0
    if tracking is not None and tracking.rows:
        report.track = np.array(tracking.rows)
    if tracking is not None and tracking.errors:
        err = np.array(tracking.errors)
        report.pos_rmse_m, report.pos_max_m, report.poses = float(np.sqrt(np.mean(err**2))), float(err.max()), len(err)
    try:
        if not report.link_lost:  # else the modes and counters are the last the modules sent
            commander.refresh_status()
    except TransportError as e:  # it failed as fly asked for the last statuses
        if armed:
            report.outcome += f"; then link lost: {e}"
            report.link_lost = modules_alone(Limits.default())
    for i, m in enumerate(commander.modes()):
        st = commander.statuses.get(i)
        d = commander.delivery.get(i)
        report.modules.append(
            ModuleReport(
                spec.modules[i].name, m,
                st.last_error if st else 0, st.rx_errors if st else -1, st.saturated_steps if st else -1,
                st.clock_spread_us if st else -1, st.mocap_age_ms if st else -1,
                N.strerror(st.safety_reason) if st and st.safety_reason else "",
                st.rotors_out if st else -1,
                d.delivered() if d else float("nan"), d.age_max_ms if d else float("nan"),
                _or_nan(battery_guard.lowest[i]) if battery_guard is not None else float("nan"),
                _or_nan(None if (quiet := commander.longest_silence_us(i)) is None else quiet / 1e3),
            )
        )  # fmt: skip
    return report


def _or_nan(v: float | None) -> float:
    return float("nan") if v is None else v


# A stop below this height above where the structure took off cuts every module's motors at once instead of
# landing (a decision): near the floor a landing stops each module as its own estimate reaches land_z, and one
# module stopped, or still holding in its failsafe, while the others push tips the structure over on the floor
# (rect6: 44 deg); cut, it drops that far, level.
CUT_BELOW_M = 0.10
REST_MODES = ("idle", "configured", "synced")  # motors off, disarmed
NO_MOCAP = -51  # HMQ_ERR_NO_MOCAP (firmware/core/hmq_error.h): a module's mocap timeout
START_SLACK_US = 500_000  # after the start time: a module still armed has not started (2 STATUS periods + a radio's delay)

MOTORS_ALLOWED = 0x20  # STATUS flags: the platform lets the motors run (contract 2)


def _wait_motors_allowed(commander: Commander, timeout_s: float, say: StatusLine) -> None:
    """Until every module says its platform lets the motors run. A Bolt's supervisor takes a few of its
    steps from the arming request to a state where motors may run (Arming, ReadyToFly); a module armed
    before that sees its motors stopped and disarms (contract 2). (The supervisor ticks at 25 Hz, 40 ms.)"""
    say("waiting for the platforms to allow the motors")
    deadline = time.monotonic() + timeout_s
    while True:
        commander.refresh_status()
        waiting = [i for i in range(commander.n) if not (i in commander.statuses and commander.statuses[i].flags & MOTORS_ALLOWED)]
        if not waiting:
            return
        if time.monotonic() > deadline:
            i = waiting[0]
            raise FlightAborted(f"module {i + 1} ({commander.structure.modules[i].name}): its platform did not let the "
                                f"motors run within {timeout_s:g} s of the arming request")  # fmt: skip
        commander.pump(0.05)


def _set_tumble_check(spec: StructureSpec, program: list[tuple[float, Trajectory]], params: BoardParams,
                      say: StatusLine) -> str:  # fmt: skip
    """The supervisor's tumble check on every board that has it, as the program's envelope needs; read back."""
    boards = [i for i in range(len(spec.modules)) if params.has_param(i, tumble.PARAM)]
    if not boards:
        return ""
    decision = tumble.decide(build(spec), program)
    for i in boards:
        params.set_param(i, tumble.PARAM, int(decision.enable))  # raises ParamError if not kept
    say(decision.describe())
    return decision.describe()


STATUS_PARAM = "hmqLimit.status_us"  # the app's status_period_us (docs/crazyflie-app.md)
SILENT_PERIODS = 2.5  # STATUS periods a module may go unheard in flight
SILENCE_MIN_S, SILENCE_MAX_S = 0.25, 5.0  # fly --silence: above the longest healthy silence measured (418 ms),
# and not forever


def check_status_periods(spec: StructureSpec, params: BoardParams, silent_s: float) -> None:
    """FlightAborted for a board (one with the app's parameter) whose STATUS period does not let fly watch it:
    0 sends no STATUS unasked, not even on a mode change, so fly could tell neither its failsafe nor its
    silence; one longer than silent_s / SILENT_PERIODS would make a healthy module look silent (a longer period
    is flown with fly --silence raised to match: a decision, so that no board loosens the watch unsaid)."""
    longest_us = silent_s * 1e6 / SILENT_PERIODS
    for i, m in enumerate(spec.modules):
        if not params.has_param(i, STATUS_PARAM):
            continue
        period_us = int(params.get_param(i, STATUS_PARAM))
        if period_us <= 0:
            raise FlightAborted(f"module {i + 1} ({m.name}): {STATUS_PARAM} is 0, it sends no STATUS unasked and "
                                "fly could not tell it failed or went silent; set it to 200000 (the default)")  # fmt: skip
        if period_us > longest_us * (1.0 + 1e-9):  # a limit given to the ms, as suggested below, fits its period
            needed_s = math.ceil(SILENT_PERIODS * period_us / 1e3) / 1e3  # to the ms above
            fix = f" or give fly --silence {needed_s:g}" if needed_s <= SILENCE_MAX_S else ""
            raise FlightAborted(f"module {i + 1} ({m.name}): {STATUS_PARAM} is {period_us}, a STATUS every "
                                f"{period_us / 1e6:g} s: fly stops a flight on a module unheard for {silent_s:g} s, "
                                f"{SILENT_PERIODS:g} periods of at most {longest_us / 1e6:g} s; set it to 200000 (the "
                                f"default){fix}")  # fmt: skip


def _restore_tumble_check(spec: StructureSpec, params: BoardParams, say: StatusLine) -> None:
    """The check back on (the firmware's default) once the program that needed it off is over, landed or not:
    the board keeps a parameter until it reboots, and the next client (cfclient, a joystick) would fly unguarded."""
    restored = True
    for i in range(len(spec.modules)):
        try:
            if params.has_param(i, tumble.PARAM):
                params.set_param(i, tumble.PARAM, 1)
        except Exception as e:  # noqa: BLE001 (a refusal, a link that died): the flight's outcome stands, said once
            say(f"tumble check not restored on module {i + 1}: {e}")
            restored = False
    if restored:
        say("tumble check back on")


def _poses_line(commander: Commander) -> str:
    """The least-served module's poses over the last second, as the modules count them: '  poses 97% <=23 ms'."""
    recent = [commander.pose_delivery(i) for i in range(commander.n)]
    fractions = [f for f, _ in recent if f == f]
    ages = [a for _, a in recent if a == a]
    if not fractions:
        return ""
    worst = min(range(len(recent)), key=lambda i: recent[i][0] if recent[i][0] == recent[i][0] else 2.0)
    who = f" (module {worst + 1})" if min(fractions) < 0.9 else ""
    return f"  poses {min(fractions) * 100:3.0f}%{who} <={max(ages):3.0f} ms" if ages else f"  poses {min(fractions) * 100:3.0f}%{who}"


def modules_alone(limits: Limits) -> str:
    """What modules the host cannot reach do on their own (docs/runtime.md, limits and failsafes), for a person.

    The host does not set the limits (a board may, e.g. the Crazyflie app's parameters): these are the
    runtime's defaults, which every board runs unless changed."""
    hold_s, descent_s = limits.failsafe_hold_us / 1e6, limits.blind_descent_us / 1e6
    return (f"the modules fly on alone and fail safe once their newest pose is {limits.mocap_timeout_us / 1e3:.0f} ms old: "
            f"hold level {hold_s:g} s, descend blind at {limits.land_speed:g} m/s, motors off at the latest "
            f"{hold_s + descent_s:g} s after; one armed on the ground disarms after {limits.host_timeout_us / 1e6:g} s "
            f"without the host (the runtime's default limits)")  # fmt: skip


CUT_WINDOW_US = 100_000  # the poses the near-floor cut looks at: up to this long before the newest


def _height(mocap: PoseStream, commander: Commander, floor_z: float) -> float | None:
    """m above where the structure stood, from poses at most 0.1 s old (the modules' own timeout); else None.
    The highest of the last CUT_WINDOW_US: a frame or two of a glitch (a swapped marker, an occluded body
    reported at the origin) does not cut every motor in the air; a structure that is low stays low."""
    if mocap.stats().age_s > 0.1 or math.isnan(floor_z):
        return None
    pose = mocap(commander.transport.now_us())
    if pose is None:
        return None
    recent = [p for p in mocap.since(pose.t_us - CUT_WINDOW_US) if math.isfinite(float(p.pos[2]))] or [pose]
    return max(float(p.pos[2]) for p in recent) - floor_z


def _stop_safely(commander: Commander, wait_s: float, say: StatusLine, cut: bool = False,
                 gone: Callable[[int], bool] | None = None) -> TransportError | None:  # fmt: skip
    """Land and wait until every module is down (a failsafe module comes down on its own; one gone() says is out
    of reach is not waited for); else cut the motors. cut: cut them now (on or near the floor, CUT_BELOW_M).
    Returns the transport's error if its medium failed meanwhile (then nothing reaches the modules)."""
    try:
        if cut:
            say("stopping: near the floor: cutting the motors")
            commander.emergency()
            return None
        say("stopping: landing")
        try:
            commander.land(wait_s=wait_s, gone=gone)
            return None
        except CommanderError as e:
            say(f"stopping: {e}: cutting the motors")
        except KeyboardInterrupt:  # a second Ctrl-C (a second SIGTERM does not raise: host/termination.py)
            say("stopping: landing interrupted, cutting the motors")
        commander.emergency()
    except TransportError as e:
        say(f"stopping: link lost: {e}")
        return e
    return None


def write_outputs(report: FlightReport, folder: Path) -> list[Path]:
    """flight.json, flight.csv (mocap against the reference) and its position-error plot."""
    import json

    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "flight.json", folder / "flight.csv"]
    paths[0].write_text(json.dumps(report.to_json(), indent=1) + "\n")
    header = "t,x,y,z,x_ref,y_ref,z_ref"  # s from the trajectory's start; m, world (ENU)
    np.savetxt(paths[1], report.track, delimiter=",", header=header, comments="", fmt="%.6g")
    if len(report.track):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t, pos, ref = report.track[:, 0], report.track[:, 1:4], report.track[:, 4:7]
        fig, ax = plt.subplots(figsize=(7, 3.2))
        for k, axis in enumerate("xyz"):
            ax.plot(t, (pos[:, k] - ref[:, k]) * 1e3, label=f"e_{axis}")
        ax.plot(t, np.linalg.norm(pos - ref, axis=1) * 1e3, color="k", lw=0.8, label="|e|")
        ax.axvline(METRICS_AFTER_S, color="0.7", lw=0.8)
        ax.set_xlabel("t from the trajectory's start (s)")
        ax.set_ylabel("position error (mm)")
        ax.set_title(f"flight: {report.pos_rmse_m * 1e3:.1f} mm RMSE (mocap against the reference)")
        ax.legend(ncol=4, fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(folder / "position_error.png", dpi=120)
        plt.close(fig)
        paths.append(folder / "position_error.png")
    return paths

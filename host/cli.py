"""The ``hmodquad`` command line. Thin: every command is a library call plus printing."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import textwrap
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .can_log import CanLogError
from .commander import CommanderError
from .design import design_report, format_report
from .presets import preset_names, preset_structure, preset_trajectory
from .structure import Structure, StructureSpec
from .structure_file import StructureFileError, build_from_spec, load_structure_file
from .termination import EXIT_INTERRUPTED, EXIT_TERMINATED, exit_code, sigterm_as_interrupt, stopped_by
from .trajectory import Trajectory, TrajectoryError
from .trajectory_spec import parse_trajectory_spec, require_dof
from .transport import TransportError

EXPERIMENT_SECONDS = {"helix4": 20.0, "rect5": 22.0, "rect6": 22.0}  # a helix's z period and more; a rectangle loop

if TYPE_CHECKING:
    from .control import Gains
    from .sim.world import Imperfections

EXIT_USAGE = 2
EXIT_LINK_LOST = 3  # fly: the transport's medium failed in flight (a CAN bus-off); the modules fail safe alone
METRICS_AFTER_FLY_S = 1.0  # the flight's metrics leave out the trajectory's first second


class CliError(Exception):
    """A user error: printed as one line on stderr, exit code 2."""


def resolve_structure(arg: str) -> tuple[StructureSpec, str]:
    """A preset name or a YAML file; returns the spec and where it came from."""
    if arg in preset_names():
        return preset_structure(arg), f"preset {arg}"
    path = Path(arg)
    if path.suffix.lower() in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise CliError(f"{arg}: no such file")
        return load_structure_file(path), str(path)
    raise CliError(f"{arg!r} is neither a preset ({', '.join(preset_names())}) nor a structure file")


def cmd_design(args: argparse.Namespace) -> int:
    spec, source = resolve_structure(args.structure)
    structure = build_from_spec(spec, source)
    report = design_report(structure)
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(format_report(report))
    return 0


class _Progress:
    """A one-line progress bar on stderr, only when stderr is a terminal."""

    def __init__(self, label: str, seconds: float, enabled: bool) -> None:
        self.label, self.seconds = label, seconds
        self.enabled = enabled and sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        if self.enabled:
            bar = "#" * int(30 * fraction)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * fraction:3.0f}% ({fraction * self.seconds:5.1f}/{self.seconds:g} s)")
            sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def cmd_sim(args: argparse.Namespace) -> int:
    from .sim.report import write_outputs  # matplotlib only when a run writes files
    from .sim.runner import SimInterrupted, run

    if args.experiment and (args.structure or args.trajectory):
        raise CliError("give an experiment, or --structure and --trajectory, not both")
    if args.experiment:
        if args.pitch != 0.0 and args.experiment != "rect5":
            raise CliError(f"--pitch is rect5's pitch reference; {args.experiment} takes none")
        spec, source = preset_structure(args.experiment), f"preset {args.experiment}"
        trajectory = preset_trajectory(args.experiment, args.pitch)
        title = args.experiment + (f" pitch {args.pitch:g} deg" if args.experiment == "rect5" else "")
        seconds = args.duration or EXPERIMENT_SECONDS[args.experiment]
    else:
        if not (args.structure and args.trajectory):
            raise CliError("give an experiment (helix4, rect5, rect6), or both --structure and --trajectory")
        if args.pitch != 0.0:
            raise CliError("--pitch belongs to the rect5 experiment; put pitch= in --trajectory instead")
        spec, source = resolve_structure(args.structure)
        trajectory = parse_trajectory_spec(args.trajectory)
        title = f"{spec.name} {args.trajectory.split(':')[0]}"
        seconds = args.duration or 20.0
    structure = build_from_spec(spec, source)
    require_dof(trajectory, structure.dof)
    if not seconds > 1.0:
        raise CliError(f"--duration must be more than 1 s (metrics start after 1 s), got {seconds:g}")
    if not args.force:
        _check_feasible(structure, [(0.0, trajectory)], seconds)
    failures = _rotor_failures(args, len(spec.modules), seconds)
    progress = _Progress(f"sim {title}", seconds, not args.json)
    if not 1 <= args.radios <= min(8, len(spec.modules)):
        raise CliError(f"--radios {args.radios}: 1 to {min(8, len(spec.modules))} for {len(spec.modules)} modules")
    if not 1.0 <= args.pose_hz <= 500.0:
        raise CliError(f"--pose-hz must be within 1..500 Hz, got {args.pose_hz:g}")
    link = _sim_link(args)
    if "can" not in link:
        link.update(radios=args.radios, broadcast=not args.unicast, pose_hz=args.pose_hz)
    imperfections, gains = _check_actuators(_imperfections(args), spec), _gains(args)
    interrupted: BaseException | None = None
    try:
        result = run(spec, trajectory, seconds, imperfections=imperfections,
                     seed=args.seed, progress=progress, gains=gains, fail_rotors=failures, streams=args.streams, **link)
    except SimInterrupted as e:  # Ctrl-C or SIGTERM in flight: what was flown is written like a whole run
        result, interrupted = e.result, e.__cause__
        seconds = result.metrics["flown_s"]
    progress.done()
    if result.can_log_error:
        print(f"hmodquad: warning: the CAN log {args.can_log} stopped: {result.can_log_error}", file=sys.stderr)
    if result.streams_note is not None:  # asked for the C streams, which cannot serve this session
        print(f"note: the commander's streams ran in Python: {result.streams_note}", file=sys.stderr)
    files = write_outputs(result, Path(args.out), title) if args.out else []
    if args.json:
        json.dump(result.metrics, sys.stdout)
        sys.stdout.write("\n")
    else:
        m = result.metrics
        settings = "".join(f", {t}" for t in [*args.set, *args.gain])
        stop = f" (stopped by {stopped_by(interrupted)})" if interrupted is not None else ""
        print(f"{title}: {seconds:g} s flown{stop}, {'ideal' if args.ideal else 'default imperfections'}{settings}, seed {args.seed}")
        print(f"  position RMSE {m['pos_rmse_m'] * 1e3:.1f} mm, max {m['pos_max_m'] * 1e3:.1f} mm (after 1 s)")
        print(f"  F attitude RMSE {m['att_rmse_deg']:.2f} deg, saturated {100 * m['saturation_fraction']:.2f} % of rotor steps")
        print(f"  real-time factor {m['realtime_factor']:.1f}, modules ended {', '.join(result.modes)}")
        if "can" in link:
            _print_can_sim(m)
        elif "clock_skew_p99_us" in m:
            print(f"  clocks: modules apart by {m['clock_skew_p50_us']:.0f} / {m['clock_skew_p99_us']:.0f} us "
                  f"(p50 / p99), off the host by {m['clock_host_offset_p99_us']:.0f} us p99; poses "
                  f"{m.get('pose_age_p50_ms', float('nan')):.1f} ms old on arrival (p50)")  # fmt: skip
        for module, rotor, t in failures:
            print(f"  module {module + 1} M{rotor + 1} stopped at {t:g} s; its module reported it "
                  f"{m.get('detect_latency_s', float('nan')) * 1e3:.0f} ms later")  # fmt: skip
        if imperfections.battery_charge is not None or imperfections.true_thrust_curve is not None:
            c = result.columns
            vbat = [c[k] for k in c if k.startswith("vbat")]
            print(f"  actuators: true thrust curve {imperfections.true_thrust_curve or 'as configured'}; battery "
                  + (f"from {100 * imperfections.battery_charge:.0f} %: {min(v[0] for v in vbat):.2f} V at the start, "
                     f"{min(v.min() for v in vbat):.2f} V lowest" if imperfections.battery_charge is not None else "ideal"))  # fmt: skip
        for r in result.radios:
            print(f"  radio {r.radio}: traffic {100 * r.traffic_utilisation:.0f} % of its time ({100 * r.utilisation:.0f} % "
                  f"with cflib's polls), {r.broadcasts} broadcasts, {r.unicasts} unicasts, {r.queue_drops} dropped")  # fmt: skip
        for f in files:
            print(f"  wrote {f}")
    return exit_code(interrupted) if interrupted is not None else 0


def _check_feasible(structure: Structure, segments: list[tuple[float, Trajectory]], horizon_s: float) -> None:
    """Refuse (exit 2) a program whose wrench the rotors cannot give somewhere along it."""
    from .feasibility import check_program

    verdict = check_program(structure, segments, horizon_s=horizon_s)
    if not verdict.feasible:
        raise CliError(f"trajectory: {verdict.describe()}; --force flies it anyway")


def _trajectory_for(structure_arg: str, spec_text: str | None) -> Trajectory:
    if spec_text:
        return parse_trajectory_spec(spec_text)
    if structure_arg in EXPERIMENT_SECONDS:
        return preset_trajectory(structure_arg)
    raise CliError("give --trajectory NAME:key=value,... (only the presets helix4, rect5, rect6 have a default)")


class _StatusLine:
    """A live one-line status on stderr when it is a terminal; otherwise a line every few seconds."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self._last = 0.0

    def __call__(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            sys.stderr.write("\r\x1b[2K" + text)
        elif time.monotonic() - self._last >= 2.0 or not text.startswith("t "):  # a log, not a flood
            sys.stderr.write(text + "\n")
            self._last = time.monotonic()
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")


def _fly_gains(texts: list[str], can_uri: str | None) -> dict[str, float | int]:
    """fly's --gain options, each name and value checked now (exit 2 before anything connects)."""
    from .sim.overrides import OverrideError, parse_assignments

    if not texts:
        return {}
    if can_uri is not None:
        raise CliError("--gain: the gains are the app's hmqGain parameters, which only cflib's links carry; not over can://")
    try:
        return parse_assignments(texts, gains=True)
    except OverrideError as e:
        raise CliError(f"--gain: {e}") from None


def _not_flown(why: str, as_json: bool, **report: object) -> int:
    """fly refused before anything flew: one line on stderr (and the --json outcome with report's entries); exit 1."""
    print(f"hmodquad: {why}: not flown", file=sys.stderr)
    if as_json:
        json.dump({"outcome": f"not flown: {why}", **report}, sys.stdout)
        sys.stdout.write("\n")
    return 1


def cmd_fly(args: argparse.Namespace) -> int:
    from .battery_guard import BatteryGuard, low_voltages
    from .board_gains import BoardGainsError, check_board_gains, not_default, write_board_gains
    from .cflib_transport import DEFAULT_CACHE, CflibTransport, ConnectError, ParamError
    from .sim.overrides import OverrideError, apply_gains
    from .commander import Commander
    from . import tumble
    from .fly import SILENCE_MAX_S, SILENCE_MIN_S, FlightAborted, FlyOptions, check_status_periods, fly, write_outputs
    from .mocap import MocapError, open_source
    from .prop_test_command import check_motors, check_options, failures, print_results
    from .streams import StreamRates

    spec, source = resolve_structure(args.structure)
    structure = build_from_spec(spec, source)
    trajectory = _trajectory_for(args.structure, args.trajectory)
    require_dof(trajectory, structure.dof)
    uris = [u.strip() for u in args.uris.split(",") if u.strip()]
    can_uri = _fly_can_uri(uris, args)  # one can:// URI for every module, or None: cflib's, one per module
    for uri in uris if can_uri is None else []:
        if not re.match(r"^(radio|radiobroadcast|udp|usb|tcp|serial|prrt)://", uri):
            raise CliError(f"--uris: {uri!r} is not a cflib URI (e.g. radio://0/80/2M/E7E7E7E7E7, udp://127.0.0.1:19850)")
    if can_uri is None and len(uris) != len(spec.modules):
        raise CliError(f"--uris gives {len(uris)} URIs; the structure has {len(spec.modules)} modules (in module order)")
    duration = args.duration or EXPERIMENT_SECONDS.get(args.structure, 20.0)
    if not duration > METRICS_AFTER_FLY_S:
        raise CliError(f"--duration must be more than {METRICS_AFTER_FLY_S:g} s, got {duration:g}")
    if not args.force:  # the take-off is checked too, once the modules say where the structure stands
        _check_feasible(structure, [(duration, trajectory)], duration)
    if can_uri is not None and not (steep := tumble.decide(structure, [(duration, trajectory)])).enable:
        raise CliError(f"{steep.describe()}: over CAN fly cannot turn the boards' tumble check off (a firmware "
                       "parameter, which only cflib's links carry), and the supervisor would cut the motors in "
                       "flight; fly this program over the radio")  # fmt: skip
    if args.mocap_latency_ms < 0:
        raise CliError(f"--mocap-latency-ms must be >= 0, got {args.mocap_latency_ms:g}")
    if not 1.0 <= args.pose_hz <= 500.0:
        raise CliError(f"--pose-hz must be within 1..500 Hz, got {args.pose_hz:g}")
    if not SILENCE_MIN_S <= args.silence <= SILENCE_MAX_S:
        raise CliError(f"--silence must be within {SILENCE_MIN_S:g}..{SILENCE_MAX_S:g} s, got {args.silence:g}")
    prop_test_timeout_s = 0.0
    if args.prop_test:
        prop_test_timeout_s = check_options(args.prop_test_ratio, args.prop_test_timeout, "prop-test-")
        if can_uri is not None:
            raise CliError("--prop-test: the propeller test is the firmware's parameters and logs, which only cflib's links "
                           "carry; not over can://")  # fmt: skip
    elif args.prop_test_ratio is not None:
        raise CliError("--prop-test-ratio is given without --prop-test")
    elif args.prop_test_timeout is not None:
        raise CliError("--prop-test-timeout is given without --prop-test")
    gain_overrides = _fly_gains(args.gain, can_uri)
    gains = None  # the gains every module flies, read from their parameters (cflib's links only)
    try:
        mocap = open_source(args.mocap, latency_us=int(args.mocap_latency_ms * 1000))
    except MocapError as e:
        raise CliError(str(e)) from e
    status = _StatusLine(not args.json)
    try:
        status(f"connecting {len(spec.modules)} modules")
        try:
            transport = (_open_can(can_uri, spec, args) if can_uri is not None else
                         CflibTransport(uris, cache_dir=Path(args.cache) if args.cache else DEFAULT_CACHE,
                                        names=[m.name for m in spec.modules], connect_timeout_s=args.connect_timeout,
                                        broadcast=not args.unicast))  # fmt: skip
        except ConnectError as e:
            raise CliError(str(e)) from e
        try:
            for warning in getattr(transport, "warnings", []):
                status(warning)
            if can_uri is not None:  # what fly reads over cflib's links and cannot over the bus
                status("note: over CAN fly watches no battery, sets no tumble check and reads no gains and no STATUS "
                       "period (the boards' pm log and parameters are cflib's): check each pack and the boards before "
                       "the flight")  # fmt: skip
            planned = None  # (what each module holds, the gains they are to fly): read and checked before the prop test
            if hasattr(transport, "get_param"):  # cflib's links carry the parameters: the gains every module flies
                try:  # a board fly could not watch, refused before a gain or a propeller test touches any board
                    check_status_periods(spec, transport, args.silence)  # type: ignore[arg-type]
                except (FlightAborted, ParamError) as e:
                    return _not_flown(str(e), args.json)
                try:
                    planned = check_board_gains(transport, len(spec.modules), gain_overrides, apply_gains, status)  # type: ignore[arg-type]
                except (BoardGainsError, OverrideError) as e:
                    raise CliError(f"--gain: {e}" if isinstance(e, OverrideError) else str(e)) from None
            prop_test: list[dict[str, object]] = []
            if args.prop_test:  # on the floor, before anything is configured or armed
                results = check_motors(transport, spec, args.prop_test_ratio, prop_test_timeout_s, status)
                status.done()
                print_results(results)
                prop_test = [r.to_json() for r in results]
                if failed := failures(results):
                    return _not_flown(f"propeller test failed: {failed}", args.json, prop_test=prop_test)
            if planned is not None:  # written once the propellers passed (what is written stays until a reboot)
                try:
                    gains = write_board_gains(transport, *planned, status)  # type: ignore[arg-type]
                except BoardGainsError as e:
                    raise CliError(str(e)) from None
            commander = Commander(transport, spec, mocap=mocap.stream, rates=StreamRates(pose_hz=args.pose_hz))
            commander.plan_streams(probes=True)  # refuses, exit 2, a flight whose traffic cannot fit
            guard = None  # pm.vbat and pm.state, where the modules log them (cflib's links)
            if hasattr(transport, "power"):
                lows = low_voltages(len(spec.modules), [m.params.board for m in spec.modules], transport.low_voltage)  # type: ignore[attr-defined]
                guard = BatteryGuard([m.name for m in spec.modules], lows, transport.power)  # type: ignore[attr-defined]
            options = FlyOptions(duration_s=duration, takeoff_s=args.takeoff, check=not args.force, silent_s=args.silence)
            report = fly(commander, mocap.stream, trajectory, options, platform_arm=getattr(transport, "platform_arm", None),
                         lost_links=getattr(transport, "lost_links", None), battery=getattr(transport, "battery", None),
                         status=status, params=transport if hasattr(transport, "set_param") else None,
                         battery_guard=guard)  # fmt: skip
            can_errors = dict(getattr(transport, "errors", {}))
            if getattr(transport, "log_error", None):
                can_errors[f"the CAN log stopped: {transport.log_error}"] = 1  # type: ignore[attr-defined]
        finally:
            transport.close()
    finally:
        status.done()
        mocap.close()
    out = report.to_json()
    if gains is not None:
        out["gains_not_default"] = not_default(gains)
    if can_uri is not None:
        out["can_errors"] = can_errors
    if args.prop_test:
        out["prop_test"] = prop_test
    files = write_outputs(report, Path(args.out)) if args.out else []
    if report.link_lost:
        print(f"hmodquad: {report.outcome}; {report.link_lost}", file=sys.stderr)
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{spec.name}: {report.outcome}")
        print(f"  position RMSE {report.pos_rmse_m * 1e3:.1f} mm, max {report.pos_max_m * 1e3:.1f} mm "
              f"(mocap against the reference, {report.poses} poses after {METRICS_AFTER_FLY_S:g} s)")  # fmt: skip
        print(f"  clock skew between modules {report.clock_skew_ms:.3f} ms (the host's estimate, from {report.clock_skew_method})")
        if can_uri is not None:
            print(f"  CAN bus errors: {', '.join(f'{k} x{v}' for k, v in can_errors.items()) or 'none'}")
        if gains is not None:
            changed = not_default(gains)
            print("  gains: " + (", ".join(f"{k}={v:g}{' rad' if k == 'max_tilt' else ''}" for k, v in changed.items()) + " (the rest the defaults)"
                                 if changed else "the defaults"))  # fmt: skip
        if report.tumble_check:
            print(f"  {report.tumble_check}")
        if report.link_lost:
            print("  modules as they last reported, before the link was lost:")
        for m in report.modules:
            print(f"  {m.name}: {m.mode}, last error {m.last_error}, refused packets {m.rx_errors}, "
                  f"saturated steps {m.saturated_steps}, poses {m.poses_delivered * 100:.0f}% "
                  f"(the oldest {m.pose_age_max_ms:.0f} ms on arrival)"
                  + (f", unheard {m.silent_max_ms:.0f} ms at most" if m.silent_max_ms == m.silent_max_ms else "")
                  + (f", battery down to {m.vbat_min_v:.2f} V" if m.vbat_min_v == m.vbat_min_v else ""))  # fmt: skip
        for f in files:
            print(f"  wrote {f}")
    if report.link_lost:
        return EXIT_LINK_LOST
    if report.outcome.startswith("interrupted"):
        return EXIT_TERMINATED if "SIGTERM" in report.outcome else EXIT_INTERRUPTED
    return 0 if report.outcome == "landed" else 1


def cmd_bridge(args: argparse.Namespace) -> int:
    from .sim.bridge import Bridge

    spec, source = resolve_structure(args.structure)
    build_from_spec(spec, source)  # a clear error for a structure that cannot fly
    if not 1 <= args.radios <= min(8, len(spec.modules)):
        raise CliError(f"--radios {args.radios}: 1 to {min(8, len(spec.modules))} for {len(spec.modules)} modules")
    last = args.port + len(spec.modules) + args.radios - 1  # module endpoints, then one broadcast endpoint per radio
    if not 1 <= args.port <= last <= 65535:
        raise CliError(f"--port {args.port}: ports {args.port}..{last} must be valid")
    try:
        fail_rotors = _rotor_failures(args, len(spec.modules), args.duration)
        imperfections = _check_actuators(_imperfections(args), spec)
        if args.firmware:
            from .sim.sitl import FirmwareBridge, FirmwareError

            if args.no_arming:
                raise CliError("--no-arming: with --firmware the firmware's own supervisor decides (a Bolt: arming required)")
            try:
                bridge = FirmwareBridge(spec, Path(args.firmware), imperfections=imperfections, seed=args.seed,
                                        host=args.host, port=args.port, mocap_out=args.mocap_out,
                                        fail_rotors=fail_rotors, radios=args.radios)  # fmt: skip
            except FirmwareError as e:
                raise CliError(str(e)) from e
        else:
            bridge = Bridge(spec, imperfections=imperfections, seed=args.seed,
                            host=args.host, port=args.port, mocap_out=args.mocap_out,
                            requires_arming=False if args.no_arming else None,
                            fail_rotors=fail_rotors, radios=args.radios)  # fmt: skip
    except OSError as e:
        raise CliError(str(e)) from e
    print(f"hmodquad bridge: {spec.name}, {len(spec.modules)} modules: {','.join(bridge.uris)}"
          + (f"; mocap to {args.mocap_out}" if args.mocap_out else "")
          + (f"; firmware {args.firmware}" if args.firmware else ""), flush=True)  # fmt: skip
    status = _StatusLine(not args.json)
    failure = None
    try:
        try:
            bridge.serve(duration_s=args.duration, status=status)
        except KeyboardInterrupt:
            pass  # Ctrl-C or SIGTERM: a clean stop, outputs still written
        except RuntimeError as e:  # a firmware process died or hung (FirmwareError): stop, say so, keep the log
            if not args.firmware:
                raise
            failure = str(e)
        status.done()
        files = bridge.write_outputs(Path(args.out)) if args.out else []
    finally:
        bridge.close()
    summary: dict[str, object] = {**bridge.stats.summary()}
    if args.firmware:
        summary["datagrams_received"] = float(getattr(bridge, "datagrams_received", 0))
        summary["datagrams_dropped"] = 0.0  # the firmware parses them itself
        if failure:
            summary["failure"] = failure
    else:
        summary["datagrams_dropped"] = float(sum(e.counters.dropped for e in bridge.endpoints))
        summary["datagrams_received"] = float(sum(e.counters.received for e in bridge.endpoints))
        summary["modules"] = [bridge.module_counters(i) for i in range(len(bridge.modules))]
    summary["radios"] = bridge.stats.radios
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"hmodquad bridge: {summary['simulated_s']:.1f} s simulated; steps late p50 {summary['late_p50_us']:.0f} us, "
              f"p99 {summary['late_p99_us']:.0f} us; headroom {summary['headroom']:.0f}x real time; "
              f"{summary['datagrams_dropped']:.0f} of {summary['datagrams_received']:.0f} datagrams dropped")  # fmt: skip
        for r in bridge.stats.radios:
            print(f"  radio {r['radio']}: busy {100 * float(r['utilisation']):.0f} %, {r['broadcasts']} broadcasts, "  # type: ignore[arg-type]
                  f"{r['unicasts']} unicasts, {r['polls']} polls, {r['retransmits']} retransmissions, "
                  f"{r['queue_drops']} dropped (queue full), {r['failed']} given up")  # fmt: skip
        for f in files:
            print(f"  wrote {f}")
    if failure:
        print(f"hmodquad: error: {failure}", file=sys.stderr)
        return 1
    return 0


# ---- CAN: hmodquad sim --link can, hmodquad fly --uris can://..., hmodquad decode (docs/can.md) ----


def _add_can_sim_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link", choices=("radio", "can"), default="radio",
                   help="the modules' link: the simulated radio (default) or a simulated CAN FD bus (docs/can.md)")  # fmt: skip
    p.add_argument("--can-bitrate", metavar="BPS", help="with --link can: nominal bit rate, bit/s (default 1M)")
    p.add_argument("--can-data-bitrate", metavar="BPS", help="with --link can: CAN FD data bit rate, bit/s (default 5M)")
    p.add_argument("--can-log", metavar="FILE", help="with --link can: write the bus traffic to FILE (.log candump, .asc, .blf)")


def _sim_link(args: argparse.Namespace) -> dict[str, object]:
    """run()'s keyword arguments for --link: nothing for the radio, the bus (and its log) for CAN."""
    from .can_transport import CanUriError, check_log_path, parse_can_uri

    given = [o for o, v in (("--can-bitrate", args.can_bitrate), ("--can-data-bitrate", args.can_data_bitrate),
                            ("--can-log", args.can_log)) if v is not None]  # fmt: skip
    if args.link != "can":
        if given:
            raise CliError(f"{given[0]} needs --link can")
        return {}
    from .sim.can_bus import BusTiming
    from .sim.can_network import CanLink

    query = "&".join(f"{k}={v}" for k, v in (("bitrate", args.can_bitrate or "1M"), ("data_bitrate", args.can_data_bitrate or "5M")))
    try:
        uri = parse_can_uri(f"can://virtual/sim?{query}")
        if args.can_log is not None:
            check_log_path(args.can_log)
    except CanUriError as e:
        raise CliError(str(e).replace("can://virtual/sim?" + query + ": ", "--link can: ")) from e
    timing = BusTiming(uri.bitrate or 1_000_000, uri.data_bitrate)
    return {"can": CanLink.ideal(timing) if args.ideal else CanLink(timing), "can_log": args.can_log}


def _print_can_sim(m: dict[str, float]) -> None:
    print(f"  CAN bus load {100 * m['can_bus_load']:.1f} %, {m['can_frames']:.0f} frames; host -> module "
          f"p50 {m['can_host_to_module_p50_us']:.0f} us, p99 {m['can_host_to_module_p99_us']:.0f} us")  # fmt: skip
    print(f"  module clocks: skew p50 {m['clock_skew_p50_us']:.0f} us, p99 {m['clock_skew_p99_us']:.0f} us")


def _fly_can_uri(uris: list[str], args: argparse.Namespace) -> str | None:
    """The can:// URI when --uris names a CAN bus (then exactly one, for every module), else None."""
    from .can_transport import CanUriError, check_log_path, parse_can_uri

    can_uris = [u for u in uris if u.startswith("can:")]
    if not can_uris:
        if args.can_log is not None:
            raise CliError("--can-log needs a can:// URI in --uris")
        return None
    if len(uris) != 1:
        raise CliError(f"--uris: a CAN bus is one URI for the whole structure (modules by index), got {len(uris)} URIs")
    try:
        parse_can_uri(uris[0])
        if args.can_log is not None:
            check_log_path(args.can_log)
    except CanUriError as e:
        raise CliError(f"--uris: {e}") from e
    return uris[0]


def _open_can(uri: str, spec: StructureSpec, args: argparse.Namespace) -> object:
    from .can_transport import CanTransport

    return CanTransport.open(uri, len(spec.modules), log=args.can_log)


def cmd_decode(args: argparse.Namespace) -> int:
    from .can_log import read_log, summary

    frames = []
    for f in read_log(args.file):
        frames.append(f)
        if not args.json:
            print(f.describe())
    s = summary(frames)
    if args.json:
        json.dump({"summary": s, "frames": [{"t_s": f.t_s, "id": f.arbitration_id, "route": f.route,
                   "type": type(f.message).__name__ if f.message else None,
                   "message": f.message.__dict__ if f.message else None, "note": f.note} for f in frames]},
                  sys.stdout, default=lambda b: b.hex() if isinstance(b, bytes) else str(b))  # fmt: skip
        sys.stdout.write("\n")
    else:
        kinds = ", ".join(f"{k} {v}" for k, v in s["messages"].items())  # type: ignore[union-attr]
        print(f"{args.file}: {s['frames']} frames over {s['span_s']:.3f} s: {kinds or 'no messages'}; "
              f"{s['error_frames']} error frames, {s['undecoded']} not decoded")  # fmt: skip
    return 0


def _add_decode_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    dec = sub.add_parser("decode", help="print a CAN log (.log, .asc, .blf) as protocol messages",
                         **_page("Print a CAN bus log (candump .log, Vector .asc or .blf, as hmodquad fly --can-log, hmodquad "
                                 "sim --link can --can-log or any CAN tool writes them) one frame a line: time (s), identifier, "
                                 "priority class, who to whom, the protocol message; then a summary. Exit 2 for a missing, "
                                 "unknown or damaged file.", "docs/can.md#logs"))  # fmt: skip
    dec.add_argument("file", help="a log written by hmodquad fly --can-log, hmodquad sim --can-log or any CAN tool")
    dec.add_argument("--json", action="store_true", help="print one JSON object: a summary and every frame")
    dec.set_defaults(func=cmd_decode)


def cmd_motor_fit(args: argparse.Namespace) -> int:
    from .motor_fit import MotorFitError, fit, read_samples, report, to_json

    if args.idle is not None and not 0.0 <= args.idle < 1.0:
        raise CliError(f"--idle: the idle command lies in [0, 1), got {args.idle:g}")
    if args.voltage_ref is not None and not args.voltage_ref > 0.0:
        raise CliError(f"--voltage-ref must be > 0 V, got {args.voltage_ref:g}")
    try:
        samples = read_samples(args.csv)
        if args.voltage_ref is not None and samples.voltage_v is None:
            raise CliError(f"--voltage-ref: {args.csv} has no voltage_V column")
        result = fit(samples, idle=args.idle, v_ref=args.voltage_ref, source=args.csv)
    except MotorFitError as e:
        raise CliError(str(e)) from e
    if args.json:
        json.dump(to_json(result), sys.stdout)
        sys.stdout.write("\n")
    else:
        print(report(result, args.csv))
    return 0


def _add_world_options(p: argparse.ArgumentParser) -> None:
    """The simulated world's options, the same for hmodquad sim and hmodquad bridge."""
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed of the imperfections (default 0)")
    p.add_argument("--ideal", action="store_true",
                   help="turn every imperfection off (--true-thrust-curve and --battery still apply)")  # fmt: skip
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="one Imperfections field, after --ideal, e.g. mass_error=0.1 (repeatable; docs/campaigns.md)")  # fmt: skip
    p.add_argument("--fail-rotor", action="append", default=[], metavar="MODULE:ROTOR@T",
                   help="stop a rotor in the simulated world: 1-based module, rotor 1-4 (M1-M4), at T s of the "
                        "log's time (repeatable)")  # fmt: skip
    p.add_argument("--true-thrust-curve", metavar="C0,C1,C2",
                   help="every rotor's true thrust, N at the command u: c0 + c1 u + c2 u^2 (default: the configured "
                        "curve; not for a CF2); docs/actuators.md")  # fmt: skip
    p.add_argument("--battery", type=float, metavar="CHARGE",
                   help="fly on a LiPo charged to this fraction (0..1] that sags with charge and current "
                        "(default: an ideal supply); needs a board in the structure file; docs/actuators.md")  # fmt: skip


MAX_FAIL_S = 1e9  # s: far beyond any run, and within the world's uint64 microseconds


def _rotor_failures(args: argparse.Namespace, n_modules: int, duration_s: float | None) -> list[tuple[int, int, float]]:
    """--fail-rotor MODULE:ROTOR@T as (0-based module, 0-based rotor, t s), T within the run (duration_s,
    when the run has one): a later time would stop nothing, and one beyond 2^64 us would wrap to the start."""
    out = []
    for text in args.fail_rotor:
        m = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*@\s*([0-9.eE+-]+)\s*", text)
        if not m:
            raise CliError(f"--fail-rotor {text!r}: expected MODULE:ROTOR@T, e.g. 2:1@5")
        module, rotor, t = int(m.group(1)), int(m.group(2)), float(m.group(3))
        if not 1 <= module <= n_modules:
            raise CliError(f"--fail-rotor {text!r}: module {module} outside 1..{n_modules}")
        if not 1 <= rotor <= 4:
            raise CliError(f"--fail-rotor {text!r}: rotor {rotor} outside 1..4 (M1..M4)")
        if not (math.isfinite(t) and t >= 0.0):
            raise CliError(f"--fail-rotor {text!r}: the time must be a finite number of seconds >= 0")
        if duration_s is not None and t >= duration_s:
            raise CliError(f"--fail-rotor {text!r}: {t:g} s is not within the run (--duration {duration_s:g} s)")
        if t >= MAX_FAIL_S:
            raise CliError(f"--fail-rotor {text!r}: {t:g} s is beyond any run (at most {MAX_FAIL_S:g} s)")
        out.append((module - 1, rotor - 1, t))
    return out


def _imperfections(args: argparse.Namespace) -> Imperfections:
    """--ideal, --set and the actuator options as the simulated world's Imperfections (spec-free, so a
    campaign's replay command reads back as its run; _check_actuators then holds them to the file)."""
    from dataclasses import replace

    from .sim.overrides import OverrideError, apply_imperfections, parse_assignments
    from .sim.world import Imperfections  # numpy and the simulator only for the commands that simulate

    try:
        imp = apply_imperfections(Imperfections.ideal() if args.ideal else Imperfections(), parse_assignments(args.set, gains=False))
    except OverrideError as e:
        raise CliError(f"--set {e}") from None
    if args.true_thrust_curve is not None:
        imp = replace(imp, true_thrust_curve=_true_thrust_curve(args.true_thrust_curve))
    if args.battery is not None:
        if not 0.0 < args.battery <= 1.0:
            raise CliError(f"--battery: a state of charge in (0, 1], got {args.battery:g}")
        imp = replace(imp, battery_charge=args.battery)
    return imp


def _check_actuators(imp: Imperfections, spec: StructureSpec) -> Imperfections:
    """The actuator options against the structure file's boards."""
    from .boards import BOARDS

    if imp.battery_charge is not None:
        boardless = [m.name for m in spec.modules if m.params.board is None]
        if boardless:
            raise CliError(f"--battery: module {boardless[0]!r} has no board (give board: bolt or cf2 in the structure "
                           "file); the ideal actuator has no battery")  # fmt: skip
    if imp.true_thrust_curve is not None:
        for m in spec.modules:
            if m.params.board is not None and BOARDS[m.params.board].compensated:
                raise CliError(f"--true-thrust-curve: module {m.name!r} is a {m.params.board}, whose thrust is its "
                               "firmware's motor-voltage fit (battery compensation), not a curve in u")  # fmt: skip
    return imp


def _true_thrust_curve(text: str) -> tuple[float, float, float]:
    from .motor import curve_problem

    try:
        curve = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CliError(f"--true-thrust-curve: {text!r} is not three numbers c0,c1,c2 (N)") from None
    if len(curve) != 3:
        raise CliError(f"--true-thrust-curve: {text!r} is not three numbers c0,c1,c2 (N)")
    problem = curve_problem(curve)
    if problem is not None:
        raise CliError(f"--true-thrust-curve: {problem}")
    return curve  # type: ignore[return-value]


def _gains(args: argparse.Namespace) -> Gains | None:
    """--gain NAME=VALUE over the module runtime's defaults; None when none is given."""
    from .control import Gains
    from .sim.overrides import OverrideError, apply_gains, parse_assignments

    try:
        values = parse_assignments(args.gain, gains=True)
        return apply_gains(Gains.default(), values) if values else None
    except OverrideError as e:
        raise CliError(f"--gain {e}") from None


UNITS = "Units: lengths m, masses kg, angles deg (rad inside), times s unless the option says ms or us."
EPILOG = f"""{UNITS}
Exit codes: 0 done, 1 a flight stopped early, 2 bad arguments or input (one line says which), 130 Ctrl-C,
143 SIGTERM (which stops every command the way Ctrl-C does).

Reference (in the repository's docs/ folder):
  docs/structure-files.md   structure files, every key, unit and check; design
  docs/simulator.md         sim: trajectories, imperfections, outputs
  docs/campaigns.md         sweep: campaign files, Dask, the cache, --set and --gain
  docs/flying.md            bridge and fly: the real-flight runbook, motion capture
  docs/runtime.md           what each module does: modes, limits, failsafes
  docs/can.md               a CAN bus: fly over can://, sim --link can, decode, joining a board
  docs/actuators.md         motor curves, boards, the battery, motor-fit and calibration
  docs/README.md            every page"""


def _page(text: str, page: str) -> dict[str, Any]:
    """A subcommand's description and epilog: what it does, the units, the docs page to read."""
    return {"description": textwrap.fill(text, 79), "epilog": f"{UNITS}\nReference: {page}",
            "formatter_class": argparse.RawDescriptionHelpFormatter}  # fmt: skip


def parser() -> argparse.ArgumentParser:
    from .fly import SILENCE_MAX_S, SILENCE_MIN_S, FlyOptions

    p = argparse.ArgumentParser(prog="hmodquad", description="H-ModQuad modular multi-rotors: design, simulate and fly structures of modules.",
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("design", help="analyse a structure: DOF, F-frame, design matrix, hover margin",
                       **_page("Analyse a structure: DOF, ranks, singular values, the F-frame, A, mass (kg), centre of mass (m), "
                               "inertia (kg m^2), the hover margin (rotor thrust as a fraction of max thrust), each module's balance.",
                               "docs/structure-files.md"))  # fmt: skip
    d.add_argument("structure", help="a preset (" + ", ".join(("helix4", "rect5", "rect6")) + ") or a YAML structure file (docs/structure-files.md)")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    d.set_defaults(func=cmd_design)
    sm = sub.add_parser("sim", help="fly a structure in simulation with its compiled modules and the commander",
                        **_page("Fly a whole session in simulation: configure, sync, arm, start and land the compiled modules over "
                                "simulated radio and motion capture, with the default imperfections unless --ideal. Ctrl-C or SIGTERM in flight "
                                "writes what was flown (exit 130, 143).",
                                "docs/simulator.md"))  # fmt: skip
    sm.add_argument("experiment", nargs="?", choices=("helix4", "rect5", "rect6"), help="one of the paper's experiments")
    sm.add_argument("--structure", help="a preset or a YAML structure file (with --trajectory; docs/structure-files.md)")
    sm.add_argument("--trajectory", help="NAME:key=value,... e.g. circle:z=1,radius=0.5,period=8 (m, s, deg, deg/s; "
                                         "docs/simulator.md#trajectories)")  # fmt: skip
    sm.add_argument("--pitch", type=float, default=0.0, metavar="DEG", help="rect5's pitch reference, deg (the paper flies 0 and -5)")
    sm.add_argument("--duration", type=float, metavar="S", help="s of flight after the start (default: the experiment's, else 20)")
    _add_world_options(sm)
    _add_can_sim_options(sm)
    sm.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                    help="a gain: kp, kv, kR, kw, ki (all axes) or one axis, e.g. ki_z=3 (1/s^2, 1/s, 1/s^3; repeatable; docs/campaigns.md)")  # fmt: skip
    sm.add_argument("--force", action="store_true",
                    help="fly a trajectory even if the rotors cannot give the wrench it needs somewhere (refused otherwise)")  # fmt: skip
    sm.add_argument("--radios", type=int, default=1, metavar="N",
                    help="simulated Crazyradios serving the modules, in blocks (default 1; docs/radio.md)")
    sm.add_argument("--unicast", action="store_true", help="beacons and poses to each module instead of one broadcast per radio")
    sm.add_argument("--pose-hz", type=float, default=120.0, metavar="HZ",
                    help="the most motion-capture poses per second relayed to the modules (default 120)")
    sm.add_argument("--streams", choices=("c", "python"), default="c",
                    help="where the commander's in-flight streams run: c, inside the simulator's loop (default), or "
                         "python, in the commander (the same flight, bit for bit, slower; docs/simulator.md#the-fast-path)")  # fmt: skip
    sm.add_argument("--out", help="folder for log.csv, metrics.json and the plots")
    sm.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    sm.set_defaults(func=cmd_sim)
    b = sub.add_parser("bridge", help="serve simulated modules as Crazyflie endpoints on UDP, paced to the wall clock",
                       **_page("Serve the simulated structure's modules as Crazyflie endpoints on UDP that stock cflib (and hmodquad fly) "
                               "connects to, paced to the wall clock; Ctrl-C or SIGTERM stops it and writes --out.",
                               "docs/flying.md#without-hardware-hmodquad-bridge"))  # fmt: skip
    b.add_argument("structure", help="a preset or a YAML structure file")
    b.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    b.add_argument("--port", type=int, default=19850, help="module i listens on PORT + i (default 19850, cflib's UDP scan)")
    b.add_argument("--mocap-out", help="publish the simulated motion capture as MAVLink ATT_POS_MOCAP, e.g. udpout:127.0.0.1:14550")
    b.add_argument("--no-arming", action="store_true",
                   help="motors spin without platform arming (default: as each module's board: a CF2 needs none, a Bolt "
                        "or a module without a board does)")  # fmt: skip
    b.add_argument("--firmware", help="the firmware in the loop: a `make sitl` build (build/sitl/hmodquad-sitl), one process "
                   "per module answering CRTP itself (docs/sitl.md)")  # fmt: skip
    b.add_argument("--duration", type=float, metavar="S", help="stop after this many s of wall-clock time (default: run until Ctrl-C or SIGTERM)")
    b.add_argument("--radios", type=int, default=1, metavar="N",
                   help="Crazyradios serving the modules, in blocks (default 1); each has a broadcast endpoint on "
                        "the port after the modules' (docs/radio.md)")  # fmt: skip
    _add_world_options(b)
    b.add_argument("--out", help="folder for log.csv, metrics.json and the plots, written when it stops")
    b.add_argument("--json", action="store_true", help="print the timing summary as one JSON object")
    b.set_defaults(func=cmd_bridge)
    mf = sub.add_parser("motor-fit", help="fit a rotor's thrust curve (N at the command u) from thrust-stand samples",
                        **_page("Fit a rotor's thrust curve T(u) = c0 + c1 u + c2 u^2 (N at the board's command u in [0, 1]) "
                                "from thrust-stand samples, with the residual and, given voltages (V), thrust's dependence on "
                                "the battery; prints the structure file's motor block.",
                                "docs/actuators.md#calibrating-a-bolt-module"))  # fmt: skip
    mf.add_argument("csv", help="a CSV with a header: command (0..1), thrust_N (N), and optionally voltage_V (V)")
    mf.add_argument("--idle", type=float, metavar="U",
                    help="the board's idle command (0..1): samples below it are left out and it goes in the block")  # fmt: skip
    mf.add_argument("--voltage-ref", type=float, metavar="V",
                    help="with voltage_V: the voltage (V) whose curve is printed (default: the samples' median)")  # fmt: skip
    mf.add_argument("--json", action="store_true", help="print the fit as one JSON object")
    mf.set_defaults(func=cmd_motor_fit)
    f = sub.add_parser("fly", help="fly a structure of real (or bridged) modules under motion capture",
                       **_page("Fly a structure of real (or bridged) modules running the app: connect, configure, take off, fly the "
                               "trajectory, land, disarm; on any failure land and disarm. Exit 0 landed, 1 stopped early (or not flown: a motor "
                               "failed --prop-test), "
                               "2 bad arguments, a module that does not connect or a CAN bus-off before the flight, "
                               "3 the CAN bus lost in flight (the modules fail safe on their own), 130 Ctrl-C, "
                               "143 SIGTERM (both land first).",
                               "docs/flying.md"))  # fmt: skip
    f.add_argument("structure", help="a preset or a YAML structure file")
    f.add_argument("--uris", required=True, help="one cflib URI per module, in module order, comma-separated; or one can://INTERFACE/CHANNEL for the whole structure (docs/can.md)")
    f.add_argument("--mocap", required=True,
                   help="mavlink:udpin:HOST:PORT or motioncapture:TYPE:key=value,...:BODY (docs/flying.md#motion-capture)")  # fmt: skip
    f.add_argument("--mocap-latency-ms", type=float, default=0.0, metavar="MS",
                   help="the mocap system's latency in ms, subtracted from arrival times (default 0)")  # fmt: skip
    f.add_argument("--trajectory", help="NAME:key=value,... as in hmodquad sim (default: the preset's)")
    f.add_argument("--duration", type=float, metavar="S", help="s of trajectory after the take-off (default: the preset's, else 20)")
    f.add_argument("--takeoff", type=float, default=3.0, metavar="S", help="s from the floor to the trajectory's start (default 3)")
    f.add_argument("--silence", type=float, default=FlyOptions.silent_s, metavar="S",
                   help="stop the flight when a module has not been heard for S s: its link or its board gone (default "
                        f"0.5: 2.5 STATUS periods; {SILENCE_MIN_S:g}..{SILENCE_MAX_S:g}; docs/flying.md)")  # fmt: skip
    f.add_argument("--connect-timeout", type=float, default=20.0, metavar="S", help="s to wait for each module's link (default 20)")
    f.add_argument("--cache", help="cflib TOC cache folder (default ~/.cache/hmodquad/cflib-toc)")
    f.add_argument("--can-log", metavar="FILE", help="with a can:// URI: write the bus traffic to FILE (.log candump, .asc, .blf)")
    f.add_argument("--force", action="store_true",
                   help="fly a trajectory even if the rotors cannot give the wrench it needs somewhere (refused otherwise)")  # fmt: skip
    f.add_argument("--unicast", action="store_true",
                   help="send beacons and poses to each module, even where one broadcast would reach them all (docs/radio.md)")
    f.add_argument("--pose-hz", type=float, default=120.0, metavar="HZ",
                   help="the most motion-capture poses per second relayed to the modules (default 120)")
    f.add_argument("--out", help="folder for flight.json, flight.csv and position_error.png")
    f.add_argument("--json", action="store_true", help="print the flight report as one JSON object")
    f.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE",
                   help="set a controller gain on every module before arming, as hmodquad sim --gain (e.g. kiR_x=400; "
                        "written to the hmqGain parameters, checked whole first; they stay until the boards reboot)")  # fmt: skip
    f.add_argument("--prop-test", action="store_true",
                   help="first run the firmware's propeller test on every module (as hmodquad prop-test); a motor that "
                        "fails it: not flown, exit 1")  # fmt: skip
    from .prop_test_command import add_prop_test_options, add_prop_test_parser  # the propeller test's own file

    add_prop_test_options(f, "prop-test-")
    f.set_defaults(func=cmd_fly)
    _add_decode_parser(sub)
    from .sweep_command import add_sweep_parser  # the campaign command lives in its own file

    add_sweep_parser(sub)
    add_prop_test_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        with sigterm_as_interrupt():  # a process manager's SIGTERM stops every command the way Ctrl-C does
            return int(args.func(args))
    except (CliError, StructureFileError, TrajectoryError, CommanderError, TransportError, CanLogError) as e:
        print(f"hmodquad: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as e:
        detail = f" {e}" if str(e) else ""  # where it stopped and what it left (board_gains: the gains written)
        print(f"hmodquad: interrupted ({stopped_by(e)}){detail}", file=sys.stderr)
        return exit_code(e)
    except BrokenPipeError:
        # the reader (`| head`) went away: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    # run as the package's module, not as __main__: the commands in their own files (sweep_command.py,
    # prop_test_command.py) raise hmodquad.cli's CliError, which a second copy of this file would not catch
    from hmodquad.cli import main as package_main

    sys.exit(package_main())

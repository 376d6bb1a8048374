"""One simulated flight: a structure, a trajectory, the compiled modules, the commander.

The run is what a real session would be: the commander configures every
module, uploads the trajectory, synchronises the clocks, arms and starts them
at one structure time while relaying motion capture, over simulated radio
links; the structure starts at rest, hovering at the trajectory's start pose.
The log has one row per control step (500 Hz) from the start time on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hmodquad.control import Controller, Gains, State
from hmodquad.loopback import CONTROL_PERIOD_US, Link
from hmodquad.protocol import MODES
from hmodquad.radio import RadioParams
from hmodquad.runtime import ModuleRuntime, RuntimeStatus
from hmodquad.streams import StreamRates
from hmodquad.structure import Structure, StructureSpec, build
from hmodquad.trajectory import Trajectory
from hmodquad.transport import Transport

from .physics import matrix_to_quat, quat_to_matrix
from .cradio import ChannelStats
from .cworld import CWorld, reference_positions
from .fast_streams import FastStreams, SimCommander, fast_path_refusal
from .transport import SimTransport
from .world import Imperfections, radio_links

if TYPE_CHECKING:
    from .can_network import CanLink, CanNetwork

METRICS_AFTER_S = 1.0  # metrics ignore the first second (the start's transient)
START_DELAY_S = 0.3
COLLECT_EVERY = 10  # pumps of 0.1 s between two reads of the C loop's log (it keeps 32 s)
FLYING = MODES.index("flying")
STREAMS = ("c", "python")  # where the commander's in-flight streams run (sim/fast_streams.py)


class SimInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during the flight: what was flown until then, as a SimResult (the cause is the interrupt)."""

    def __init__(self, result: SimResult) -> None:
        super().__init__()
        self.result = result


@dataclass
class SimResult:
    structure: Structure
    trajectory: Trajectory
    columns: dict[str, np.ndarray]
    metrics: dict[str, float]
    modes: list[str] = field(default_factory=list)  # as the commander last heard them
    modules: list[RuntimeStatus] = field(default_factory=list)  # each module's own status at the end
    # (module, rotor bits, t in the log's time) of every ROTOR_REPORT the commander heard
    rotor_reports: list[tuple[int, int, float]] = field(default_factory=list)
    radios: list[ChannelStats] = field(default_factory=list)  # each simulated radio's statistics
    can_log_error: str | None = None  # why the simulated bus's log stopped (a full disk), if it did
    mocap_rejected: int = 0  # poses the commander could not send (out of the packet's +-32.767 m, not finite)
    streams: str = "python"  # where the commander's streams ran: "c" (the loop's) or "python"
    streams_note: str | None = None  # why they ran in Python when C was asked for
    # what the C streams sent and kept, the wall-clock time inside the loop (session, flight) (c only)
    stream_counts: dict[str, float] = field(default_factory=dict)
    # with run(..., time_modules=True): the CPU time inside every module's steps over the session, and their
    # number; the same for the packets the radio delivered to them (hmq_module_receive)
    module_step_s: float | None = None
    module_steps: int = 0
    module_rx_s: float | None = None
    module_rx: int = 0
    # the longest the commander went without a packet from each module, from the ARM to the end (us)
    silence_max_us: list[int] = field(default_factory=list)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle between stacks of rotation matrices."""
    tr = np.einsum("nij,nij->n", Ra, Rb)  # trace(Ra^T Rb)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0)))


def run(
    spec: StructureSpec,
    trajectory: Trajectory,
    duration_s: float,
    *,
    imperfections: Imperfections | None = None,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    during: Callable[[float, CWorld], None] | None = None,
    gains: Gains | None = None,
    can: CanLink | None = None,
    can_log: str | Path | None = None,
    check: bool = False,
    fail_rotors: Sequence[tuple[int, int, float]] = (),
    announce: bool = True,
    radios: int = 1,
    broadcast: bool = True,
    pose_hz: float = 120.0,
    radio: RadioParams | None = None,
    streams: str = "c",
    time_modules: bool = False,
) -> SimResult:
    """Fly `trajectory` for duration_s seconds with the default imperfections unless told otherwise.

    progress gets the fraction flown; during(t, world) is called every 0.1 s of flight (t from the
    start, s) and may change the world, e.g. switch the motion capture off; gains replace every
    module's defaults; check: the commander evaluates the program against what the rotors can give
    first (hmodquad sim does it itself, before building the world); fail_rotors: (module, rotor,
    t) with 0-based module and rotor (M1..M4 = 0..3) and t in the log's time (s from the start): the
    rotor stops in the simulated world then; announce: the commander announces what the modules
    report (else they fly on with the rotor in their allocation, as the paper's law would); radios: how
    many simulated Crazyradios serve the modules (contiguous blocks), radio their figures (default: a
    Crazyradio's, docs/radio.md); broadcast: beacons and poses as one broadcast per radio (else one unicast
    per module); pose_hz: the most motion-capture poses relayed per second; streams: "c" runs the
    commander's waiting (beacons, pose relay, the STATUS it only stores) inside the C loop
    (sim/fast_streams.py; the same flight bit for bit), "python" in the commander; a session the C
    streams cannot serve (the CAN bus) runs them in Python and says why in result.streams_note. Ctrl-C or
    SIGTERM during the flight raises SimInterrupted with what was flown (its metrics gain flown_s) once
    more than the first second is in the log; before that, the interrupt itself. time_modules (for the
    benchmark): the loop times every module's step and every packet it hands a module (the thread's CPU
    time, the timer's own share taken off; the loop runs several times slower), in result.module_step_s,
    module_steps, module_rx_s and module_rx.
    """
    if streams not in STREAMS:
        raise ValueError(f"streams must be one of {', '.join(STREAMS)}, got {streams!r}")
    imp = Imperfections() if imperfections is None else imperfections
    structure = build(spec)
    trajectory.validate(structure.dof)
    wall0 = time.perf_counter()
    r0 = trajectory.evaluate(0.0)
    _, out0 = Controller(structure).thrusts(State.at_rest(r0.pos), r0)
    world = CWorld(structure, r0.pos, matrix_to_quat(out0.R_des @ structure.R_SF.T), imperfections=imp, seed=seed,
                   radios=radios, radio=radio)
    world._w.time_modules = time_modules
    links = radio_links(imp, len(spec.modules), seed)
    transport, modules, network = _connect(world, links, can, can_log, seed, broadcast)
    if gains is not None:  # the firmware takes them as parameters; here straight into each runtime
        for module in modules:
            module.set_gains(gains)
    commander = SimCommander(transport, spec, mocap=world.mocap, rates=StreamRates(pose_hz=pose_hz))
    commander.plan_streams()  # the streams fitted to the radios; refuses a flight that cannot fit
    note = fast_path_refusal(transport, world, commander) if streams == "c" else None
    if streams == "c" and note is None:
        commander.fast_streams = FastStreams(world, transport, commander)
    commander.configure()
    commander.upload_program([(0.0, trajectory)], check=check, horizon_s=duration_s)
    commander.sync(2.0)
    commander.watch_silence()
    commander.arm()
    commander.auto_announce = announce
    start_us = commander.start(START_DELAY_S)
    for module, rotor, t_fail in fail_rotors:
        world.fail_rotor(4 * module + rotor, start_us + int(t_fail * 1e6))
    end_us = start_us + int(duration_s * 1e6)
    world.drain_log()  # the setup is not part of the log
    chunks: list[np.ndarray] = []
    n_rotors = len(structure.max_thrust)
    n_modules = len(spec.modules)

    def collect() -> None:
        steps = world.drain_log()
        t_step = steps["t_us"].astype(np.int64) - CONTROL_PERIOD_US  # the log stamps the end of each step
        keep = (t_step >= start_us) & (t_step < end_us)
        if not chunks:  # the log starts with the first step every module controls
            per_module = steps["command"][:, :n_rotors].reshape(len(steps), -1, 4)
            all_on = (per_module > 0).any(axis=2).all(axis=1)
            flying = np.flatnonzero(keep & (steps["mode0"] == FLYING) & all_on)
            keep &= np.arange(len(steps)) >= (flying[0] if len(flying) else len(steps))
        s = steps[keep]
        if len(s):
            t = (t_step[keep] - start_us) / 1e6
            chunks.append(np.column_stack([t, s["pos"], s["quat"], s["att_ref"], s["command"][:, :n_rotors],
                                           s["vbat"][:, :n_modules]]))  # fmt: skip

    flight_wall0, flight_sim0 = time.perf_counter(), transport.now_us()
    fast = commander.fast_streams
    flight_loop0 = (fast.loop_wall_s, fast.loop_cpu_s) if fast is not None else (0.0, 0.0)
    clocks: list[list[int]] = []  # each module's structure time at one step, and that step's host time
    interrupted: KeyboardInterrupt | None = None
    pose_ages: list[int] = []  # us, the truth
    pumps = 0
    try:
        while transport.now_us() < end_us:
            commander.pump(min(0.1, (end_us - transport.now_us()) / 1e6))
            pumps += 1
            if pumps % COLLECT_EVERY == 0:
                collect()
            readings = [m.clock_reading() for m in modules]  # (structure time, oldest pose age), us
            host_us = world.next_step_us - CONTROL_PERIOD_US
            clocks.append([t for t, _ in readings] + [host_us])
            # the oldest pose on arrival in each module's current STATUS interval, less its clock's error
            pose_ages.extend(age - (t - host_us) for t, age in readings if age)
            t_flown = (transport.now_us() - start_us) / 1e6
            if during is not None:
                during(t_flown, world)
            if progress is not None:
                progress(min(1.0, max(0.0, t_flown / duration_s)))
        collect()
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: keep what was flown, if there is enough for metrics
        interrupted = e
        collect()
        if not chunks or chunks[-1][-1, 0] <= METRICS_AFTER_S:
            if network is not None:
                network.close()
            raise
    simulated_s = transport.now_us() / 1e6
    wall_s = time.perf_counter() - wall0
    flight_sim_s = (transport.now_us() - flight_sim0) / 1e6
    flight_rtf = flight_sim_s / (time.perf_counter() - flight_wall0)
    flight_loop = (fast.loop_wall_s - flight_loop0[0], fast.loop_cpu_s - flight_loop0[1]) if fast is not None else (0.0, 0.0)
    commander.refresh_status()

    logged = np.concatenate(chunks)
    reference = reference_positions(trajectory, logged[:, 0])  # the same C function the modules evaluate
    data = np.column_stack([logged[:, :8], reference, logged[:, 8:]])
    names = ["t", "x", "y", "z", "qw", "qx", "qy", "qz", "x_ref", "y_ref", "z_ref", "qw_ref", "qx_ref", "qy_ref", "qz_ref"]
    names += [f"u{k // 4 + 1}_{k % 4 + 1}" for k in range(n_rotors)]  # module i, rotor M1..M4, N
    names += [f"vbat{i + 1}" for i in range(n_modules)]  # V, module i's battery at its terminals
    columns = {name: data[:, k] for k, name in enumerate(names)}
    result = SimResult(structure, trajectory, columns, metrics(columns, structure, simulated_s, wall_s), commander.modes())
    result.metrics["flight_realtime_factor"] = float(flight_rtf)  # the flight alone, without set-up and sync
    result.metrics.update(_clock_metrics(np.array(clocks, dtype=np.int64)))
    if pose_ages:
        result.metrics["pose_age_p50_ms"] = float(np.percentile(pose_ages, 50)) / 1e3
        result.metrics["pose_age_p99_ms"] = float(np.percentile(pose_ages, 99)) / 1e3
    result.modules = [m.status() for m in modules]
    result.streams = "c" if commander.fast_streams is not None else "python"
    result.streams_note = note
    result.mocap_rejected = commander.mocap_rejected
    result.silence_max_us = [commander.longest_silence_us(i) or 0 for i in range(len(spec.modules))]
    if commander.fast_streams is not None:
        result.stream_counts = vars(commander.fast_streams.counts())
        result.stream_counts["flight_loop_wall_s"], result.stream_counts["flight_loop_cpu_s"] = flight_loop
        result.stream_counts["flight_simulated_s"] = flight_sim_s
    if network is None:
        result.radios = world.channel_stats()
    else:
        result.metrics.update(network.figures())
        network.close()
        result.can_log_error = network.log_error
    if time_modules:
        result.module_step_s, result.module_steps = world._w.module_step_ns / 1e9, int(world._w.module_steps)
        result.module_rx_s, result.module_rx = world._w.module_rx_ns / 1e9, int(world._w.module_rx)
    result.rotor_reports = [(i, r.rotors, (t_us - start_us) / 1e6) for i, r, t_us in commander.rotor_reports]
    for module, rotor, t_fail in fail_rotors:  # how long the owner took to report it
        heard = [t for i, bits, t in result.rotor_reports if i == module and bits >> rotor & 1 and t >= t_fail]
        result.metrics.setdefault("detect_latency_s", float(heard[0] - t_fail) if heard else float("nan"))
    if interrupted is not None:
        result.metrics["flown_s"] = float(columns["t"][-1])
        raise SimInterrupted(result) from interrupted
    return result


def _connect(world: CWorld, links: list[Link], can: CanLink | None, can_log: str | Path | None,
             seed: int, broadcast: bool = True) -> tuple[Transport, list[ModuleRuntime], CanNetwork | None]:  # fmt: skip
    """The simulated radio (in C), or the modules on a simulated CAN bus with the host on python-can."""
    if can is None:
        if can_log is not None:
            raise ValueError("a CAN log needs the CAN bus")
        radio = SimTransport(world, links, broadcast=broadcast)
        return radio, radio.modules, None
    from .can_network import CanNetwork

    network = CanNetwork(world, links, can, seed=seed, log=can_log)
    return network.transport(), network.modules, network


def _clock_metrics(clocks: np.ndarray) -> dict[str, float]:
    """The modules' structure clocks during the flight, sampled at one step every 0.1 s: their spread, and
    their error against the host's clock (the reference)."""
    times, host = clocks[:, :-1], clocks[:, -1:]
    skew = times.max(axis=1) - times.min(axis=1)
    offset = np.abs(times - host)
    return {
        "clock_skew_p50_us": float(np.percentile(skew, 50)),
        "clock_skew_p99_us": float(np.percentile(skew, 99)),
        "clock_host_offset_p50_us": float(np.percentile(offset, 50)),
        "clock_host_offset_p99_us": float(np.percentile(offset, 99)),
    }


def metrics(columns: dict[str, np.ndarray], structure: Structure, simulated_s: float, wall_s: float) -> dict[str, float]:
    m = columns["t"] >= METRICS_AFTER_S
    pos = np.column_stack([columns[k][m] for k in ("x", "y", "z")])
    ref = np.column_stack([columns[k][m] for k in ("x_ref", "y_ref", "z_ref")])
    err = np.linalg.norm(pos - ref, axis=1)
    R_S = quat_to_matrix(np.column_stack([columns[k][m] for k in ("qw", "qx", "qy", "qz")]).T)
    R_ref = quat_to_matrix(np.column_stack([columns[k][m] for k in ("qw_ref", "qx_ref", "qy_ref", "qz_ref")]).T)
    R_S, R_ref = np.moveaxis(R_S, -1, 0), np.moveaxis(R_ref, -1, 0)  # (n, 3, 3)
    att = _angle_deg((R_S.reshape(-1, 3) @ structure.R_SF).reshape(R_S.shape), R_ref)  # one (3n x 3) product, not n
    thrust = np.column_stack([v[m] for k, v in columns.items() if k.startswith("u")])
    clipped = (thrust <= structure.min_thrust * (1 + 1e-5) + 1e-9) | (thrust >= structure.max_thrust * (1 - 1e-6))
    return {
        "pos_rmse_m": float(np.sqrt(np.mean(err**2))),
        "pos_max_m": float(err.max()),
        "att_rmse_deg": float(np.sqrt(np.mean(att**2))),
        "saturation_fraction": float(np.mean(clipped)),
        "realtime_factor": float(simulated_s / wall_s),
        "simulated_s": float(simulated_s),
        "wall_s": float(wall_s),
    }

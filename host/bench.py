"""``make bench``: the C core's timings plus the structure clock's accuracy, as one JSON object.

Clock figures come from the loopback transport: N in-process modules (the
compiled C), each with its own crystal drift (uniform +-100 ppm) and boot
offset, every packet delayed 1 ms + uniform [0, 3] ms and the commander's
sync() of the given length. Ground truth is the loopback's host clock.
"""

from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .commander import Commander
from .loopback import Link, LoopbackTransport
from .structure import ModuleSpec, StructureSpec


def clock_case(n_modules: int, broadcast: bool, sync_s: float, seeds: int) -> dict[str, Any]:
    skews, host_errors, reported = [], [], []
    for seed in range(seeds):
        rng = random.Random(seed)
        spec = StructureSpec(tuple(ModuleSpec.r_module(f"m{i}", (-0.12 * i, 0.0)) for i in range(n_modules)))
        links = [
            Link(latency_us=1000, jitter_us=3000, drift_ppm=rng.uniform(-100, 100), boot_offset_us=rng.randint(0, 10**9))
            for _ in range(n_modules)
        ]
        transport = LoopbackTransport(links, seed=seed, broadcast=broadcast)
        commander = Commander(transport, spec)
        commander.configure()
        reported.append(commander.sync(sync_s).skew_us)
        for _ in range(100):  # one second after sync, beacons continuing
            commander.pump(0.01)
            errors = [m.status().structure_time_us - transport.last_step_us for m in transport.modules]
            skews.append(max(errors) - min(errors))
            host_errors += [abs(e) for e in errors]
    return {
        "modules": n_modules,
        "beacons": "broadcast" if broadcast else "unicast",
        "sync_s": sync_s,
        "runs": seeds,
        "inter_module_skew_us": {"p50": float(np.percentile(skews, 50)), "p99": float(np.percentile(skews, 99))},
        "host_offset_us": {
            "p50": float(np.percentile(host_errors, 50)),
            "p99": float(np.percentile(host_errors, 99)),
            "max": float(max(host_errors)),
        },
        "commander_reported_skew_us_median": float(np.median(reported)),
    }


def simulator_figures(seconds: float) -> dict[str, Any]:
    """Real-time factor of each experiment with the default imperfections (the whole session, sync included)."""
    from .presets import preset_structure, preset_trajectory
    from .sim.runner import run

    cases = []
    for name, pitch in (("helix4", 0.0), ("rect5", -5.0), ("rect6", 0.0)):
        r = run(preset_structure(name), preset_trajectory(name, pitch), seconds)
        cases.append({"experiment": name, "pitch_deg": pitch, "flight_s": seconds, **{k: round(v, 4) for k, v in r.metrics.items()}})
    return {"target_realtime_factor": 200, "cases": cases}


def actuator_figures(quick: bool) -> dict[str, Any]:
    """Bolt-like modules (examples/*-bolt.yaml) on a fresh LiPo that sags, with and without the integral."""
    from dataclasses import replace
    from pathlib import Path

    from .control import Gains
    from .presets import preset_trajectory
    from .sim.runner import run
    from .sim.world import Imperfections
    from .structure_file import load_structure_file
    from .trajectory_spec import parse_trajectory_spec

    examples = Path(__file__).resolve().parent.parent / "examples"
    flights = [("rect6-bolt", "hover:z=1", parse_trajectory_spec("hover:z=1"), 4.0 if quick else 60.0)]
    if not quick:
        flights += [("rect5-bolt", "rect5 rectangle, pitch -5 deg", preset_trajectory("rect5", -5.0), 22.0),
                    ("rect6-bolt", "rect6 rectangle", preset_trajectory("rect6"), 22.0)]  # fmt: skip
    cases = []
    for name, what, traj, seconds in flights:
        spec = load_structure_file(examples / f"{name}.yaml")
        for battery in (None, 1.0):
            for ki in (0.0, 3.0):
                imp = replace(Imperfections(), battery_charge=battery)
                gains = replace(Gains.default(), ki=(ki, ki, ki))
                r = run(spec, traj, seconds, imperfections=imp, gains=gains, seed=1)
                c = r.columns
                ez = c["z"] - c["z_ref"]
                after = c["t"] >= 1.0
                cases.append({
                    "structure": name, "trajectory": what, "flight_s": seconds,
                    "battery": "ideal supply at 7.6 V" if battery is None else f"LiPo 2S 450 mAh from {100 * battery:.0f} %",
                    "ki": ki, "pos_rmse_m": round(r.metrics["pos_rmse_m"], 4), "pos_max_m": round(r.metrics["pos_max_m"], 4),
                    "z_error_mean_m": round(float(ez[after].mean()), 4),
                    "z_error_first_5s_m": round(float(ez[after & (c["t"] < 6.0)].mean()), 4),
                    "z_error_last_5s_m": round(float(ez[c["t"] > seconds - 5.0].mean()), 4),
                    "vbat_start_v": round(float(c["vbat1"][0]), 3), "vbat_end_v": round(float(c["vbat1"][-1]), 3),
                    "saturation_fraction": round(r.metrics["saturation_fraction"], 4),
                })  # fmt: skip
    return {"what": "default imperfections, seed 1; a Bolt's thrust ~ (V / 7.6 V)^2 at one command",
            "cases": cases}  # fmt: skip
def simulator_speed(seconds: float, repeats: int) -> dict[str, Any]:
    """Single-run real-time factors, the C streams (the default) beside the Python ones, on one core.

    rect6 (4 modules) on its rectangle and one module alone on a circle (r 0.5 m, 8 s), default
    imperfections, seed 0: the whole session (set-up, uploads, 2 s sync, arming, the 0.3 s start delay,
    the flight, a last STATUS round) and the flight alone, best of `repeats` runs (the least disturbed by
    the machine's other jobs). loop_ceiling: simulated time over the wall-clock time spent inside the C
    loop itself (physics, every module's step, the radio, the C streams), what no streams work can beat.
    modules_ceiling: simulated time over the CPU time inside the modules' own code (every module's steps,
    hmq_module_step, and every packet handed to it, hmq_module_receive; the whole session, timed in a
    separate session of the same flight, whose loop the per-call timer slows several times): what no work on
    the simulator can beat without making the firmware cheaper; modules_share_of_loop_cpu: that time over the
    CPU time of the untimed sessions' loop (their least).
    The cpu_ figures divide by this process's CPU time instead: what one core gives, whatever else runs.
    """
    import os

    from .presets import preset_structure, preset_trajectory
    from .sim.runner import run
    from .structure import ModuleSpec, StructureSpec
    from .trajectory_spec import parse_trajectory_spec

    cases = {
        "rect6": (preset_structure("rect6"), preset_trajectory("rect6")),
        "one_module": (StructureSpec((ModuleSpec.r_module("m1", (0.0, 0.0)),), name="one"),
                       parse_trajectory_spec("circle:z=1,radius=0.5,period=8")),  # fmt: skip
    }
    out: dict[str, Any] = {}
    for name, (spec, trajectory) in cases.items():
        run(spec, trajectory, 1.5)  # warm: libraries loaded, caches filled
        entry: dict[str, Any] = {"flight_s": seconds, "runs": repeats}
        for streams in ("c", "python"):
            load_before = os.getloadavg()[0]
            runs, cpu = [], []
            for _ in range(repeats):
                c0 = time.process_time()
                runs.append(run(spec, trajectory, seconds, streams=streams))
                cpu.append(time.process_time() - c0)
            best = max(runs, key=lambda r: r.metrics["realtime_factor"])
            fig: dict[str, Any] = {
                "session_realtime_factor": round(best.metrics["realtime_factor"], 1),
                "flight_realtime_factor": round(max(r.metrics["flight_realtime_factor"] for r in runs), 1),
                "session_cpu_realtime_factor": round(best.metrics["simulated_s"] / min(cpu), 1),
                "session_simulated_s": round(best.metrics["simulated_s"], 3),
                "session_wall_s": round(best.metrics["wall_s"], 4),
                "load_average_1min": round(max(load_before, os.getloadavg()[0]), 2),
            }
            if streams == "c":
                c = best.stream_counts
                fig["loop_ceiling_session"] = round(best.metrics["simulated_s"] / c["loop_wall_s"], 1)
                fig["loop_ceiling_flight"] = round(c["flight_simulated_s"] / c["flight_loop_wall_s"], 1)
                fig["loop_cpu_ceiling_session"] = round(best.metrics["simulated_s"] / c["loop_cpu_s"], 1)
                fig["loop_cpu_ceiling_flight"] = round(c["flight_simulated_s"] / c["flight_loop_cpu_s"], 1)
                fig["loop_share_of_session"] = round(c["loop_wall_s"] / best.metrics["wall_s"], 3)
                fig["handbacks_to_python"] = int(c["handbacks"])
                # one more session with every module step timed (the thread's CPU time around hmq_module_step):
                # what the modules' own code costs, the ceiling no work on the simulator itself can beat
                timed = min((run(spec, trajectory, seconds, time_modules=True) for _ in range(repeats)),
                            key=lambda r: (r.module_step_s or 0.0) + (r.module_rx_s or 0.0))  # fmt: skip
                assert timed.module_step_s is not None and timed.module_rx_s is not None and timed.module_steps > 0
                modules_s = timed.module_step_s + timed.module_rx_s
                fig["module_steps_s"] = round(timed.module_step_s, 4)
                fig["module_steps"] = timed.module_steps
                fig["module_step_ns_mean"] = round(1e9 * timed.module_step_s / timed.module_steps, 1)
                fig["module_packets_s"] = round(timed.module_rx_s, 4)
                fig["module_packets"] = timed.module_rx
                fig["modules_ceiling_session"] = round(timed.metrics["simulated_s"] / modules_s, 1)
                # of the untimed loop: the timed one carries the timer's own system calls
                loop_cpu_s = min(r.stream_counts["loop_cpu_s"] for r in runs)
                fig["modules_share_of_loop_cpu"] = round(modules_s / loop_cpu_s, 3)
            entry[streams] = fig
        entry["speedup_session"] = round(entry["c"]["session_realtime_factor"] / entry["python"]["session_realtime_factor"], 2)
        out[name] = entry
    what = (f"default imperfections, seed 0, {seconds:g} s flights, best of {repeats} run(s): rect6 (4 modules, its rectangle) "
            "and one module alone (a circle of 0.5 m in 8 s); the session is set-up, uploads, 2 s sync, arming, the 0.3 s "
            "start delay, the flight and a last STATUS round; the C loop alone: simulated time over the CPU time spent "
            "inside it (physics, every module's step, the radio, the C streams)")  # fmt: skip
    return {"what": what, "target_session_realtime_factor": 1000, "cases": out}


def bridge_figures(seconds: float) -> dict[str, Any]:
    """How late the bridge's control steps run against the wall clock, idle and serving a flight."""
    from .presets import preset_structure
    from .sim.bridge import Bridge
    from .sim.bridge_session import free_port_base, run_session

    idle = Bridge(preset_structure("rect6"), port=free_port_base(4))
    try:
        idle.serve(duration_s=seconds)
    finally:
        idle.close()
    session = run_session("rect6", 4, seconds)
    return {
        "what": "lateness of each batch's first control step against its wall-clock time; headroom = simulated / busy time",
        "idle_rect6": idle.stats.summary(),
        "serving_a_flight_rect6": session.bridge,
        "flight": {k: session.flight.get(k) for k in ("outcome", "pos_rmse_m", "clock_skew_ms", "error") if k in session.flight},
    }


def can_figures(seconds: float, seeds: int) -> dict[str, Any]:
    """The modules' clocks and the host -> module delay over the simulated CAN bus, beside the radio's.

    rect6 (4 modules) flies its rectangle with the default imperfections over each link, `seeds` runs
    each; the modules' structure clocks are compared at one control step every 0.1 s of the flight
    (the simulator knows the truth), against each other (skew) and the host's clock (offset).
    """
    from .presets import preset_structure, preset_trajectory
    from .sim.can_network import CanLink
    from .sim.runner import run

    def case(link: str) -> dict[str, Any]:
        runs = [run(preset_structure("rect6"), preset_trajectory("rect6"), seconds, seed=seed,
                    can=CanLink() if link == "can" else None) for seed in range(seeds)]  # fmt: skip
        per_run = {k: [r.metrics[k] for r in runs] for k in ("clock_skew_p50_us", "clock_skew_p99_us", "clock_host_offset_p99_us", "pos_rmse_m")}
        out: dict[str, Any] = {
            "runs": seeds,
            **{k: {"median": float(np.median(v)), "max": float(np.max(v))} for k, v in per_run.items()},
            "module_latency_estimate_us": float(np.median([m.latency_us for r in runs for m in r.modules])),
            "realtime_factor": float(np.median([r.metrics["realtime_factor"] for r in runs])),
        }
        if link == "can":
            for k in ("can_host_to_module_p50_us", "can_host_to_module_p99_us", "can_host_to_module_max_us", "can_bus_load"):
                out[k] = float(np.median([r.metrics[k] for r in runs]))
        else:
            out["radio_host_to_module"] = "1 ms + uniform [0, 3] ms (the simulator's radio model)"
        return out

    return {
        "what": f"rect6, {seconds:g} s of its rectangle per run, default imperfections; per-run percentiles, median and max over runs",
        "can_bus": "1 Mbit/s nominal, 5 Mbit/s data; host adapter 125 us + uniform [0, 875] us each way",
        "radio": case("radio"),
        "can": case("can"),
    }


def campaign_figures(runs: int, flight_s: float) -> dict[str, Any]:
    """Campaign throughput on a LocalCluster of 1 and 2 workers: helix4 flights, a seed per run, nothing cached."""
    import tempfile
    from pathlib import Path

    from .sim.campaign import parse_campaign
    from .sim.sweep import run_campaign

    campaign = parse_campaign({"name": "bench", "flights": ["helix4"], "duration": flight_s, "runs": runs,
                               "vary": {"rotor_thrust_error": {"uniform": [0, 0.05]}}}, "bench")  # fmt: skip
    cases = []
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as cache:
            r = run_campaign(campaign, Path(cache), workers=workers)
        flown = r.table["run_wall_s"]
        cases.append({
            "workers": workers,
            "runs": runs,
            "runs_per_s": round(r.executed / r.run_wall_s, 3),
            "cluster_start_and_close_s": round(r.wall_s - r.run_wall_s, 2),
            "run_wall_s_mean": round(float(flown.mean()), 3),  # one run on its worker: the session alone
            "failed": r.failed,
        })
    return {"what": f"{runs} runs of helix4 ({flight_s:g} s flights + set-up and 2 s sync), cache empty; "
                    "runs_per_s from the first submission to the last result", "cases": cases}  # fmt: skip
EIGHT = "examples/grid8.yaml"
EIGHT_TRAJECTORY = "rectangle:z=1,length=0.8,width=0.6,period=20,corner=0.5,ramp=2"


def _radio_totals(radios: list[dict[str, Any]]) -> dict[str, Any]:
    """The busiest radio's share of time, and what every radio lost or dropped."""
    return {
        "radios": len(radios),
        "utilisation_max": max(float(r["utilisation"]) for r in radios),
        "traffic_utilisation_max": max(float(r["traffic_utilisation"]) for r in radios),
        "queue_drops": sum(int(r["queue_drops"]) for r in radios),
        "given_up": sum(int(r["failed"]) for r in radios),
        "broadcast_misses": sum(int(r["broadcast_misses"]) for r in radios),
        "retransmits": sum(int(r["retransmits"]) for r in radios),
        "unicast_wait_mean_ms": round(max(float(r["wait_mean_us"]) for r in radios) / 1e3, 2),
        "broadcast_wait_mean_ms": round(max(float(r["cast_wait_mean_us"]) for r in radios) / 1e3, 2),
    }


def eight_module_figures(quick: bool) -> dict[str, Any]:
    """grid8 (8 modules, 6 DOF) over the simulated Crazyradios: broadcast and unicast, one to eight radios.

    In hmodquad sim (the same channel model, simulated time, every imperfection at its default), then, unless
    quick, through hmodquad bridge and hmodquad fly (two processes, paced to the wall clock). The truth (skew,
    host offset, pose age) is the simulator's; 'refused' is the commander's budget saying it cannot fit.
    """
    from .commander import CommanderError
    from .sim.bridge_session import run_session
    from .sim.runner import run
    from .structure_file import load_structure_file
    from .trajectory_spec import parse_trajectory_spec

    spec, trajectory = load_structure_file(Path(EIGHT)), parse_trajectory_spec(EIGHT_TRAJECTORY)
    cases: list[tuple[str, int, bool, float]] = [  # (name, radios, broadcast, pose Hz)
        ("broadcast, 1 radio", 1, True, 120.0), ("broadcast, 2 radios", 2, True, 120.0),
        ("unicast, 1 radio", 1, False, 120.0), ("unicast, 4 radios", 4, False, 120.0),
        ("unicast, 4 radios, 50 Hz poses", 4, False, 50.0), ("unicast, 8 radios", 8, False, 120.0),
    ]  # fmt: skip
    keys = ("pos_rmse_m", "clock_skew_p50_us", "clock_skew_p99_us", "clock_host_offset_p50_us", "clock_host_offset_p99_us",
            "pose_age_p50_ms", "pose_age_p99_ms", "flight_realtime_factor")  # fmt: skip
    seconds, seeds = (3.0, 1) if quick else (10.0, 3)
    sim = []
    for name, radios, broadcast, pose_hz in cases:
        runs = []
        for seed in range(seeds):
            try:
                r = run(spec, trajectory, seconds, seed=seed, radios=radios, broadcast=broadcast, pose_hz=pose_hz)
            except CommanderError as e:
                runs.append({"refused": str(e)})
                break
            runs.append({**{k: round(r.metrics[k], 4) for k in keys}, "modes": sorted(set(r.modes)),
                         **_radio_totals([x.to_json() for x in r.radios])})  # fmt: skip
        sim.append({"case": name, "flight_s": seconds, "seeds": seeds, "runs": runs})
    out: dict[str, Any] = {
        "what": f"{EIGHT} on {EIGHT_TRAJECTORY}; the channel model's Crazyradio figures (docs/radio.md)",
        "simulator": sim,
    }
    if quick:
        return out
    bridged = []
    for name, radios, unicast, fly_args in (("broadcast, 1 radio", 1, False, ()), ("broadcast, 2 radios", 2, False, ()),
                                            ("unicast, 8 radios", 8, True, ())):  # fmt: skip
        s = run_session(EIGHT, 8, 10.0, radios=radios, unicast=unicast, trajectory=EIGHT_TRAJECTORY, fly_args=fly_args)
        f, b = s.flight, s.bridge
        bridged.append({
            "case": name,
            "flight": {k: f.get(k) for k in ("outcome", "pos_rmse_m", "clock_skew_ms", "clock_skew_method", "error")
                       if k in f},
            "poses_delivered_min": min((m.get("poses_delivered") or 0.0 for m in f.get("modules", [])), default=None),
            "pose_age_max_ms": max((m.get("pose_age_max_ms") or 0.0 for m in f.get("modules", [])), default=None),
            "bridge": {k: b.get(k) for k in ("late_p50_us", "late_p99_us", "late_max_us", "headroom",
                                             "flight_clock_skew_us_p50", "flight_clock_skew_us_p99",
                                             "flight_host_offset_us_p50", "flight_pose_age_us_p50",
                                             "flight_pose_age_us_p99")},
            **(_radio_totals(b["radios"]) if b.get("radios") else {}),
        })  # fmt: skip
    out["bridge"] = bridged
    return out


def m4_figures(elf: str) -> dict[str, Any]:
    """The core on a Cortex-M4F in qemu, instructions counted (firmware/bench/m4/m4_bench.c)."""
    import shutil

    if not shutil.which("qemu-system-arm"):
        return {"skipped": "qemu-system-arm is not installed (make bench-m4 installs it)"}
    cmd = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", elf]  # fmt: skip
    m4 = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=120).stdout)
    mhz, budget_us = 168.0, 2000.0
    for cpi in (1.0, 2.0):  # the M4's CPI on this code lies between (docs/crazyflie-app.md)
        m4[f"module_step_us_at_cpi_{cpi:g}"] = round(m4["module_step_max"] * cpi / mhz, 1)
    m4["budget_us"] = budget_us
    m4["budget_used_at_cpi_2"] = round(m4["module_step_max"] * 2.0 / mhz / budget_us, 4)
    # a step whose allocation saturates: the flying step plus the allocation's worst per-step solve
    # (HMQ_ALLOC_STEP_ITER iterations from a cold start; docs/allocation.md)
    for a in m4.get("allocation", []):
        worst = m4["module_step_max"] + a["step_max"]
        a["worst_step_us_at_cpi_1"] = round(worst / mhz, 1)
        a["worst_step_us_at_cpi_2"] = round(worst * 2.0 / mhz, 1)
        a["budget_used_at_cpi_2"] = round(worst * 2.0 / mhz / budget_us, 4)
    return m4


_SESSIONS = """
import sys
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.runner import run
spec, traj = preset_structure("rect6"), preset_trajectory("rect6")
run(spec, traj, 1.5)
for _ in range(int(sys.argv[1])):
    run(spec, traj, float(sys.argv[2]))
"""


def session_instructions(seconds: float) -> dict[str, Any]:
    """rect6's whole session (default imperfections, seed 0) in instructions executed, counted by valgrind's
    callgrind: deterministic, whatever else the machine runs, unlike every timing here. One process that
    flies one session after its imports and a warm-up flight, minus one that stops before the session;
    the C loop is hmq_world_run_radio's inclusive count (physics, sensors, the modules, the radio, the streams),
    the modules' own code hmq_module_step's and hmq_module_receive's."""
    import re
    import shutil
    import tempfile

    if not shutil.which("valgrind") or not shutil.which("callgrind_annotate"):
        return {"skipped": "valgrind is not installed (apt-get install valgrind)"}

    def count(sessions: int, out: str) -> dict[str, int]:
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-c", _SESSIONS,
               str(sessions), str(seconds)]  # fmt: skip
        subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=900)
        ann = subprocess.run(["callgrind_annotate", "--inclusive=yes", out], capture_output=True, text=True, check=True).stdout
        figures = {}
        for name, pattern in (("total", r"^([\d,]+) \(100.0%\)  PROGRAM TOTALS"),
                              *((f, rf"^\s*([\d,]+) \([^)]*\)\s+\S*:{f} \[")
                                for f in ("hmq_world_run_radio", "hmq_module_step", "hmq_module_receive"))):  # fmt: skip
            m = re.search(pattern, ann, re.M)
            if m is None and sessions > 0:  # a figure that cannot be read must not read as 0
                raise RuntimeError(f"callgrind_annotate's output has no line for {name}")
            figures[name] = int(m.group(1).replace(",", "")) if m else 0
        return figures

    with tempfile.TemporaryDirectory() as d:
        zero, one = count(0, f"{d}/0.out"), count(1, f"{d}/1.out")
    diff = {k: one[k] - zero[k] for k in one}
    m = 1e-6
    return {
        "what": f"rect6, {seconds:g} s of its rectangle, the whole session; millions of instructions (callgrind)",
        "session_minstr": round(diff["total"] * m, 1),
        "c_loop_minstr": round(diff["hmq_world_run_radio"] * m, 1),
        "modules_minstr": round((diff["hmq_module_step"] + diff["hmq_module_receive"]) * m, 1),
        "rest_minstr": round((diff["total"] - diff["hmq_world_run_radio"]) * m, 1),  # Python, numpy, ctypes, set-up
    }


def run_facts(quick: bool) -> dict[str, Any]:
    """When, where and under what load the figures were taken (docs/benchmarks.md prints it with the tables)."""
    import datetime
    import os

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    return {
        "date": datetime.date.today().isoformat(),
        "commit": commit or None,
        "quick": quick,
        "cpus": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),  # others' jobs slow every timing here
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hmodquad.bench", description=__doc__)
    p.add_argument("--core", help="path of the C benchmark binary (build/bench/hmq_bench)")
    p.add_argument("--quick", action="store_true", help="one run per clock case (for tests)")
    p.add_argument("--m4", help="path of the Cortex-M4 benchmark image (build/m4/m4_bench.elf)")
    args = p.parse_args(argv)
    out: dict[str, Any] = {"run": run_facts(args.quick)}
    if args.core:
        out["core"] = json.loads(subprocess.run([args.core], capture_output=True, text=True, check=True).stdout)
    t0 = time.perf_counter()
    seeds = 1 if args.quick else 30
    out["clock_sync"] = {
        "latency": "1 ms + uniform [0, 3] ms each way, drift uniform +-100 ppm",
        "requirement": "after 2 s: inter-module p99 < 200 us, host < 1000 us",
        "cases": [
            clock_case(4, broadcast, sync_s, seeds)
            for broadcast in (True, False)
            for sync_s in (2.0, 4.0)
        ],
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    out["simulator"] = simulator_figures(4.0 if args.quick else 10.0)
    out["actuators"] = actuator_figures(args.quick)
    out["simulator_speed"] = simulator_speed(3.0 if args.quick else 10.0, 1 if args.quick else 3)
    if not args.quick:  # two runs under valgrind: a minute or two
        out["session_instructions"] = session_instructions(10.0)
    out["bridge"] = bridge_figures(3.0 if args.quick else 10.0)
    out["can_vs_radio"] = can_figures(3.0 if args.quick else 20.0, 1 if args.quick else 5)
    out["campaign"] = campaign_figures(2 if args.quick else 16, 1.5 if args.quick else 5.0)
    out["eight_modules"] = eight_module_figures(args.quick)
    if args.m4:
        out["cortex_m4"] = m4_figures(args.m4)
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

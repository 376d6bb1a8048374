"""The benchmark tables of docs/benchmarks.md, rendered from ``make bench``'s JSON.

    make bench > build/bench.json
    .venv/bin/python -m hmodquad.bench_report build/bench.json --write docs/benchmarks.md

(``make bench-docs`` does both.) ``--write`` replaces what lies between the page's
``<!-- bench-tables:begin -->`` and ``<!-- bench-tables:end -->`` markers; without it the tables go to
stdout. Sections this module has no table for (a new benchmark) are rendered as a generic key/value
table, so nothing the benchmark measures is left out of the page.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

BEGIN, END = "<!-- bench-tables:begin -->", "<!-- bench-tables:end -->"


class BenchReportError(ValueError):
    """The JSON is not a benchmark report, or the page has no markers."""


def _num(x: Any, digits: int = 0) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return str(x)
    return f"{x:,.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _core(c: Mapping[str, Any]) -> list[str]:
    out = [f"{c.get('what', 'host C timings of firmware/core')}; host figures, not the Cortex-M4's.", ""]
    out += _table(
        ["DOF", "modules", "control step, whole structure (ns)", "control step, one module (ns)", "configure (us)"],
        [[str(k["dof"]), str(k["modules"]), _num(k.get("control_structure_ns")), _num(k.get("control_module_ns")),
          _num(k.get("configure_us"), 1) + (f" ({k['note']})" if k.get("note") else "")] for k in c.get("cases", [])],  # fmt: skip
    )
    packets = c.get("packet_ns", {})
    out += ["", f"A flying module's 500 Hz step: {_num(c.get('module_step_ns'))} ns. Packet handling per packet: "
            + ", ".join(f"{k} {_num(v)} ns" for k, v in packets.items())
            + f". Sizes: a module runtime {_num(c.get('module_bytes'))} B, a configuration {_num(c.get('config_bytes'))} B."]  # fmt: skip
    alloc = c.get("allocation", [])
    if alloc:
        out += ["", "The bounded allocation's worst cases (ns, the least of 20 runs each; docs/allocation.md):", ""]
        out += _table(
            ["modules", "rotors", "DOF", "cold mean", "cold max", "cold iterations", "one step's share (max)"],
            [[str(a["modules"]), str(a["rotors"]), str(a["dof"]), _num(a.get("cold_mean_ns")), _num(a.get("cold_max_ns")),
              str(a.get("cold_max_iterations")), _num(a.get("step_max_ns"))] for a in alloc],  # fmt: skip
        )
    return out


def _clock(c: Mapping[str, Any]) -> list[str]:
    out = [f"Loopback, {c.get('latency', '')}; requirement: {c.get('requirement', '')}.", ""]
    rows = []
    for k in c.get("cases", []):
        skew, host = k["inter_module_skew_us"], k["host_offset_us"]
        rows.append([k["beacons"], f"{k['sync_s']:g} s", str(k["modules"]), str(k["runs"]),
                     f"{_num(skew['p50'])} / {_num(skew['p99'])} us", f"{_num(host['p99'])} / {_num(host['max'])} us",
                     f"{_num(k.get('commander_reported_skew_us_median'))} us"])  # fmt: skip
    out += _table(["beacons", "sync", "modules", "runs", "inter-module skew p50 / p99", "host offset p99 / max",
                   "commander's skew estimate (median)"], rows)  # fmt: skip
    return out


def _simulator(s: Mapping[str, Any]) -> list[str]:
    rows = [[k["experiment"] + (f" pitch {k['pitch_deg']:g} deg" if k.get("pitch_deg") else ""), f"{k['flight_s']:g} s",
             _num(k["pos_rmse_m"] * 1e3, 1) + " mm", _num(k["att_rmse_deg"], 2) + " deg",
             _num(k["realtime_factor"]) + "x", _num(k.get("flight_realtime_factor")) + "x"] for k in s.get("cases", [])]  # fmt: skip
    out = ["Whole sessions with the default imperfections on one core (set-up, 2 s sync, then the flight).", ""]
    out += _table(["experiment", "flight", "position RMSE", "F attitude RMSE", "real-time factor, session",
                   "real-time factor, flight"], rows)  # fmt: skip
    if "target_realtime_factor" in s:
        out += ["", f"Target: {s['target_realtime_factor']}x real time."]
    return out


def _actuators(a: Mapping[str, Any]) -> list[str]:
    rows = [[f"{k['structure']}, {k['trajectory']} {k['flight_s']:g} s", k["battery"], _num(k["ki"], 0),
             _num(k["pos_rmse_m"] * 1e3, 1) + " mm", _num(k["pos_max_m"] * 1e3, 1) + " mm",
             _num(k["z_error_first_5s_m"] * 1e3, 1) + " mm", _num(k["z_error_last_5s_m"] * 1e3, 1) + " mm",
             f"{_num(k['vbat_start_v'], 2)} -> {_num(k['vbat_end_v'], 2)} V"] for k in a.get("cases", [])]  # fmt: skip
    out = [f"Bolt-like modules on an ideal supply and on a sagging pack, {a.get('what', '')} ([actuators.md](actuators.md)).", ""]
    return out + _table(["flight", "supply", "ki (1/s^3)", "position RMSE", "position max", "z error, first 5 s",
                         "z error, last 5 s", "vbat"], rows)  # fmt: skip
def _simulator_speed(s: Mapping[str, Any]) -> list[str]:
    rows = []
    for name, case in s.get("cases", {}).items():
        for streams, label in (("c", "C loop"), ("python", "Python")):
            k = case.get(streams, {})
            ceiling = (_num(k.get("loop_cpu_ceiling_session")) + "x / " + _num(k.get("loop_cpu_ceiling_flight")) + "x"
                       if streams == "c" else "-")  # fmt: skip
            modules = (f"{_num(k.get('modules_ceiling_session'))}x ({_num(k.get('module_step_ns_mean'))} ns a step)"
                       if streams == "c" and "modules_ceiling_session" in k else "-")  # fmt: skip
            rows.append([name.replace("_", " "), label, _num(k.get("session_realtime_factor")) + "x / " +
                         _num(k.get("flight_realtime_factor")) + "x", _num(k.get("session_cpu_realtime_factor")) + "x",
                         ceiling, modules, _num(k.get("load_average_1min"), 2)])  # fmt: skip
    out = [f"Single runs, {s.get('what', '')}", ""]
    out += _table(["structure", "streams", "real time x, session / flight (wall clock)", "session (CPU time)",
                   "the C loop alone, session / flight (CPU time)", "the modules' steps alone, session", "load"],
                  rows)  # fmt: skip
    if "target_session_realtime_factor" in s:
        out += ["", f"Target: {s['target_session_realtime_factor']}x real time for rect6's whole session."]
    return out


def _bridge(b: Mapping[str, Any]) -> list[str]:
    out = [f"rect6's bridge, {b.get('what', '')}.", ""]
    rows = []
    for case in ("idle_rect6", "serving_a_flight_rect6"):
        if case in b:
            k = b[case]
            rows.append([case.replace("_", " "), f"{_num(k['late_p50_us'])} / {_num(k['late_p99_us'])} / {_num(k['late_max_us'])} us",
                         _num(k["headroom"], 1) + "x",
                         f"{_num(k['flight_clock_skew_us_p50'])} / {_num(k['flight_clock_skew_us_p99'])} us" if "flight_clock_skew_us_p99" in k else "-",
                         f"{_num(k['true_clock_skew_us_p99'])} us" if "true_clock_skew_us_p99" in k else "-"])  # fmt: skip
    out += _table(["", "steps late p50 / p99 / max", "headroom", "true clock skew in flight p50 / p99",
                   "true skew p99, whole session"], rows)  # fmt: skip
    f = b.get("flight")
    if f:
        out += ["", f"The flight (`hmodquad fly rect6` over UDP in another process): {f.get('outcome')}, position RMSE "
                f"{_num(f.get('pos_rmse_m', float('nan')) * 1e3, 2)} mm, clock skew {_num(f.get('clock_skew_ms'), 2)} ms as fly reports it."]  # fmt: skip
    return out


def _can_vs_radio(c: Mapping[str, Any]) -> list[str]:
    out = [f"{c.get('what', '')}; CAN: {c.get('can_bus', '')} (docs/can.md).", ""]
    rows = []
    for link in ("radio", "can"):
        if link not in c:
            continue
        k = c[link]

        def both(key: str) -> str:
            return f"{_num(k[key]['median'])} / {_num(k[key]['max'])} us" if key in k else "-"

        delay = (f"p50 {_num(k['can_host_to_module_p50_us'])}, p99 {_num(k['can_host_to_module_p99_us'])} us"
                 if "can_host_to_module_p50_us" in k else str(k.get("radio_host_to_module", "-")))  # fmt: skip
        rows.append([link, str(k.get("runs", "-")), both("clock_skew_p50_us"), both("clock_skew_p99_us"),
                     both("clock_host_offset_p99_us"), delay, f"{_num(k.get('module_latency_estimate_us'))} us"])  # fmt: skip
    out += _table(["link", "runs", "clock skew p50 (median / worst run)", "clock skew p99", "host offset p99",
                   "host to module", "modules' latency estimate"], rows)  # fmt: skip
    return out


def _campaign(c: Mapping[str, Any]) -> list[str]:
    rows = [[str(k["workers"]), str(k["runs"]), _num(k["runs_per_s"], 2), _num(k["cluster_start_and_close_s"], 1) + " s",
             _num(k["run_wall_s_mean"], 2) + " s", str(k.get("failed", 0))] for k in c.get("cases", [])]  # fmt: skip
    out = [f"`hmodquad sweep` on a LocalCluster: {c.get('what', '')}.", ""]
    return out + _table(["workers", "runs", "runs/s", "cluster start and close", "one run on its worker", "failed"], rows)


def _m4(m: Mapping[str, Any]) -> list[str]:
    if "skipped" in m:
        return [f"Skipped: {m['skipped']}."]
    conf = m.get("configure_8_modules", {})
    rows = [["500 Hz step of a flying rect6 module, mean / max", f"{_num(m.get('module_step_mean'))} / {_num(m.get('module_step_max'))}"],
            ["one mocap packet, mean", _num(m.get("mocap_packet_mean"))]]  # fmt: skip
    rows += [[f"configure 8 modules, {dof} DOF", _num(v)] for dof, v in conf.items()]
    out = [f"{m.get('what', 'instructions on a Cortex-M4F')}.", ""] + _table(["", "instructions"], rows)
    times = [f"{_num(v, 1)} us at CPI {k.rsplit('_', 1)[-1]}" for k, v in m.items() if k.startswith("module_step_us_at_cpi_")]
    if times:
        out += ["", f"The step's worst case at 168 MHz: {', '.join(times)}, of a {_num(m.get('budget_us'))} us budget "
                f"({_num(100 * m.get('budget_used_at_cpi_2', 0), 1)} % at CPI 2)."]  # fmt: skip
    alloc = m.get("allocation", [])
    if alloc:
        out += ["", f"The bounded allocation's worst cases (docs/allocation.md), instructions: cold, solved to the end "
                f"(at most {m.get('allocation_iteration_limit')} iterations), and one step's share (at most "
                f"{m.get('allocation_step_iterations')} iterations, the next step going on from there); the worst step is "
                "the flying step's maximum plus that share.", ""]  # fmt: skip
        out += _table(
            ["modules", "cold mean", "cold max", "cold iterations", "per iteration", "one step's share",
             "worst step at CPI 1 / 2 (us)", "budget at CPI 2"],
            [[str(a["modules"]), _num(a.get("cold_mean")), _num(a.get("cold_max")), str(a.get("cold_max_iterations")),
              _num(a.get("per_iteration")) if a.get("per_iteration") else "(none of 8+)", _num(a.get("step_max")),
              f"{_num(a.get('worst_step_us_at_cpi_1'), 1)} / {_num(a.get('worst_step_us_at_cpi_2'), 1)}",
              f"{_num(100 * a.get('budget_used_at_cpi_2', 0), 1)} %"] for a in alloc],  # fmt: skip
        )
    return out


def _eight(e: Mapping[str, Any]) -> list[str]:
    out = [f"{e.get('what', '')}. Skew, host offset and pose age are the simulator's truth; 'refused' is the "
           "commander's budget (docs/radio.md).", ""]  # fmt: skip
    rows = []
    for case in e.get("simulator", []):
        runs = [r for r in case.get("runs", []) if "refused" not in r]
        if not runs:
            refusal = case["runs"][0]["refused"] if case.get("runs") else "-"
            rows.append([case["case"], "refused: " + refusal.split(": ", 2)[-1].split(";")[0]] + ["-"] * 6)
            continue
        worst = lambda k: max(r[k] for r in runs)  # noqa: E731
        rows.append([case["case"], f"{_num(worst('pos_rmse_m') * 1e3, 1)} mm",
                     f"{_num(worst('clock_skew_p50_us'))} / {_num(worst('clock_skew_p99_us'))} us",
                     f"{_num(worst('clock_host_offset_p99_us'))} us",
                     f"{_num(worst('pose_age_p50_ms'), 1)} / {_num(worst('pose_age_p99_ms'), 1)} ms",
                     f"{_num(100 * worst('traffic_utilisation_max'))} % ({_num(100 * worst('utilisation_max'))} %)",
                     _num(sum(r["queue_drops"] + r["given_up"] for r in runs)) + f" ({_num(sum(r['broadcast_misses'] for r in runs))} missed broadcasts)",
                     f"{_num(worst('unicast_wait_mean_ms'), 1)} / {_num(worst('broadcast_wait_mean_ms'), 1)} ms"])  # fmt: skip
    runs_note = e["simulator"][0] if e.get("simulator") else {}
    out += [f"`hmodquad sim`, {runs_note.get('flight_s', '?'):g} s flights, the worst of {runs_note.get('seeds', '?')} seeds:", ""]
    out += _table(["case", "position RMSE", "true skew p50 / p99", "host offset p99", "pose age p50 / p99",
                   "busiest radio: traffic (with cflib's polls)", "packets dropped", "wait: unicast / broadcast"], rows)  # fmt: skip
    bridged = e.get("bridge", [])
    if bridged:
        rows = []
        for k in bridged:
            f, b = k.get("flight", {}), k.get("bridge", {})
            rows.append([k["case"], str(f.get("outcome")), f"{_num((f.get('pos_rmse_m') or float('nan')) * 1e3, 1)} mm",
                         f"{_num(b.get('flight_clock_skew_us_p50'))} / {_num(b.get('flight_clock_skew_us_p99'))} us",
                         f"{_num(f.get('clock_skew_ms'), 3)} ms", f"{_num(b.get('flight_pose_age_us_p99', 0) / 1e3, 1)} ms",
                         f"{_num(b.get('late_p99_us'))} / {_num(b.get('late_max_us'))} us", f"{_num(b.get('headroom'), 1)}x",
                         f"{_num(100 * k.get('traffic_utilisation_max', 0))} % ({_num(100 * k.get('utilisation_max', 0))} %)"])  # fmt: skip
        out += ["", "Through `hmodquad bridge` and `hmodquad fly` (two processes, paced to the wall clock; 10 s flights):", ""]
        out += _table(["case", "outcome", "position RMSE (fly)", "true skew in flight p50 / p99", "skew as fly estimates it",
                       "pose age p99", "steps late p99 / max", "headroom", "busiest radio: traffic (with polls)"], rows)  # fmt: skip
    return out


def _generic(section: Any) -> list[str]:
    rows: list[list[str]] = []

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, Mapping):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v):
            for i, x in enumerate(v):
                walk(f"{prefix}[{i}]", x)
        else:
            rows.append([f"`{prefix}`", _num(v, 3) if isinstance(v, float) else json.dumps(v) if isinstance(v, list) else str(v)])

    walk("", section)
    return _table(["key", "value"], rows)


def _instructions(s: Mapping[str, Any]) -> list[str]:
    if "skipped" in s:
        return [f"Skipped: {s['skipped']}."]
    rows = [["the whole session", _num(s.get("session_minstr"), 1)],
            ["the C loop (physics, sensors, the modules, the radio, the streams)", _num(s.get("c_loop_minstr"), 1)],
            ["of it, the modules' own code (their steps and the packets they take)", _num(s.get("modules_minstr"), 1)],
            ["the rest (Python: the commander, the transport, set-up, the log)", _num(s.get("rest_minstr"), 1)]]  # fmt: skip
    return [f"{s.get('what', '')}: counted, so the same on a loaded machine.", ""] + _table(["", "M instructions"], rows)


SECTIONS: dict[str, tuple[str, Callable[[Any], list[str]]]] = {
    "core": ("Core (host C)", _core),
    "clock_sync": ("Clock synchronisation", _clock),
    "simulator": ("Simulator", _simulator),
    "actuators": ("Actuators", _actuators),
    "simulator_speed": ("Simulator speed: the streams in C beside Python", _simulator_speed),
    "session_instructions": ("Simulator speed in instructions", _instructions),
    "bridge": ("Bridge", _bridge),
    "can_vs_radio": ("Clocks over CAN beside the radio", _can_vs_radio),
    "campaign": ("Campaigns", _campaign),
    "cortex_m4": ("Cortex-M4", _m4),
    "eight_modules": ("Eight modules", _eight),
}


def render(report: Mapping[str, Any], provenance: str) -> str:
    """Markdown: a provenance line, then one ### section per top-level key of the report."""
    if not isinstance(report, Mapping) or not report:
        raise BenchReportError("not a benchmark report: expected a JSON object with one key per section")
    lines = [f"Rendered from {provenance} by `python -m hmodquad.bench_report` (`make bench-docs`).", ""]
    for key, section in report.items():
        if key == "run":
            continue
        title, fn = SECTIONS.get(key, (key.replace("_", " ").capitalize(), _generic))
        lines += [f"### {title}", ""] + fn(section) + [""]
    return "\n".join(lines).rstrip() + "\n"


def provenance_of(report: Mapping[str, Any], path: Path) -> str:
    run = report.get("run")
    if isinstance(run, Mapping) and "date" in run:
        quick = " --quick" if run.get("quick") else ""
        commit = f" at commit {run['commit']}" if run.get("commit") else ""
        load = (f", {run['cpus']} cores at a load average of {run['load_average_1min']:g} (timings are pessimistic under load)"
                if "load_average_1min" in run else "")  # fmt: skip
        return f"`make bench{' BENCH_ARGS=--quick' if quick else ''}` of {run['date']}{commit}{load}"
    date = datetime.datetime.fromtimestamp(path.stat().st_mtime, tz=datetime.timezone.utc).date().isoformat()
    return f"`make bench` output `{path.name}` of {date}"


def write_into(page: Path, tables: str) -> None:
    text = page.read_text(encoding="utf-8")
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise BenchReportError(f"{page}: needs one {BEGIN} and one {END} marker, in that order")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    page.write_text(f"{head}{BEGIN}\n{tables}{END}{tail}", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hmodquad.bench_report", description=__doc__.splitlines()[0])
    p.add_argument("json", help="make bench's output")
    p.add_argument("--write", metavar="PAGE", help="replace the tables between the markers of PAGE (docs/benchmarks.md)")
    args = p.parse_args(argv)
    path = Path(args.json)
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
        tables = render(report, provenance_of(report, path))
        if args.write:
            write_into(Path(args.write), tables)
        else:
            sys.stdout.write(tables)
    except (OSError, json.JSONDecodeError, BenchReportError, KeyError, TypeError) as e:
        print(f"bench_report: error: {args.json}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

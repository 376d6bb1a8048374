"""``make demo``, second part: the paper's three experiments flown in simulation.

Each run is a whole session: the commander configures the compiled module
runtimes over simulated radio, uploads the trajectory, synchronises the
clocks, arms and starts them, relaying 120 Hz motion capture; the structure
flies the simulator's physics with the default imperfections. Prints a table
of the metrics and where the plots are.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .presets import preset_structure, preset_trajectory

EXPERIMENTS = (("helix4", 0.0, 20.0), ("rect5", -5.0, 22.0), ("rect6", 0.0, 22.0))


def main(out: str = "build/demo") -> int:
    from .sim.report import write_outputs
    from .sim.runner import run

    rows = []
    for name, pitch, seconds in EXPERIMENTS:
        title = name + (f" pitch {pitch:g} deg" if name == "rect5" else "")
        print(f"flying {title} for {seconds:g} s ...", flush=True)
        result = run(preset_structure(name), preset_trajectory(name, pitch), seconds)
        folder = Path(out) / (name if name != "rect5" else f"rect5_pitch{pitch:g}")
        write_outputs(result, folder, title)
        rows.append((title, result.metrics, folder))
    print()
    print(f"{'experiment':<20} {'pos RMSE':>9} {'pos max':>9} {'F att RMSE':>11} {'saturated':>10} {'RT factor':>10}")
    for title, m, _ in rows:
        print(
            f"{title:<20} {m['pos_rmse_m'] * 1e3:6.1f} mm {m['pos_max_m'] * 1e3:6.1f} mm {m['att_rmse_deg']:7.2f} deg"
            f" {100 * m['saturation_fraction']:8.2f} % {m['realtime_factor']:9.1f}"
        )
    print("\n(metrics after the first second; default imperfections; the paper's bounds: position RMSE <= 3 cm)")
    for title, _, folder in rows:
        print(f"plots of {title}: {folder}/{{path3d,position_error,attitude,thrusts}}.png, log {folder}/log.csv")
    return bridge_demo(Path(out) / "bridge_rect6")


def bridge_demo(out: Path, seconds: float = 12.0) -> int:
    """rect6 once more, now the way a lab flies it: hmodquad fly over stock cflib to the bridge."""
    from .sim.bridge_session import run_session

    print(f"\nflying rect6 through the bridge: hmodquad bridge + hmodquad fly over udp:// (stock cflib), "
          f"MAVLink mocap, {seconds:g} s of trajectory ...", flush=True)  # fmt: skip
    s = run_session("rect6", 4, seconds, out)
    f, b = s.flight, s.bridge
    if s.fly_returncode != 0 or f.get("outcome") != "landed":
        print(f"the flight did not complete: {f.get('outcome') or f.get('error')}")
        return 1
    print(f"  {f['outcome']}: position RMSE {f['pos_rmse_m'] * 1e3:.1f} mm (mocap against the reference), "
          f"clock skew {f['clock_skew_ms']:.2f} ms as the modules report it, "
          f"{b.get('flight_clock_skew_us_p99', float('nan')):.0f} us p99 as the simulator knows it")  # fmt: skip
    print(f"  bridge: steps late p50 {b['late_p50_us']:.0f} us, p99 {b['late_p99_us']:.0f} us; "
          f"{b['datagrams_received']:.0f} datagrams, {b['datagrams_dropped']:.0f} dropped")  # fmt: skip
    print(f"  flight: {out}/flight/{{flight.json,flight.csv,position_error.png}}; "
          f"bridge: {out}/bridge/{{log.csv,metrics.json,*.png}}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))

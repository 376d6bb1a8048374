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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hmodquad.bench", description=__doc__)
    p.add_argument("--core", help="path of the C benchmark binary (build/bench/hmq_bench)")
    p.add_argument("--quick", action="store_true", help="one run per clock case (for tests)")
    args = p.parse_args(argv)
    out: dict[str, Any] = {}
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
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

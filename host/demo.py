"""``make demo``, second part: the paper's structures through the whole module conversation.

For each preset, N compiled module runtimes behind simulated radio links
(1-4 ms latency, +-100 ppm crystals) are configured, synchronised, armed,
started at one structure time, and landed by the commander, which prints
what every step took and what the modules reported. No physics yet: the
motion-capture pose is scripted (hovering, then descending when told to land).
"""

from __future__ import annotations

import random
import sys
import time

import numpy as np

from .commander import Commander, Pose
from .loopback import Link, LoopbackTransport
from .presets import preset_names, preset_structure, preset_trajectory
from .trajectory import Trajectory


def run(name: str, seed: int = 0) -> None:
    spec = preset_structure(name)
    rng = random.Random(seed)
    links = [
        Link(latency_us=1000, jitter_us=3000, drift_ppm=rng.uniform(-100, 100), boot_offset_us=rng.randint(0, 10**9))
        for _ in spec.modules
    ]
    transport = LoopbackTransport(links, seed=seed)
    z = [0.03]
    commander = Commander(transport, spec, mocap=lambda now: Pose(now - 10_000, np.array([0.0, 0.0, z[0]]), np.array([1.0, 0, 0, 0])))
    start_pose = preset_trajectory(name).evaluate(0.0).pos

    def step(label: str, action) -> object:  # type: ignore[no-untyped-def]
        t0 = transport.now_us()
        result = action()
        print(f"  {label:<48} {(transport.now_us() - t0) / 1e3:7.1f} ms simulated")
        return result

    print(f"{name}: {len(spec.modules)} module(s) over loopback radio links")
    report = step("configure (upload, build, compare digests)", commander.configure)
    print(f"    every module computed DOF {report.dof}, digest {report.digests[0]:08x}")
    takeoff = Trajectory(kind="goto", x0=0.0, y0=0.0, z0=0.03, x=float(start_pose[0]), y=float(start_pose[1]), z=float(start_pose[2]), period=3.0)
    step("upload program (take-off, then the experiment)", lambda: commander.upload_program([(3.0, takeoff), (0.0, preset_trajectory(name).with_(ramp=2.0))]))
    sync = step("sync clocks (2 s of beacons and round trips)", lambda: commander.sync(2.0))
    print(f"    estimated inter-module skew {sync.skew_us:.0f} us")
    truth = [m.status().structure_time_us - transport.last_step_us for m in transport.modules]
    print(f"    true structure-clock errors {', '.join(f'{e:+d}' for e in truth)} us")
    step("arm", commander.arm)
    z[0] = 1.0  # the scripted pose: in the air from here on
    step("start 0.5 s from now, fly 1 s", lambda: (commander.start(0.5), commander.pump(1.5)))
    commander.refresh_status()
    print(f"    modes {commander.modes()}")

    def land() -> None:
        commander.land(wait_s=0.0)
        while any(m != "synced" for m in commander.modes()):
            z[0] = max(0.02, z[0] - 0.03)  # 0.3 m/s
            commander.pump(0.1)
            commander.refresh_status()

    step("land (the scripted pose descends 0.3 m/s)", land)
    print(f"    modes {commander.modes()}, packets sent {transport.sent}, lost {transport.lost}")


def main() -> int:
    t0 = time.perf_counter()
    for name in preset_names():
        run(name)
        print()
    print(f"({time.perf_counter() - t0:.1f} s of wall time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

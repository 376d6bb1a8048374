"""Take-off from the floor with a host that runs late (docs/flying.md, Known problems).

On 2026-12-16 `examples/t4.yaml` rolled over taking off from the floor through a loaded bridge (1.39 m RMSE) and
rect6 once never lifted (1.08 m). Here the same take-offs run in simulated time (SimTransport), with the lateness
a loaded machine causes injected where it acts, test-only:

- `LateTransport`: what the host sends inside a stall (poses, beacons, requests) is held and handed to the radio
  together at the stall's end, as a descheduled `fly` sends late and a descheduled bridge reads its sockets late
  (its broadcast beacons are stamped as they leave, so at the stall's end, as the bridge stamps them);
- `LateMocap`: the host sees no new motion-capture frame inside a stall, and a frame that reached it during one is
  stamped at the stall's end less the stated latency, as `fly` stamps a frame on arrival (frames bunched, the one
  relayed stamped newer than it is).

The roll-over was not the lateness: the core of that day (f9522df) clipped the pseudo-inverse's thrusts at the
rotors' limits, and t4's take-off from level saturates them: the clipped rotors gave a torque nobody asked for and
it rolled over, loaded or not (max tilt 140 deg, 1.378 m RMSE in this very session, no stall). The bounded
allocation (9b1f941) flies it. The first test fails on f9522df's core.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from case_report import report
from hmodquad.commander import Commander, Pose
from hmodquad.fly import takeoff_segment
from hmodquad.presets import preset_structure
from hmodquad.sim.cworld import CWorld
from hmodquad.sim.transport import SimTransport
from hmodquad.sim.world import Imperfections, radio_links
from hmodquad.structure import build
from hmodquad.structure_file import load_structure_file
from hmodquad.trajectory_spec import parse_trajectory_spec

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TRAJECTORIES = {  # the Known problems entry's flights
    "t4": "circle:z=1,radius=0.4,period=8",
    "rect6": "rectangle:z=1,length=0.8,width=0.6,period=12,corner=0.3",
}
MOCAP_LATENCY_US = 10_000  # fly --mocap-latency-ms 10, as bridge_session flies; the simulated mocap's own latency


class Stalls:
    """Windows [start, end) of host time (us) in which the host does not run."""

    def __init__(self, windows: list[tuple[int, int]]) -> None:
        self.windows = sorted(windows)

    def end_of(self, t_us: int) -> int | None:
        """The end of the stall t_us falls in, or None."""
        for s, e in self.windows:
            if s <= t_us < e:
                return e
            if s > t_us:
                return None
        return None

    @classmethod
    def drawn(cls, seed: int, t0_us: int, t1_us: int, duration_us: tuple[int, int],
              gap_us: tuple[int, int] = (10_000, 200_000)) -> Stalls:  # fmt: skip
        rng = random.Random(seed)
        windows, t = [], t0_us
        while t < t1_us:
            t += rng.randint(*gap_us)
            d = rng.randint(*duration_us)
            windows.append((t, t + d))
            t += d
        return cls(windows)


class LateTransport:
    """A transport whose host stalls: what it sends inside a stall reaches the radio together at the stall's end."""

    def __init__(self, inner: SimTransport, stalls: Stalls) -> None:
        self.inner, self.stalls = inner, stalls
        self._held: list[tuple[int, str, tuple]] = []
        self.held = 0  # packets held to a stall's end

    def __getattr__(self, name: str):  # now_us, channels, supports_broadcast, ... as the inner transport's
        return getattr(self.inner, name)

    def _release(self) -> None:
        now, held = self.inner.now_us(), self._held
        self._held = [h for h in held if h[0] > now]
        for due, name, args in held:
            if due <= now:
                getattr(self.inner, name)(*args)  # a stamped broadcast is stamped now, as it leaves

    def _out(self, name: str, *args: object) -> None:
        self._release()
        end = self.stalls.end_of(self.inner.now_us())
        if end is None:
            getattr(self.inner, name)(*args)
        else:
            self._held.append((end, name, args))
            self.held += 1

    def send(self, module: int, packet: bytes) -> None:
        self._out("send", module, packet)

    def broadcast(self, packet: bytes) -> None:
        self._out("broadcast", packet)

    def broadcast_on(self, channel: int, packet: bytes) -> None:
        self._out("broadcast_on", channel, packet)

    def broadcast_stamped(self, channel: int, packet: bytes, stamp_at: int) -> None:
        self._out("broadcast_stamped", channel, packet, stamp_at)

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        self._release()
        if self._held:  # wake at the stall's end to let them go
            timeout_s = max(0.0, min(timeout_s, (min(h[0] for h in self._held) - self.inner.now_us()) / 1e6))
        out = self.inner.receive(timeout_s)
        self._release()
        return out


class LateMocap:
    """The host's motion capture when it stalls: nothing new inside a stall; a frame that arrived during one is
    stamped at the stall's end less the stated latency (fly's arrival stamp), not when it was taken."""

    def __init__(self, source, stalls: Stalls) -> None:
        self.source, self.stalls = source, stalls
        self._last: Pose | None = None
        self._last_taken = -1
        self.stamp_error_max_us = 0
        self.stamped_late = 0  # frames relayed with a stamp newer than when they were taken

    def __call__(self, now_us: int) -> Pose | None:
        if self.stalls.end_of(now_us) is not None:
            return self._last
        pose = self.source(now_us)
        if pose is None or pose.t_us == self._last_taken:
            return self._last
        self._last_taken = pose.t_us
        arrived = pose.t_us + MOCAP_LATENCY_US
        end = self.stalls.end_of(arrived)
        stamp = pose.t_us if end is None else end - MOCAP_LATENCY_US
        self.stamp_error_max_us = max(self.stamp_error_max_us, stamp - pose.t_us)
        self.stamped_late += stamp > pose.t_us
        self._last = Pose(stamp, pose.pos, pose.quat)
        return self._last


def _spec(name: str):
    return load_structure_file(EXAMPLES / "t4.yaml") if name == "t4" else preset_structure(name)


def _tilt_deg(q) -> float:
    w, x, y, z = q
    return float(np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))))


def take_off(name: str, stalls: Stalls | None = None, seed: int = 1, traj_s: float = 8.0,
             after_start: list[tuple[int, int]] = ()) -> dict[str, object]:  # fmt: skip
    """Stand `name` on the floor (as the bridge starts it), take off over 3 s to its trajectory's start and fly it
    for traj_s, the host stalling as `stalls` says and for each (offset, duration) of after_start from the START's
    time on (us): the structure's worst tilt, the position RMSE after the
    trajectory's first second (as fly reports it, from the truth), each module's mode and safety reason."""
    spec, traj = _spec(name), parse_trajectory_spec(TRAJECTORIES[name])
    s = build(spec)
    imp = Imperfections()
    world = CWorld(s, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), imperfections=imp, seed=seed)
    w = world._w
    w.held, w.has_ground, w.on_ground, w.ground_z = False, True, True, 0.0
    for c in range(len(s.max_thrust)):
        w.thrust[c] = 0.0
    inner = SimTransport(world, radio_links(imp, len(spec.modules), seed))
    stalls = stalls or Stalls([])
    mocap = LateMocap(world.mocap, stalls)
    late = LateTransport(inner, stalls)
    c = Commander(late, spec, mocap=mocap)
    c.configure()
    c.upload_program([(3.0, takeoff_segment(np.zeros(3), traj, 3.0)), (traj_s, traj)])
    c.sync(2.0)
    c.arm()
    start_us = c.start(0.3)
    stalls.windows = sorted(stalls.windows + [(start_us + t, start_us + t + d) for t, d in after_start])
    traj0 = start_us + 3_000_000
    tilt, errors = 0.0, []
    while inner.now_us() < traj0 + int(traj_s * 1e6):
        c.pump(0.01)
        pos, q = world.pose_at(inner.now_us())
        tilt = max(tilt, _tilt_deg(q))
        tau = (inner.now_us() - traj0) / 1e6
        if tau >= 1.0:
            errors.append(float(np.linalg.norm(np.asarray(pos) - traj.evaluate(tau).pos)))
    statuses = [m.status() for m in inner.modules]
    return {"tilt_deg": tilt, "rmse_m": float(np.sqrt(np.mean(np.square(errors)))),
            "modes": [st.mode for st in statuses], "reasons": [st.safety_reason for st in statuses],
            "stamp_error_max_ms": mocap.stamp_error_max_us / 1e3, "held": late.held,
            "stamped_late": mocap.stamped_late}  # fmt: skip


def test_t4_takes_off_from_level_on_the_floor_without_rolling_over() -> None:
    """The 2026-12-16 roll-over with no load at all: f9522df's clipped pseudo-inverse rolled t4 over 0.2-0.9 s
    after the start (max tilt 140 deg, 1.378 m RMSE, every module back to synced); the bounded allocation keeps
    the torque and lifts it to its hover attitude (5.2 deg from level)."""
    r = take_off("t4")
    assert r["tilt_deg"] < 12.0, r
    assert r["rmse_m"] < 0.005, r
    assert set(r["modes"]) <= {"flying", "landing"} and r["reasons"] == [0] * 4, r  # landing: the program ended
    report(f"t4 from the floor, circle: max tilt {r['tilt_deg']:.1f} deg, RMSE {r['rmse_m'] * 1e3:.1f} mm")


@pytest.mark.parametrize("name, seed", [("t4", 0), ("t4", 1), ("rect6", 0), ("rect6", 1)])
def test_take_off_with_the_host_late_and_its_poses_bunched(name: str, seed: int) -> None:
    """The loaded bridge's lateness (steps up to 10-40 ms late): the host stalls 10-40 ms every 10-200 ms, from
    before the clocks are synchronised to the end; its packets reach the radio in bursts up to 40 ms late, and the
    pose it relays after a stall is stamped newer than it is (by up to a frame period: it relays the newest
    frame). The take-off and the flight are as without it."""
    stalls = Stalls.drawn(100 + seed, 0, 30_000_000, (10_000, 40_000))
    r = take_off(name, stalls, seed=seed)
    # the injection did act: packets held to stalls' ends, poses relayed stamped late (by up to a frame period,
    # 8.3 ms: how much late depends on where the frames fall in the stalls)
    assert r["held"] > 100 and r["stamped_late"] > 10 and r["stamp_error_max_ms"] > 0.0, r
    assert r["tilt_deg"] < (12.0 if name == "t4" else 2.0), r
    assert r["rmse_m"] < 0.005, r
    assert set(r["modes"]) <= {"flying", "landing"} and not any(r["reasons"]), r
    report(f"{name} from the floor, host stalling 10-40 ms (seed {seed}): max tilt {r['tilt_deg']:.1f} deg, "
           f"RMSE {r['rmse_m'] * 1e3:.1f} mm, poses stamped up to {r['stamp_error_max_ms']:.1f} ms late")  # fmt: skip


@pytest.mark.parametrize("name", ["t4", "rect6"])
def test_a_host_stalled_past_the_mocap_timeout_at_take_off_fails_safe_on_the_floor(name: str) -> None:
    """One stall of 85 ms half a second into the take-off: with the 10 ms latency and a frame period the modules'
    newest pose is older than mocap_timeout_us (100 ms) and every module fails safe (HMQ_ERR_NO_MOCAP), comes
    down and stops its motors: the structure never lifts (rect6's 1.08 m RMSE of 2026-12-16) and does not tip."""
    r = take_off(name, after_start=[(500_000, 85_000)])
    assert r["reasons"] == [-51] * len(r["reasons"]), r  # HMQ_ERR_NO_MOCAP, every module
    assert all(m in ("synced", "failsafe") for m in r["modes"]), r
    assert r["tilt_deg"] < 10.0, r
    assert r["rmse_m"] > 0.9, r

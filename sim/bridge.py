"""``hmodquad bridge``: the simulator paced to the wall clock, its modules served as Crazyflie endpoints.

Module i listens on UDP ``port + i`` (cflib's ``udp://HOST:PORT`` driver: one
datagram per CRTP packet). What arrives on the app channel enters the simulated
radio on its way to the compiled module runtime; what the module sends goes
back the same way and out to the last address that talked to that endpoint.
The radio is the channel model (``sim/csrc/hmq_radio.h``, docs/radio.md):
``radios`` Crazyradios, each serving a block of modules, each with its
broadcast endpoint on UDP ``port + n_modules + r``: one datagram there (CRTP
header + app-channel packet) is one broadcast on radio r, reaching each of its
modules or not, as ``hmodquad fly`` sends beacons and poses through a real
Crazyradio (a beacon is stamped as it leaves the radio, as the cflib transport
stamps it). The module URIs name their radio and its broadcast endpoint
(``udp://HOST:PORT?radio=R&broadcast=BPORT``). cflib's own link services
(TOCs, parameters, pings) are answered at once; the channel carries cflib's
10 Hz pings and its polls itself. The structure starts at rest on the floor (S's origin
at z = 0, level) and lands back on it. With mocap_out set, the simulated
motion capture (120 Hz, with its latency, noise and dropouts) is published as
MAVLink ``ATT_POS_MOCAP`` in NED.

The loop runs the C world up to "now" (wall clock), then waits for datagrams
until the next control step is due. Lateness is how far behind its due wall
time the first control step of each batch ran; headroom is simulated time
over the wall time spent computing it (how much faster than real time the
bridge could run).
"""

from __future__ import annotations

import ctypes as C
import ipaddress
import json
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hmodquad.frames import enu_to_ned
from hmodquad.loopback import CONTROL_PERIOD_US
from hmodquad.protocol import BEACON_STAMP_AT, MODES, MocapBeacon, SyncBeacon, SyncRequest
from hmodquad.radio_broadcast import stamp
from hmodquad.runtime import ModuleRuntime
from hmodquad.structure import StructureSpec, build

from hmodquad.boards import BOARDS

from .actuators import armed_idle
from .board import motor_ratios
from .cworld import CWorld
from .endpoint import PLATFORM, CrazyflieEndpoint, header, packet
from .module_vars import Power
from .world import Imperfections, radio_links

DEFAULT_PORT = 19850
FLYING = MODES.index("flying")
APP_HEADER_MASK = 0xF3  # the link bits (2-3) are cflib's; port 13, channel 2 is the app channel
APP = header(PLATFORM, 2) & APP_HEADER_MASK
# packets whose u64 host time at BEACON_STAMP_AT is stamped as they leave the radio: their lengths
STAMPED = {bytes([1, SyncBeacon.TYPE]): 13, bytes([1, SyncRequest.TYPE]): 12, bytes([1, MocapBeacon.TYPE]): 27}


@dataclass
class BridgeStats:
    late_us: list[float] = field(default_factory=list)  # per batch of control steps
    busy_s: float = 0.0
    simulated_s: float = 0.0
    wall_s: float = 0.0
    mocap_sent: int = 0
    to_unknown_peer: int = 0  # module packets before any client talked to that endpoint
    clock_skew_us: list[float] = field(default_factory=list)  # the truth: modules' structure clocks at one step
    flight_clock_skew_us: list[float] = field(default_factory=list)  # ... while they are armed, flying or landing
    flight_host_offset_us: list[float] = field(default_factory=list)  # their mean structure time - host time, flying
    flight_pose_age_us: list[float] = field(default_factory=list)  # poses' age on arrival at the modules, by the truth
    mocap_gap_max_ms: float = 0.0  # the longest wall time between two motion-capture frames it published
    broadcasts_in: int = 0  # datagrams on the broadcast endpoints that became broadcasts
    broadcasts_dropped: int = 0  # ... that were not app-channel packets
    radios: list[dict[str, object]] = field(default_factory=list)  # each radio's channel statistics, at the end

    def summary(self) -> dict[str, float]:
        late = np.array(self.late_us) if self.late_us else np.zeros(1)
        return {
            "late_p50_us": float(np.percentile(late, 50)),
            "late_p99_us": float(np.percentile(late, 99)),
            "late_max_us": float(late.max()),
            "headroom": float(self.simulated_s / self.busy_s) if self.busy_s > 0 else float("inf"),
            "simulated_s": self.simulated_s,
            "wall_s": self.wall_s,
            "mocap_sent": float(self.mocap_sent),
            **_percentiles("true_clock_skew_us", self.clock_skew_us),
            **_percentiles("flight_clock_skew_us", self.flight_clock_skew_us),
            **_percentiles("flight_host_offset_us", [abs(v) for v in self.flight_host_offset_us]),
            **_percentiles("flight_pose_age_us", self.flight_pose_age_us),
            "mocap_gap_max_ms": self.mocap_gap_max_ms,
            "broadcasts_in": float(self.broadcasts_in),
            "broadcasts_dropped": float(self.broadcasts_dropped),
        }


# the kernel's receive time of each datagram (Linux's SO_TIMESTAMPNS, 35; Python does not name it)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_SCM_TIMESTAMPNS = _SO_TIMESTAMPNS
_KERNEL_STAMPS = _SO_TIMESTAMPNS is not None and hasattr(socket.socket, "recvmsg")


def _bind(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    if _KERNEL_STAMPS:
        s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    try:
        s.bind((host, port))
    except OSError:
        s.close()
        raise
    return s


def _percentiles(name: str, values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    v = np.array(values)
    return {f"{name}_p50": float(np.percentile(v, 50)), f"{name}_p99": float(np.percentile(v, 99)), f"{name}_max": float(v.max())}


class Bridge:
    def __init__(
        self,
        spec: StructureSpec,
        *,
        imperfections: Imperfections | None = None,
        seed: int = 0,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        mocap_out: str | None = None,
        requires_arming: bool | None = None,
        fail_rotors: Sequence[tuple[int, int, float]] = (),
        battery: Callable[[int], float] | None = None,
        radios: int = 1,
    ) -> None:
        """requires_arming None: each module as its board (a CF2 has no arming; a Bolt, or no board, has).
        battery(i): overrides module i's battery voltage (V) as reported (pm.vbat, and what a firmware in the
        loop measures); default the simulated battery's (sim/actuators.py), which also drives the motors and
        pm.state in either case."""
        self.spec = spec
        self.structure = build(spec)
        imp = Imperfections() if imperfections is None else imperfections
        self.world = CWorld(self.structure, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), imperfections=imp, seed=seed,
                            radios=radios)  # fmt: skip
        w = self.world._w
        w.held, w.has_ground, w.on_ground, w.ground_z = False, True, True, 0.0
        for module, rotor, t_s in fail_rotors:  # (0-based module, rotor M1..M4 = 0..3, s of the log's time)
            self.world.fail_rotor(4 * module + rotor, int(t_s * 1e6))
        w.arm_with_mode = 0  # the platform is armed when its endpoint is (cflib's arming request)
        for i, m in enumerate(spec.modules):  # the firmware's propeller test, as the board's (a Bolt's without one)
            self.world._lib.hmq_health_init(C.byref(w.health[i]), m.params.board is None or BOARDS[m.params.board].brushless)
        for c in range(len(self.structure.max_thrust)):
            w.thrust[c] = 0.0
        links = radio_links(imp, len(spec.modules), seed)
        self.modules = [ModuleRuntime() for _ in spec.modules]
        self.world.attach(self.modules, links)
        self._battery = battery
        self._lib, self._wp = self.world._lib, C.byref(w)
        def arming(i: int) -> bool:
            if requires_arming is not None:
                return requires_arming
            board = spec.modules[i].params.board
            return board is None or BOARDS[board].requires_arming

        self.endpoints = [
            CrazyflieEndpoint(
                m,
                (lambda data, i=i: self._lib.hmq_world_send(self._wp, i, data, len(data), self._arrival_us)),
                requires_arming=arming(i),
                on_arming=(lambda armed, i=i: self._lock_motors(i, not armed)),
                power=(lambda i=i: self.power(i)),
                motors=(lambda i=i: self.motor_ratios(i)),
                health=w.health[i],
                idle=armed_idle(self.structure, i),
            )
            for i, m in enumerate(self.modules)
        ]
        for i, e in enumerate(self.endpoints):
            self._lock_motors(i, not e.platform_armed)
        self.sockets: list[socket.socket] = []
        self._mav = None  # before the sockets: close() after a failed bind reads it
        self.broadcast_sockets: list[socket.socket] = []  # one per radio
        n, n_radios = len(spec.modules), max(self.world.radio_of) + 1
        try:
            for i in range(n):
                self.sockets.append(_bind(host, port + i))
        except OSError as e:
            self.close()
            raise OSError(f"cannot bind UDP {host}:{port + len(self.sockets)} for module {len(self.sockets) + 1}: {e}") from e
        try:
            for r in range(n_radios):
                self.broadcast_sockets.append(_bind(host, port + n + r))
        except OSError as e:
            self.close()
            raise OSError(f"cannot bind UDP {host}:{port + n + len(self.broadcast_sockets)} for radio "
                          f"{len(self.broadcast_sockets) + 1}'s broadcasts: {e}") from e  # fmt: skip
        self.peers: list[tuple[str, int] | None] = [None] * n
        radio_q = "radio={}&" if self.world.radio_params is not None else ""  # the ideal channel has no airtime to budget
        self.uris = [f"udp://{host}:{port + i}?{radio_q.format(r)}broadcast={port + n + r}"
                     for i, r in enumerate(self.world.radio_of)]  # fmt: skip
        if mocap_out:
            from pymavlink import mavutil

            self._mav = mavutil.mavlink_connection(mocap_out, source_system=1, source_component=1, dialect="common")
        self.stats = BridgeStats()
        self._buf = C.create_string_buffer(32)
        self._from = C.c_int(0)
        self._wall0, self._sim0 = time.perf_counter(), 0
        self._mono0 = time.monotonic()  # the same instant on the host's clock
        self._arrival_us = 0  # the datagram being handled arrived at this simulated time
        self._last_frame = -1  # the newest mocap frame sent (its time, us)
        self._last_publish: float | None = None

    def _sim_now_us(self) -> int:
        """The wall clock in simulated time: what the world's time should be now."""
        return self._sim0 + int((time.perf_counter() - self._wall0) * 1e6)

    def _host_us(self, sim_us: int) -> int:
        """A simulated time on the host's clock (time.monotonic, as hmodquad.mocap.host_clock_us)."""
        return int(self._mono0 * 1e6) + (sim_us - self._sim0)

    def battery_voltage(self, module: int) -> float:
        """Module's battery voltage (V): the hook given, else the simulated battery's at its terminals."""
        if self._battery is not None:
            return float(self._battery(module))
        return self.world.battery_voltage(module)

    def power(self, module: int) -> Power:
        """What module's power management reports (pm.vbat, pm.state): pm.state is the simulated battery's."""
        return Power(self.battery_voltage(module), self.world.pm_state(module))

    def motor_ratios(self, module: int) -> tuple[int, int, int, int]:
        """The 16-bit ratios module's motors got at the last step (its commands u, or its propeller test's), as
        motor.m1..m4 report them."""
        w = self.world._w
        if w.testing[module]:
            return tuple(int(r) for r in w.health[module].ratio)  # type: ignore[return-value]
        return motor_ratios(self.world.last_forces()[module], bool(w.motors_locked[module]))

    def _lock_motors(self, module: int, locked: bool) -> None:
        self.world._w.motors_locked[module] = int(locked)

    # ---- the loop ----

    def status_line(self) -> str:
        """One line for a person watching: time, each module's mode, datagrams, the structure's height."""
        modes = " ".join(m.status().mode for m in self.modules)
        rx = sum(e.counters.received for e in self.endpoints)
        dropped = sum(e.counters.dropped for e in self.endpoints)
        busy = ""
        if self.world.radio_params is not None:
            busy = "  radios busy " + " ".join(f"{s.traffic_utilisation:.0%}" for s in self.world.channel_stats())
        return (f"t {self.stats.simulated_s:7.1f} s  modes {modes}  z {self.world._w.pos[2]:5.2f} m  "
                f"datagrams {rx} ({dropped} dropped)  peers {sum(p is not None for p in self.peers)}/{len(self.peers)}"
                + busy)  # fmt: skip

    def serve(
        self,
        duration_s: float | None = None,
        stop: threading.Event | None = None,
        status: Callable[[str], None] | None = None,
    ) -> BridgeStats:
        """Run paced to the wall clock until duration_s (None: forever) or stop is set; status() each second."""
        w = self.world._w
        wall0, sim0 = time.perf_counter(), int(w.now_us)
        self._wall0, self._sim0, self._mono0 = wall0, sim0, time.monotonic()
        next_heartbeat, next_drain, next_skew, next_status = sim0, sim0 + 1_000_000, sim0, sim0
        self._last_frame = -1
        try:
            while not (stop is not None and stop.is_set()):
                elapsed = time.perf_counter() - wall0
                if duration_s is not None and elapsed >= duration_s:
                    break
                target = sim0 + int(elapsed * 1e6)
                busy0 = time.perf_counter()
                if int(w.next_step_us) <= target:
                    self.stats.late_us.append(target - int(w.next_step_us))
                self._advance(target)
                now = int(w.now_us)
                self._publish_mocap(now)
                if self._mav is not None and now >= next_heartbeat:
                    self._mav.mav.heartbeat_send(2, 0, 0, 0, 0)  # MAV_TYPE_QUADROTOR, generic autopilot
                    next_heartbeat = now + 1_000_000
                for i, e in enumerate(self.endpoints):
                    e.supervise(now / 1e3)  # its timeouts, whoever listens
                    if self.peers[i] is not None:
                        for p in e.due_log_packets(now / 1e3, now // 1000):
                            self._send(i, p)
                if now >= next_drain:
                    self.world.drain_log(keep=True)
                    next_drain = now + 1_000_000
                if now >= next_skew:
                    self._sample_clock_skew()
                    next_skew = now + 100_000
                if status is not None and now >= next_status:
                    self.stats.simulated_s = (now - sim0) / 1e6
                    status(self.status_line())
                    next_status = now + 1_000_000
                self.stats.busy_s += time.perf_counter() - busy0
                # sleep until the next step is due or a module's packet reaches the host, whichever is first
                due = self._next_due_us()
                wait = (due - sim0) / 1e6 - (time.perf_counter() - wall0)
                self._receive(max(0.0, min(wait, 0.002)))
        finally:
            self.stats.simulated_s = (int(w.now_us) - sim0) / 1e6
            self.stats.wall_s = time.perf_counter() - wall0
            self.world.drain_log(keep=True)
            self.stats.radios = [s.to_json() for s in self.world.channel_stats()]
        return self.stats

    def _sample_clock_skew(self) -> None:
        """Every module stepped at the same instant last: their structure times then should agree (with the host's)."""
        statuses = [m.status() for m in self.modules]
        if all(s.synced for s in statuses):
            times = [s.structure_time_us for s in statuses]
            self.stats.clock_skew_us.append(float(max(times) - min(times)))
            if any(s.mode in ("armed", "flying", "landing") for s in statuses):
                self.stats.flight_clock_skew_us.append(float(max(times) - min(times)))
                # the host's clock when they stepped: hmodquad fly's (this machine's CLOCK_MONOTONIC, which
                # paces the bridge too), so structure time minus it is the modules' error
                host_us = self._host_us(int(self.world._w.next_step_us) - CONTROL_PERIOD_US)
                self.stats.flight_host_offset_us.append(float(np.mean(times)) - host_us)
                # the oldest pose on arrival in each module's current STATUS interval, less its clock's error
                self.stats.flight_pose_age_us += [s.pose_age_max_us - (s.structure_time_us - host_us)
                                                  for s in statuses if s.pose_age_max_us]  # fmt: skip

    def _advance(self, target_us: int) -> None:
        """Run the world to target_us; packets reaching the host on the way go out as they arrive."""
        w = self.world._w
        while int(w.now_us) < target_us:
            self._lib.hmq_world_run_radio(self._wp, self.world._modules, target_us)
            while (n := self._lib.hmq_world_host_pop(self._wp, int(w.now_us), self._buf, C.byref(self._from))) > 0:
                self._send(self._from.value, packet(PLATFORM, 2, self._buf.raw[:n]))
                self.endpoints[self._from.value].counters.app_out += 1

    def _next_due_us(self) -> int:
        """When the loop must run the world next (simulated us)."""
        return min(int(self.world._w.next_step_us), self._next_uplink_us())

    def _next_uplink_us(self) -> int:
        radio = self.world._w.radio
        return min((int(radio.up[k].at_us) for k in range(int(radio.n_up))), default=2**63)

    def _receive(self, timeout_s: float) -> None:
        readable, _, _ = select.select(self.sockets + self.broadcast_sockets, [], [], timeout_s)
        now_ms = int(self.world._w.now_us) / 1e3
        for s in readable:
            if s in self.broadcast_sockets:
                self._receive_broadcasts(self.broadcast_sockets.index(s))
                continue
            i = self.sockets.index(s)
            for _ in range(64):  # drain what is there, bounded
                try:
                    data, addr, arrived_us = self._recv(s)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ECONNREFUSED from an earlier send to a closed client
                    continue
                self.peers[i] = addr
                # stamped when it arrived (the kernel's stamp: a busy bridge reads it late), not when the world
                # last caught up: the radio's latency starts here
                self._arrival_us = max(int(self.world._w.now_us), arrived_us)
                for reply in self.endpoints[i].handle(data, now_ms):
                    self._send(i, reply)

    def _recv(self, s: socket.socket) -> tuple[bytes, tuple[str, int], int]:
        """A datagram, who sent it, and when it arrived in simulated time (the kernel's receive stamp where
        the platform has SO_TIMESTAMPNS, else now)."""
        if not _KERNEL_STAMPS:
            data, addr = s.recvfrom(64)
            return data, addr, self._sim_now_us()
        data, anc, _flags, addr = s.recvmsg(64, socket.CMSG_SPACE(16))
        for level, kind, raw in anc:
            if level == socket.SOL_SOCKET and kind == _SCM_TIMESTAMPNS and len(raw) >= 16:
                sec, nsec = struct.unpack("qq", raw[:16])
                mono = sec + nsec * 1e-9 - (time.time() - time.monotonic())  # CLOCK_REALTIME -> monotonic
                return data, addr, self._sim0 + int((mono - self._mono0) * 1e6)
        return data, addr, self._sim_now_us()

    def _broadcast_datagrams(self, radio: int) -> Iterator[tuple[bytes, bytes, int, bool]]:
        """What waits on radio `radio`'s broadcast endpoint (at most 64 datagrams): for each app-channel packet,
        its CRTP header, its payload, its arrival in simulated time and whether it is a stamped message; the
        rest is counted in `broadcasts_dropped`. Beacons and sync requests are stamped by the transport as they
        leave the radio, right before its USB write; here the UDP hop stands for that write, so a sender on
        this machine (whose clock is this one's, hmodquad.mocap.host_clock_us) gets the stamp of its arrival,
        and the radio's model adds the time it waited: the hop's own delay (a loaded host's) is not in it."""
        s = self.broadcast_sockets[radio]
        for _ in range(64):
            try:
                data, addr, arrived_us = self._recv(s)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            payload = data[1:]
            if not data or data[0] & APP_HEADER_MASK != APP or not 1 <= len(payload) <= 30:
                self.stats.broadcasts_dropped += 1
                continue
            arrival_us = max(int(self.world._w.now_us), arrived_us)
            timed = payload[:2] in STAMPED and len(payload) == STAMPED[payload[:2]]
            if timed and ipaddress.ip_address(addr[0]).is_loopback:
                payload = stamp(payload, BEACON_STAMP_AT, self._host_us(arrival_us))
            self.stats.broadcasts_in += 1
            yield data[:1], payload, arrival_us, timed

    def _receive_broadcasts(self, radio: int) -> None:
        """Datagrams on radio `radio`'s broadcast endpoint: each an app-channel packet, one broadcast."""
        for _header, payload, arrival_us, timed in self._broadcast_datagrams(radio):
            self._arrival_us = arrival_us
            self._lib.hmq_radio_broadcast_stamped(C.byref(self.world._w.radio), radio, payload, len(payload),
                                                  BEACON_STAMP_AT if timed else 0, arrival_us)  # fmt: skip

    def _send(self, module: int, data: bytes) -> None:
        peer = self.peers[module]
        if peer is None:
            self.stats.to_unknown_peer += 1
            return
        try:
            self.sockets[module].sendto(data, peer)
        except OSError:
            pass  # the client went away; the next datagram from it sets the peer again

    def _publish_mocap(self, now_us: int) -> None:
        """The motion capture's newest frame at now_us, if not sent yet."""
        pose = self.world.mocap(now_us)
        if pose is not None and pose.t_us != self._last_frame:
            self._last_frame = pose.t_us
            self._publish_pose(pose.t_us, pose.pos, pose.quat)

    def _publish_pose(self, t_us: int, pos: np.ndarray, quat: np.ndarray) -> None:
        if self._mav is None:
            return
        p, q = enu_to_ned(np.asarray(pos), np.asarray(quat))
        self._mav.mav.att_pos_mocap_send(t_us, [float(v) for v in q], float(p[0]), float(p[1]), float(p[2]))
        self.stats.mocap_sent += 1
        wall = time.perf_counter()
        if self._last_publish is not None:  # a stalled bridge stalls its motion capture too
            self.stats.mocap_gap_max_ms = max(self.stats.mocap_gap_max_ms, (wall - self._last_publish) * 1e3)
        self._last_publish = wall

    # ---- after ----

    def module_counters(self, i: int) -> dict[str, object]:
        """What module i's runtime counted: its safety record for the summary."""
        s = self.modules[i].status()
        return {"mode": s.mode, "safety_reason": s.safety_reason, "failsafes": s.failsafes, "emergencies": s.emergencies,
                "mocap_gated": s.mocap_gated, "mocap_reacquired": s.mocap_reacquired, "mocap_dropped": s.mocap_dropped,
                "clock_outliers": s.clock_outliers, "rx_errors": s.rx_errors}

    def log_columns(self) -> dict[str, np.ndarray]:
        """The whole session, one row per control step: the same columns as ``hmodquad sim``'s log.csv."""
        steps = self.world.kept_log()
        if steps is None:
            return {}
        n_rotors = len(self.structure.max_thrust)
        t = (steps["t_us"].astype(np.int64) - CONTROL_PERIOD_US) / 1e6
        cols = {"t": t}
        for k, name in enumerate("xyz"):
            cols[name] = steps["pos"][:, k]
        for k, name in enumerate(("qw", "qx", "qy", "qz")):
            cols[name] = steps["quat"][:, k]
        for k, name in enumerate(("x_ref", "y_ref", "z_ref")):
            cols[name] = steps["ref_pos"][:, k].astype(np.float64)
        for k, name in enumerate(("qw_ref", "qx_ref", "qy_ref", "qz_ref")):
            cols[name] = steps["att_ref"][:, k].astype(np.float64)
        for c in range(n_rotors):
            cols[f"u{c // 4 + 1}_{c % 4 + 1}"] = steps["command"][:, c].astype(np.float64)
        for i in range(len(self.spec.modules)):
            cols[f"vbat{i + 1}"] = steps["vbat"][:, i].astype(np.float64)
        cols["mode1"] = steps["mode0"].astype(np.float64)
        return cols

    def write_outputs(self, folder: Path) -> list[Path]:
        """log.csv, metrics.json (over the steps module 1 flew its program) and the plots."""
        from .report import write_log, write_outputs
        from .runner import SimResult, metrics

        cols = self.log_columns()
        if not cols:
            return []
        flying = cols["mode1"] == FLYING
        flown = {k: v[flying] for k, v in cols.items()}
        if len(flown["t"]):
            flown["t"] = flown["t"] - flown["t"][0]
        m = self.stats.summary()
        if len(flown["t"]) <= 500:  # no flight worth a plot: the log and the timing only
            folder.mkdir(parents=True, exist_ok=True)
            result = SimResult(self.structure, None, cols, m)  # type: ignore[arg-type]
            write_log(result, folder / "log.csv")
            (folder / "metrics.json").write_text(json.dumps(m, indent=1) + "\n")
            return [folder / "log.csv", folder / "metrics.json"]
        m.update(metrics(flown, self.structure, self.stats.simulated_s, self.stats.wall_s))
        return write_outputs(SimResult(self.structure, None, cols, m), folder, "bridge")  # type: ignore[arg-type]

    def close(self) -> None:
        for s in self.sockets + self.broadcast_sockets:
            s.close()
        if self._mav is not None:
            self._mav.close()

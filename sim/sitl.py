"""``hmodquad bridge STRUCTURE --firmware EXE``: the real Crazyflie firmware in the loop.

One firmware process per module (``make sitl``: the firmware of a checkout built natively with this
project's app and core; ``firmware/sitl`` is its hardware layer), stepped in lockstep with the bridge's
physics by ``sim/csrc/hmq_sitl.c``: simulated time drives each firmware's FreeRTOS tick and
``usecTimestamp()`` (the module's crystal: drift and boot offset from the world), each module's IMU goes in
at 1 kHz, and the motors' ratios the firmware's power distribution sets come out and drive the physics.

Module i listens on UDP ``port + i`` as without ``--firmware``, but every datagram is a CRTP packet for the
firmware itself (app-channel packets through the world's radio: latency, jitter, loss; the rest straight
through, as the emulated endpoints answer it): the firmware's own parameter and log subsystems, supervisor,
commander, app channel and the app answer cflib and cfclient. Everything else is the bridge's: the world, the floor, mocap out,
``--out``, the status line, ``--ideal``, ``--seed``.

The firmware processes die with the bridge: their end of the socket closing is the power going off, and
each asks the kernel to kill it if the bridge dies (``PR_SET_PDEATHSIG``), whatever ends the bridge.
"""

from __future__ import annotations

import ctypes as C
import functools
import os
import select
import socket
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from hmodquad import _native as N
from hmodquad.structure import StructureSpec

from .bridge import DEFAULT_PORT, Bridge
from .cworld import _World
from .world import Imperfections

BOLT_FULL_V = 2 * 4.2  # V: a charged 2S pack at rest (the firmware in the loop is a Bolt build)

MAX_M = N.MAX_MODULES
QUEUE = 512
ERRORS = {1: "died", 2: "stopped answering (hung)", 3: "sent a malformed message"}
CATCH_UP_SLICE_US = 4000  # the mocap's 120 Hz frames are 8.3 ms apart
MODE_NAMES = ("idle", "configured", "synced", "armed", "flying", "landing", "failsafe", "emergency")


class FirmwareError(RuntimeError):
    """A firmware process died, hung, or could not be started; the message names the module."""


class _Packet(C.Structure):
    _fields_ = [("at_us", C.c_uint64), ("module", C.c_uint8), ("len", C.c_uint8), ("data", C.c_uint8 * 31)]


class _Sitl(C.Structure):
    _fields_ = [
        ("n_modules", C.c_int),
        ("fd", C.c_int * MAX_M),
        ("answer_timeout_ms", C.c_int),
        ("next_tick_us", C.c_uint64),
        ("vbat", C.c_float * MAX_M),
        ("ratio", (C.c_uint16 * 4) * MAX_M),
        ("app_mode", C.c_uint8 * MAX_M),
        ("app_ref", (C.c_float * 3) * MAX_M),
        ("app_t_ms", C.c_uint32 * MAX_M),
        ("supervisor_info", C.c_uint16 * MAX_M),
        ("down_last_us", C.c_uint64 * (2 * MAX_M)),
        ("up_last_us", C.c_uint64 * (2 * MAX_M)),
        ("down", _Packet * QUEUE),
        ("up", _Packet * QUEUE),
        ("n_down", C.c_uint32),
        ("n_up", C.c_uint32),
        ("sent", C.c_uint32),
        ("lost", C.c_uint32),
        ("overflow", C.c_uint32),
        ("ticks", C.c_uint64),
        ("failed_module", C.c_int),
        ("error", C.c_int),
    ]


@functools.cache
def _lib() -> C.CDLL:
    from .cworld import _lib as world_lib

    dll = world_lib()
    W, S = C.POINTER(_World), C.POINTER(_Sitl)
    dll.hmq_sitl_sizeof.restype = C.c_ulong
    dll.hmq_sitl_init.argtypes = [S, C.c_int, C.POINTER(C.c_int), C.c_uint64]
    dll.hmq_sitl_run.argtypes = [S, W, C.c_uint64]
    dll.hmq_sitl_run.restype = C.c_int
    dll.hmq_sitl_send.argtypes = [S, W, C.c_int, C.c_char_p, C.c_size_t, C.c_uint64]
    dll.hmq_sitl_host_pop.argtypes = [S, C.c_uint64, C.c_char_p, C.POINTER(C.c_int)]
    dll.hmq_sitl_host_pop.restype = C.c_size_t
    dll.hmq_sitl_next_up_us.argtypes = [S]
    dll.hmq_sitl_next_up_us.restype = C.c_uint64
    dll.hmq_sitl_link.argtypes = [S, W, C.c_int, C.c_bool]
    dll.hmq_sitl_link.restype = C.c_int
    if dll.hmq_sitl_sizeof() != C.sizeof(_Sitl):
        raise RuntimeError(f"struct hmq_sitl is {dll.hmq_sitl_sizeof()} bytes, the mirror {C.sizeof(_Sitl)}")
    return dll


class FirmwareBridge(Bridge):
    """The bridge with a firmware process per module instead of the compiled runtime in this process."""

    def __init__(
        self,
        spec: StructureSpec,
        firmware: Path,
        *,
        imperfections: Imperfections | None = None,
        seed: int = 0,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        mocap_out: str | None = None,
        battery: Callable[[int], float] | None = None,
        fail_rotors: Sequence[tuple[int, int, float]] = (),
        answer_timeout_s: float = 10.0,
        radios: int = 1,
    ) -> None:
        firmware = Path(firmware)
        if not (firmware.is_file() and os.access(firmware, os.X_OK)):
            raise FirmwareError(f"--firmware {firmware}: no such executable (build it with `make sitl CRAZYFLIE_BASE=...`)")
        # the world, sockets and mocap as the bridge has them; the platform's arming is the firmware's own
        super().__init__(spec, imperfections=imperfections, seed=seed, host=host, port=port, mocap_out=mocap_out,
                         requires_arming=False, battery=battery, fail_rotors=fail_rotors, radios=radios)  # fmt: skip
        self.firmware = firmware
        self.endpoints = []  # the firmware answers CRTP itself
        self.datagrams_received = 0
        self._sitl_lib = _lib()
        self._procs: list[subprocess.Popen[bytes]] = []
        self._socks: list[socket.socket] = []
        cpus = sorted(os.sched_getaffinity(0))
        try:
            for i in range(len(spec.modules)):
                ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
                self._socks.append(ours)
                try:
                    cmd = [str(firmware), "--fd", str(theirs.fileno()), "--module", str(i), "--parent", str(os.getpid()),
                           "--cpu", str(cpus[i % len(cpus)])]  # fmt: skip
                    self._procs.append(subprocess.Popen(cmd, pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL))
                finally:
                    theirs.close()
        except OSError as e:
            self.close()
            raise FirmwareError(f"cannot start {firmware} for module {len(self._procs) + 1}: {e}") from e
        self.sitl = _Sitl()
        fds = (C.c_int * len(self._socks))(*[s.fileno() for s in self._socks])
        self._sitl_lib.hmq_sitl_init(C.byref(self.sitl), len(self._socks), fds, int(self.world._w.now_us))
        self.sitl.answer_timeout_ms = int(answer_timeout_s * 1000)
        self._sp = C.byref(self.sitl)
        self._set_batteries()

    # ---- what the endpoints did without a firmware ----

    def _lock_motors(self, module: int, locked: bool) -> None:
        pass  # the firmware's supervisor and power distribution decide what the motors get

    def battery_voltage(self, module: int) -> float:
        """What the firmware measures: the hook given, else the simulated battery's when the module names its
        board; a module without one gets the full 2S pack of the Bolt this firmware is built as (the simulator's
        battery for no board is a 1S cell: the firmware would fall to low power at its 6.4 V in 5 s)."""
        if self._battery is None and self.spec.modules[module].params.board is None:
            return BOLT_FULL_V
        return super().battery_voltage(module)

    def motor_ratios(self, module: int) -> tuple[int, int, int, int]:
        return tuple(int(r) for r in self.sitl.ratio[module])  # type: ignore[return-value]

    def module_modes(self) -> list[str]:
        """Each module's mode as its app logs it (hmq.mode); "booting" before the app runs."""
        return [MODE_NAMES[m] if m < len(MODE_NAMES) else "booting" for m in self.sitl.app_mode[: len(self._socks)]]

    def supervisor_info(self, module: int) -> int:
        return int(self.sitl.supervisor_info[module])

    def set_downlink(self, module: int, ok: bool) -> None:
        """Open or close module's radio downlink (the firmware's sends then fail, as with a busy radio)."""
        if self._sitl_lib.hmq_sitl_link(self._sp, C.byref(self.world._w), module, ok) < 0:
            self._raise_failure()

    def status_line(self) -> str:
        modes = " ".join(self.module_modes())
        return (f"t {self.stats.simulated_s:7.1f} s  firmware  modes {modes}  z {self.world._w.pos[2]:5.2f} m  "
                f"datagrams {self.datagrams_received}  peers {sum(p is not None for p in self.peers)}/{len(self.peers)}")  # fmt: skip

    def _sample_clock_skew(self) -> None:
        pass  # the firmware logs its structure time in ms only (hmq.t_ms): too coarse for the skew

    def _set_batteries(self) -> None:
        for i in range(len(self._socks)):
            self.sitl.vbat[i] = self.battery_voltage(i)

    # ---- the loop's two halves ----

    def _raise_failure(self) -> None:
        i, why = int(self.sitl.failed_module), ERRORS.get(int(self.sitl.error), "failed")
        code = self._procs[i].poll() if 0 <= i < len(self._procs) else None
        raise FirmwareError(f"module {i + 1} ({self.spec.modules[i].name}): its firmware {why}"
                            + (f" (exit status {code})" if code is not None else ""))  # fmt: skip

    def _advance(self, target_us: int) -> None:
        """Run to target_us in slices of at most CATCH_UP_SLICE_US, the motion capture sent after each: a
        bridge that fell behind the wall clock (a loaded machine) catches up without a gap in the mocap
        stream (a gap of 100 ms is a failsafe for every module)."""
        w = self.world._w
        self._set_batteries()
        while int(w.now_us) < target_us:
            until = min(target_us, int(w.now_us) + CATCH_UP_SLICE_US)
            while int(w.now_us) < until:
                if self._sitl_lib.hmq_sitl_run(self._sp, C.byref(w), until) < 0:
                    self._raise_failure()
                while (n := self._sitl_lib.hmq_sitl_host_pop(self._sp, int(w.now_us), self._buf, C.byref(self._from))) > 0:
                    self._send(self._from.value, self._buf.raw[:n])
            self._publish_mocap(int(w.now_us))

    def _next_uplink_us(self) -> int:
        return int(self._sitl_lib.hmq_sitl_next_up_us(self._sp))

    def _next_due_us(self) -> int:
        """Not every tick: the ticks run in C between two wakes. What the host sees is on time: a firmware's
        packet when it reaches the host, the next mocap frame when the system has it; a client's datagram
        wakes the loop and is stamped at its arrival."""
        w, imp = self.world._w, self.world.imperfections
        period = self.world._mocap.period_us
        frame = ((int(w.now_us) - imp.mocap_latency_us) // period + 1) * period + imp.mocap_latency_us
        return min(self._next_uplink_us(), frame)

    def _receive(self, timeout_s: float) -> None:
        readable, _, _ = select.select(self.sockets + self.broadcast_sockets, [], [], timeout_s)
        for s in readable:
            if s in self.broadcast_sockets:
                self._receive_firmware_broadcasts(self.broadcast_sockets.index(s))
                continue
            i = self.sockets.index(s)
            for _ in range(64):
                try:
                    data, addr, arrived_us = self._recv(s)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue
                self.peers[i] = addr
                self.datagrams_received += 1
                arrival = max(int(self.world._w.now_us), arrived_us)  # the kernel's stamp, as the bridge's
                self._sitl_lib.hmq_sitl_send(self._sp, C.byref(self.world._w), i, data, len(data), arrival)

    def _receive_firmware_broadcasts(self, radio: int) -> None:
        """A datagram on radio `radio`'s broadcast endpoint goes to each of its modules' firmware as the
        app-channel packet it is. The firmware's link has no broadcast airtime model: each copy takes that
        module's link (its latency and losses), and a beacon carries the host time of its arrival here, as
        the bridge stamps it (the link's latency is then the module's to measure, as with a unicast beacon)."""
        modules = [i for i, r in enumerate(self.world.radio_of) if r == radio]
        for header, payload, arrival_us, _timed in self._broadcast_datagrams(radio):
            crtp = header + payload
            self.datagrams_received += 1
            for i in modules:
                self._sitl_lib.hmq_sitl_send(self._sp, C.byref(self.world._w), i, crtp, len(crtp), arrival_us)

    def close(self) -> None:
        """Stop every firmware (their sockets closing is the power going off), then the bridge's sockets."""
        for s in getattr(self, "_socks", []):
            s.close()
        for p in getattr(self, "_procs", []):
            try:
                p.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=2.0)
        super().close()

    def log_columns(self) -> dict[str, np.ndarray]:
        cols = super().log_columns()
        for k in ("qw_ref", "qx_ref", "qy_ref", "qz_ref"):  # the firmware does not log F's attitude reference
            if k in cols:
                cols[k] = np.full_like(cols[k], np.nan)
        return cols

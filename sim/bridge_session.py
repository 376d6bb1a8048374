"""A whole no-hardware session in two processes: ``hmodquad bridge`` serving, ``hmodquad fly`` flying.

What a user would type in two terminals, run from Python for ``make demo`` and
``make bench``: the bridge on free UDP ports with MAVLink mocap out, ``fly`` over
``udp://`` reading that mocap, then Ctrl-C (SIGINT, or SIGTERM as a process
manager would send) to the bridge so it writes its outputs and prints its summary.
"""

from __future__ import annotations

import json
import random
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CLI = [sys.executable, "-m", "hmodquad.cli"]


def free_port_base(n: int) -> int:
    """A base port with n free UDP ports after it, on 127.0.0.1."""
    for _ in range(100):
        base = random.randint(20000, 60000)
        socks = []
        try:
            for i in range(n):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError("no free UDP ports on 127.0.0.1")


@dataclass
class SessionResult:
    fly_returncode: int
    flight: dict[str, Any]  # fly's --json report, or {"error": ...}
    bridge: dict[str, Any]  # the bridge's --json summary
    fly_stderr: str
    bridge_returncode: int
    bridge_stderr: str


def run_session(
    structure: str,
    n_modules: int,
    duration_s: float,
    out: Path | None = None,
    env: dict[str, str] | None = None,
    stop_signal: signal.Signals = signal.SIGINT,
    *,
    radios: int = 1,
    unicast: bool = False,
    trajectory: str | None = None,
    bridge_args: tuple[str, ...] = (),
    fly_args: tuple[str, ...] = (),
    firmware: str | None = None,
) -> SessionResult:
    """out: folders out/bridge and out/flight for their outputs; env: the processes' environment;
    stop_signal: what stops the bridge at the end (SIGINT: Ctrl-C); radios: the bridge's Crazyradios;
    unicast: fly sends beacons and poses to each module (else one broadcast per radio); firmware: a
    `make sitl` build to put in the loop (`hmodquad bridge --firmware`)."""
    base, mav = free_port_base(n_modules + radios), free_port_base(1)
    bridge_cmd = [*CLI, "bridge", structure, "--port", str(base), "--mocap-out", f"udpout:127.0.0.1:{mav}",
                  "--radios", str(radios), "--json", *bridge_args]  # fmt: skip
    if firmware is not None:
        bridge_cmd += ["--firmware", firmware]
    if out is not None:
        bridge_cmd += ["--out", str(out / "bridge")]
    bridge = subprocess.Popen(bridge_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert bridge.stdout is not None
        first = bridge.stdout.readline()  # printed once its sockets are bound, with the module URIs to fly
        if not first.startswith("hmodquad bridge:"):
            raise RuntimeError(f"the bridge did not start: {first}{bridge.stderr.read() if bridge.stderr else ''}")
        uris = first.split("modules: ", 1)[1].split(";", 1)[0].strip()
        fly_cmd = [*CLI, "fly", structure, "--uris", uris, "--mocap", f"mavlink:udpin:127.0.0.1:{mav}",
                   "--mocap-latency-ms", "10", "--duration", str(duration_s), "--json"]  # fmt: skip
        if unicast:
            fly_cmd.append("--unicast")
        if trajectory:
            fly_cmd += ["--trajectory", trajectory]
        fly_cmd += list(fly_args)
        if out is not None:
            fly_cmd += ["--out", str(out / "flight")]
        fly = subprocess.run(fly_cmd, capture_output=True, text=True, timeout=600, env=env)
    finally:
        bridge.send_signal(stop_signal)  # a clean stop: outputs, summary
        try:
            out_text, bridge_err = bridge.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            bridge.kill()  # never leave a bridge running behind a failed session (it loads the next ones)
            bridge.communicate()
            raise
    flight = json.loads(fly.stdout) if fly.returncode in (0, 1) and fly.stdout.strip() else {"error": fly.stderr[-400:]}
    summary = json.loads(out_text.strip().splitlines()[-1]) if out_text.strip() else {}
    return SessionResult(fly.returncode, flight, summary, fly.stderr, bridge.returncode, bridge_err)

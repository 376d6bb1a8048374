"""`hmodquad sim`: the paper's claims, other structures, the outputs, and refusals.

Short flights (8 s) with the default imperfections; bounds from the issue.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hmodquad.cli import main
from hmodquad.design import euler_zyx_deg
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.sim.physics import quat_to_matrix
from hmodquad.sim.runner import run
from hmodquad.structure import ModuleSpec, StructureSpec, build
from hmodquad.trajectory_spec import parse_trajectory_spec

SECONDS = 8.0


def euler_after(columns: dict[str, np.ndarray], t0: float = 1.0) -> np.ndarray:
    m = columns["t"] >= t0
    quats = np.column_stack([columns[k][m] for k in ("qw", "qx", "qy", "qz")])
    return np.array([euler_zyx_deg(quat_to_matrix(q)) for q in quats])


def test_helix4_tracks_with_s_pitched_about_minus_10_deg() -> None:
    r = run(preset_structure("helix4"), preset_trajectory("helix4"), SECONDS)
    assert r.metrics["pos_rmse_m"] <= 0.03
    assert all(m.bounded_steps == 0 for m in r.modules)  # the paper's pseudo-inverse throughout: its law unchanged
    pitch = euler_after(r.columns)[:, 1]
    assert abs(np.mean(pitch) + 10.0) < 2.0, f"mean S pitch {np.mean(pitch):.2f} deg"


@pytest.mark.parametrize("pitch_deg", [0.0, -5.0])
def test_rect5_holds_its_pitch_while_translating(pitch_deg: float) -> None:
    r = run(preset_structure("rect5"), preset_trajectory("rect5", pitch_deg), SECONDS)
    assert r.metrics["pos_rmse_m"] <= 0.03
    assert all(m.bounded_steps == 0 for m in r.modules)
    pitch = euler_after(r.columns)[:, 1]
    assert math.sqrt(np.mean((pitch - pitch_deg) ** 2)) <= 1.0
    moved = np.ptp(r.columns["x"]) + np.ptp(r.columns["y"])
    assert moved > 0.2, "it did translate"


def test_rect6_keeps_roll_and_pitch_level_while_translating() -> None:
    r = run(preset_structure("rect6"), preset_trajectory("rect6"), SECONDS)
    assert r.metrics["pos_rmse_m"] <= 0.03
    assert all(m.bounded_steps == 0 for m in r.modules)
    e = euler_after(r.columns)
    assert np.abs(e[:, 0]).max() <= 2.0 and np.abs(e[:, 1]).max() <= 2.0


UNTUNED = {
    "T4 circle": (
        StructureSpec(
            (
                ModuleSpec.r_module("a", (0.0, 0.0), pitch=math.radians(20)),
                ModuleSpec.r_module("b", (-0.12, 0.0)),
                ModuleSpec.r_module("c", (-0.24, 0.0), pitch=math.radians(-20)),
                ModuleSpec.r_module("d", (-0.12, 0.12), roll=math.radians(20)),
            ),
            name="T4",
        ),
        "circle:z=1,radius=0.4,period=8",
    ),
    "row3 helix": (
        StructureSpec(tuple(ModuleSpec.r_module(n, (0.0, -0.12 * i), roll=math.radians(10)) for i, n in enumerate("abc")), name="row3"),
        "helix:radius=0.3,z_min=0.8,z_max=1.2,period_xy=8,period_z=12,yaw_rate=15",
    ),
    "square4 rectangle": (
        StructureSpec(tuple(ModuleSpec.r_module(f"m{i}", (-0.12 * (i // 2), -0.12 * (i % 2))) for i in range(4)), name="square4"),
        "rectangle:z=1,length=1,width=0.5,period=16,yaw=30",
    ),
    "rect5 hover": (preset_structure("rect5"), "hover:x=0.2,y=-0.1,z=1.2,yaw=45,pitch=8"),
}


@pytest.mark.parametrize("case", sorted(UNTUNED))
def test_other_structures_fly_within_5_cm(case: str) -> None:
    spec, text = UNTUNED[case]
    assert build(spec).hover.feasible
    r = run(spec, parse_trajectory_spec(text), SECONDS, seed=3)
    assert r.metrics["pos_rmse_m"] <= 0.05, r.metrics
    assert r.metrics["att_rmse_deg"] <= 3.0, r.metrics
    assert all(m == "flying" for m in r.modes)


def test_cli_writes_the_log_metrics_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["sim", "rect5", "--pitch", "-5", "--duration", "3", "--out", str(out), "--json", "--seed", "2"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    for key in ("pos_rmse_m", "pos_max_m", "att_rmse_deg", "saturation_fraction", "realtime_factor"):
        assert key in metrics and math.isfinite(metrics[key])
    assert json.loads((out / "metrics.json").read_text()) == metrics
    with open(out / "log.csv") as f:
        header = next(csv.reader(f))
        rows = sum(1 for _ in f)
    required = "t x y z qw qx qy qz x_ref y_ref z_ref qw_ref qx_ref qy_ref qz_ref".split()
    assert all(k in header for k in required)
    assert sum(1 for k in header if k.startswith("u")) == 8
    assert abs(rows - 3.0 * 500) < 10, "one row per 2 ms control step"
    for png in ("path3d.png", "position_error.png", "attitude.png", "thrusts.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_cli_human_summary_and_ideal(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--structure", "rect6", "--trajectory", "hover:z=1", "--duration", "2", "--ideal"]) == 0
    out = capsys.readouterr().out
    assert "ideal" in out and "position RMSE" in out and "real-time factor" in out


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["sim", "--structure", "helix4", "--trajectory", "hover:z=1,pitch=5"], "needs 5 or 6 controllable DOF"),
        (["sim", "--structure", "rect5", "--trajectory", "hover:z=1,roll=5"], "needs 6 controllable DOF"),
        (["sim", "--structure", "rect5", "--trajectory", "spiral:z=1"], "unknown trajectory 'spiral'"),
        (["sim", "--structure", "rect5", "--trajectory", "circle:radius=0.5,speed=2"], "unknown key 'speed'"),
        (["sim", "--structure", "rect5", "--trajectory", "circle:radius=big"], "not a number"),
        (["sim", "helix4", "--pitch", "5"], "takes none"),
        (["sim"], "give an experiment"),
        (["sim", "rect6", "--structure", "rect5"], "not both"),
        (["sim", "rect6", "--duration", "0.5"], "more than 1 s"),
        (["sim", "--structure", "nope.yaml", "--trajectory", "hover:z=1"], "no such file"),
        (["sim", "helix4", "--gain", "kiR=600"], "kiR_z = 600 must be below kR_z x kw_z = 400"),
        (["sim", "helix4", "--gain", "kiR_y=-1"], "kiR_y: must be"),
    ],
)
def test_cli_refusals_exit_2_with_a_clear_message(argv: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_the_optional_position_integral_removes_a_mass_error_offset() -> None:
    """The paper's PD law leaves g x 10 % / kp_z of z error with a 10 % heavier structure; ki removes it."""
    from dataclasses import replace

    from hmodquad.control import Gains
    from hmodquad.sim.world import Imperfections

    heavy = replace(Imperfections(), mass_error=0.10)
    spec, traj = preset_structure("rect6"), parse_trajectory_spec("hover:z=1")

    def late_z_error(gains: Gains | None) -> float:
        c = run(spec, traj, 10.0, imperfections=heavy, gains=gains).columns
        late = c["t"] > 7.0
        return float(np.mean(c["z"][late] - c["z_ref"][late]))

    pd = late_z_error(None)
    assert pd == pytest.approx(-9.81 * 0.10 / Gains.default().kp[2], rel=0.2)
    with_integral = late_z_error(replace(Gains.default(), ki=(3.0, 3.0, 3.0)))
    assert abs(with_integral) < 0.01


@pytest.mark.parametrize(("stop", "code", "name"), [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")])
def test_sim_stopped_in_flight_writes_what_was_flown(tmp_path: Path, stop: signal.Signals, code: int, name: str) -> None:
    """Ctrl-C, or SIGTERM from a process manager, mid-flight: the log, metrics and plots of the flight so far."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hmodquad.cli", "sim", "rect6", "--duration", "3000", "--out", str(out)]
    master, slave = os.openpty()  # a terminal for stderr, so the progress bar says how far it has flown
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    seen = ""
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if select.select([master], [], [], 1.0)[0]:
                seen += os.read(master, 4096).decode(errors="replace")
            flown = re.findall(r"\(\s*([0-9.]+)/3000 s\)", seen)
            if flown and float(flown[-1]) > 3.0:
                break
        assert flown and float(flown[-1]) > 3.0, seen[-500:]
        proc.send_signal(stop)
        stdout, _ = proc.communicate(timeout=60)
        while select.select([master], [], [], 0.2)[0]:
            try:
                seen += os.read(master, 4096).decode(errors="replace")
            except OSError:  # the child closed its end
                break
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert proc.returncode == code, (stdout, seen[-500:])
    assert f"stopped by {name}" in stdout and "Traceback" not in seen, (stdout, seen[-500:])
    metrics = json.loads((out / "metrics.json").read_text())
    assert 3.0 < metrics["flown_s"] < 3000 and metrics["pos_rmse_m"] < 0.03, metrics
    with open(out / "log.csv") as f:
        rows = sum(1 for _ in f) - 1
    assert abs(rows - 500 * metrics["flown_s"]) < 10, (rows, metrics["flown_s"])
    for png in ("path3d.png", "position_error.png", "attitude.png", "thrusts.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

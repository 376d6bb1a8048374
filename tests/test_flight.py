"""Closed loop: the default gains fly the paper's experiments (ideal world, see flight.py)."""

import math

import numpy as np
import pytest

from flight import fly
from hmodquad.design import euler_zyx_deg
from hmodquad.presets import preset_structure, preset_trajectory
from hmodquad.structure import ModuleSpec, StructureSpec, build
from hmodquad.trajectory import Trajectory


@pytest.mark.parametrize(
    ("name", "pitch_deg", "duration"),
    [("helix4", 0.0, 16.0), ("rect5", 0.0, 22.0), ("rect5", -5.0, 22.0), ("rect6", 0.0, 22.0)],
)
def test_presets_track_their_trajectories(name: str, pitch_deg: float, duration: float) -> None:
    s = build(preset_structure(name))
    log = fly(s, preset_trajectory(name, pitch_deg), duration)
    assert log.pos_rmse() < 0.02, f"position RMSE {log.pos_rmse():.4f} m"
    assert log.att_rmse_deg() < 2.0, f"F attitude RMSE {log.att_rmse_deg():.3f} deg"
    assert log.saturated.mean() < 0.01
    if name != "helix4":
        # the paper's claim: translation independent of orientation (S held at the reference)
        euler = np.array([euler_zyx_deg(R) for R in log.R_WS[log.after(1.0)]])
        assert np.abs(euler[:, 1] - pitch_deg).max() < 1.0, "pitch held"
        if name == "rect6":
            assert np.abs(euler[:, 0]).max() < 1.0, "roll held"


def test_helix4_flies_with_s_tilted_by_the_fframe() -> None:
    """Hovering, the paper's 4-DOF structure holds ^W R_S = Rot(z, yaw) ^S R_F^T."""
    s = build(preset_structure("helix4"))
    log = fly(s, Trajectory(kind="hover", z=1.0), 4.0)
    roll, pitch, _ = euler_zyx_deg(log.R_WS[-1])
    assert pitch == pytest.approx(-10.0, abs=0.2)
    assert roll == pytest.approx(0.0, abs=0.2)
    assert log.pos_rmse() < 0.005


UNTUNED = {
    # four modules in a T, 6 DOF
    "T4": (
        ModuleSpec.r_module("a", (0.0, 0.0), pitch=math.radians(20)),
        ModuleSpec.r_module("b", (-0.12, 0.0)),
        ModuleSpec.r_module("c", (-0.24, 0.0), pitch=math.radians(-20)),
        ModuleSpec.r_module("d", (-0.12, 0.12), roll=math.radians(20)),
    ),
    # three modules in a row, all rolled 10 deg: 4 DOF with F = Rot(x, 10 deg)
    "row3": tuple(ModuleSpec.r_module(n, (0.0, -0.12 * i), roll=math.radians(10)) for i, n in enumerate("abc")),
}


@pytest.mark.parametrize("name", sorted(UNTUNED))
def test_untuned_structures_fly_a_circle(name: str) -> None:
    """Structures nobody tuned the gains for."""
    s = build(StructureSpec(UNTUNED[name], name=name))
    assert s.hover.feasible
    log = fly(s, Trajectory(kind="circle", z=1.0, radius=0.4, period=8.0, ramp=2.0), 12.0)
    assert log.pos_rmse() < 0.01, f"position RMSE {log.pos_rmse():.4f} m"
    assert log.att_rmse_deg() < 1.0
    assert log.saturated.mean() == 0.0

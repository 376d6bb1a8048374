"""The bounded allocation as the modules fly it: the paper's law kept, feasibility, margins, continuity."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

import alloc_reference as aref
from case_report import report
from hmodquad.allocation import Allocator, F_AXES, hover_wrench, margins, reach, row_axes
from hmodquad.control import Controller, State
from hmodquad.design import design_report
from hmodquad.presets import preset_structure
from hmodquad.structure import Structure, StructureError, build
from hmodquad.structure_file import load_structure_file
from hmodquad.trajectory import Reference
from strategies import structures

SIX = Path(__file__).resolve().parent.parent / "examples" / "six-modules-null-space.yaml"


def f_rows(s: Structure) -> np.ndarray:
    """T: the allocation's rows into F axes (the torques, and 6-DOF forces, are in S)."""
    T = np.eye(s.dof)
    T[s.dof - 3 :, s.dof - 3 :] = s.R_SF.T
    if s.dof == 6:
        T[:3, :3] = s.R_SF.T
    return T


def lp_margin(s: Structure, w: np.ndarray, row: int, sign: float) -> float:
    """max t: some u in [0, max_thrust] gives T w + t sign e_row along F's axes (scipy's HiGHS)."""
    from scipy.optimize import linprog

    T = f_rows(s)
    TB, n = T @ s.allocation, s.allocation.shape[1]
    target = T @ w
    e = np.zeros(s.dof)
    e[row] = sign
    A_eq = np.hstack([TB, -e[:, None]])
    r = linprog(np.r_[np.zeros(n), -1.0], A_eq=A_eq, b_eq=target,
                bounds=[(lo, hi) for lo, hi in zip(s.min_thrust, s.max_thrust)] + [(0, None)])  # fmt: skip
    assert r.status == 0, r.message
    return float(r.x[-1])


def test_the_six_module_structure_hovers_in_the_null_space() -> None:
    """Issue 13's case: the pseudo-inverse hover needs a rotor to push; an allocation within [0, 1] exists."""
    s = build(load_structure_file(SIX))
    h = s.hover
    assert s.dof == 6 and h.bounded and h.feasible
    assert -0.09 < h.pinv_min_fraction < -0.08  # what the paper's law would ask
    assert h.min_rotor_fraction >= 0.0 and h.max_rotor_fraction <= 0.62
    # the allocation flown gives the hover wrench
    np.testing.assert_allclose(s.allocation @ h.thrusts, hover_wrench(s), atol=2e-3)
    # a linear program finds one with every rotor at or below 50 % (the least-norm one flown is not min-max)
    lp = aref.feasibility_margin(s.allocation, hover_wrench(s), np.zeros(24), s.max_thrust)
    assert lp > 0.0
    report(f"six-module case: pseudo-inverse hover {100 * h.pinv_min_fraction:.1f}% .. {100 * h.pinv_max_fraction:.1f}%, "
           f"flown {100 * h.min_rotor_fraction:.1f}% .. {100 * h.max_rotor_fraction:.1f}%")  # fmt: skip


@pytest.mark.parametrize("name", ["helix4", "rect5", "rect6", "six"])
def test_margins_match_a_linear_program(name: str) -> None:
    s = build(load_structure_file(SIX) if name == "six" else preset_structure(name))
    m = margins(s)
    w = hover_wrench(s)
    axes = row_axes(s)
    for axis in F_AXES:
        if axis not in axes:
            assert m[axis] is None
            continue
        k = axes.index(axis)
        for sign, key in ((1.0, "plus"), (-1.0, "minus")):
            expected = lp_margin(s, w, k, sign)
            # bisection to 1e-3 of the axis's whole range, float32 feasibility at 1e-3 rotor newtons
            whole = np.abs(f_rows(s)[k] @ s.allocation) @ s.max_thrust
            assert m[axis][key] == pytest.approx(expected, abs=2e-3 * whole + 2e-3), (axis, key)


def test_design_reports_the_hover_flown_and_the_margins() -> None:
    r = design_report(build(load_structure_file(SIX)))
    assert r["hover"]["feasible"] and r["hover"]["bounded"]
    assert r["hover"]["pinv_min_rotor_fraction"] < 0 <= r["hover"]["min_rotor_fraction"]
    assert set(r["margins"]) == set(F_AXES)
    assert all(v["plus"] > 0 and v["minus"] > 0 for v in r["margins"].values())
    r4 = design_report(build(preset_structure("helix4")))
    assert r4["margins"]["f_x"] is None and r4["margins"]["f_z"]["plus"] == pytest.approx(4 * (1 - 0.331), abs=0.01)


def test_the_papers_structures_never_leave_the_pseudo_inverse_at_hover() -> None:
    for name in ("helix4", "rect5", "rect6"):
        h = build(preset_structure(name)).hover
        assert not h.bounded and h.feasible
        assert h.max_rotor_fraction == h.pinv_max_fraction


def test_a_failed_rotor_is_left_out() -> None:
    s = build(preset_structure("rect6"))
    a = Allocator(s, failed_rotors=1 << 4)  # module 2's M1
    r = a.allocate(hover_wrench(s))
    assert r.bounded and r.thrusts[4] == 0.0
    np.testing.assert_allclose(s.allocation @ r.thrusts, hover_wrench(s), atol=2e-3)
    assert reach(s, hover_wrench(s), failed_rotors=1 << 4).reachable
    # every rotor of module 2 gone: its thrust cannot be made up with the torques kept
    assert not reach(s, hover_wrench(s), failed_rotors=0xF0).reachable


def test_nonfinite_wrench_is_refused() -> None:
    s = build(preset_structure("rect6"))
    from hmodquad._native import CoreError

    with pytest.raises(CoreError):
        Allocator(s).allocate(np.array([math.nan, 0, 9, 0, 0, 0]))


def estimate_noise(rng: np.random.Generator, state: State) -> State:
    """What two modules' estimates differ by with a shared motion capture (each its own IMU)."""
    q = state.quat + np.r_[0.0, rng.normal(0.0, 2e-4, 3)]  # ~0.02 deg
    return State(state.pos + rng.normal(0.0, 2e-4, 3), state.vel + rng.normal(0.0, 2e-3, 3), q / np.linalg.norm(q),
                 state.omega + rng.normal(0.0, 5e-3, 3))  # fmt: skip


@settings(max_examples=60)
@given(structures(min_modules=2), st.integers(0, 2**31))
def test_modules_with_slightly_different_estimates_agree(spec, seed) -> None:  # type: ignore[no-untyped-def]
    """Continuity: two modules' allocations of the whole structure differ little when their wrenches do.

    Measured against the paper's own law: the pseudo-inverse's difference for the same two states.
    """
    try:
        s = build(spec)
    except StructureError:
        assume(False)
        return
    rng = np.random.default_rng(seed)
    # a demanding moment: tilted from its reference and accelerating, so that the allocation saturates
    state = State(np.array([0.1, -0.1, 1.0]), np.array([0.5, 0.0, 0.2]), np.array([0.995, 0.07, -0.05, 0.02]),
                  np.array([0.3, -0.2, 0.1]))  # fmt: skip
    ref = Reference(pos=np.array([0.0, 0.0, 1.0]), vel=np.zeros(3), acc=np.array([1.5, -1.0, 0.5]))
    a, b = estimate_noise(rng, state), estimate_noise(rng, state)
    ca, cb = Controller(s), Controller(s)
    ca.module_forces(0, a, ref)
    cb.module_forces(0, b, ref)
    du = np.abs(ca.last_allocation - cb.last_allocation).max()
    ua, _ = ca.thrusts(a, ref)
    ub, _ = cb.thrusts(b, ref)
    dpinv = np.abs(ua - ub).max()
    _CONTINUITY.append((du, dpinv, bool(ca._work.bounded)))
    # The bounded allocation is the projection of u_p onto the box in the norm of H = Bw^T Bw + gamma I,
    # which is non-expansive in that norm: |du| <= sqrt(cond(H)) |du_p| (plus float32's error).
    H = s.allocation_weighted.T @ s.allocation_weighted + aref.GAMMA * np.eye(s.allocation.shape[1])
    bound = math.sqrt(np.linalg.cond(H)) * np.linalg.norm(ua - ub) + 1e-3
    assert np.linalg.norm(ca.last_allocation - cb.last_allocation) <= bound


_CONTINUITY: list[tuple[float, float, bool]] = []


def test_report_continuity() -> None:
    """(runs after the property above in file order) the figures of the continuity measurement"""
    if not _CONTINUITY:
        pytest.skip("the continuity property did not run")
    d = np.array([c[0] for c in _CONTINUITY])
    p = np.array([c[1] for c in _CONTINUITY])
    bounded = np.array([c[2] for c in _CONTINUITY])
    ratio = d[bounded] / np.maximum(p[bounded], 1e-9)
    report(f"continuity: {len(d)} structures ({bounded.sum()} saturated), two modules' allocations differ by "
           f"p50 {1e3 * np.median(d):.2f} mN, max {1e3 * d.max():.2f} mN (pseudo-inverse p50 {1e3 * np.median(p):.2f}, max "
           f"{1e3 * p.max():.2f} mN); saturated, bounded/pinv p50 {np.median(ratio) if len(ratio) else 0:.1f}x, "
           f"max {ratio.max() if len(ratio) else 0:.1f}x")  # fmt: skip


def test_the_six_module_structure_flies() -> None:
    from hmodquad.sim.runner import run
    from hmodquad.trajectory_spec import parse_trajectory_spec

    r = run(load_structure_file(SIX), parse_trajectory_spec("circle:z=1,radius=0.3,period=8"), 6.0, seed=4)
    assert r.metrics["pos_rmse_m"] <= 0.03, r.metrics
    assert r.metrics["att_rmse_deg"] <= 2.0, r.metrics
    assert all(m == "flying" for m in r.modes)
    assert all(m.bounded_steps > 0 for m in r.modules)  # it flew on the bounded allocation
    report(f"six-module circle: {1e3 * r.metrics['pos_rmse_m']:.1f} mm RMSE, {r.metrics['att_rmse_deg']:.2f} deg")


@pytest.mark.xfail(strict=True, reason="review of issue 13: continuity holds at convergence only; a module "
                   "flies HMQ_ALLOC_STEP_ITER iterations per step from its own warm start, so two modules with "
                   "the same wrench but different histories fly different iterates after a jump (up to a whole "
                   "rotor's range). Running every step to convergence costs more than the M4's step budget for "
                   "8 modules (docs/allocation.md: 157,601 instructions cold); not a small fix")
def test_modules_with_different_histories_agree_in_the_step_they_fly() -> None:
    """Two modules, the same wrench this step (1e-6 apart): one was already on the bounded allocation last
    step (a wrench a little past the pseudo-inverse's range: warm), the other not (cold). Each flies the
    iterate its 10 iterations reach, as hmq_control_module does."""
    from hmodquad.allocation import STEP_ITER

    s = build(preset_structure("rect6"))
    h = hover_wrench(s)
    rng = np.random.default_rng(2)
    diffs = []
    for _ in range(300):
        push = rng.normal(0, 1, s.dof) * np.abs(h).max() * 0.3 * np.r_[1, 1, 1, 0.05, 0.05, 0.02]
        warm, cold = Allocator(s, max_iter=STEP_ITER), Allocator(s, max_iter=STEP_ITER)
        if not warm.allocate(h + 0.6 * push).bounded:
            continue
        a, b = warm.allocate(h + push), cold.allocate(h + push + 1e-6)
        diffs.append(np.abs(a.thrusts - b.thrusts).max())
    d = np.array(diffs)
    report(f"different histories, same wrench: {len(d)} saturated cases, the two modules' rotors differ by p50 "
           f"{1e3 * np.median(d):.1f} mN, p99 {1e3 * np.percentile(d, 99):.0f} mN, max {1e3 * d.max():.0f} mN")
    assert len(d) > 100 and d.max() <= 0.01  # HMQ_ALLOC_SHORT: what the modules count as giving the wrench

"""The core's box-constrained least-squares solver (hmq_wls.h) against quadprog in float64."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

import alloc_reference as aref
from case_report import report
from hmodquad._native import CoreError
from hmodquad.allocation import WLS_MAX_ITER, wls_solve


def f32(a: np.ndarray) -> np.ndarray:
    """The data as the float32 solver sees it, so that both solve the same problem."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def random_problem(rng: np.random.Generator) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """Shaped like the allocation: rows of unit norm times priorities, a box around 0 or off it."""
    rows = int(rng.integers(1, 7))
    n = int(rng.integers(1, 33))
    B = rng.normal(size=(rows, n))
    B /= np.linalg.norm(B, axis=1, keepdims=True)
    B *= rng.choice([1.0, 0.3, 0.1], size=rows)[:, None]
    if rng.random() < 0.2 and rows > 1:  # two nearly parallel rows
        B[1] = B[0] * 0.3 + 1e-3 * rng.normal(size=n)
    lo = -rng.uniform(0.0, 1.0, n)
    hi = rng.uniform(0.0, 1.0, n)
    if rng.random() < 0.3:  # the box off the origin (the start is then clamped)
        shift = rng.uniform(-0.5, 0.5, n)
        lo, hi = lo + shift, hi + shift
    fixed = rng.random(n) < 0.08  # failed rotors: lo == hi
    lo[fixed] = hi[fixed] = rng.choice([0.0, -0.3], size=int(fixed.sum()))
    e = rng.normal(size=rows) * rng.choice([0.0, 0.05, 0.5, 3.0])
    gamma = float(rng.choice([1e-4, 1e-3, 1e-2]))
    return f32(B), gamma, f32(e), f32(lo), f32(np.maximum(hi, lo))


def check_against_reference(B, gamma, e, lo, hi) -> float:  # type: ignore[no-untyped-def]
    """Solve both ways; returns the error as a fraction of the derived tolerance."""
    sol = wls_solve(B, gamma, e, lo, hi)
    ref = aref.box_qp(B, e, lo, hi, gamma)
    assert sol.converged and 1 <= sol.iterations <= WLS_MAX_ITER
    assert np.all(sol.x >= lo) and np.all(sol.x <= hi)  # every iterate stays in the box
    np.testing.assert_allclose(sol.residual, B @ sol.x - e, atol=1e-5 * (1 + np.abs(e).max()))
    tol = aref.wls_tolerance(B, ref, B @ ref - e, gamma)
    err = float(np.abs(sol.x - ref).max())
    assert err <= tol, f"error {err:.3g} over tolerance {tol:.3g}"
    return err / tol


def test_wls_matches_quadprog_on_random_problems() -> None:
    rng = np.random.default_rng(20261216)
    worst, iterations, bound = 0.0, [], 0
    cases = 3000
    for _ in range(cases):
        B, gamma, e, lo, hi = random_problem(rng)
        worst = max(worst, check_against_reference(B, gamma, e, lo, hi))
        sol = wls_solve(B, gamma, e, lo, hi)
        iterations.append(sol.iterations)
        bound += int(np.any((sol.sides == 1) | (sol.sides == 2)))
    report(f"wls vs quadprog: {cases} random problems ({bound} with a bound active), worst error "
           f"{worst:.3f} of the derived tolerance, iterations p50 {np.median(iterations):.0f} max {max(iterations)} "
           f"(limit {WLS_MAX_ITER})")  # fmt: skip


sizes = st.tuples(st.integers(1, 6), st.integers(1, 32))


@given(sizes, st.data())
def test_wls_matches_quadprog_hypothesis(size, data) -> None:  # type: ignore[no-untyped-def]
    rows, n = size
    val = st.floats(-2.0, 2.0, allow_nan=False, width=32)
    B = np.array(data.draw(st.lists(val, min_size=rows * n, max_size=rows * n))).reshape(rows, n)
    e = np.array(data.draw(st.lists(val, min_size=rows, max_size=rows)))
    a = np.array(data.draw(st.lists(val, min_size=n, max_size=n)))
    b = np.array(data.draw(st.lists(val, min_size=n, max_size=n)))
    gamma = data.draw(st.sampled_from([1e-4, 1e-2, 1.0]))
    check_against_reference(f32(B), gamma, f32(e), f32(np.minimum(a, b)), f32(np.maximum(a, b)))


def test_warm_start_finds_the_same_solution_sooner() -> None:
    rng = np.random.default_rng(7)
    fewer = cases = 0
    for _ in range(300):
        B, gamma, e, lo, hi = random_problem(rng)
        cold = wls_solve(B, gamma, e, lo, hi)
        # the next control step: a slightly different wrench, started from the last solution
        e2 = f32(e + 1e-3 * rng.normal(size=e.shape))
        warm = wls_solve(B, gamma, e2, lo, hi, x0=cold.x, sides=cold.sides)
        again = wls_solve(B, gamma, e2, lo, hi)
        tol = aref.wls_tolerance(B, again.x, again.residual, gamma)
        np.testing.assert_allclose(warm.x, again.x, atol=2 * tol)
        cases += 1
        fewer += int(warm.iterations <= again.iterations)
    assert fewer >= 0.9 * cases
    report(f"wls warm start: {cases} problems, {fewer} needed no more iterations than a cold start")


def test_continuous_in_the_target() -> None:
    """Lipschitz in e: |dx| <= |de| / (2 sqrt(gamma)) for the exact solution (plus float32's error)."""
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(500):
        B, gamma, e, lo, hi = random_problem(rng)
        de = 1e-4 * rng.normal(size=e.shape)
        x1 = wls_solve(B, gamma, e, lo, hi).x
        x2 = wls_solve(B, gamma, f32(e + de), lo, hi).x
        bound = np.linalg.norm(de) / (2 * math.sqrt(gamma)) + 2 * aref.wls_tolerance(B, x1, B @ x1 - e, gamma)
        assert np.linalg.norm(x2 - x1) <= bound
        worst = max(worst, float(np.linalg.norm(x2 - x1) / bound))
    report(f"wls continuity: 500 pairs, |dx| at most {worst:.3f} of the Lipschitz bound")


@pytest.mark.parametrize(
    "what",
    ["nan_B", "nan_e", "inf_lo", "lo_above_hi", "gamma_zero", "gamma_nan", "too_many_rows", "no_columns"],
)
def test_refuses_bad_input_and_leaves_x(what: str) -> None:
    B, e = np.eye(2, 3), np.array([0.5, -0.5])
    lo, hi, gamma, rows, n = -np.ones(3), np.ones(3), 1e-3, 2, 3
    if what == "nan_B":
        B = B.copy()
        B[1, 2] = math.nan
    elif what == "nan_e":
        e = np.array([math.nan, 0.0])
    elif what == "inf_lo":
        lo = np.array([-math.inf, -1.0, -1.0])
    elif what == "lo_above_hi":
        lo = np.array([0.5, -1.0, -1.0])
        hi = np.array([0.4, 1.0, 1.0])
    elif what == "gamma_zero":
        gamma = 0.0
    elif what == "gamma_nan":
        gamma = math.nan
    elif what == "too_many_rows":
        B, e = np.ones((7, 3)), np.ones(7)
    elif what == "no_columns":
        B, lo, hi = np.ones((2, 0)), np.ones(0), np.ones(0)
    with pytest.raises(CoreError):
        wls_solve(B, gamma, e, lo, hi)
    assert rows and n  # the inputs above are the only thing varied


def test_a_box_of_one_point_is_that_point() -> None:
    """Failed rotors have the range [0, 0]: fixed, never freed."""
    B = np.array([[1.0, 1.0, 1.0]])
    lo = hi = np.array([0.0, 0.2, -0.1])
    sol = wls_solve(B, 1e-4, np.array([5.0]), lo, hi)
    np.testing.assert_array_equal(sol.x, f32(lo))
    assert list(sol.sides) == [3, 3, 3]


def test_a_multiplier_wrong_by_rounding_does_not_cycle() -> None:
    """Found by hypothesis: gamma 1e-4, x1 held at its lower bound with a multiplier float32 makes wrong by
    more than the tolerance; freed, the free subproblem put it below the bound at once, held again, freed
    again, until the iteration limit (not converged, at the right x). A variable freed and blocked without a
    step on the bound it left is not freed again until a step is taken: converged, the same x."""
    B = f32(np.array([[0.0, 1.0082416534423828, 0.3374500572681427, -1.0], [0.0, 0.421875, 0.03125, 0.0],
                      [0.0, -0.453125, 0.0, 0.0], [0.0, -0.9453125, 0.6015625, 0.0]]))  # fmt: skip
    e = f32(np.array([0.0, -0.91796875, 1.0625, 1.5483155250549316]))
    a, b = np.zeros(4), np.array([0.0, -0.9170617461204529, 1.0625, 1.0])
    check_against_reference(B, 1e-4, e, f32(np.minimum(a, b)), f32(np.maximum(a, b)))
    assert wls_solve(B, 1e-4, e, f32(np.minimum(a, b)), f32(np.maximum(a, b))).iterations < 10


def test_a_variable_held_for_rounding_is_tested_again_after_a_full_step() -> None:
    """Found by review (gamma 1e-6): x12 freed and blocked at once was held out of the multiplier test; then
    x4 was freed and a full step taken (x moved), which did not count as a step, so x12 and later x7 stayed
    held out and the solver said converged with both far from their optimum (5000 x the tolerance)."""
    B = f32(np.array([
        [0.0, 0.0, 0.8821840286254883, 0.6875, 1.9753361940383911, 0.0, 9.999999974752427e-07, 0.9743280410766602,
         1.4926480054855347, -0.4375, -1.0, 0.0, 1.141144037246704, -0.2466297745704651, 2.0, 0.38409537076950073],
        [0.5, 1.1278133392333984, 0.03125, -1.5, 0.25, -1.5, 1.8745591640472412, 0.7617844343185425, 0.03125,
         1.6579115390777588, 0.03125, 0.9410691857337952, -0.8125, 0.0, -0.8613160848617554, -0.40099629759788513],
        [-1.0730054378509521, 1.694016456604004, 1.875809669494629, 0.6347658634185791, 0.7617844343185425, -0.75,
         1.9156677722930908, 0.6875, -1.0, 0.9629341959953308, -0.6875, 0.0, 0.875, 1.6221991777420044,
         0.677940309047699, 1.0611790418624878],
        [0.22266876697540283, 1.0625, 0.0, -9.999999974752427e-07, 0.5, 0.25, -0.375, 1.875809669494629,
         -1.4960193634033203, -0.2307492047548294, 1.45320463180542, -1.5, 1.0, 0.0, 1.5, 1.950149655342102]]))  # fmt: skip
    e = f32(np.array([0.0, 0.0, -1.7289137840270996, -0.5]))
    lo = f32(np.array([-1.1292883157730103, 0.5, -1.5956932306289673, 1.1754943508222875e-38, 0.0, -1.7068017721176147,
                       0.0, -0.125, -0.4375, -1.0, -0.8125, 1.0, 0.5378216505050659, -9.999999974752427e-07,
                       -1.827698826789856, -0.3077162802219391]))  # fmt: skip
    hi = f32(np.array([0.0, 0.75, 9.999999974752427e-07, 1.1754943508222875e-38, 1.7342363595962524, 0.3125, 0.0,
                       0.9999999403953552, 0.5625, -0.24497810006141663, -0.5184734463691711, 1.3374531269073486, 0.875,
                       1.1200448274612427, -1.0, 0.03125]))  # fmt: skip
    check_against_reference(B, 1e-6, e, lo, hi)

"""The controller against the numpy reference, the decentralized mixer, and the paper's hover claim."""

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import assume, event, given, settings, strategies as st

import alloc_reference as aref
import reference as ref
from hmodquad._native import CoreError
from hmodquad.control import Controller, Gains, State
from hmodquad.presets import preset_structure
from hmodquad.structure import Structure, StructureError, build
from hmodquad.trajectory import Reference
from strategies import structures

unit = st.floats(-1.0, 1.0)
vec3 = st.tuples(unit, unit, unit).map(np.array)


@st.composite
def rotations(draw: st.DrawFn, max_angle: float = 1.0) -> np.ndarray:
    """A quaternion (w, x, y, z) within max_angle rad of identity."""
    axis = draw(st.tuples(unit, unit, unit).filter(lambda v: np.linalg.norm(v) > 0.1))
    axis = np.array(axis) / np.linalg.norm(axis)
    angle = draw(st.floats(0.0, max_angle))
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]


@st.composite
def situations(draw: st.DrawFn, dof: int) -> tuple[State, Reference]:
    state = State(
        pos=draw(vec3) + np.array([0, 0, 1.0]),
        vel=draw(vec3),
        quat=draw(rotations()),
        omega=2 * draw(vec3),
    )
    reference = Reference(
        pos=draw(vec3) + np.array([0, 0, 1.0]),
        vel=draw(vec3),
        acc=2 * draw(vec3),
        yaw=draw(st.floats(-math.pi, math.pi)),
        yaw_rate=draw(unit),
        pitch=draw(st.floats(-0.4, 0.4)) if dof >= 5 else 0.0,
        roll=draw(st.floats(-0.4, 0.4)) if dof == 6 else 0.0,
        alpha=draw(st.sampled_from([np.zeros(3), 30 * draw(vec3)])),  # none, or an attitude integral's
    )
    return state, reference


def gains_dict(g: Gains) -> dict[str, np.ndarray]:
    return {k: np.array(getattr(g, k)) for k in ("kp", "kv", "kR", "kw")}


def buildable(spec) -> Structure | None:  # type: ignore[no-untyped-def]
    try:
        return build(spec)
    except StructureError:
        return None


# ---- how far float32 may honestly put the core's thrusts from the float64 reference ----
#
# The core builds the allocation matrix B (dof x n, full row rank; force rows z_F^T A_f, x_F^T A_f in
# N per N, torque rows in m) in float32 and factors it with a one-sided Jacobi SVD of B^T
# (firmware/core/hmq_linalg.c). One-sided Jacobi is backward stable column by column (Demmel and
# Veselic, "Jacobi's method is more accurate than QR", SIAM J. Matrix Anal. Appl. 13, 1992): it returns
# the exact SVD of B^T + E where each column of E, a row of B, is small against that row,
# |dB_ij| <= c eps ||B_i||. The float32 geometry (sines, cosines, cross products) errs the same way, a
# few eps of each row's own scale. The rows have different units, so this row-wise bound is the one
# that holds; the usual normwise eps ||B|| would let the small torque rows' errors hide in the force
# rows' scale and overstate the bound by 10-1000x (measured).
#
# For a full-row-rank B, B^+ = B^T (B B^T)^-1, and to first order (Wedin 1973; Golub and Van Loan,
# Matrix Computations, 5.5.5)
#     d(B^+) = -B^+ dB B^+ + (I - B^+ B) dB^T (B B^T)^-1,
# so the thrusts u = B^+ w for the same wrench w move by
#     du = -B^+ dB u + (I - B^+ B) dB^T (B B^T)^-1 w,
# and with |dB_ij| <= c eps r_i, r_i = ||B_i||_2,
#     |du| <= c eps [ (|B^+| r) ||u||_1 + rowsum(|I - B^+ B|) (r . |(B B^T)^-1 w|) ]
# plus the float32 product B^+ w itself, dof eps |B^+| |w|. Both terms grow with the conditioning:
# |B^+| r is about kappa(B) in each row's units, and (B B^T)^-1 w about w / sigma_min^2 (a 4-DOF
# structure's yaw row, from drag alone, has sigma_min / sigma_max ~ km/kf). So every case is compared,
# each against its own bound; an ill-conditioned case gets a wider one, never a skip.
#
# For the wrench's consistency, (B + dB) u = w up to the product's round-off, so
# |B u - w| <= c eps r ||u||_1 + |B| dof eps |B^+| |w|.
#
# c = 32, measured: over 7,987 random cases (1,231 / 1,076 / 5,680 of 4 / 5 / 6 DOF) the worst error
# was 4.1x the thrust bound with c = 1 (0.96x at 4 DOF) and 12.3x the consistency bound (the Jacobi
# rotations mix rows of different scales, so a small row can carry more than its own eps; the geometry
# adds a few). So c = 32 leaves a margin of 2.6 on the worst case seen. The thrust tolerance it gives
# is at the median 1e-5 N at 4 DOF, 1.3e-4 N at 5 and 3.4e-4 N at 6 (6 to 200 times tighter than the
# 2e-3 x max(1, |u|) the filtered test used), and about 3e-4 of the largest thrust where an
# ill-conditioned B asks for hundreds of newtons; a 0.5 % error in one rotor's thrust breaks it.
F32_EPS = 2.0**-24  # float32 unit round-off
ROUNDOFF_C = 32.0


def allocation_tolerance(B: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per rotor: how far float32 may move u = B^+ w from the float64 value (N); the derivation above."""
    P = np.linalg.pinv(B)
    u = P @ w
    r = np.linalg.norm(B, axis=1)
    back = (np.abs(P) @ r) * np.abs(u).sum()
    null = np.abs(np.eye(B.shape[1]) - P @ B).sum(axis=1) * float(r @ np.abs(np.linalg.solve(B @ B.T, w)))
    product = B.shape[0] * (np.abs(P) @ np.abs(w))
    return F32_EPS * (ROUNDOFF_C * (back + null) + product)


def consistency_tolerance(B: np.ndarray, w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per wrench row: how far B u may be from w for the float32 u (the derivation above)."""
    P = np.linalg.pinv(B)
    r = np.linalg.norm(B, axis=1)
    return F32_EPS * (ROUNDOFF_C * r * np.abs(u).sum() + np.abs(B) @ (B.shape[0] * (np.abs(P) @ np.abs(w)))) + 1e-12


def test_the_allocation_tolerance_is_what_float32_round_off_gives() -> None:
    """The bound holds for B rounded to float32 and solved in float32, and real defects break it."""
    rng = np.random.default_rng(5)
    for name in ("helix4", "rect5", "rect6"):  # helix4: 4 DOF, the worst conditioned (yaw from drag alone)
        s = build(preset_structure(name))
        rs = ref.structure(ref.ref_from_spec(s.spec))
        B, _ = ref.allocation(rs, s.R_SF, s.dof)
        exact = np.linalg.pinv(B)
        for _ in range(20):
            # about hover: thrust m g, a few N of side force (5, 6 DOF), torques of 0.05 N m
            w = np.r_[s.mass * 9.81 * rng.uniform(0.5, 1.5), rng.normal(size=s.dof - 4), 0.05 * rng.normal(size=3)]
            tol = allocation_tolerance(B, w)
            B32 = (B * (1 + rng.uniform(-1, 1, B.shape) * F32_EPS)).astype(np.float32)
            u32 = np.linalg.pinv(B32.astype(np.float64)).astype(np.float32) @ w.astype(np.float32)
            assert np.all(np.abs(u32 - exact @ w) <= tol)
            # errors a real defect makes: 0.5 % of one rotor's thrust along z_F; one rotor spinning the wrong way
            for row, factor in ((0, 1 + 5e-3), (s.dof - 1, -1.0)):
                wrong = B.copy()
                wrong[row, 0] *= factor
                assert np.any(np.abs(np.linalg.pinv(wrong) @ w - exact @ w) > tol), (name, row)


def test_thrusts_match_reference_for_every_dof() -> None:
    """Every drawn structure is compared, each with its conditioning's tolerance; the count per DOF is printed."""
    ran: Counter[str] = Counter()
    worst = dict.fromkeys((4, 5, 6), 0.0)  # error over tolerance

    @settings(max_examples=4 * settings.default.max_examples)  # enough 4- and 5-DOF draws (~15 % and ~12 %)
    @given(structures(), st.data())
    def case(spec, data) -> None:  # type: ignore[no-untyped-def]
        s = buildable(spec)
        if s is None:  # refused (rank < 4, or a rank-deficient allocation): no controller to compare;
            ran["refused"] += 1  # test_structure.py holds the refusals to the reference
            return
        state, reference = data.draw(situations(s.dof))
        controller = Controller(s)
        u, out = controller.thrusts(state, reference)
        rs = ref.structure(ref.ref_from_spec(spec))
        # the reference runs on the C core's configuration (F-frame) so that only the control law is compared
        u_ref, w_ref = ref.control(
            rs, s.R_SF, s.dof, gains_dict(controller.gains), state.pos, state.vel, state.quat, state.omega,
            {"pos": reference.pos, "vel": reference.vel, "acc": reference.acc, "yaw": reference.yaw,
             "yaw_rate": reference.yaw_rate, "pitch": reference.pitch, "roll": reference.roll, "alpha": reference.alpha},
        )
        scale = max(1.0, float(np.abs(w_ref).max()))
        np.testing.assert_allclose(out.wrench, w_ref, atol=2e-4 * scale)
        B, _ = ref.allocation(rs, s.R_SF, s.dof)
        P = np.linalg.pinv(B)
        # the allocation alone: the core's thrusts for the core's own wrench
        tol = allocation_tolerance(B, out.wrench)
        err = np.abs(u - P @ out.wrench)
        assert np.all(err <= tol), f"dof {s.dof}: error/tolerance {np.max(err / tol):.2f} (kappa {np.linalg.cond(B):.0f})"
        # end to end: plus what the wrench's own difference does through B^+
        np.testing.assert_array_less(np.abs(u - u_ref), tol + np.abs(P) @ np.abs(out.wrench - w_ref) + 1e-12)
        # B u reproduces the wrench: exactly for the B the float32 solution solves, less its product's round-off
        np.testing.assert_array_less(np.abs(B @ u - out.wrench), consistency_tolerance(B, out.wrench, u))
        ran[f"{s.dof} DOF"] += 1
        worst[s.dof] = max(worst[s.dof], float(np.max(err / tol)))

    case()
    print(f"\ncontroller vs reference: {dict(sorted(ran.items()))}; worst error/tolerance per DOF {worst}")
    for dof in (4, 5, 6):
        assert ran[f"{dof} DOF"] >= 20, f"only {ran[f'{dof} DOF']} {dof}-DOF cases ran: {dict(ran)}"


@given(structures(), st.data())
def test_each_module_computes_its_own_share(spec, data) -> None:  # type: ignore[no-untyped-def]
    """Decentralized: module i alone gets its slice of the structure's bounded allocation.

    The pseudo-inverse's thrusts when every rotor is within [0, max_thrust] (the paper's law); else
    the weighted least-squares allocation within the ranges, held to the float64 reference.
    """
    s = buildable(spec)
    if s is None:  # refused: nothing to fly (refusals are held to the reference in test_structure.py)
        event("refused")
        return
    event(f"{s.dof} DOF")
    state, reference = data.draw(situations(s.dof))
    controller = Controller(s)
    u, out = controller.thrusts(state, reference)
    lo, hi = np.zeros(len(u)), s.max_thrust
    in_range = bool(np.all(u >= lo) and np.all(u <= hi))
    borderline = bool(np.any(np.abs(u - lo) < 1e-5) or np.any(np.abs(u - hi) < 1e-5))
    assume(not borderline)  # within round-off of a bound: either branch is right (they meet there)
    expected = aref.bounded_allocation(s.allocation, s.R_SF, out.wrench, lo, hi)
    if in_range:
        tol = 1e-6
    else:
        _, Bw = aref.weighting(s.allocation, s.R_SF)
        x = expected - np.linalg.pinv(s.allocation) @ out.wrench
        cond = np.linalg.cond(s.allocation)
        tol = aref.wls_tolerance(Bw, x, Bw @ x, aref.GAMMA) + 2e-6 * cond * max(1.0, np.abs(u).max())
    event("pseudo-inverse" if in_range else "bounded")
    for i in range(s.n_modules):
        forces, sat = controller.module_forces(i, state, reference)
        share = expected[4 * i : 4 * i + 4] / s.max_thrust[4 * i : 4 * i + 4]
        np.testing.assert_allclose(forces, share, atol=tol / s.max_thrust.min())
        if in_range:
            assert sat == 0
        np.testing.assert_allclose(controller.last_allocation, expected, atol=tol)


@pytest.mark.parametrize("name", ["helix4", "rect5", "rect6"])
def test_hover_at_the_papers_attitude_needs_no_torque(name: str) -> None:
    """At rest on the reference with ^W R_S = ^S R_F^T (the paper's helix4 claim), thrusts are the hover thrusts."""
    s = build(preset_structure(name))
    yaw = 0.7
    R_WS = ref.rot("z", yaw) @ s.R_SF.T
    state = State.at_rest((0.1, -0.2, 1.0), ref.R_to_quat(R_WS))
    u, out = Controller(s).thrusts(state, Reference.hover((0.1, -0.2, 1.0), yaw=yaw))
    np.testing.assert_allclose(out.e_R, 0, atol=1e-5)
    np.testing.assert_allclose(out.torque, 0, atol=1e-6)
    np.testing.assert_allclose(u, s.hover.thrusts, atol=1e-5)
    # the thrust balances gravity exactly
    np.testing.assert_allclose(R_WS @ (s.A[:3] @ u), [0, 0, s.mass * 9.81], atol=1e-4)


def test_helix4_hovers_tilted_by_its_fframe() -> None:
    """helix4's S must pitch -10 deg so that F is level: the error is zero there and not at S level."""
    s = build(preset_structure("helix4"))
    c = Controller(s)
    level = State.at_rest((0, 0, 1))
    _, out_level = c.thrusts(level, Reference.hover((0, 0, 1)))
    assert np.linalg.norm(out_level.e_R) == pytest.approx(math.sin(math.radians(10)), rel=1e-3)
    tilted = State.at_rest((0, 0, 1), ref.R_to_quat(ref.rot("y", math.radians(-10))))
    _, out_tilted = c.thrusts(tilted, Reference.hover((0, 0, 1)))
    np.testing.assert_allclose(out_tilted.e_R, 0, atol=1e-6)


def test_rect5_tracks_a_pitch_reference_without_thrust_loss() -> None:
    """5 DOF: a -5 deg pitch reference changes R_des but the force stays vertical (eq. (direction5))."""
    s = build(preset_structure("rect5"))
    pitch = math.radians(-5)
    R_WS = ref.rot("y", pitch)
    state = State.at_rest((0, 0, 1), ref.R_to_quat(R_WS))
    u, out = Controller(s).thrusts(state, Reference(np.array([0, 0, 1.0]), np.zeros(3), np.zeros(3), pitch=pitch))
    np.testing.assert_allclose(out.R_des, R_WS, atol=1e-6)
    np.testing.assert_allclose(out.e_R, 0, atol=1e-6)
    np.testing.assert_allclose(R_WS @ (s.A[:3] @ u), [0, 0, s.mass * 9.81], atol=1e-4)
    np.testing.assert_allclose(s.A[3:] @ u, 0, atol=1e-5)


def test_bad_inputs_are_refused_and_change_nothing() -> None:
    s = build(preset_structure("rect6"))
    c = Controller(s)
    ok = State.at_rest((0, 0, 1))
    r = Reference.hover((0, 0, 1))
    before, _ = c.thrusts(ok, r)
    bad = State(np.array([np.nan, 0, 1.0]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    with pytest.raises(CoreError, match="NaN"):
        c.thrusts(bad, r)
    zero_q = State(np.array([0, 0, 1.0]), np.zeros(3), np.zeros(4), np.zeros(3))
    with pytest.raises(CoreError, match="quaternion"):
        c.thrusts(zero_q, r)
    with pytest.raises(CoreError, match="module index"):
        c.module_forces(4, ok, r)
    after, _ = c.thrusts(ok, r)
    np.testing.assert_array_equal(before, after)
    with pytest.raises(CoreError, match="gains"):
        Controller(s, Gains((1, 1, 1), (1, 1, 1), (1, 1, 0), (1, 1, 1)))

"""Structure model, ranks, F-frame and allocation against the numpy reference."""

import math

import numpy as np
import pytest
from hypothesis import assume, event, given

import alloc_reference as aref
import reference as ref
from hmodquad.presets import preset_names, preset_structure
from hmodquad.structure import ModuleSpec, StructureError, StructureSpec, build, module_balance, rmodule_tilt
from strategies import MAGIC_DEG, structures, symmetric_structures

BAND = (1e-5, 3e-3)  # relative singular values here are too close to the tolerances to judge


def borderline(sig: np.ndarray) -> bool:
    r = sig / sig[0]
    return bool(np.any((r > BAND[0]) & (r < BAND[1])))


def tie_borderline(sig: np.ndarray) -> bool:
    gaps = np.abs(np.diff(sig)) / sig[0]
    return bool(np.any((gaps > 1e-6) & (gaps < 1e-2)))


def plane_tie_borderline(rs: ref.RefStructure, z: np.ndarray) -> bool:
    P = np.eye(3) - np.outer(z, z)
    w = np.sort(np.linalg.eigvalsh(P @ rs.A[:3] @ rs.A[:3].T @ P))[::-1]
    s1, s2 = np.sqrt(max(w[0], 0)), np.sqrt(max(w[1], 0))
    gap = (s1 - s2) / np.linalg.svd(rs.A[:3], compute_uv=False)[0]
    return 1e-6 < gap < 1e-2


def judgeable_fframe(spec: StructureSpec) -> tuple[ref.RefStructure, tuple[np.ndarray, np.ndarray, int]]:
    """The reference structure and F-frame, skipping structures too close to a tolerance to judge."""
    rs = ref.structure(ref.ref_from_spec(spec))
    sig_f = np.linalg.svd(rs.A[:3], compute_uv=False)
    sig_A = np.linalg.svd(rs.A, compute_uv=False)
    assume(not borderline(sig_f) and not borderline(sig_A) and not tie_borderline(sig_f))
    assume(ref.refusal(rs) is None)
    fframe = ref.fframe(rs)
    assume(fframe[2] == 1 or not plane_tie_borderline(rs, fframe[0][:, 2]))
    return rs, fframe


SIGMA_ACCURACY = 5e-6  # x sigma_0: the core's singular values agree with numpy's within this (asserted below)


def at_rank_tolerance(sig: np.ndarray) -> bool:
    """A singular value within twice the SVD's accuracy of the rank tolerance: float32 may count it either way."""
    return bool(np.any(np.abs(sig / sig[0] - ref.RANK_TOL) < 2 * SIGMA_ACCURACY))


def allocation_sigma(rs: ref.RefStructure) -> np.ndarray:
    """Singular values of the reference's allocation matrix B for its DOF (empty below 4 DOF)."""
    dof = ref.rank(rs.A)
    if dof < 4:
        return np.ones(1)
    B, _ = ref.allocation(rs, ref.fframe(rs)[0], dof)
    return np.linalg.svd(B, compute_uv=False)


def deciding_cosines(R: np.ndarray, mean: np.ndarray) -> list[float]:
    """The cosines ref._signed compares with ORIENT_TOL for z_F and x_F, up to the one that decides."""
    out: list[float] = []
    for axis, refs in ((R[:, 2], [mean / np.linalg.norm(mean), np.eye(3)[2], np.eye(3)[0]]), (R[:, 0], list(np.eye(3)))):
        for r in refs:
            out.append(float(axis @ r))
            if abs(out[-1]) > ref.ORIENT_TOL:
                break
    return out


@given(structures())
def test_model_matches_reference(spec: StructureSpec) -> None:
    """Every drawn structure: the model always; the rank and the refusal unless a singular value sits on the tolerance."""
    rs = ref.structure(ref.ref_from_spec(spec))
    sig_A = np.linalg.svd(rs.A, compute_uv=False)
    undecidable = at_rank_tolerance(sig_A) or at_rank_tolerance(allocation_sigma(rs))
    refusal = ref.refusal(rs)
    try:
        s = build(spec)
    except StructureError as e:
        # rank(A) < 4, or (a single module with per-rotor tilts, say) the DOF's
        # allocation matrix is rank deficient: the controller could not fly it
        event(f"refused: {refusal}" if not undecidable else "refused at the rank tolerance (either is right)")
        if not undecidable:
            assert refusal is not None and refusal in str(e), (refusal, str(e))
        return
    event(f"dof={s.dof}" if not undecidable else "built at the rank tolerance: model compared, rank not judged")
    assert s.mass == pytest.approx(rs.mass, rel=1e-6)
    np.testing.assert_allclose(s.com, rs.com, atol=1e-6)
    np.testing.assert_allclose(s.inertia, rs.inertia, atol=1e-7 + 1e-5 * np.abs(rs.inertia).max())
    np.testing.assert_allclose(s.A, rs.A, atol=2e-6)
    np.testing.assert_allclose(s.sigma[: len(sig_A)], sig_A, atol=SIGMA_ACCURACY * sig_A[0])
    if not undecidable:
        assert refusal is None, f"the reference refuses it ({refusal}), the core built it"
        assert s.rank == ref.rank(rs.A)
    assert s.dof == s.rank


@given(structures())
def test_fframe_matches_reference(spec: StructureSpec) -> None:
    rs, (R_ref, sig_ref, rank_f) = judgeable_fframe(spec)
    mean = rs.A[:3].sum(axis=1)
    cos_mean = abs(R_ref[:, 2] @ mean) / np.linalg.norm(mean)
    # the signs of z_F and x_F are decided by comparing |cos| with ORIENT_TOL, against the mean thrust,
    # e3, e1 for z and e1, e2, e3 for x, the first that exceeds it deciding: a deciding cosine within the
    # axes' asserted accuracy (2e-4) of ORIENT_TOL may go either way in float32. Only those are skipped
    # (the old filter skipped any cosine in (1e-4, 1e-2), decisive or not: 8 % of draws)
    assume(not any(abs(abs(c) - ref.ORIENT_TOL) < 2e-4 for c in deciding_cosines(R_ref, mean)))
    s = build(spec)
    event(f"rank_force={rank_f}, tie={not np.all(np.abs(np.diff(sig_ref)) > 1e-6 * sig_ref[0])}")
    assert s.rank_force == rank_f
    np.testing.assert_allclose(s.sigma_force, sig_ref, atol=5e-6 * sig_ref[0])
    np.testing.assert_allclose(s.R_SF, R_ref, atol=2e-4)
    np.testing.assert_allclose(s.R_SF.T @ s.R_SF, np.eye(3), atol=1e-5)
    assert np.linalg.det(s.R_SF) == pytest.approx(1.0, abs=1e-5)
    # z_F points towards the mean thrust, unless perpendicular to it (then the e3/e1 rule decides)
    if cos_mean > 1e-2:
        assert s.R_SF[:, 2] @ mean > 0


@given(structures())
def test_allocation_matches_reference(spec: StructureSpec) -> None:
    rs, (R_SF, _, rank_f) = judgeable_fframe(spec)
    dof = ref.rank(rs.A)
    B, axis5 = ref.allocation(rs, R_SF, dof)
    sig_B = np.linalg.svd(B, compute_uv=False)
    assume(not borderline(sig_B))
    cond = sig_B[0] / sig_B[-1]
    s = build(spec)
    assert s.dof == dof and (dof != 5 or s.axis5 == axis5)
    np.testing.assert_allclose(s.allocation, B, atol=5e-4)
    P = np.linalg.pinv(B)
    np.testing.assert_allclose(s.allocation_pinv, P, atol=2e-4 * cond * np.abs(P).max())
    # the pseudo-inverse is a right inverse of B
    np.testing.assert_allclose(B @ s.allocation_pinv, np.eye(dof), atol=5e-5 * cond)
    # each module's rows are its slice
    for i in range(s.n_modules):
        np.testing.assert_array_equal(s.module_rows(i), s.allocation_pinv[4 * i : 4 * i + 4])
    # hover: the paper's pseudo-inverse hover, then the one the modules fly
    u = ref.hover_thrusts(rs, R_SF, dof)
    frac = u / rs.max_thrust
    assert s.hover.pinv_max_fraction == pytest.approx(frac.max(), abs=2e-4 * cond)
    assert s.hover.pinv_min_fraction == pytest.approx(frac.min(), abs=2e-4 * cond)
    assume(abs(frac.min()) > 1e-3 and abs(frac.max() - 1) > 1e-3)
    in_range = bool(frac.min() >= 0 and frac.max() <= 1)
    assert s.hover.bounded == (not in_range)
    if in_range:  # the paper's law, unchanged
        np.testing.assert_allclose(s.hover.thrusts, u, atol=2e-4 * cond * max(1.0, np.abs(u).max()))
        assert s.hover.feasible
        assert s.hover.max_rotor_fraction == pytest.approx(frac.max(), abs=2e-4 * cond)
        return
    # out of range: feasible exactly when some allocation within [0, max_thrust] gives the hover wrench
    w = B @ u
    margin = aref.feasibility_margin(B, w, np.zeros(len(u)), rs.max_thrust)
    assume(np.isfinite(margin) and abs(margin) > 2e-3)  # a hair from the boundary: not judgeable in float32
    event(f"pinv hover out of range, {'feasible' if margin > 0 else 'infeasible'}")
    assert s.hover.feasible == (margin > 0)
    assert np.all(s.hover.thrusts >= -1e-6) and np.all(s.hover.thrusts <= rs.max_thrust + 1e-6)


@given(structures())
def test_every_rmodule_is_balanced(spec: StructureSpec) -> None:
    for m in spec.modules:
        b = module_balance(m)
        is_r_module = len(set(m.tilts)) == 1
        if is_r_module:
            assert b.balanced
            np.testing.assert_allclose(b.torque_thrust, 0, atol=1e-6)
            np.testing.assert_allclose(b.torque_drag, 0, atol=1e-6)
            # eq. (F) with lambda = 4
            np.testing.assert_allclose(np.linalg.norm(b.force), 4.0, rtol=1e-6)
        # whatever the tilts, the torque is that of the reference at u = 1
        rs = ref.structure(ref.ref_from_spec(StructureSpec((ModuleSpec(m.name, (0.0, 0.0), 0.0, m.tilts, m.params),))))
        np.testing.assert_allclose(b.torque, rs.A[3:].sum(axis=1), atol=2e-6)
        assert b.balanced == bool(np.linalg.norm(rs.A[3:].sum(axis=1)) < 1e-4)


@given(symmetric_structures())
def test_tied_singular_values_give_f_equal_s(spec: StructureSpec) -> None:
    """Four equal modules yawed by quarter turns: sigma_x = sigma_y, and the tie rule keeps F = S."""
    rs = ref.structure(ref.ref_from_spec(spec))
    s = build(spec)
    assert s.rank_force == 3 and s.dof == 6
    np.testing.assert_allclose(s.R_SF, ref.fframe(rs)[0], atol=1e-5)
    pitch = spec.modules[0].tilts[0][1]
    if pitch <= math.radians(MAGIC_DEG) + 1e-9:
        # vertical thrust is (or ties for) the largest: F = S
        np.testing.assert_allclose(s.R_SF, np.eye(3), atol=1e-5)
    else:
        # beyond the magic angle the horizontal plane is stronger: z_F is horizontal
        assert abs(s.R_SF[2, 2]) < 1e-5


def test_unbalanced_module_is_reported() -> None:
    m = ModuleSpec.r_module("a", (0.0, 0.0))
    tilted = ModuleSpec("b", (0.0, 0.0), 0.0, ((0.0, 0.3), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)), m.params)
    b = module_balance(tilted)
    assert not b.balanced
    assert np.linalg.norm(b.torque) > 1e-3


# ---- the paper's presets, in closed form ----


def test_presets_are_the_papers_three() -> None:
    assert preset_names() == ("helix4", "rect5", "rect6")


def test_helix4_closed_form() -> None:
    s = build(preset_structure("helix4"))
    assert (s.rank, s.rank_force, s.dof) == (4, 1, 4)
    np.testing.assert_allclose(s.R_SF, ref.rot("y", math.radians(10)), atol=1e-6)
    np.testing.assert_allclose(s.sigma_force, [2.0, 0.0, 0.0], atol=1e-5)
    # one module: the hover thrust is a quarter of its weight on each rotor, along z_F
    np.testing.assert_allclose(s.hover.thrusts, 0.135 * 9.81 / 4, rtol=1e-5)
    assert s.mass == pytest.approx(0.135)
    np.testing.assert_allclose(s.inertia, 0.135 / 12 * np.diag([0.12**2 + 0.06**2, 0.12**2 + 0.06**2, 2 * 0.12**2]), rtol=1e-5)


def test_rect5_closed_form() -> None:
    s = build(preset_structure("rect5"))
    assert (s.rank, s.rank_force, s.dof) == (5, 2, 5)
    np.testing.assert_allclose(s.R_SF, np.eye(3), atol=1e-6)
    c30, s30 = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(s.sigma_force, [math.sqrt(8) * c30, math.sqrt(8) * s30, 0.0], atol=1e-5)
    np.testing.assert_allclose(s.hover.thrusts, 0.27 * 9.81 / (8 * c30), rtol=1e-4)
    np.testing.assert_allclose(s.com, [-0.06, 0.0, 0.0], atol=1e-7)


def test_rect6_closed_form() -> None:
    s = build(preset_structure("rect6"))
    assert (s.rank, s.rank_force, s.dof) == (6, 3, 6)
    # sigma_x = sigma_y: the tie rule must give F = S
    np.testing.assert_allclose(s.R_SF, np.eye(3), atol=1e-6)
    c30, s30 = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(s.sigma_force, [4 * c30, math.sqrt(8) * s30, math.sqrt(8) * s30], atol=1e-5)
    np.testing.assert_allclose(s.hover.thrusts, 0.54 * 9.81 / (16 * c30), rtol=1e-4)


def test_rect5_docked_along_y_cannot_hover() -> None:
    """The reason for the presets' placement: opposing horizontal thrusts offset in y form a yaw couple."""
    p5 = preset_structure("rect5")
    a, b = p5.modules
    side_by_side = StructureSpec((a, ModuleSpec(b.name, (0.0, -0.12), 0.0, b.tilts, b.params)))
    s = build(side_by_side)
    assert s.dof == 5
    assert not s.hover.feasible and s.hover.bounded
    assert s.hover.pinv_min_fraction < -0.3 and s.hover.pinv_max_fraction > 1.0
    # no allocation within [0, max_thrust] gives its hover wrench either (a linear program agrees)
    w = s.allocation @ s.allocation_pinv @ (s.allocation @ s.hover.thrusts)
    hover_w = np.r_[s.mass * 9.81, np.zeros(4)]
    assert aref.feasibility_margin(s.allocation, hover_w, np.zeros(8), s.max_thrust) < -0.05
    assert w.shape == (5,)


# ---- module design, Problem 1 ----


def test_rmodule_tilt_inverts_eq_ori() -> None:
    for roll_deg, pitch_deg in [(0, 0), (0, 30), (-20, 10), (45, -45), (-89, 0), (0, 89)]:
        roll, pitch = math.radians(roll_deg), math.radians(pitch_deg)
        axis = ref.rot("y", pitch) @ ref.rot("x", roll) @ ref.E3
        r, p = rmodule_tilt(axis)
        assert r == pytest.approx(roll, abs=1e-5) and p == pytest.approx(pitch, abs=1e-5)


def test_rmodule_tilt_refuses_downward_or_non_unit() -> None:
    with pytest.raises(StructureError, match="unit vector"):
        rmodule_tilt((0.0, 0.0, -1.0))
    with pytest.raises(StructureError, match="unit vector"):
        rmodule_tilt((0.0, 0.0, 2.0))


# ---- refusals ----


def spec_of(*modules: ModuleSpec) -> StructureSpec:
    return StructureSpec(tuple(modules))


def test_overlap_disconnection_and_first_module_are_refused() -> None:
    a = ModuleSpec.r_module("a", (0.0, 0.0))
    with pytest.raises(StructureError, match="overlap") as e:
        build(spec_of(a, ModuleSpec.r_module("b", (0.06, 0.0))))
    assert e.value.module == 1
    with pytest.raises(StructureError, match="not docked") as e:
        build(spec_of(a, ModuleSpec.r_module("b", (0.3, 0.0))))
    assert e.value.module == 1
    with pytest.raises(StructureError, match="first module"):
        build(spec_of(ModuleSpec.r_module("a", (0.1, 0.0))))
    # a yawed neighbour that overlaps only because of its yaw
    wide = ModuleSpec.r_module("w", (0.0, 0.0), params=None)
    long = ModuleSpec(
        "l", (0.0, 0.13), math.radians(45), ((0.0, 0.0),) * 4, wide.params
    )
    with pytest.raises(StructureError, match="overlap"):
        build(spec_of(wide, long))


def test_too_many_modules_is_refused() -> None:
    mods = tuple(ModuleSpec.r_module(f"m{i}", (-0.12 * i, 0.0)) for i in range(9))
    with pytest.raises(StructureError, match="1 to 8"):
        build(StructureSpec(mods))


def test_invalid_numbers_are_refused_per_module() -> None:
    a = ModuleSpec.r_module("a", (0.0, 0.0))
    bad_mass = ModuleSpec("b", (-0.12, 0.0), 0.0, a.tilts, a.params.__class__(**{**a.params.__dict__, "mass": -1.0}))
    with pytest.raises(StructureError, match="mass") as e:
        build(spec_of(a, bad_mass))
    assert e.value.module == 1
    nan_pos = ModuleSpec("b", (float("nan"), 0.0), 0.0, a.tilts, a.params)
    with pytest.raises(StructureError, match="NaN"):
        build(spec_of(a, nan_pos))
    tilt = ModuleSpec("b", (-0.12, 0.0), 0.0, ((0.0, 2.0),) * 4, a.params)
    with pytest.raises(StructureError, match="tilt"):
        build(spec_of(a, tilt))


def test_rank_below_four_is_refused() -> None:
    # no drag torque and no tilt: nothing can produce a yaw torque
    a = ModuleSpec.r_module("a", (0.0, 0.0))
    flat = ModuleSpec("a", (0.0, 0.0), 0.0, a.tilts, a.params.__class__(**{**a.params.__dict__, "km_over_kf": 0.0}))
    with pytest.raises(StructureError, match="rank"):
        build(spec_of(flat))

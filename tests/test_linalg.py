"""The core's float32 SVD against numpy's float64 one, on random and rank-deficient matrices."""

import numpy as np
import pytest
from hypothesis import event, given, strategies as st

from hmodquad import linalg
from hmodquad._native import CoreError


@st.composite
def matrices(draw: st.DrawFn) -> np.ndarray:
    rows = draw(st.integers(1, 6))
    cols = draw(st.integers(1, 32))
    k = draw(st.integers(1, min(rows, cols)))  # rank by construction
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    return rng.standard_normal((rows, k)) @ rng.standard_normal((k, cols))


@given(matrices())
def test_singular_values_match_numpy(a: np.ndarray) -> None:
    s = linalg.svd(a)
    ref = np.zeros(a.shape[0])
    sv = np.linalg.svd(a, compute_uv=False)
    ref[: len(sv)] = sv
    np.testing.assert_allclose(s.sigma, ref, atol=2e-6 * ref[0])
    assert np.all(np.diff(s.sigma) <= 1e-6 * ref[0]), "descending"
    np.testing.assert_allclose(s.u.T @ s.u, np.eye(a.shape[0]), atol=1e-5)


@given(matrices())
def test_rank_and_pinv_match_numpy(a: np.ndarray) -> None:
    sv = np.linalg.svd(a, compute_uv=False)
    ratios = sv / sv[0]
    # The core's singular values are within 2e-6 sigma_0 of numpy's (the test above): only a value
    # within twice that of the rank tolerance may honestly fall on the other side of it. Those are
    # the only cases not compared (1 in 5,000 draws; the old (1e-5, 1e-2) band skipped 2-3 %).
    if np.any(np.abs(ratios - linalg.RANK_TOL) < 4e-6):
        event("a singular value at the rank tolerance: not judged")
        return
    expected_rank = int(np.sum(ratios > linalg.RANK_TOL))
    assert linalg.rank(a) == expected_rank
    P = linalg.pinv(a)
    ref = np.linalg.pinv(a, rcond=linalg.RANK_TOL)
    cond = sv[0] / sv[expected_rank - 1]
    # float32 perturbation theory: the error of the truncated pseudo-inverse grows with the condition
    # number of what is kept and with 1 / the gap to what is cut off (the kept subspace is only as
    # well determined as that gap; Wedin's sin-theta theorem); worst of 5,000 draws: 0.2 of this bound
    cut = sv[expected_rank] if expected_rank < len(sv) else 0.0
    gap = (sv[expected_rank - 1] - cut) / sv[0]
    np.testing.assert_allclose(P, ref, atol=1e-6 * (cond + 1.0 / gap) * np.abs(ref).max())


def test_rank_deficient_rows_exceed_columns() -> None:
    a = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 2], [0, 0, 1, 2]])
    assert linalg.rank(a) == 4
    np.testing.assert_allclose(linalg.pinv(a), np.linalg.pinv(a), atol=1e-5)


def test_zero_matrix_has_rank_zero() -> None:
    assert linalg.rank(np.zeros((3, 5))) == 0
    np.testing.assert_array_equal(linalg.pinv(np.zeros((3, 5))), np.zeros((5, 3)))


def test_nonfinite_input_is_refused() -> None:
    a = np.ones((3, 4))
    a[1, 2] = np.nan
    with pytest.raises(CoreError, match="NaN"):
        linalg.svd(a)


def test_oversized_matrix_is_refused() -> None:
    with pytest.raises(ValueError, match="6 x"):
        linalg.svd(np.ones((7, 4)))

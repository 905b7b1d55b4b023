"""The one LU elimination against numpy (LAPACK gesv and det)."""

from __future__ import annotations

import numpy as np
import pytest

from skind.model.linalg import lu_solve


@pytest.mark.parametrize("m", [1, 3, 6])
@pytest.mark.parametrize("k", [0, 1, 2])
def test_solve_and_determinant_match_numpy(m: int, k: int) -> None:
    rng = np.random.default_rng(10 * m + k)
    for _ in range(50):
        A = rng.normal(size=(m, m))
        B = rng.normal(size=(m, k))
        A_work, B_work = A.copy(), B.copy()
        ok, det = lu_solve(A_work, B_work)
        assert ok
        assert det == pytest.approx(np.linalg.det(A), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(B_work, np.linalg.solve(A, B), rtol=1e-8, atol=1e-10)


def test_pivoting_takes_the_largest_entry() -> None:
    A = np.array([[0.0, 1.0], [1.0, 0.0]])  # no solve without a row swap
    B = np.array([[2.0], [3.0]])
    ok, det = lu_solve(A, B)
    assert ok and det == -1.0
    np.testing.assert_array_equal(B[:, 0], [3.0, 2.0])


def test_an_exactly_singular_matrix_fails() -> None:
    A = np.array([[1.0, 2.0], [2.0, 4.0]])
    assert lu_solve(A, np.ones((2, 1))) == (False, 0.0)
    assert lu_solve(np.zeros((3, 3)), np.ones((3, 0))) == (False, 0.0)

"""Small dense linear algebra for the compiled kernels: one LU elimination.

The control kernels solve systems of the task size (m = 3 or 6, the damped ``J J^T + lambda I``
and SNS's ``J W (J W)^T + lambda I``); at that size a loop compiled with the caller beats a call
into LAPACK, and it allocates nothing.
"""

from __future__ import annotations

from hal.jit import kernel
from hal.types import FloatArray

__all__ = ["lu_solve"]


@kernel
def lu_solve(A: FloatArray, B: FloatArray) -> tuple[bool, float]:
    """``B = A^-1 B`` for an (m, m) ``A`` and (m, k) right-hand sides ``B``; and ``det A``.

    Gaussian elimination with partial pivoting (the row of the largest ``|A[i, k]|``, as
    LAPACK's ``gesv``); the determinant is the product of the pivots, negated per row swap.
    ``A`` is overwritten by its factors. ``k = 0`` computes the determinant alone. Returns
    ``(True, det)``, or ``(False, 0.0)`` at an exactly zero pivot (``B`` is then partly
    eliminated).
    """
    m = A.shape[0]
    k_rhs = B.shape[1]
    det = 1.0
    for k in range(m):
        p = k
        for i in range(k + 1, m):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if p != k:
            det = -det
            for c in range(m):
                A[k, c], A[p, c] = A[p, c], A[k, c]
            for c in range(k_rhs):
                B[k, c], B[p, c] = B[p, c], B[k, c]
        piv = A[k, k]
        det *= piv
        if piv == 0.0:
            return False, 0.0
        for i in range(k + 1, m):
            f = A[i, k] / piv
            for c in range(k + 1, m):
                A[i, c] -= f * A[k, c]
            for c in range(k_rhs):
                B[i, c] -= f * B[k, c]
    for k in range(m - 1, -1, -1):
        for c in range(k_rhs):
            acc = B[k, c]
            for i in range(k + 1, m):
                acc -= A[k, i] * B[i, c]
            B[k, c] = acc / A[k, k]
    return True, det

"""Small dense products and factorizations of the kernels, the same bits in every BLAS environment.

Each function's body is the numpy reference (BLAS and LAPACK): that is what
every Python caller runs. Compiled code (:mod:`.kernels`) runs instead the
hand-written loops below it (:func:`.compiled.compiled_as`): a fixed order
of IEEE operations, no ``fastmath``, no library call. OpenBLAS picks its
kernel from the CPU or from ``OPENBLAS_CORETYPE``, and kernels round
differently (docs/hosts.md, "What is bit-identical"); with the loops, an
FMU gives the same bits in every host of a machine, whatever that host's
BLAS environment. The matrices are at most 19 × 19 (the filter's state),
where the loops cost about what a BLAS call does.

Every loop function is tested against its reference (``tests/test_linalg.py``).
"""
from __future__ import annotations

import math
from typing import cast

import numpy as np

from . import compiled
from .compiled import Array


def matmul(a: Array, b: Array) -> Array:
    """A B: ``a @ b`` for 2-D or 1-D float64 arrays (matrix, matrix-vector, vector-matrix or inner product).

    Compiled: :func:`matmul_mm`, :func:`matmul_mv`, :func:`matmul_vm`, :func:`matmul_vv`
    (each sum in the order k = 0, 1, …).
    """
    return a @ b


def matmul_mm(a: Array, b: Array) -> Array:
    """(n, k) × (k, m) → (n, m), each C_ij = Σ_k A_ik B_kj summed in k order."""
    n, kk = a.shape
    m = b.shape[1]
    c = np.zeros((n, m))
    for i in range(n):
        for k in range(kk):
            aik = a[i, k]
            for j in range(m):
                c[i, j] += aik * b[k, j]
    return c


def matmul_mv(a: Array, b: Array) -> Array:
    """(n, k) × (k,) → (n,)."""
    n, kk = a.shape
    c = np.zeros(n)
    for i in range(n):
        s = 0.0
        for k in range(kk):
            s += a[i, k] * b[k]
        c[i] = s
    return c


def matmul_vm(a: Array, b: Array) -> Array:
    """(k,) × (k, m) → (m,)."""
    kk, m = b.shape
    c = np.zeros(m)
    for k in range(kk):
        ak = a[k]
        for j in range(m):
            c[j] += ak * b[k, j]
    return c


def matmul_vv(a: Array, b: Array) -> float:
    """(k,) · (k,) → float."""
    s = 0.0
    for k in range(a.shape[0]):
        s += a[k] * b[k]
    return s


compiled.compiled_as(matmul, {(2, 2): matmul_mm, (2, 1): matmul_mv, (1, 2): matmul_vm,
                             (1, 1): matmul_vv})


def triangular_factor(a: Array) -> Array:
    """The upper-triangular factor R (min(m, n), n) of the QR decomposition of ``a`` (m, n): LAPACK's, as
    ``numpy.linalg.qr(a, mode="r")`` returns it (typed: numpy's stubs give that call the ``QRResult`` of the
    other modes). Python callers only; the kernels do not factorize."""
    r: Array = np.linalg.qr(a, mode="r")  # type: ignore[assignment]
    return r


def cholesky(a: Array) -> Array:
    """The lower Cholesky factor L of a symmetric positive definite A = L Lᵀ, shape (n, n).

    Only the lower triangle of A is read. Compiled: :func:`cholesky_loops`.

    Raises
    ------
    numpy.linalg.LinAlgError
        If A is not positive definite (or not finite).
    """
    return cast(Array, np.linalg.cholesky(a))  # numpy's stubs: floating; float64 for float64 input


def cholesky_loops(a: Array) -> Array:
    """:func:`cholesky` by the Cholesky–Banachiewicz recursion (row by row)."""
    n = a.shape[0]
    lo = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= lo[i, k] * lo[j, k]
            if i == j:
                if not s > 0.0:  # also a NaN
                    raise np.linalg.LinAlgError("Matrix is not positive definite.")
                lo[i, i] = math.sqrt(s)
            else:
                lo[i, j] = s / lo[j, j]
    return lo


compiled.compiled_as(cholesky, {(2,): cholesky_loops})


def spd_solve(a: Array, b: Array) -> Array:
    """A⁻¹ B for a symmetric positive definite A (n, n) and B (n,) or (n, m).

    Reference: ``np.linalg.cholesky`` (the test of definiteness) then
    ``np.linalg.solve``. Compiled: :func:`spd_solve_matrix`,
    :func:`spd_solve_vector` (forward and back substitution with the
    Cholesky factor).

    Raises
    ------
    numpy.linalg.LinAlgError
        If A is not positive definite.
    """
    np.linalg.cholesky(a)
    return cast(Array, np.linalg.solve(a, b))  # numpy's stubs: floating; float64 for float64 input


def spd_solve_matrix(a: Array, b: Array) -> Array:
    """:func:`spd_solve` for B (n, m): L Y = B, then Lᵀ X = Y, column by column."""
    return cholesky_solve_loops(cholesky_loops(a), b)


@compiled.jitable
def cholesky_solve_loops(lo: Array, b: Array) -> Array:
    """X = (L Lᵀ)⁻¹ B from the lower Cholesky factor L (n, n) of :func:`cholesky_loops`, B (n, m): L Y = B,
    then Lᵀ X = Y, column by column (compiled callers that need the factor once for several solves)."""
    n, m = b.shape
    x = np.empty((n, m))
    for j in range(m):
        for i in range(n):
            s = b[i, j]
            for k in range(i):
                s -= lo[i, k] * x[k, j]
            x[i, j] = s / lo[i, i]
        for i in range(n - 1, -1, -1):
            s = x[i, j]
            for k in range(i + 1, n):
                s -= lo[k, i] * x[k, j]
            x[i, j] = s / lo[i, i]
    return x


def spd_solve_vector(a: Array, b: Array) -> Array:
    """:func:`spd_solve` for B (n,)."""
    lo = cholesky_loops(a)
    n = b.shape[0]
    x = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= lo[i, k] * x[k]
        x[i] = s / lo[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= lo[k, i] * x[k]
        x[i] = s / lo[i, i]
    return x


compiled.compiled_as(spd_solve, {(2, 2): spd_solve_matrix, (2, 1): spd_solve_vector})

"""The loops that compiled code runs for the small products and factorizations (components/linalg.py).

Each loop function against its numpy reference (BLAS, LAPACK), compiled and
as plain Python, at the kernels' sizes, with tolerances from the rounding
bounds of tests/rounding.py; and the loops' bits independent of the BLAS
kernel, in two child processes that run two kernels.
"""
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ginscal.components import compiled, linalg
from rounding import UNIT_ROUNDOFF, gamma, product_bound

SIZES = (4, 8, 11, 19)
"""The measurement, navigation, sensor-error and full state sizes of the filters."""


def random_spd(rng, n, condition=1e6):
    """A symmetric positive definite matrix with the given condition number."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.geomspace(1.0, 1.0 / condition, n)) @ q.T


def jitted(func):
    """``func`` compiled, where numba is available (the loops then run as compiled code runs them)."""
    if not compiled.AVAILABLE:
        pytest.skip(compiled.UNAVAILABLE_REASON)
    import numba
    return numba.njit(func)


@pytest.fixture(scope="module")
def compiled_calls():
    """The references called from compiled code: that is, the loops."""
    return {
        "matmul": jitted(lambda a, b: linalg.matmul(a, b)),
        "cholesky": jitted(lambda a: linalg.cholesky(a)),
        "spd_solve": jitted(lambda a, b: linalg.spd_solve(a, b)),
    }


@pytest.mark.parametrize("n", SIZES)
def test_products_within_the_rounding_bound_of_the_reference(compiled_calls, n):
    rng = np.random.default_rng(n)
    a, b, v, w = rng.normal(size=(n, n)), rng.normal(size=(n, 2 * n)), rng.normal(size=n), rng.normal(size=n)
    for x, y in ((a, b), (a, v), (v, b), (v, w), (a[:, ::2], b[::2]), (a.T, v)):  # strided views too
        exact = np.asarray(x, dtype=np.longdouble) @ np.asarray(y, dtype=np.longdouble)
        bound = product_bound(x, y)
        for got in (compiled_calls["matmul"](x, y), linalg.matmul_mm(x, y) if x.ndim == y.ndim == 2 else None):
            if got is not None:
                assert np.all(np.abs(got - exact) <= bound)
        assert np.all(np.abs(linalg.matmul(x, y) - exact) <= bound)  # the reference (BLAS) too


def test_products_sum_in_order(compiled_calls):
    """Each entry is the sum in k order: 1 + 2⁻⁵³ + 2⁻⁵³ rounds to 1 each time, (2⁻⁵³ + 2⁻⁵³) + 1 does not."""
    tiny = UNIT_ROUNDOFF
    a = np.array([[1.0, tiny, tiny]])
    b = np.ones((3, 1))
    assert compiled_calls["matmul"](a, b)[0, 0] == 1.0
    assert compiled_calls["matmul"](a[0], b[:, 0]) == 1.0
    assert compiled_calls["matmul"](a[:, ::-1].copy(), b)[0, 0] == 1.0 + 2 * tiny


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_and_solve_within_their_backward_error(compiled_calls, n):
    """L Lᵀ = A + ΔA with |ΔA| ≤ γ_{n+1} |L||Lᵀ| (Higham Thm 10.3); the solve's residual is at that level."""
    rng = np.random.default_rng(100 + n)
    a = random_spd(rng, n)
    for lo in (compiled_calls["cholesky"](a), linalg.cholesky_loops(a)):
        assert np.all(np.triu(lo, 1) == 0.0)
        assert np.all(np.abs(lo @ lo.T - a) <= gamma(n + 1) * (np.abs(lo) @ np.abs(lo.T)) + product_bound(lo, lo.T))
    lo = np.linalg.cholesky(a)
    b, v = rng.normal(size=(n, 3)), rng.normal(size=n)
    for x, rhs in ((compiled_calls["spd_solve"](a, b), b), (compiled_calls["spd_solve"](a, v), v),
                   (linalg.spd_solve_matrix(a, b), b), (linalg.spd_solve_vector(a, v), v)):
        # (A + ΔA) x = b with |ΔA| ≤ γ_{3n+1} |L||Lᵀ| (Higham Thm 10.4), so |A x − b| ≤ that times |x|
        bound = gamma(3 * n + 1) * (np.abs(lo) @ np.abs(lo.T)) @ np.abs(x) + product_bound(a, x)
        assert np.all(np.abs(a @ x - rhs) <= bound)


@pytest.mark.parametrize("bad", ["indefinite", "nan"])
def test_cholesky_refuses_what_numpy_refuses(compiled_calls, bad):
    a = random_spd(np.random.default_rng(7), 8)
    if bad == "indefinite":
        a[3, 3] = -1.0
    else:
        a[2, 2] = np.nan
    if bad == "indefinite":  # LAPACK's potrf lets a NaN through; the loops refuse it as not > 0
        with pytest.raises(np.linalg.LinAlgError):
            np.linalg.cholesky(a)
    for call in (compiled_calls["cholesky"], linalg.cholesky_loops,
                 lambda a: compiled_calls["spd_solve"](a, np.ones(8))):
        with pytest.raises(np.linalg.LinAlgError):
            call(a)


CHILD = textwrap.dedent("""
    import json, sys
    import numpy as np, numba
    from ginscal.components import linalg
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(19, 19)), rng.normal(size=(19, 19))
    s = linalg.matmul_mm(a, a.T) + np.eye(19)  # as Python loops: the input must not depend on BLAS
    loops = numba.njit(lambda a, b, s: (linalg.matmul(a, b), linalg.matmul(a, b[0]), linalg.spd_solve(s, b)))
    blas = a @ b, a @ b[0], np.linalg.solve(s, b)
    print(json.dumps({"loops": [x.tobytes().hex() for x in loops(a, b, s)],
                      "blas": [x.tobytes().hex() for x in blas]}))
""")


def run_child(coretype):
    env = {**os.environ, "OPENBLAS_CORETYPE": coretype}
    done = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def cpu_has(flag):
    try:
        return flag in open("/proc/cpuinfo").read().split()
    except OSError:
        return False


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is unavailable")
@pytest.mark.skipif(not cpu_has("avx"), reason="the Sandybridge kernel needs AVX")
def test_loops_give_the_same_bits_under_two_blas_kernels():
    """OpenBLAS's Prescott and Sandybridge kernels: the loops' bits are the same under both."""
    first, second = run_child("Prescott"), run_child("Sandybridge")
    assert first["loops"] == second["loops"]

"""Rounding-error bounds that the tests' tolerances are derived from.

u = 2⁻⁵³ is the unit roundoff of float64; a sum of n products computed in
any order is within γ_n Σ|a_k b_k| of the exact one, γ_n = n u / (1 − n u)
(N. J. Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed.,
SIAM 2002, §3.1 and Lemma 3.1).
"""
import numpy as np

UNIT_ROUNDOFF = 2.0 ** -53


def gamma(n: int) -> float:
    """γ_n = n u / (1 − n u)."""
    return n * UNIT_ROUNDOFF / (1.0 - n * UNIT_ROUNDOFF)


def product_bound(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The elementwise bound γ_k |A| |B| on the error of a computed product A B (inner dimension k)."""
    return gamma(np.shape(a)[-1]) * (np.abs(a) @ np.abs(b))

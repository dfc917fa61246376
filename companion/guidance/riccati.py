"""The state-dependent Riccati equation of the enclosing law, paper [ARE].

For the augmented pseudo-linear model [augdynamics] with

    A = [[0, 1, 0], [a, 0, c], [0, 0, -lam]],  B = [0, s, 0]^T,  C = [I2 0],
    a = thetadot^2,  s = sin(sigma_P),  c = g / eta,  Q = diag(q1, q2),

the algebraic Riccati equation ``A^T P + P A - P B R^-1 B^T P + C^T Q C = 0``
has a closed-form stabilising solution. With ``k = s^2 / R``:

    root = sqrt(a^2 + k q1)
    p12  = (a + root) / k
    p22  = sqrt((2 p12 + q2) / k)
    p11  = p22 root
    p23  = c (p12 + lam p22) / (root + lam^2 + lam k p22)
    p13  = -c p22 + (lam + k p22) p23
    p33  = (2 c p23 - k p23^2) / (2 lam)

Entries (1,1) and (2,2) of the ARE give the 2x2 block (positive roots give the
stabilising solution); entries (1,3) and (2,3) are linear in p13 and p23; entry
(3,3) gives p33. Only the gain row ``K = R^-1 B^T P = (s/R)[p12, p22, p23]``
enters the law [nominal_controller].

:func:`solve_closed_form` is the fast path (a few microseconds, no allocation of
arrays); :func:`solve_scipy` wraps :func:`scipy.linalg.solve_continuous_are` and
serves as the oracle in the tests and as a selectable backend.
:func:`closed_form_gains_batch` evaluates the same closed form on arrays of
states (the batch simulator's path). The entries the gain row needs are one
formula written twice, in the same order of operations:
:func:`_closed_form_gain_entries` for the scalar path (inline, since the scalar
law solves twice a step) and :func:`gains_given_factors` for the batch law
(which lets it share ``a^2`` and ``s^2 / R`` between its two gain rows).
tests/test_batch.py holds the two equal bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

__all__ = [
    "RiccatiError",
    "RiccatiSolution",
    "solve_closed_form",
    "solve_scipy",
    "closed_form_gains_batch",
    "system_matrices",
    "residual",
    "BACKENDS",
]


class RiccatiError(ArithmeticError):
    """The Riccati equation has no stabilising solution at this state, or the solver failed."""


class RiccatiSolution(NamedTuple):
    """The entries of the symmetric 3x3 solution P and the gain row K = R^-1 B^T P.

    An immutable record; a NamedTuple rather than a frozen dataclass because one
    is built at every control step and costs a third as much to construct.
    """

    p11: float
    p12: float
    p13: float
    p22: float
    p23: float
    p33: float
    k_rho: float
    k_rhodot: float
    k_eta: float

    def matrix(self) -> np.ndarray:
        return np.array(
            [
                [self.p11, self.p12, self.p13],
                [self.p12, self.p22, self.p23],
                [self.p13, self.p23, self.p33],
            ]
        )


def _check_inputs(a: float, s: float, c: float, lam: float, q1: float, q2: float, r: float) -> None:
    if not (math.isfinite(a) and math.isfinite(s) and math.isfinite(c)):
        raise RiccatiError(f"non-finite state in the Riccati equation: a={a!r}, s={s!r}, c={c!r}")
    if s == 0.0:
        raise RiccatiError("B = 0 (sin(sigma_P) = 0): input singularity, no stabilising gain exists")
    if not (a >= 0.0 and lam > 0.0 and q1 > 0.0 and q2 >= 0.0 and r > 0.0):
        raise RiccatiError(
            f"need thetadot^2 >= 0, Lambda > 0, q1 > 0, q2 >= 0, R > 0; got a={a}, "
            f"Lambda={lam}, q1={q1}, q2={q2}, R={r}"
        )


def solve_closed_form(
    a: float, s: float, c: float, lam: float, q1: float, q2: float, r: float
) -> RiccatiSolution:
    """Closed-form stabilising solution of [ARE] for the enclosing law's structure.

    Parameters
    ----------
    a : float
        ``thetadot^2`` (rad^2/s^2).
    s : float
        ``sin(sigma_P)``; must be non-zero.
    c : float
        ``g / eta`` (the curvature column of A), zero in the unknown-curvature mode.
    lam : float
        ``Lambda > 0``, decay rate of the auxiliary state.
    q1, q2 : float
        Diagonal of the output weight Q.
    r : float
        Input weight R.
    """
    _check_inputs(a, s, c, lam, q1, q2, r)
    k, root, p12, p22, p23 = _closed_form_gain_entries(a, s, c, lam, q1, q2, r)
    p11 = p22 * root
    p13 = -c * p22 + (lam + k * p22) * p23
    p33 = (2.0 * c * p23 - k * p23 * p23) / (2.0 * lam)
    g = s / r
    return RiccatiSolution(p11, p12, p13, p22, p23, p33, g * p12, g * p22, g * p23)


def _closed_form_gain_entries(a: float, s: float, c: float, lam: float, q1: float, q2: float,
                              r: float) -> tuple[float, float, float, float, float]:
    """``k, root, p12, p22, p23``: the entries the gain row needs, for floats (the scalar path)."""
    # The arithmetic of gains_given_factors, inline: this runs twice a step of the scalar law, where
    # a further call costs a fifth of the solve (test_batch checks the two bit for bit).
    k = s * s / r
    root = math.sqrt(a * a + k * q1)
    p12 = (a + root) / k
    p22 = math.sqrt((2.0 * p12 + q2) / k)
    p23 = c * (p12 + lam * p22) / (root + lam * lam + lam * k * p22)
    return k, root, p12, p22, p23


def gain_factors(s, r) -> tuple:
    """``k = s^2 / R`` of the closed form and ``s / R`` of the gain row, for floats or arrays alike."""
    return s * s / r, s / r


def _is_array(x: float | np.ndarray) -> bool:
    """``np.ndim(x) > 0`` for a float or an array, without its wrapper's cost."""
    return isinstance(x, np.ndarray) and x.ndim > 0


def closed_form_gains_batch(
    a: np.ndarray, s: np.ndarray, c: np.ndarray, lam: float, q1: float | np.ndarray,
    q2: float | np.ndarray, r: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gain rows ``K = R^-1 B^T P`` of [ARE] for arrays of states, by the closed form.

    Element by element the same arithmetic as :func:`solve_closed_form`
    (``a``, ``s``, ``c`` are arrays of one shape; the weights are shared floats, or arrays of that
    shape when every element has its own tuning).
    Returns ``(k_rho, k_rhodot, k_eta)``.

    Raises
    ------
    RiccatiError
        If any element has no stabilising solution (non-finite state, ``s = 0``
        or ``a < 0``), naming the first such element.
    """
    a = np.asarray(a, dtype=float)
    s = np.asarray(s, dtype=float)
    c = np.asarray(c, dtype=float)
    check_batch_state(a, s, c, lam, q1, q2, r)
    check_batch_weights(lam, q1, q2, r)
    k, g = gain_factors(s, r)
    return gains_given_factors(a, a * a, k, g, c, lam, q1, q2)


def finite_probe(x: np.ndarray | float) -> float:
    """A number that is finite only if every element of ``x`` is: its sum of squares, or a float itself.

    One pass for the common case of the batch's checks: a dot product costs a fraction of a ufunc
    reduction on the few elements of a small batch. Finite elements may overflow it too; a caller
    then makes the exact check, which finds nothing.
    """
    if type(x) is not np.ndarray:
        return x
    return x.dot(x) if x.ndim == 1 else np.vdot(x, x)


def check_batch_state(a: np.ndarray, s: np.ndarray, c: np.ndarray, lam: float, q1: float | np.ndarray,
                      q2: float | np.ndarray, r: float | np.ndarray) -> None:
    """The state checks of :func:`closed_form_gains_batch` (float arrays of one shape).

    Raises
    ------
    RiccatiError
        Naming the first element that is not finite, has ``s = 0`` or ``a < 0``.
    """
    # One pass for the common case (finite_probe; count_nonzero, as cheap, for the signs).
    if not (math.isfinite(finite_probe(a) + finite_probe(s) + finite_probe(c))
            and np.count_nonzero(s) == s.size and not np.count_nonzero(a < 0.0)):
        bad = ~(np.isfinite(a) & np.isfinite(s) & np.isfinite(c) & (s != 0.0) & (a >= 0.0))
        if np.any(bad):
            i = int(np.flatnonzero(bad.ravel())[0])
            _check_inputs(float(a.ravel()[i]), float(s.ravel()[i]), float(c.ravel()[i]), lam,
                          *(float(np.broadcast_to(w, a.shape).ravel()[i]) for w in (q1, q2, r)))


def check_batch_weights(lam: float, q1: float | np.ndarray, q2: float | np.ndarray,
                        r: float | np.ndarray) -> None:
    """The weight checks of :func:`closed_form_gains_batch`: shared floats, or one per element."""
    if _is_array(q1) or _is_array(q2) or _is_array(r):
        # Weights per element (a sweep tunes every engagement): check them all at once.
        if not (lam > 0.0 and np.all(np.asarray(q1) > 0.0) and np.all(np.asarray(q2) >= 0.0)
                and np.all(np.asarray(r) > 0.0)):
            raise RiccatiError(f"need Lambda > 0, q1 > 0, q2 >= 0, R > 0 in every element; got Lambda={lam}")
    else:
        _check_inputs(0.0, 1.0, 0.0, lam, q1, q2, r)  # the shared weights


def gains_given_factors(a: np.ndarray, a_sq: np.ndarray, k: np.ndarray, g: np.ndarray, c: np.ndarray,
                        lam: float, q1: float | np.ndarray, q2: float | np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gain rows of :func:`closed_form_gains_batch`, without its checks, given ``a^2`` and
    :func:`gain_factors` (a caller that has made the checks and shares those factors between two look
    angles, or keeps those of a constant one)."""
    root = np.sqrt(a_sq + k * q1)
    p12 = (a + root) / k
    p22 = np.sqrt((2.0 * p12 + q2) / k)
    p23 = c * (p12 + lam * p22) / (root + lam * lam + lam * k * p22)
    return g * p12, g * p22, g * p23


def system_matrices(a: float, s: float, c: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """The SDC matrices A and B of [augdynamics] at one state."""
    a_mat = np.array([[0.0, 1.0, 0.0], [a, 0.0, c], [0.0, 0.0, -lam]])
    b_mat = np.array([[0.0], [s], [0.0]])
    return a_mat, b_mat


def solve_scipy(
    a: float, s: float, c: float, lam: float, q1: float, q2: float, r: float
) -> RiccatiSolution:
    """Stabilising solution of [ARE] by :func:`scipy.linalg.solve_continuous_are`."""
    from scipy.linalg import solve_continuous_are

    _check_inputs(a, s, c, lam, q1, q2, r)
    a_mat, b_mat = system_matrices(a, s, c, lam)
    try:
        p = solve_continuous_are(a_mat, b_mat, np.diag([q1, q2, 0.0]), np.array([[r]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"scipy's Riccati solver failed: {exc}") from exc
    if not np.all(np.isfinite(p)):
        raise RiccatiError("scipy's Riccati solver returned a non-finite solution")
    g = s / r
    return RiccatiSolution(
        float(p[0, 0]), float(p[0, 1]), float(p[0, 2]), float(p[1, 1]), float(p[1, 2]),
        float(p[2, 2]), g * float(p[0, 1]), g * float(p[1, 1]), g * float(p[1, 2]),
    )


def residual(solution: RiccatiSolution, a: float, s: float, c: float, lam: float,
             q1: float, q2: float, r: float) -> np.ndarray:
    """The left-hand side of [ARE] evaluated at ``solution`` (zero for an exact solution)."""
    a_mat, b_mat = system_matrices(a, s, c, lam)
    p = solution.matrix()
    return a_mat.T @ p + p @ a_mat - (p @ b_mat) @ (b_mat.T @ p) / r + np.diag([q1, q2, 0.0])


Solver = Callable[[float, float, float, float, float, float, float], RiccatiSolution]

BACKENDS: dict[str, Solver] = {"closed_form": solve_closed_form, "scipy": solve_scipy}

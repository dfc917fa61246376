"""Baseline guidance laws behind the :class:`~companion.guidance.protocol.GuidanceLaw` interface.

Two laws a user would compare the enclosing law of Sinha and Nanavati against:

* :class:`LyapunovVectorFieldLaw` -- the Lyapunov guidance vector field for
  standoff tracking of Frew, Lawrence and Morris ("Coordinated standoff tracking
  of moving targets using Lyapunov guidance vector fields", J. Guidance,
  Control, and Dynamics 31(2), 2008), with its moving-target extension, flown
  as a heading-rate tracker;
* :class:`FeedbackLinearisingRangeLaw` -- the obvious engineer's choice: cancel
  the known terms of the range-error dynamics [eddot] (the ``v^2 / r`` turn)
  and close a PD loop on ``rho``.

Both command the pursuer's lateral acceleration ``a_P`` under the same limit
``|a_P| <= a_max`` as the enclosing law, and return the enclosing law's
:class:`~companion.guidance.law.Command`. Its SDRE-specific fields are filled
as follows: ``nominal_accel_m_s2`` holds the unsaturated command, ``robust_accel_m_s2``,
``sliding_surface_m_s``, ``twisting_integral_m_s2`` and ``aux_state`` are 0,
``solver_fallback`` is False, and ``range_error_m``, ``range_error_rate_m_s`` are
``rho = r - r_d`` and ``rhodot = rdot - r_d'`` as for the enclosing law.

The equations of each law are written once, as functions of plain arithmetic
plus a small set of operations (``ops``), so that the scalar laws here and the
vectorised ones of :mod:`companion.guidance.batch` evaluate the same formulas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np

from companion.guidance.kinematics import RelativeState
from companion.guidance.law import Command
from companion.guidance.reference import ReferenceSample

__all__ = [
    "VectorFieldParams",
    "FeedbackLinearisingParams",
    "LyapunovVectorFieldLaw",
    "FeedbackLinearisingRangeLaw",
    "vector_field_accel",
    "feedback_linearising_accel",
    "initial_circulation",
    "SCALAR_OPS",
    "ARRAY_OPS",
]


class _ScalarOps:
    """The operations the shared formulas need, on Python floats."""

    sqrt = staticmethod(math.sqrt)
    atan2 = staticmethod(math.atan2)

    @staticmethod
    def floor_abs(value: float, floor: float) -> tuple[float, bool]:
        """``value`` with its magnitude raised to ``floor``, sign kept (``+`` at zero)."""
        if abs(value) < floor:
            return math.copysign(floor, value), True
        return value, False

    @staticmethod
    def saturate(value: float, limit: float) -> tuple[float, bool]:
        if abs(value) > limit:
            return math.copysign(limit, value), True
        return value, False

    @staticmethod
    def sign_or_plus(value: float) -> float:
        return -1.0 if value < 0.0 else 1.0


class _ArrayOps:
    """The same operations on numpy arrays, element by element."""

    sqrt = staticmethod(np.sqrt)
    atan2 = staticmethod(np.arctan2)

    @staticmethod
    def floor_abs(value: np.ndarray, floor: Any) -> tuple[np.ndarray, np.ndarray]:
        clamped = np.abs(value) < floor
        return np.where(clamped, np.copysign(floor, value), value), clamped

    @staticmethod
    def saturate(value: np.ndarray, limit: Any) -> tuple[np.ndarray, np.ndarray]:
        saturated = np.abs(value) > limit
        return np.where(saturated, np.copysign(limit, value), value), saturated

    @staticmethod
    def sign_or_plus(value: np.ndarray) -> np.ndarray:
        return np.where(value < 0.0, -1.0, 1.0)


SCALAR_OPS = _ScalarOps()
ARRAY_OPS = _ArrayOps()


def _check_finite(params: Any) -> None:
    for f in fields(params):
        value = getattr(params, f.name)
        if isinstance(value, float | int) and not isinstance(value, bool) and not math.isfinite(value):
            raise ValueError(f"{type(params).__name__}.{f.name} must be finite, got {value!r}")


# --------------------------------------------------------------------------------------------
# Lyapunov guidance vector field (Frew, Lawrence and Morris 2008)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class VectorFieldParams:
    """Tuning of :class:`LyapunovVectorFieldLaw`.

    Attributes
    ----------
    heading_gain_rad_s : float
        ``k_psi`` of the heading-rate tracker ``psi_dot_c = psi_dot_d + k_psi
        wrap(psi_d - gamma_P)``. 2 rad/s gives a heading time constant of 0.5 s,
        four times faster than the field's own radial convergence ``r_d / v_P``
        (about 1.9 s at 75 m and 40 m/s), so the heading loop follows the field.
    a_max_m_s2 : float
        Saturation ``|a_P| <= a_max``, the same limit as the enclosing law.
    circulation : {"auto", "ccw", "cw"}
        Direction of the limit cycle. ``"auto"`` picks it once, at the first
        step after :meth:`LyapunovVectorFieldLaw.reset`, from the sign of the
        measured LOS rate: the pursuer keeps the sense in which it already
        turns about the target (``thetadot >= 0`` gives counter-clockwise).
    """

    heading_gain_rad_s: float = 2.0
    a_max_m_s2: float = 10.0 * 9.81
    circulation: Literal["auto", "ccw", "cw"] = "auto"

    def __post_init__(self) -> None:
        _check_finite(self)
        if not self.heading_gain_rad_s > 0.0:
            raise ValueError(f"heading_gain_rad_s must be > 0, got {self.heading_gain_rad_s!r}")
        if not self.a_max_m_s2 > 0.0:
            raise ValueError(f"a_max_m_s2 must be > 0, got {self.a_max_m_s2!r}")
        if self.circulation not in ("auto", "ccw", "cw"):
            raise ValueError(f"circulation must be 'auto', 'ccw' or 'cw', got {self.circulation!r}")


def initial_circulation(circulation: str, los_rate_rad_s: Any, ops: Any = SCALAR_OPS) -> Any:
    """``+1`` for a counter-clockwise limit cycle, ``-1`` for clockwise (see :class:`VectorFieldParams`)."""
    if circulation == "ccw":
        return 1.0 if ops is SCALAR_OPS else np.ones_like(los_rate_rad_s, dtype=float)
    if circulation == "cw":
        return -1.0 if ops is SCALAR_OPS else -np.ones_like(los_rate_rad_s, dtype=float)
    return ops.sign_or_plus(los_rate_rad_s)


def vector_field_accel(ops: Any, r: Any, cos_theta: Any, sin_theta: Any, cos_sigma: Any, sin_sigma: Any,
                       cos_aspect: Any, sin_aspect: Any, rdot: Any, thetadot: Any, v_p: Any, v_t: Any,
                       r_d: Any, r_d_dot: Any, circulation: Any, heading_gain: Any) -> Any:
    """Unsaturated lateral acceleration of the vector-field heading tracker.

    Equations (guidance frame, target at the origin of the relative frame):

    1. Pursuer position relative to the target ``p = -r (cos theta, sin theta)``
       (theta points from the pursuer to the target), pursuer heading
       ``gamma_P = sigma_P + theta`` and target velocity ``v_T (cos gamma_T,
       sin gamma_T)`` with ``gamma_T = theta + (gamma_T - theta)``.
    2. The Lyapunov field of unit speed, for standoff ``r_d``,

           f = -1 / (r (r^2 + r_d^2)) [ x (r^2 - r_d^2) + lambda y 2 r r_d ;
                                        y (r^2 - r_d^2) - lambda x 2 r r_d ],

       ``lambda = +1`` counter-clockwise, ``-1`` clockwise. It is a unit
       vector whose radial part ``-(r^2 - r_d^2) / (r^2 + r_d^2)`` drives the
       range to ``r_d`` and whose tangential part circulates; ``V = (r^2 -
       r_d^2)^2`` is its Lyapunov function.
    3. Moving-target extension: the field is the velocity *relative to the
       target*, and the desired ground velocity is ``g = v_T + s f``. The
       vehicle flies at constant speed, so the relative speed ``s`` is the
       positive root of ``|v_T + s f| = v_P``:
       ``s = -u + sqrt(u^2 - v_T^2 + v_P^2)``, ``u = f . v_T`` (real because
       ``v_P > v_T``). For a still target ``g = v_P f``.
    4. Heading command ``psi_d = atan2(g_y, g_x)``, tracked by
       ``a_P = v_P (psi_dot_d + k_psi wrap(psi_d - gamma_P))``. The error is
       taken as ``atan2(h x g, h . g)`` with ``h`` the heading unit vector,
       which is the wrapped angle without an explicit wrap.
    5. Feed-forward ``psi_dot_d``: the field direction is ``chi = phi +
       beta(r, r_d)`` with ``phi`` the target-to-pursuer bearing (``phi_dot =
       thetadot``) and ``beta = atan2(lambda 2 r r_d, r_d^2 - r^2)``, so
       ``chi_dot = thetadot + lambda 2 (r_d rdot - r r_d') / (r^2 + r_d^2)``;
       ``f_dot = chi_dot f_perp``, ``u_dot = chi_dot f_perp . v_T`` (the target
       velocity is taken as constant: its maneuver is what the law does not
       know), ``s_dot = u_dot (u / sqrt(.) - 1)``, and ``psi_dot_d = (g x
       g_dot) / |g|^2``. For a still target on the circle this is
       ``v_P / r_d`` and the command is the steady turn ``v_P^2 / r_d``.

    A time-varying ``r_d(t)`` enters through the instantaneous standoff and
    ``r_d'`` in ``chi_dot``; the field was designed for a constant standoff,
    so a moving ``r_d`` is followed with a lag.
    """
    px = -r * cos_theta
    py = -r * sin_theta
    hx = cos_sigma * cos_theta - sin_sigma * sin_theta
    hy = sin_sigma * cos_theta + cos_sigma * sin_theta
    tx = v_t * (cos_aspect * cos_theta - sin_aspect * sin_theta)
    ty = v_t * (sin_aspect * cos_theta + cos_aspect * sin_theta)
    r2 = r * r
    rd2 = r_d * r_d
    den = r2 + rd2
    radial = r2 - rd2
    tangential = circulation * 2.0 * r * r_d
    scale = -1.0 / (r * den)
    fx = scale * (px * radial + py * tangential)
    fy = scale * (py * radial - px * tangential)
    u = fx * tx + fy * ty
    root = ops.sqrt(u * u - v_t * v_t + v_p * v_p)
    s = root - u
    gx = tx + s * fx
    gy = ty + s * fy
    heading_error = ops.atan2(hx * gy - hy * gx, hx * gx + hy * gy)
    chi_dot = thetadot + circulation * 2.0 * (r_d * rdot - r * r_d_dot) / den
    # f rotated by +90 degrees: the direction in which f turns as chi grows.
    fpx = -fy
    fpy = fx
    u_dot = chi_dot * (fpx * tx + fpy * ty)
    s_dot = u_dot * (u / root - 1.0)
    gdx = s_dot * fx + s * chi_dot * fpx
    gdy = s_dot * fy + s * chi_dot * fpy
    psi_dot = (gx * gdy - gy * gdx) / (gx * gx + gy * gy)
    return v_p * (psi_dot + heading_gain * heading_error)


def _baseline_command(a_p: float, a_unsat: float, rho: float, rhodot: float, saturated: bool,
                      singular: bool) -> Command:
    return Command(
        lateral_accel_m_s2=a_p, nominal_accel_m_s2=a_unsat, robust_accel_m_s2=0.0, sliding_surface_m_s=0.0,
        twisting_integral_m_s2=0.0, range_error_m=rho, range_error_rate_m_s=rhodot, aux_state=0.0,
        saturated=saturated, singular=singular, solver_fallback=False,
    )


def _check_inputs(rel: RelativeState, ref: ReferenceSample) -> None:
    from companion.guidance.law import GuidanceError

    values = (rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s, rel.look_angle_rad,
              rel.los_angle_rad, rel.target_aspect_rad, rel.pursuer_speed_m_s, rel.target_speed_m_s,
              ref.r_d_m, ref.r_d_dot_m_s, ref.r_d_ddot_m_s2)
    if not all(math.isfinite(v) for v in values):
        raise GuidanceError(f"non-finite input to the law: {rel!r}, {ref!r}")
    if not rel.range_m > 0.0:
        raise GuidanceError(f"range must be positive, got {rel.range_m!r} m")


class LyapunovVectorFieldLaw:
    """Frew-Lawrence-Morris Lyapunov guidance vector field as a heading-rate tracker.

    See :func:`vector_field_accel` for the equations and
    :class:`VectorFieldParams` for the tuning. The only state is the
    circulation sense, chosen at the first step after :meth:`reset` when
    ``circulation = "auto"``. The command is saturated at ``a_max``;
    ``singular`` is always False (the field has no look-angle singularity).
    """

    __slots__ = ("params", "_circulation")

    def __init__(self, params: VectorFieldParams | None = None) -> None:
        self.params = params if params is not None else VectorFieldParams()
        self.reset()

    def reset(self) -> None:
        self._circulation: float | None = None

    @property
    def circulation(self) -> float | None:
        """+1 (counter-clockwise), -1 (clockwise), or None before the first step."""
        return self._circulation

    def step(self, dt_s: float, rel: RelativeState, ref: ReferenceSample) -> Command:
        """Command for the measured state; ``dt_s`` is unused (the law is memoryless)."""
        _check_inputs(rel, ref)
        p = self.params
        if self._circulation is None:
            self._circulation = initial_circulation(p.circulation, rel.los_rate_rad_s)
        theta, sigma, aspect = rel.los_angle_rad, rel.look_angle_rad, rel.target_aspect_rad
        a_unsat = vector_field_accel(
            SCALAR_OPS, rel.range_m, math.cos(theta), math.sin(theta), math.cos(sigma), math.sin(sigma),
            math.cos(aspect), math.sin(aspect), rel.range_rate_m_s, rel.los_rate_rad_s,
            rel.pursuer_speed_m_s, rel.target_speed_m_s, ref.r_d_m, ref.r_d_dot_m_s,
            self._circulation, p.heading_gain_rad_s,
        )
        a_p, saturated = SCALAR_OPS.saturate(a_unsat, p.a_max_m_s2)
        return _baseline_command(a_p, a_unsat, rel.range_m - ref.r_d_m,
                                 rel.range_rate_m_s - ref.r_d_dot_m_s, saturated, False)


# --------------------------------------------------------------------------------------------
# Feedback-linearising range controller
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FeedbackLinearisingParams:
    """Tuning of :class:`FeedbackLinearisingRangeLaw`.

    Attributes
    ----------
    omega_n_rad_s, zeta : float
        Natural frequency and damping of the imposed error dynamics
        ``rho'' + 2 zeta omega_n rho' + omega_n^2 rho = 0``. 1.5 rad/s with
        ``zeta = 0.9`` settles a metre-sized error in about 3 s, comparable to
        the enclosing law in the paper's cases, while keeping the PD part of
        the command a few m/s^2 per metre so the limit is not hit on the
        circle.
    a_max_m_s2 : float
        Saturation ``|a_P| <= a_max``, the same limit as the enclosing law.
    min_abs_sin_look : float
        Floor on ``|sin(sigma_P)|`` in the division (sign kept, ``+`` at zero):
        the same input-singularity guard as the enclosing law.
    """

    omega_n_rad_s: float = 1.5
    zeta: float = 0.9
    a_max_m_s2: float = 10.0 * 9.81
    min_abs_sin_look: float = 0.02

    def __post_init__(self) -> None:
        _check_finite(self)
        if not self.omega_n_rad_s > 0.0:
            raise ValueError(f"omega_n_rad_s must be > 0, got {self.omega_n_rad_s!r}")
        if not self.zeta > 0.0:
            raise ValueError(f"zeta must be > 0, got {self.zeta!r}")
        if not self.a_max_m_s2 > 0.0:
            raise ValueError(f"a_max_m_s2 must be > 0, got {self.a_max_m_s2!r}")
        if not 0.0 < self.min_abs_sin_look < 1.0:
            raise ValueError(f"min_abs_sin_look must be in (0, 1), got {self.min_abs_sin_look!r}")

    @property
    def kp(self) -> float:
        return self.omega_n_rad_s * self.omega_n_rad_s

    @property
    def kd(self) -> float:
        return 2.0 * self.zeta * self.omega_n_rad_s


def feedback_linearising_accel(ops: Any, r: Any, rdot: Any, thetadot: Any, sin_sigma: Any, r_d: Any,
                               r_d_dot: Any, r_d_ddot: Any, kp: Any, kd: Any, floor: Any) -> tuple[Any, Any]:
    """Unsaturated command and singularity flag of the feedback-linearising range law.

    From [eddot], ``rho'' = r thetadot^2 + a_P sin(sigma_P) - a_T sin(gamma_T -
    theta) - r_d''``. Cancelling the known terms and imposing a PD law,

        a_P = ( r_d'' - r thetadot^2 - kp rho - kd rhodot ) / sin(sigma_P),

    gives ``rho'' + kd rho' + kp rho = -a_T sin(gamma_T - theta)``: the target's
    maneuver is left uncompensated. On a circle about a still target
    ``sigma_P = +-pi/2`` and ``r thetadot^2 = v_P^2 / r``, so the law reduces
    to the steady turn ``|a_P| = v_P^2 / r`` plus the PD correction. The
    division uses ``sin(sigma_P)`` floored to ``min_abs_sin_look`` in
    magnitude; saturation bounds the result.
    """
    rho = r - r_d
    rhodot = rdot - r_d_dot
    s, singular = ops.floor_abs(sin_sigma, floor)
    return (r_d_ddot - r * thetadot * thetadot - kp * rho - kd * rhodot) / s, singular


class FeedbackLinearisingRangeLaw:
    """Feedback-linearising range controller: ``v^2 / r`` turn plus PD on ``rho``.

    See :func:`feedback_linearising_accel` for the equation and
    :class:`FeedbackLinearisingParams` for the tuning. Memoryless: ``reset``
    does nothing and ``dt_s`` is unused. ``singular`` reports the clamp of
    ``|sin(sigma_P)|``.
    """

    __slots__ = ("params",)

    def __init__(self, params: FeedbackLinearisingParams | None = None) -> None:
        self.params = params if params is not None else FeedbackLinearisingParams()

    def reset(self) -> None:
        """Nothing to forget: the law has no state."""

    def step(self, dt_s: float, rel: RelativeState, ref: ReferenceSample) -> Command:
        _check_inputs(rel, ref)
        p = self.params
        a_unsat, singular = feedback_linearising_accel(
            SCALAR_OPS, rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s, math.sin(rel.look_angle_rad),
            ref.r_d_m, ref.r_d_dot_m_s, ref.r_d_ddot_m_s2, p.kp, p.kd, p.min_abs_sin_look,
        )
        a_p, saturated = SCALAR_OPS.saturate(a_unsat, p.a_max_m_s2)
        return _baseline_command(a_p, a_unsat, rel.range_m - ref.r_d_m,
                                 rel.range_rate_m_s - ref.r_d_dot_m_s, saturated, singular)

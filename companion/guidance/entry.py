"""The entry phase of the enclosing law: through the look-angle singularity without chatter.

Near ``sigma_P in {0, pi}`` the input matrix ``B = [0, sin(sigma_P), 0]^T`` of
[augdynamics] vanishes: the gains of [nominal_controller] and ``(L C B)^-1 =
1 / (l2 sin(sigma_P))`` grow without bound and their sign follows
``sin(sigma_P)``. When the law wants to close the range (``rho > 0``) the
state ``sigma_P = 0`` is where it wants to be, so it turns the pursuer onto the
target; the command is then the sign of a measured ``sin(sigma_P)`` that noise
and the control period's overshoot flip at every step, a saturated bang-bang
at the control rate. :class:`~companion.guidance.law.EnclosingLaw` therefore
runs an entry phase, with hysteresis on ``|sin(sigma_P)|``:

* **Enter** when ``|sin sigma_P| < entry_enter_abs_sin``; **leave** when
  ``|sin sigma_P| > entry_exit_abs_sin`` (the larger) and the caller reports
  a measured course (``RelativeState.course_valid``). Noise on ``sigma_P``
  smaller than the gap between the two thresholds cannot toggle the phase.
* **What the law wants, without the noisy sign.** ``a sin(sigma_P)`` is the
  input's share of the range acceleration [eddot]. The law's nominal command
  ``a_Pn`` (in the measured-drift mode with its feed-forward), evaluated with
  the gains of the look angle the phase hands over at, ``|s| =
  entry_exit_abs_sin``, gives the radial acceleration ``u = a_Pn s = -(s^2/R)
  P2 xt`` (minus ``r thetadot^2 - r_d''`` in that mode), which does not depend
  on the sign of ``s``: it says, robustly, whether the law wants the range to
  accelerate inwards (< 0) or outwards (> 0). A turn of either sense away from
  ``sigma_P = 0`` makes ``a sin(sigma_P)`` positive (it slows the closing);
  away from ``pi`` negative. So a turn serves the law iff ``u cos(sigma_P) >
  0``. Two choices, both against what the present command would say: the
  super-twisting term ``(w - alpha1 |S|^beta sign S) / l2`` is left out, since
  S and w are frozen in the phase and that term is the disturbance as
  estimated where the phase began, not a function of the present range error
  (a frozen ``w`` carrying the turn, ``w ~ -v_P^2 / r``, would decide alone,
  "close", and hold the pursuer on the target through the circle: near ``s =
  0`` the unknown-curvature nominal tends to ``-(2 thetadot^2 rho + 2
  |thetadot| rhodot)``, near zero on a course at the target); and the gains
  are the hand-over look angle's, not the clamped singular one's, whose
  switching line ``p12 rho + p22 rhodot = 0`` lies far out (the rate gain
  grows as ``1 / sqrt|s|``) and would slide the pursuer along it, closing
  slowly, and turn it out only to have the law turn it back in at the
  hand-over.
* **Hold** while it does not (flying straight at the target to close, or
  straight away to open, is the fastest the law can do): proportional pursuit
  ``a = v_P (thetadot - k sin(sigma_P) cos(sigma_P))``, which keeps the look
  angle and draws it to the nearest of 0 and pi with rate ``k =
  entry_look_gain_per_s``. It is smooth in ``sigma_P`` (no sign), small, and
  clipped to ``+-a_e,max``. It runs until the law first asks for a turn.
* **Turn** once it does: pure pursuit plus ``d m``, ``m`` the law's command
  measured in the turn-out sense (``u cos(sigma_P) / |s cos(sigma_P)|``,
  free of the sign noise for the same reason) clipped to ``[0, a_e,max]``
  with ``a_e,max = entry_accel_fraction a_max``: the turn is as hard as the
  law asks, within the bound, and fades to pure pursuit (the look angle held)
  if the law changes its mind and wants to close again, so the pursuer never
  turns out further than the law wants. The sense ``d`` is chosen once, when
  the turn first starts, and held to the end of the phase: against the LOS
  rotation, ``d = -sign(thetadot)``. Then
  ``sigma_P' = a / v_P - thetadot`` has both terms of one sign, so
  ``|sin sigma_P|`` leaves the singular band fastest, and since ``r thetadot =
  v_T sin(gamma_T - theta) - v_P sin(sigma_P)`` the pursuer ends up circling
  in the sense the LOS already turns: it joins the target's relative motion
  rather than fighting it. With ``thetadot = 0`` exactly (a still target dead
  ahead) the sense keeps the side ``sin(sigma_P) cos(sigma_P)`` is on, ``+``
  (counter-clockwise) at zero. After the turn the law's own command has the
  sign ``d``: the turn was started because the law wanted ``|sigma_P|`` to
  grow.
* **No step inside the phase either.** While the phase commands, ``a_P``
  moves by at most ``(1 + entry_accel_fraction) a_max dt / entry_blend_s``
  per step (the blend's rate): into the phase from the law's command and from
  the hold to the turn it ramps, so a saturated law command that the phase
  replaces does not flip in one step.
* **Hand-over by a blend.** For ``entry_blend_s`` after leaving, the command is
  ``a_e + lambda (a_law - a_e)``, ``a_e`` the last entry command and ``lambda``
  the time since leaving over ``entry_blend_s`` (at most 1), so the first law
  step moves the command by at most ``lambda |a_law - a_e| <= (1 +
  entry_accel_fraction) a_max dt / entry_blend_s``.
* **Integrators.** While the applied command is not the law's (entry and
  blend) or the course is not measured, neither S nor w is integrated, the
  freeze anti-windup of the law: the manifold is re-anchored at each step and
  resumes from its held value at hand-over, so the entry command is never
  learnt as a disturbance. eta decays with time as always. Both curvature
  modes run the same entry (it uses only the law's command).

The functions here are the pieces both the scalar law and
:class:`~companion.guidance.batch.BatchEnclosingLaw` evaluate, written once
for floats and numpy arrays alike (they use only arithmetic and ``ops``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["turn_sense", "hold_accel", "turn_accel", "blend", "approach_range_rate", "approach_demand",
           "approach_accel", "SCALAR", "ARRAY"]


class _Scalar:
    """The few operations the entry needs, on Python floats."""

    @staticmethod
    def sign_or_plus(value: float) -> float:
        return -1.0 if value < 0.0 else 1.0

    @staticmethod
    def where(cond: bool, a: float, b: float) -> float:
        return a if cond else b

    @staticmethod
    def clip(value: float, limit: float) -> float:
        return math.copysign(limit, value) if abs(value) > limit else value

    @staticmethod
    def minimum(a: float, b: float) -> float:
        return a if a < b else b

    @staticmethod
    def maximum(a: float, b: float) -> float:
        return a if a > b else b

    sqrt = staticmethod(math.sqrt)


class _Array:
    """The same operations on numpy arrays, element by element."""

    @staticmethod
    def sign_or_plus(value: np.ndarray) -> np.ndarray:
        return np.where(value < 0.0, -1.0, 1.0)

    where = staticmethod(np.where)

    @staticmethod
    def clip(value: np.ndarray, limit: float) -> np.ndarray:
        return np.where(np.abs(value) > limit, np.copysign(limit, value), value)

    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    sqrt = staticmethod(np.sqrt)


SCALAR = _Scalar()
ARRAY = _Array()


def turn_sense(thetadot: Any, sin_sigma: Any, cos_sigma: Any, ops: Any) -> Any:
    """Sense of the entry turn, +1 counter-clockwise or -1: ``-sign(thetadot)``, see the module docstring.

    ``ops.sign_or_plus`` is ``-1`` for negative values and ``+1`` otherwise.
    """
    side = ops.sign_or_plus(sin_sigma * cos_sigma)
    against_los = -ops.sign_or_plus(thetadot)
    return ops.where(thetadot == 0.0, side, against_los)


def hold_accel(speed_m_s: Any, thetadot: Any, sin_sigma: Any, cos_sigma: Any, gain_per_s: float,
               limit: float, ops: Any) -> Any:
    """Proportional pursuit ``v_P (thetadot - k sin(sigma) cos(sigma))`` clipped to ``+-limit``."""
    a = speed_m_s * (thetadot - gain_per_s * sin_sigma * cos_sigma)
    return ops.clip(a, limit)


def turn_accel(sense: Any, demand: Any, speed_m_s: Any, thetadot: Any, limit: float, ops: Any) -> Any:
    """The entry turn: pure pursuit ``v_P thetadot`` plus ``sense`` times the turn-out demand in [0, limit].

    ``demand`` is the law's command measured in the turn-out sense (positive: it wants ``|sigma_P|``
    to grow); the sum is clipped to ``+-limit``.
    """
    turn = ops.minimum(ops.maximum(demand, 0.0), limit)
    return ops.clip(speed_m_s * thetadot + sense * turn, limit)


def blend(start: Any, law: Any, elapsed_s: Any, duration_s: float, ops: Any) -> tuple[Any, Any]:
    """``start + lambda (law - start)`` with ``lambda = min(1, elapsed / duration)``; also lambda."""
    lam = ops.minimum(elapsed_s / duration_s, 1.0) if duration_s > 0.0 else elapsed_s * 0.0 + 1.0
    return start + lam * (law - start), lam


def approach_range_rate(rho_m: Any, braking_m_s2: float, gain_per_s: float, ops: Any) -> Any:
    """Range-rate reference of the approach: ``-(sqrt(2 b rho + (b/k)^2) - b/k)`` for ``rho > 0``, else 0.

    Far out it is the minimum-time braking curve ``-sqrt(2 b rho)`` of a range deceleration ``b``; near
    the circle it becomes ``-k rho`` (``k = gain_per_s / 4``, the slope that a range-acceleration loop
    of gain ``gain_per_s`` follows critically damped), so the pursuer arrives on the circle with the
    range rate going to zero instead of on a linear loop's exponential tail from far out.
    """
    slope = gain_per_s / 4.0
    knee = braking_m_s2 / slope
    ahead = ops.maximum(rho_m, 0.0)
    return -(ops.sqrt(2.0 * braking_m_s2 * ahead + knee * knee) - knee)


def approach_demand(rho_m: Any, rhodot_m_s: Any, range_m: Any, thetadot: Any, abs_sin: Any,
                    braking_m_s2: float, gain_per_s: float, ops: Any) -> Any:
    """Turn-out demand (m/s^2, positive turns away from the target) that tracks
    :func:`approach_range_rate`: the range acceleration ``gain (ref - rhodot)`` less the ``r thetadot^2``
    the LOS rotation already gives, over the input's share ``|sin sigma_P|`` of [eddot]."""
    ref = approach_range_rate(rho_m, braking_m_s2, gain_per_s, ops)
    wanted = gain_per_s * (ref - rhodot_m_s) - range_m * thetadot * thetadot
    return wanted / abs_sin


def approach_accel(sense: Any, demand: Any, limit: float, ops: Any) -> Any:
    """``sense`` times the signed demand, clipped to ``+-limit``. The demand is the whole command's share
    of the range acceleration (no pure-pursuit term under it), and unlike :func:`turn_accel` it may turn
    back in when the pursuer is short of the circle."""
    return ops.clip(sense * demand, limit)

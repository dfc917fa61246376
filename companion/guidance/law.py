"""The robust near-optimal enclosing law: SDRE nominal input plus super-twisting ISMC.

Paper: Sinha and Nanavati, "Robust Near-Optimal Nonlinear Target Enclosing
Guidance". The law commands the pursuer's lateral acceleration

    a_P = sat(a_Pn + a_Pd)                                          (thm:guidance)
    a_Pn = -R^-1 B^T P xt                                  [nominal_controller]
    a_Pd = (L C B)^-1 (-alpha1 |S|^beta sign(S) + w),   w' = -alpha2 sign(S)
    S    = L int_0^t [ ydot - C (A - M P) xt ] dtau       [switchingsurface]

on the augmented state ``xt = [rho, rhodot, eta]`` of [augdynamics], with
``rho = r - r_d`` and ``eta' = -Lambda eta``.

Implementation choices, each one a place where the paper is silent:

* **No differentiation.** ``int ydot = y(t) - y(0)``, so S is accumulated from
  differences of the measured output over each control interval minus the
  trapezoidal integral of ``C (A - M P) xt = [rhodot, thetadot^2 rho + c eta +
  sin(sigma_P) a_Pn]``, where the input part uses the nominal command actually
  held over the interval (zero-order hold). ``S(0) = 0``: no reaching phase.
* **Singularity guard.** ``B = 0`` at ``sigma_P in {0, pi}``. The gains and
  ``(L C B)^-1 = 1 / (l2 sin sigma_P)`` use ``sin(sigma_P)`` clamped to
  ``min_abs_sin_look`` in magnitude, sign kept (``+`` at exactly zero); the
  manifold's integrand uses the true ``sin(sigma_P)`` because it models the
  plant. Saturation bounds the resulting large command.
* **Anti-windup ("freeze", the default).** Over a control interval whose held
  command was saturated neither S nor w is integrated: w is frozen and the
  manifold is re-anchored at its value from before saturation, so the clipped
  part of the command is not mistaken for a disturbance (guidance notes, fact
  4). ``"none"`` integrates both as the paper writes them.
* **Entry phase** (``entry_mode = "hysteresis"``, the default). Near
  ``sin(sigma_P) = 0`` the command would be the sign of a noisy
  ``sin(sigma_P)``: a saturated bang-bang. Inside a hysteresis band on
  ``|sin(sigma_P)|`` the law holds the look angle or makes a bounded turn of a
  sense chosen once, freezes S and w, and hands over to the law through a
  blend; :mod:`companion.guidance.entry` gives the rules and why. The phase is
  also held while the caller reports the vehicle too slow for a measured
  course (``RelativeState.course_valid``), and S and w are frozen then.
* **Curvature modes** (rmk:gxhx). ``"known"``: ``g = r_d thetadot^2 - r_d''``
  enters A through ``g / eta``. ``"unknown"``: that column is zero and g is left
  to the super-twisting term as part of the disturbance. ``"measured"`` (not in
  the paper): the known drift of [eddot], ``thetadot^2 rho + g = r thetadot^2
  - r_d''`` formed from the measured state at every step, is cancelled by the
  feed-forward ``-(r thetadot^2 - r_d'') / sin(sigma_P)`` added to the nominal
  input, and the SDRE acts on what is left, the double integrator (A of
  [augdynamics] with ``thetadot^2`` and ``g / eta`` replaced by 0). The
  manifold's integrand carries the drift and the feed-forward, so S and w see
  only the target's maneuver and the error of the cancellation. Why: through
  ``g / eta`` the SDRE applies ``1 + a / sqrt(a^2 + q1)`` times the turn, which
  the low weights a slow vehicle needs make about twice it; left to the
  super-twisting term the turn is learnt at the rate ``alpha2``, which a lag
  caps (through the limit cycle it causes) far below what the turn's changes
  need; and with ``thetadot^2`` in A the SDRE loop can be no softer than
  ``sqrt(a)`` on the circle, its stiffness away from it only ``sqrt(q1)``, so a
  vehicle whose lag asks for a loop slower than ``v_P / r_d`` gets almost none
  far out. :attr:`Command.nominal_accel_m_s2` includes the feed-forward.
  For a shape that depends on the bearing (:mod:`companion.guidance.shapes`)
  the known and measured modes also take the shape's input gain
  ``B2 = sin(sigma_P + delta) / cos(delta)`` from the reference sample (gains,
  ``L C B``, singularity guard, entry phase); the unknown mode keeps the
  paper's ``sin(sigma_P)`` and leaves the difference to the super-twisting term.
* **Solver failure.** If the Riccati backend fails, the last good gain row is
  held and the command is flagged ``solver_fallback``; a failure before any
  gain exists raises :class:`GuidanceError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal, NamedTuple

from companion.guidance.entry import (
    SCALAR,
    approach_accel,
    approach_demand,
    blend,
    hold_accel,
    turn_accel,
    turn_sense,
)
from companion.guidance.errors import GuidanceError
from companion.guidance.kinematics import RelativeState
from companion.guidance.reference import ReferenceSample
from companion.guidance.riccati import BACKENDS, RiccatiError

__all__ = ["LawParams", "Command", "EnclosingLaw", "GuidanceError", "CURVATURE_MODES"]

CURVATURE_MODES = ("known", "unknown", "measured")


@dataclass(frozen=True, slots=True)
class LawParams:
    """Parameters of the enclosing law, defaults from the paper's section Simulations.

    Attributes
    ----------
    q1, q2 : float
        Output weight ``Q = diag(q1, q2)`` on ``[rho, rhodot]``.
    r_weight : float
        Input weight R.
    alpha1, alpha2, beta : float
        Super-twisting gains (thm:guidance).
    lam : float
        ``Lambda`` of the auxiliary state (0 < Lambda << 1). Not in the paper.
    eta0 : float
        ``eta(0) != 0``. Not in the paper.
    l1, l2 : float
        Sliding manifold design row ``L``; ``L C B = l2 sin(sigma_P)`` so ``l2 != 0``.
    a_max_m_s2 : float
        Saturation ``|a_P| <= a_max``.
    min_abs_sin_look : float
        Floor on ``|sin(sigma_P)|`` for the gains and ``(L C B)^-1``.
    curvature : {"known", "unknown", "measured"}
        Whether ``g`` is in A, in the unknown disturbance (rmk:gxhx), or cancelled by a feed-forward
        from the measured state (see the module docstring).
    riccati : {"closed_form", "scipy"}
        Riccati backend.
    anti_windup : {"freeze", "none"}
        See the module docstring.
    entry_mode : {"hysteresis", "off"}
        The entry phase of :mod:`companion.guidance.entry`, or none (the law as the paper writes it).
    entry_enter_abs_sin, entry_exit_abs_sin : float
        The phase starts when ``|sin(sigma_P)|`` falls below the first and ends when it exceeds the
        second; ``min_abs_sin_look < enter < exit < 1``.
    entry_accel_fraction : float
        The entry turn and the look-angle hold are bounded by this fraction of ``a_max``, in (0, 1].
        Half by default: a vehicle engaged from a hover is still speeding up while it turns out, and
        the law, which assumes a constant speed, asks for more turn than it will want once at speed.
    entry_look_gain_per_s : float
        ``k`` of the look-angle hold ``v_P (thetadot - k sin(sigma_P) cos(sigma_P))``, >= 0 (1/s).
    entry_blend_s : float
        Duration of the blend from the last entry command to the law's, >= 0 (0: no blend).
    entry_handover_w : {"hold", "curvature"}
        The twisting integral ``w`` at hand-over: ``"hold"`` (default) resumes it from its held value;
        ``"curvature"`` starts it at the equilibrium the circle needs, ``w = -l2 (r_d thetadot^2 -
        r_d'')`` with the measured LOS rate (the ``g`` of rmk:gxhx, which the super-twisting term
        would otherwise learn at ``alpha2``: seconds with tuned gains), and with ``curvature =
        "known"``, where ``g`` is in the model, leaves it held; ``w`` then adapts as always. Meant
        for the approach, which hands over on the circle, where the LOS rate is the circle's. The
        scalar law only.
    entry_turn : {"law", "approach"}
        What sizes the entry turn. ``"law"`` (default): the turn starts when the law first asks for
        one and is as hard as it asks (its linear range loop, slow far out at small ``|sin sigma_P|``).
        ``"approach"``: while the pursuer closes (``cos sigma_P > 0``; flying away the law's rule
        turns it) the turn tracks the range-rate reference of
        :func:`companion.guidance.entry.approach_range_rate` (braking at ``entry_approach_braking``
        of the entry bound far out, ``-entry_approach_gain_per_s / 4 rho`` near the circle), acting
        on the range rate predicted ``entry_approach_lead_s`` ahead, may turn back in (it also takes a
        first step that closes from outside ``entry_handover_m``, at any look angle), and the phase hands
        over once ``|sin sigma_P|`` is usable and ``rho <= entry_handover_m`` (or the range opens).
        The scalar law only.
    entry_approach_gain_per_s : float
        Gain of the approach's range-acceleration loop, > 0 (1/s).
    entry_approach_braking : float
        Range deceleration of the approach's braking curve as a fraction of the entry bound, in (0, 1].
    entry_approach_lead_s : float
        The approach acts on the range rate predicted this far ahead from the last command, >= 0 (s).
    entry_handover_m : float
        Range error below which the approach hands over to the law, > 0 (m).
    """

    q1: float = 1e8
    q2: float = 1e8
    r_weight: float = 4e4
    alpha1: float = 10.0
    alpha2: float = 10.0
    beta: float = 0.5
    lam: float = 0.01
    eta0: float = 1.0
    l1: float = 0.0
    l2: float = 1.0
    a_max_m_s2: float = 10.0 * 9.81
    min_abs_sin_look: float = 0.02
    curvature: Literal["known", "unknown", "measured"] = "known"
    riccati: Literal["closed_form", "scipy"] = "closed_form"
    anti_windup: Literal["freeze", "none"] = "freeze"
    entry_mode: Literal["hysteresis", "off"] = "hysteresis"
    entry_enter_abs_sin: float = 0.1
    entry_exit_abs_sin: float = 0.3
    entry_accel_fraction: float = 0.5
    entry_look_gain_per_s: float = 1.0
    entry_blend_s: float = 0.5
    entry_handover_w: Literal["hold", "curvature"] = "hold"
    entry_turn: Literal["law", "approach"] = "law"
    entry_approach_gain_per_s: float = 2.0
    entry_approach_braking: float = 0.5
    entry_approach_lead_s: float = 0.5
    entry_handover_m: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float | int) and not math.isfinite(value):
                raise ValueError(f"law parameter {f.name} must be finite, got {value!r}")
        checks = [
            (self.q1 > 0, "q1 must be > 0"),
            (self.q2 >= 0, "q2 must be >= 0"),
            (self.r_weight > 0, "r_weight (R) must be > 0"),
            (self.alpha1 > 0 and self.alpha2 > 0, "alpha1 and alpha2 must be > 0"),
            (0 < self.beta < 1, "beta must be in (0, 1); the super-twisting algorithm uses 1/2"),
            (self.lam > 0, "lam (Lambda) must be > 0"),
            (self.eta0 != 0, "eta0 must be non-zero"),
            (self.l2 != 0, "l2 must be non-zero so that L C B is invertible"),
            (self.a_max_m_s2 > 0, "a_max_m_s2 must be > 0"),
            (0 < self.min_abs_sin_look < 1, "min_abs_sin_look must be in (0, 1)"),
            (self.curvature in CURVATURE_MODES, "curvature must be 'known', 'unknown' or 'measured'"),
            (self.riccati in BACKENDS, f"riccati must be one of {sorted(BACKENDS)}"),
            (self.anti_windup in ("freeze", "none"), "anti_windup must be 'freeze' or 'none'"),
            (self.entry_mode in ("hysteresis", "off"), "entry_mode must be 'hysteresis' or 'off'"),
            (self.entry_mode == "off"
             or self.min_abs_sin_look < self.entry_enter_abs_sin < self.entry_exit_abs_sin < 1.0,
             "the entry band needs min_abs_sin_look < entry_enter_abs_sin < entry_exit_abs_sin < 1"),
            (0.0 < self.entry_accel_fraction <= 1.0, "entry_accel_fraction must be in (0, 1]"),
            (self.entry_look_gain_per_s >= 0.0, "entry_look_gain_per_s must be >= 0"),
            (self.entry_blend_s >= 0.0, "entry_blend_s must be >= 0"),
            (self.entry_handover_w in ("hold", "curvature"),
             "entry_handover_w must be 'hold' or 'curvature'"),
            (self.entry_turn in ("law", "approach"), "entry_turn must be 'law' or 'approach'"),
            (self.entry_approach_gain_per_s > 0.0, "entry_approach_gain_per_s must be > 0"),
            (self.entry_handover_m > 0.0, "entry_handover_m must be > 0"),
            (0.0 < self.entry_approach_braking <= 1.0, "entry_approach_braking must be in (0, 1]"),
            (self.entry_approach_lead_s >= 0.0, "entry_approach_lead_s must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"invalid law parameters: {message}")


class Command(NamedTuple):
    """One output of :meth:`EnclosingLaw.step`: an immutable record.

    A NamedTuple rather than a frozen dataclass because one is built at every
    control step and costs a third as much to construct.

    ======================  ==========  ===========================================
    attribute               unit        paper symbol
    ======================  ==========  ===========================================
    lateral_accel_m_s2      m/s^2       a_P, saturated, positive turns CCW
    nominal_accel_m_s2      m/s^2       a_P,n  [nominal_controller]
    robust_accel_m_s2       m/s^2       a_P,d  (thm:guidance)
    sliding_surface_m_s     m/s         S  [switchingsurface]
    twisting_integral_m_s2  m/s^2       w
    range_error_m           m           rho = r - r_d
    range_error_rate_m_s    m/s         rhodot = rdot - r_d'
    aux_state               -           eta
    saturated               bool        |a_Pn + a_Pd| exceeded a_max (in the entry
                                        phase: the entry command is at a_max)
    singular                bool        |sin(sigma_P)| was clamped
    solver_fallback         bool        Riccati solver failed; last gains held
    entry                   bool        entry phase or its hand-over blend, or no
                                        measured course: the command is not the
                                        law's own and S, w are frozen
    ======================  ==========  ===========================================

    ``entry`` has a default (False) so that the baselines, which have no entry
    phase, and older positional constructions stay valid.
    """

    lateral_accel_m_s2: float
    nominal_accel_m_s2: float
    robust_accel_m_s2: float
    sliding_surface_m_s: float
    twisting_integral_m_s2: float
    range_error_m: float
    range_error_rate_m_s: float
    aux_state: float
    saturated: bool
    singular: bool
    solver_fallback: bool
    entry: bool = False


class EnclosingLaw:
    """The stateful enclosing law: the integrators S, w and eta and one explicit :meth:`step`.

    The object holds no clock: the caller passes the time elapsed since the
    previous step. The simulator, the live companion and replay all use this
    class unchanged.
    """

    __slots__ = ("params", "_solve", "_started", "_eta", "_s_surface", "_w", "_prev", "_gains",
                 "_in_entry", "_turn", "_blend", "_last_a", "_has_last")

    def __init__(self, params: LawParams | None = None) -> None:
        self.params = params if params is not None else LawParams()
        self._solve = BACKENDS[self.params.riccati]
        self.reset()

    def reset(self) -> None:
        """Forget all history: the next step anchors the manifold anew (S = 0, w = 0)."""
        self._started = False
        self._eta = self.params.eta0
        self._s_surface = 0.0
        self._w = 0.0
        # rho, rhodot, drift term, true sin(sigma), held a_Pn, held command saturated, S and w frozen
        self._prev = (0.0, 0.0, 0.0, 0.0, 0.0, False, False)
        self._gains: tuple[float, float, float] | None = None
        self._in_entry = False
        self._turn = 0.0  # sense of the entry turn once it has started, else 0
        self._blend: tuple[float, float] | None = None  # (last entry command, time since hand-over)
        self._last_a = 0.0
        self._has_last = False  # a command has been issued since the reset: the entry's rate limit applies

    def step(self, dt_s: float, rel: RelativeState, ref: ReferenceSample) -> Command:
        """Advance the law by ``dt_s`` seconds and return the command for the new state.

        Parameters
        ----------
        dt_s : float
            Time since the previous step (s), > 0. Ignored on the first step
            after construction or :meth:`reset`, which anchors the manifold.
        rel : RelativeState
            Measured relative state at the new instant.
        ref : ReferenceSample
            ``r_d`` and its derivatives at the new instant.
        """
        p = self.params
        r, rdot, thetadot = rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s
        sigma = rel.look_angle_rad
        if not (
            math.isfinite(r) and math.isfinite(rdot) and math.isfinite(thetadot)
            and math.isfinite(sigma) and math.isfinite(ref.r_d_m)
            and math.isfinite(ref.r_d_dot_m_s) and math.isfinite(ref.r_d_ddot_m_s2)
        ):
            raise GuidanceError(f"non-finite input to the law: {rel!r}, {ref!r}")

        rho = r - ref.r_d_m
        rhodot = rdot - ref.r_d_dot_m_s
        a = thetadot * thetadot
        s_true = math.sin(sigma)
        cos_true = math.cos(sigma)
        if ref.look_offset_rad and p.curvature != "unknown":
            # A shape r_d(phi, t): B2 = sin(sigma_P) + (r_d,phi / r) cos(sigma_P)
            #   = sin(sigma_P + delta) / cos(delta)  (docs/shapes.md, [shape_eddot]); the guard and
            # the entry phase act on this gain.
            shifted = sigma + ref.look_offset_rad
            s_true = math.sin(shifted) * ref.gain_scale
            cos_true = math.cos(shifted)
        singular = abs(s_true) < p.min_abs_sin_look
        s = math.copysign(p.min_abs_sin_look, s_true) if singular else s_true

        if self._started:
            if not (dt_s > 0.0 and math.isfinite(dt_s)):
                raise GuidanceError(f"the step dt must be positive and finite, got {dt_s!r} s")
            self._eta *= math.exp(-p.lam * dt_s)
        eta = self._eta
        g = ref.r_d_m * a - ref.r_d_ddot_m_s2
        if p.curvature == "known":
            c = g / eta
            drift = a * rho + c * eta
        elif p.curvature == "measured":
            c = 0.0
            drift = a * rho + g
        else:
            c = 0.0
            drift = a * rho

        if self._started:
            rho0, rhodot0, drift0, s0, a_pn0, saturated0, frozen0 = self._prev
            if not (frozen0 or (saturated0 and p.anti_windup == "freeze")):
                integral_rhodot = 0.5 * dt_s * (rhodot0 + rhodot)
                integral_second = dt_s * (0.5 * (drift0 + drift) + 0.5 * (s0 + s_true) * a_pn0)
                s_prev = self._s_surface
                self._w -= p.alpha2 * dt_s * (1.0 if s_prev > 0 else -1.0 if s_prev < 0 else 0.0)
                self._s_surface = s_prev + (
                    p.l1 * ((rho - rho0) - integral_rhodot)
                    + p.l2 * ((rhodot - rhodot0) - integral_second)
                )
        self._started = True

        solver_fallback = False
        a_ric = 0.0 if p.curvature == "measured" else a
        try:
            sol = self._solve(a_ric, s, c, p.lam, p.q1, p.q2, p.r_weight)
            gains = (sol.k_rho, sol.k_rhodot, sol.k_eta)
            self._gains = gains
        except RiccatiError as exc:
            if self._gains is None:
                raise GuidanceError(f"no Riccati solution at the first step: {exc}") from exc
            gains = self._gains
            solver_fallback = True

        a_pn = -(gains[0] * rho + gains[1] * rhodot + gains[2] * eta)
        if p.curvature == "measured":
            a_pn -= drift / s
        surface = self._s_surface
        switching = p.alpha1 * abs(surface) ** p.beta
        if surface < 0:
            switching = -switching
        a_pd = (self._w - switching) / (p.l2 * s)
        total = a_pn + a_pd
        limit = p.a_max_m_s2
        saturated = abs(total) > limit
        a_p = math.copysign(limit, total) if saturated else total

        entry = False
        if p.entry_mode == "hysteresis":
            was_in_entry = self._in_entry
            wish = self._radial_wish(a_ric, c, rho, rhodot, eta, drift, a_pn * s) * cos_true
            a_p, saturated, entry = self._entry(dt_s, rel, wish, s_true, s, cos_true, a_p, saturated,
                                                rho, rhodot)
            if (was_in_entry and not self._in_entry and p.entry_handover_w == "curvature"
                    and p.curvature == "unknown"):
                self._w = -p.l2 * (ref.r_d_m * a - ref.r_d_ddot_m_s2)
        if not rel.course_valid:
            entry = True
        self._last_a, self._has_last = a_p, True
        self._prev = (rho, rhodot, drift, s_true, a_pn, saturated, entry)
        return Command(
            a_p, a_pn, a_pd, surface, self._w, rho, rhodot, eta, saturated, singular, solver_fallback,
            entry,
        )

    def _radial_wish(self, a_ric: float, c: float, rho: float, rhodot: float, eta: float, drift: float,
                     fallback: float) -> float:
        """The nominal's radial acceleration ``a_Pn s`` at ``s = entry_exit_abs_sin`` (entry.py).

        With the gains of the look angle the phase hands over at; ``fallback`` (the present look
        angle's) if the Riccati backend fails there.
        """
        p = self.params
        try:
            sol = self._solve(a_ric, p.entry_exit_abs_sin, c, p.lam, p.q1, p.q2, p.r_weight)
        except RiccatiError:
            return fallback
        u = -(sol.k_rho * rho + sol.k_rhodot * rhodot + sol.k_eta * eta) * p.entry_exit_abs_sin
        return u - drift if p.curvature == "measured" else u

    def _entry(self, dt_s: float, rel: RelativeState, wish: float, s_true: float, s_clamped: float,
               cos_true: float, a_law: float, law_saturated: bool, rho: float = 0.0,
               rhodot: float = 0.0) -> tuple[float, bool, bool]:
        """The entry phase of :mod:`companion.guidance.entry`: (command, at the limit, entry flag).

        ``wish`` is ``a_Pn s cos(sigma_P)`` with the nominal command at ``|sin(sigma_P)| =
        entry_exit_abs_sin`` (its measured-drift feed-forward included): > 0 iff a turn away from the
        singular look angle serves the law.
        """
        p = self.params
        limit = p.a_max_m_s2
        abs_s = abs(s_true)
        # The approach brakes a closing pursuer; flying away (cos sigma_P < 0) the law's rule turns it.
        approach = p.entry_turn == "approach" and cos_true > 0.0
        if self._in_entry:
            arrived = not approach or rho <= p.entry_handover_m or (self._turn != 0.0 and rhodot >= 0.0)
            if abs_s > p.entry_exit_abs_sin and rel.course_valid and arrived:
                self._in_entry = False
                self._blend = (self._last_a, 0.0)
        elif abs_s < p.entry_enter_abs_sin or (approach and not self._has_last
                                                and rho > p.entry_handover_m):
            # The approach also takes a first step that closes from outside the hand-over range, at any
            # look angle: the law's loop is as slow from far out at 60 deg as at 6.
            self._in_entry, self._turn, self._blend = True, 0.0, None
        if self._in_entry:
            bound = p.entry_accel_fraction * limit
            thetadot = rel.los_rate_rad_s
            if approach:
                # The range rate the commands already sent will give once the vehicle has flown them
                # (lag, delay, jerk limit): without the lead the approach over-brakes.
                rhodot_ahead = rhodot + p.entry_approach_lead_s * (
                    rel.range_m * thetadot * thetadot + s_true * self._last_a)
                demand = approach_demand(rho, rhodot_ahead, rel.range_m, thetadot, abs(s_clamped),
                                         p.entry_approach_braking * bound, p.entry_approach_gain_per_s,
                                         SCALAR)
                if self._turn == 0.0 and demand > 0.0:
                    self._turn = turn_sense(thetadot, s_true, cos_true, SCALAR)
            if self._turn == 0.0 and wish > 0.0 and not approach:
                self._turn = turn_sense(thetadot, s_true, cos_true, SCALAR)
            if self._turn != 0.0 and approach:
                a_p = approach_accel(self._turn, demand, bound, SCALAR)
            elif self._turn != 0.0:
                demand = wish / abs(s_clamped * cos_true)
                a_p = turn_accel(self._turn, demand, rel.pursuer_speed_m_s, thetadot, bound, SCALAR)
            else:
                a_p = hold_accel(rel.pursuer_speed_m_s, thetadot, s_true, cos_true,
                                 p.entry_look_gain_per_s, bound, SCALAR)
            if self._has_last and p.entry_blend_s > 0.0:
                # The blend's own rate: into the phase and between its hold and turn, no step either.
                rate = (1.0 + p.entry_accel_fraction) * limit / p.entry_blend_s
                a_p = self._last_a + SCALAR.clip(a_p - self._last_a, rate * dt_s)
            return a_p, abs(a_p) >= limit, True
        if self._blend is None:
            return a_law, law_saturated, False
        start, elapsed = self._blend
        elapsed += dt_s
        a_p, lam = blend(start, a_law, elapsed, p.entry_blend_s, SCALAR)
        if lam >= 1.0:
            self._blend = None
            return a_law, law_saturated, False
        self._blend = (start, elapsed)
        return a_p, abs(a_p) >= limit, True

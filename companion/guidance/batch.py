"""Vectorised guidance laws: N engagements advanced by one step in numpy.

Each class here is the array counterpart of a scalar law and takes the same
parameters: :class:`BatchEnclosingLaw` of
:class:`~companion.guidance.law.EnclosingLaw` (SDRE nominal input [ARE],
[nominal_controller], plus super-twisting on the integral manifold
[switchingsurface]), :class:`BatchVectorFieldLaw` and
:class:`BatchFeedbackLinearisingLaw` of the baselines. The baselines evaluate
the very formulas of :mod:`companion.guidance.baselines`; the enclosing law
repeats :meth:`EnclosingLaw.step` operation by operation, in the same order,
so that both paths round alike (the batch simulator's tests hold them to
1e-9).

The relative state is given by the sines and cosines of the angles rather
than the angles: the batch simulator forms them from Cartesian components
(``cos theta = dx / r``) and never calls ``atan2`` in the loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.guidance.baselines import (
    ARRAY_OPS,
    FeedbackLinearisingParams,
    FeedbackLinearisingRangeLaw,
    LyapunovVectorFieldLaw,
    VectorFieldParams,
    feedback_linearising_accel,
    initial_circulation,
    vector_field_accel,
)
from companion.guidance.entry import ARRAY, blend, hold_accel, turn_accel, turn_sense
from companion.guidance.law import EnclosingLaw, GuidanceError, LawParams
from companion.guidance.protocol import GuidanceLaw
from companion.guidance.riccati import (
    RiccatiError,
    check_batch_state,
    check_batch_weights,
    finite_probe,
    gain_factors,
    gains_given_factors,
)

__all__ = [
    "BatchRelativeState",
    "BatchReference",
    "BatchCommand",
    "BatchEnclosingLaw",
    "BatchVectorFieldLaw",
    "BatchFeedbackLinearisingLaw",
    "make_batch_law",
]

# 0.5 as a 0-d array: the factor of the step's trapezoids (see BatchEnclosingLaw._k).
_HALF = np.array(0.5)


@dataclass(frozen=True, slots=True)
class BatchRelativeState:
    """Relative state [engdyn] of N engagements; every attribute is an array of shape (N,).

    Angles are represented by their cosine and sine: ``theta`` (LOS, pursuer to
    target), ``sigma`` (look angle ``gamma_P - theta``) and ``aspect``
    (``gamma_T - theta``).
    """

    range_m: np.ndarray
    cos_theta: np.ndarray
    sin_theta: np.ndarray
    cos_sigma: np.ndarray
    sin_sigma: np.ndarray
    cos_aspect: np.ndarray
    sin_aspect: np.ndarray
    range_rate_m_s: np.ndarray
    los_rate_rad_s: np.ndarray
    pursuer_speed_m_s: np.ndarray
    target_speed_m_s: np.ndarray

    @classmethod
    def from_cartesian(cls, px: np.ndarray, py: np.ndarray, cos_gp: np.ndarray, sin_gp: np.ndarray,
                       v_p: np.ndarray, tx: np.ndarray, ty: np.ndarray, cos_gt: np.ndarray,
                       sin_gt: np.ndarray, v_t: np.ndarray) -> BatchRelativeState:
        """From both vehicles' positions, heading cosines/sines and speeds, by [rdot] and [thetadot]."""
        dx = tx - px
        dy = ty - py
        r = np.sqrt(dx * dx + dy * dy)
        positive = r > 0.0
        if np.count_nonzero(positive) != positive.size:  # count_nonzero: a third of .all() on few elements
            i = int(np.flatnonzero(~positive)[0])
            raise GuidanceError(f"engagement {i}: range must be positive, got {r[i]!r} m")
        ct = dx / r
        st = dy / r
        # sin(a - b) = sin a cos b - cos a sin b, and so on: no angle is formed.
        cs = cos_gp * ct + sin_gp * st
        ss = sin_gp * ct - cos_gp * st
        ca = cos_gt * ct + sin_gt * st
        sa = sin_gt * ct - cos_gt * st
        rdot = v_t * ca - v_p * cs
        thetadot = (v_t * sa - v_p * ss) / r
        return cls(r, ct, st, cs, ss, ca, sa, rdot, thetadot, v_p, v_t)


@dataclass(frozen=True, slots=True)
class BatchReference:
    """``r_d`` (m), ``r_d'`` (m/s), ``r_d''`` (m/s^2) of N engagements at one instant (arrays or floats).

    ``slope_ratio`` is ``r_d,phi / r`` of a shape ``r_d(phi, t)`` (docs/shapes.md), None or 0 for a
    circle: the input gain of [shape_eddot] is ``B2 = sin(sigma_P) + slope_ratio cos(sigma_P)``,
    the scalar law's ``sin(sigma_P + delta) / cos(delta)`` with ``tan(delta) = slope_ratio``.
    """

    r_d_m: np.ndarray
    r_d_dot_m_s: np.ndarray
    r_d_ddot_m_s2: np.ndarray
    slope_ratio: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class BatchCommand:
    """The outputs of one batch step that the simulator and the metrics need.

    ``lateral_accel_m_s2`` is the saturated ``a_P`` (m/s^2), ``saturated``,
    ``singular`` and ``entry`` the flags of
    :class:`~companion.guidance.law.Command` (``entry`` None for the
    baselines, which have no entry phase).
    """

    lateral_accel_m_s2: np.ndarray
    saturated: np.ndarray
    singular: np.ndarray
    entry: np.ndarray | None = None


def _check_finite(rel: BatchRelativeState, ref: BatchReference) -> None:
    # One pass for the common case (riccati.finite_probe); the relative state's fields are arrays of
    # one dimension, dotted directly, and a reference may give floats.
    sq = finite_probe
    r, rdot, thetadot, sin_sigma = rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s, rel.sin_sigma
    total = (r.dot(r) + rdot.dot(rdot) + thetadot.dot(thetadot) + sin_sigma.dot(sin_sigma)
             + sq(ref.r_d_m) + sq(ref.r_d_dot_m_s) + sq(ref.r_d_ddot_m_s2))
    if math.isfinite(total):
        return
    ok = (np.isfinite(rel.range_m) & np.isfinite(rel.range_rate_m_s) & np.isfinite(rel.los_rate_rad_s)
          & np.isfinite(rel.sin_sigma) & np.isfinite(ref.r_d_m) & np.isfinite(ref.r_d_dot_m_s)
          & np.isfinite(ref.r_d_ddot_m_s2))
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise GuidanceError(f"engagement {i}: non-finite input to the law")


class BatchEnclosingLaw:
    """:class:`~companion.guidance.law.EnclosingLaw` for N engagements sharing one :class:`LawParams`.

    The same integrators (eta, S, w), the same anti-windup and curvature modes,
    the same singularity guard and entry phase, element by element. The batch
    relative state has no ``course_valid``: a simulated course is always
    measured. Only the closed-form
    Riccati backend is vectorised; ``riccati = "scipy"`` is refused. All N
    engagements start together: the first :meth:`step` after :meth:`reset`
    anchors every manifold.
    """

    def __init__(self, params: LawParams, n: int) -> None:
        if params.entry_turn != "law":
            raise ValueError(f"the batch law sizes the entry turn by the law; entry_turn = "
                             f"{params.entry_turn!r} runs through the scalar simulator")
        if params.entry_handover_w != "hold":
            raise ValueError(f"the batch law holds w at the entry's hand-over; entry_handover_w = "
                             f"{params.entry_handover_w!r} runs through the scalar simulator")
        if params.riccati != "closed_form":
            raise ValueError(
                f"the batch enclosing law vectorises only the closed-form Riccati solution; got "
                f"riccati = {params.riccati!r} (run it through the scalar simulator)"
            )
        self.params = params
        self.n = n
        # Read-only constants of every step (c = 0 outside the known-curvature mode, no entry flags).
        self._zeros = np.zeros(n)
        self._no_entry = np.zeros(n, dtype=bool)
        self._weights_checked = False
        # The parameters that meet arrays in each step, as arrays (0-d for a shared value): numpy
        # converts a Python float operand at every call, half as much again as the operation on a
        # few elements. Same values, so the same products and comparisons.
        self._k = {name: np.asarray(getattr(params, name), dtype=float)
                   for name in ("min_abs_sin_look", "l1", "l2", "alpha1", "a_max_m_s2", "entry_exit_abs_sin")}
        self._k["minus_a_max"] = np.asarray(-params.a_max_m_s2, dtype=float)
        self.reset()

    def reset(self) -> None:
        p, n = self.params, self.n
        self._started = False
        self._s_exit = np.full(n, p.entry_exit_abs_sin)
        # The hand-over look angle's factors of the gain row: a constant (LawParams keeps it in (0, 1)
        # with the hysteresis entry, the one mode that uses it).
        self._exit_factors = gain_factors(self._s_exit, p.r_weight)
        # The weights for both gain rows in one pass (the look angle's N elements, then the hand-over's).
        self._paired_weights = tuple(np.concatenate((w, w)) if isinstance(w, np.ndarray) and w.ndim else w
                                     for w in (p.lam, p.q1, p.q2))
        self._eta = np.full(n, p.eta0)
        self._s_surface = np.zeros(n)
        self._w = np.zeros(n)
        zeros = np.zeros(n)
        no = np.zeros(n, dtype=bool)
        self._prev = (zeros, zeros, zeros, zeros, zeros, no, no)
        self._decay: tuple | None = None
        # The entry phase of EnclosingLaw._entry, element by element.
        self._in_entry = no
        self._turn = zeros
        self._blending = no
        self._blend_start = zeros
        self._blend_elapsed = zeros
        self._last_a = zeros
        self._has_last = False

    def step(self, dt_s: float, rel: BatchRelativeState, ref: BatchReference) -> BatchCommand:
        """Advance all N laws by ``dt_s``; the operations of :meth:`EnclosingLaw.step`, in its order."""
        p = self.params
        _check_finite(rel, ref)
        rho = rel.range_m - ref.r_d_m
        rhodot = rel.range_rate_m_s - ref.r_d_dot_m_s
        thetadot = rel.los_rate_rad_s
        a = thetadot * thetadot
        s_true = rel.sin_sigma
        cos_true = rel.cos_sigma
        if ref.slope_ratio is not None and p.curvature != "unknown":
            # A shape's input gain B2 = sin(sigma_P + delta) / cos(delta), tan(delta) = r_d,phi / r
            # (EnclosingLaw.step); a circle row (ratio 0) keeps sin and cos of sigma_P exactly.
            ratio = ref.slope_ratio
            cos_true = (cos_true - s_true * ratio) / np.sqrt(1.0 + ratio * ratio)
            s_true = s_true + rel.cos_sigma * ratio
        k_ = self._k
        abs_s = np.abs(s_true)
        singular = abs_s < k_["min_abs_sin_look"]
        # copysign(max(|s|, floor), s) is s itself above the floor: the scalar law's clamp.
        s = np.copysign(np.maximum(abs_s, k_["min_abs_sin_look"]), s_true)

        if self._started:
            if not (dt_s > 0.0 and math.isfinite(dt_s)):
                raise GuidanceError(f"the step dt must be positive and finite, got {dt_s!r} s")
            # One scalar factor, computed with the scalar law's math.exp, for bit-equal eta; with the
            # step's other factors of dt, as arrays (see self._k).
            if self._decay is None or self._decay[0] != dt_s:
                self._decay = (dt_s, np.asarray(math.exp(-p.lam * dt_s)), np.asarray(dt_s),
                               np.asarray(p.alpha2 * dt_s, dtype=float), np.asarray(0.5 * dt_s))
            self._eta = self._eta * self._decay[1]
        eta = self._eta
        g = ref.r_d_m * a - ref.r_d_ddot_m_s2
        if p.curvature == "known":
            c = g / eta
            drift = a * rho + c * eta
        elif p.curvature == "measured":
            c = self._zeros
            drift = a * rho + g
        else:
            c = self._zeros
            drift = a * rho + 0.0 * eta

        if self._started:
            rho0, rhodot0, drift0, s0, a_pn0, saturated0, frozen0 = self._prev
            _, _, dt, alpha2_dt, half_dt = self._decay
            integral_second = dt * (_HALF * (drift0 + drift) + _HALF * (s0 + s_true) * a_pn0)
            s_prev = self._s_surface
            w_new = self._w - alpha2_dt * np.sign(s_prev)
            increment = k_["l2"] * ((rhodot - rhodot0) - integral_second)
            if p.l1 != 0.0:
                integral_rhodot = half_dt * (rhodot0 + rhodot)
                increment = k_["l1"] * ((rho - rho0) - integral_rhodot) + increment
            s_new = s_prev + increment
            hold = (saturated0 | frozen0) if p.anti_windup == "freeze" else frozen0
            if np.count_nonzero(hold):
                self._w = np.where(hold, self._w, w_new)
                self._s_surface = np.where(hold, s_prev, s_new)
            else:  # no engagement held: the values np.where would select
                self._w, self._s_surface = w_new, s_new
        self._started = True

        a_ric = c if p.curvature == "measured" else a  # measured: the double integrator (c = 0)
        hysteresis = p.entry_mode == "hysteresis"
        try:
            # closed_form_gains_batch's checks; the weights are the law's, so one pass of theirs holds.
            check_batch_state(a_ric, s, c, p.lam, p.q1, p.q2, p.r_weight)
            if not self._weights_checked:
                check_batch_weights(p.lam, p.q1, p.q2, p.r_weight)
                self._weights_checked = True
            k, g_s = gain_factors(s, p.r_weight)
            if hysteresis:
                # The gain rows at the look angle and at the hand-over one (EnclosingLaw._radial_wish)
                # in one pass over 2N elements, each the arithmetic of its own call. The hand-over
                # angle is a constant that passed the checks; the state and the weights passed above.
                k_exit, g_exit = self._exit_factors
                a2 = np.concatenate((a_ric, a_ric))
                both = gains_given_factors(a2, a2 * a2, np.concatenate((k, k_exit)),
                                           np.concatenate((g_s, g_exit)), np.concatenate((c, c)),
                                           *self._paired_weights)
                n = self.n
                k_rho, k_rhodot, k_eta = (x[:n] for x in both)
                k1_rho, k1_rhodot, k1_eta = (x[n:] for x in both)
            else:
                k_rho, k_rhodot, k_eta = gains_given_factors(a_ric, a_ric * a_ric, k, g_s, c, p.lam, p.q1,
                                                             p.q2)
        except RiccatiError as exc:
            raise GuidanceError(f"no Riccati solution in the batch: {exc}") from exc
        a_pn = -(k_rho * rho + k_rhodot * rhodot + k_eta * eta)
        if p.curvature == "measured":
            a_pn = a_pn - drift / s
        surface = self._s_surface
        switching = np.copysign(k_["alpha1"] * np.abs(surface) ** p.beta, surface)
        a_pd = (self._w - switching) / (k_["l2"] * s)
        total = a_pn + a_pd
        limit = k_["a_max_m_s2"]
        saturated = np.abs(total) > limit
        a_p = np.minimum(np.maximum(total, k_["minus_a_max"]), limit)
        entry = self._no_entry
        if hysteresis:
            # The nominal's radial acceleration at the hand-over look angle (EnclosingLaw._radial_wish).
            # Its gains came with the look angle's, which passed the checks: no RiccatiError here (the
            # scalar law's fallback to a_Pn s has nothing to catch).
            u = -(k1_rho * rho + k1_rhodot * rhodot + k1_eta * eta) * k_["entry_exit_abs_sin"]
            if p.curvature == "measured":
                u = u - drift
            a_p, saturated, entry = self._entry(dt_s, rel, u * cos_true, s_true, cos_true, s, a_p,
                                                saturated)
        self._last_a, self._has_last = a_p, True
        self._prev = (rho, rhodot, drift, s_true, a_pn, saturated, entry)
        return BatchCommand(a_p, saturated, singular, entry)

    def _entry(self, dt_s: float, rel: BatchRelativeState, wish: np.ndarray, s_true: np.ndarray,
               cos_true: np.ndarray, s_clamped: np.ndarray, a_law: np.ndarray, law_saturated: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`EnclosingLaw._entry` element by element, its branches as masks.

        ``s_true`` and ``cos_true`` are those of the input gain's look angle (``sigma_P``, or
        ``sigma_P + delta`` on a shape).
        """
        p = self.params
        limit = p.a_max_m_s2
        thetadot = rel.los_rate_rad_s
        abs_s = np.abs(s_true)
        was = self._in_entry
        enter = ~was & (abs_s < p.entry_enter_abs_sin)
        if not (np.count_nonzero(was) or np.count_nonzero(self._blending) or np.count_nonzero(enter)):
            # No engagement in the phase, blending out of it or entering it (most steps of most runs):
            # every mask below is false, the state stays as it is and the law's command passes.
            return a_law, law_saturated, was
        leave = was & (abs_s > p.entry_exit_abs_sin)
        in_entry = (was & ~leave) | enter
        blending = (self._blending & ~enter) | leave
        start = np.where(leave, self._last_a, self._blend_start)
        elapsed = np.where(leave, 0.0, self._blend_elapsed)
        turn = np.where(enter, 0.0, self._turn)
        bound = p.entry_accel_fraction * limit
        starts = in_entry & (turn == 0.0) & (wish > 0.0)
        turn = np.where(starts, turn_sense(thetadot, s_true, cos_true, ARRAY), turn)
        with np.errstate(divide="ignore", invalid="ignore"):  # outside the band the quotient is unused
            demand = wish / np.abs(s_clamped * cos_true)
        a_turn = turn_accel(turn, demand, rel.pursuer_speed_m_s, thetadot, bound, ARRAY)
        a_hold = hold_accel(rel.pursuer_speed_m_s, thetadot, s_true, cos_true, p.entry_look_gain_per_s,
                            bound, ARRAY)
        a_entry = np.where(turn != 0.0, a_turn, a_hold)
        if self._has_last and p.entry_blend_s > 0.0:
            rate = (1.0 + p.entry_accel_fraction) * limit / p.entry_blend_s
            a_entry = self._last_a + ARRAY.clip(a_entry - self._last_a, rate * dt_s)
        blending = blending & ~in_entry
        elapsed = np.where(blending, elapsed + dt_s, elapsed)
        a_blend, lam = blend(start, a_law, elapsed, p.entry_blend_s, ARRAY)
        blending = blending & ~(lam >= 1.0)
        self._in_entry, self._turn, self._blending = in_entry, turn, blending
        self._blend_start, self._blend_elapsed = start, elapsed
        a_p = np.where(in_entry, a_entry, np.where(blending, a_blend, a_law))
        flagged = in_entry | blending
        saturated = np.where(flagged, np.abs(a_p) >= limit, law_saturated)
        return a_p, saturated, flagged


class BatchVectorFieldLaw:
    """:class:`~companion.guidance.baselines.LyapunovVectorFieldLaw` for N engagements."""

    def __init__(self, params: VectorFieldParams, n: int) -> None:
        self.params = params
        self.n = n
        self._never_singular = np.zeros(n, dtype=bool)  # read-only, handed out every step
        self.reset()

    def reset(self) -> None:
        self._circulation: np.ndarray | None = None

    def step(self, dt_s: float, rel: BatchRelativeState, ref: BatchReference) -> BatchCommand:
        p = self.params
        _check_finite(rel, ref)
        if self._circulation is None:
            self._circulation = initial_circulation(p.circulation, rel.los_rate_rad_s, ARRAY_OPS)
        a_unsat = vector_field_accel(
            ARRAY_OPS, rel.range_m, rel.cos_theta, rel.sin_theta, rel.cos_sigma, rel.sin_sigma,
            rel.cos_aspect, rel.sin_aspect, rel.range_rate_m_s, rel.los_rate_rad_s,
            rel.pursuer_speed_m_s, rel.target_speed_m_s, ref.r_d_m, ref.r_d_dot_m_s,
            self._circulation, p.heading_gain_rad_s,
        )
        a_p, saturated = ARRAY_OPS.saturate(a_unsat, p.a_max_m_s2)
        return BatchCommand(a_p, saturated, self._never_singular)


class BatchFeedbackLinearisingLaw:
    """:class:`~companion.guidance.baselines.FeedbackLinearisingRangeLaw` for N engagements."""

    def __init__(self, params: FeedbackLinearisingParams, n: int) -> None:
        self.params = params
        self.n = n

    def reset(self) -> None:
        """Nothing to forget: the law has no state."""

    def step(self, dt_s: float, rel: BatchRelativeState, ref: BatchReference) -> BatchCommand:
        p = self.params
        _check_finite(rel, ref)
        a_unsat, singular = feedback_linearising_accel(
            ARRAY_OPS, rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s, rel.sin_sigma,
            ref.r_d_m, ref.r_d_dot_m_s, ref.r_d_ddot_m_s2, p.kp, p.kd, p.min_abs_sin_look,
        )
        a_p, saturated = ARRAY_OPS.saturate(a_unsat, p.a_max_m_s2)
        return BatchCommand(a_p, saturated, singular)


BatchLaw = BatchEnclosingLaw | BatchVectorFieldLaw | BatchFeedbackLinearisingLaw


def make_batch_law(law: GuidanceLaw, n: int) -> BatchLaw:
    """The vectorised counterpart of the scalar law object ``law``, for ``n`` engagements.

    Raises
    ------
    TypeError
        If ``law`` has no vectorised version (run it through the scalar simulator).
    ValueError
        If its parameters select a path that is not vectorised (the scipy Riccati backend).
    """
    if isinstance(law, EnclosingLaw):
        return BatchEnclosingLaw(law.params, n)
    if isinstance(law, LyapunovVectorFieldLaw):
        return BatchVectorFieldLaw(law.params, n)
    if isinstance(law, FeedbackLinearisingRangeLaw):
        return BatchFeedbackLinearisingLaw(law.params, n)
    raise TypeError(f"no vectorised version of {type(law).__name__}; use sim.engagement.simulate")

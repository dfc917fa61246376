"""Gain design from the vehicle and its sensing: the enclosing law's [law] table and the baselines' tuning.

The paper's weights (``Q = diag(1e8, 1e8)``, ``R = 4e4``) put a range-error pole near -50 rad/s, which
assumes a vehicle that applies its lateral acceleration at once and a state known without delay. This
module sizes every law against what the vehicle and the link actually are, by one procedure:

**Range loop.** On the enclosing circle (``sin(sigma_P) = 1``) the SDC model of [augdynamics] reads
``rho'' = a rho + u`` with ``a = thetadot^2 ~ (v_P / r_d)^2``, and the SDRE gain cancels that ``a rho``.
The circle itself does not have it: with ``r thetadot = -v_P sin(sigma_P)`` for a still target,
``r thetadot^2 = v_P^2 / r`` falls as r grows, and linearising [eddot] about the circle gives
``rho'' = -a rho + u``. The design uses that true linearisation. The vehicle realises ``gain`` times the
command through a first-order lag ``tau`` (bank or lean lag) after a transport delay; the telemetry's
sample-and-hold and the control step's zero-order hold add half a period each, so the loop seen at the
command is

    L(s) = gain (k_rho + k_rhodot s) e^(-s T) / ((tau s + 1)(s^2 + a)),
    T = delay + 1 / (2 f_telemetry) + 1 / (2 f_control).

With ``R = 1`` the closed-form Riccati solution (:mod:`companion.guidance.riccati`, fact 1 of the
guidance notes) gives ``k_rho = a + sqrt(a^2 + q1)`` and ``k_rhodot = sqrt(2 k_rho + q2)``; at
``a = 0`` this is the LQR of the double integrator, ``k1 = sqrt(q1/R)``, ``k2 = sqrt(2 sqrt(q1/R) +
q2/R)``. The weights are chosen so that without lag and delay the loop is ``s^2 + 2 zeta w s + w^2``:
``gain k_rho + a = w^2``, ``gain k_rhodot = 2 zeta w`` (so ``q1 = (k_rho - a)^2 - a^2`` needs ``w^2 >
(1 + 2 gain) a``: the SDRE loop can be no softer than that). In the measured-drift mode
(``curvature = "measured"``, :mod:`companion.guidance.law`) the law cancels ``r thetadot^2 - r_d''``
from the measured state and its SDRE acts on the double integrator: there ``a = 0`` in the plant and in
the gains alike, no stiffness floor, and the loop is the feedback-linearising baseline's. For each
damping ``zeta`` of a few candidates (``damping`` times 1 to 3: more damping buys phase lead against the
lag) the bandwidth ``w`` is the largest in ``[BANDWIDTH_MIN, bandwidth_max]`` for which the phase
margin is at least ``phase_margin_deg``, the delay margin (phase margin over crossover frequency) at least
``delay_margin_factor`` times ``delay + 1 / (2 f_telemetry)``, and the 1-sigma command noise from the
position and velocity noise at most ``noise_fraction a_max``; of these the pair whose slower ideal pole
decays fastest is kept. The feedback-linearising baseline gets its loop from the same procedure (with
``a = 0``: it cancels ``r thetadot^2`` exactly); the vector field's heading tracker ``a_P = v_P
(psi_dot_d + k_psi e_psi)`` is the loop ``gain k_psi e^(-s T) / (s (tau s + 1))``, its gain the largest
meeting the same margins and noise rule (heading noise ``sigma_v / v_P``).

**Super-twisting gains.** With ``a_Pd = (L C B)^-1 (-alpha1 |S|^(1/2) sign S + w)`` and
``S' = l2 (sin(sigma_P) a_Pd + H2)`` (fact 3), ``z = w + l2 H2`` gives the standard form
``S' = -alpha1 |S|^(1/2) sign S + z``, ``z' = -alpha2 sign S + l2 H2'``: the law's alpha1, alpha2 are
the standard ``k1``, ``k2``. Levant's sufficient condition for finite-time convergence when
``|l2 H2'| <= C`` (A. Levant, "Robust exact differentiation via sliding mode technique", Automatica
34(3), 1998, the super-twisting controller of his 1993 paper with unit control gain) is ``alpha2 > C``
and ``alpha1^2 >= 4 C (alpha2 + C) / (alpha2 - C)``. We take ``alpha2 = m C`` (``m = sta_margin > 1``)
and ``alpha1`` at the bound, ``alpha1 = 2 sqrt(C (m + 1) / (m - 1))``. The bound ``C`` on the
disturbance's derivative comes from the target (``H2 = -a_T sin(gamma_T - theta)``): ``|H2'| <= j_T +
a_T (omega_T + thetadot_max)``, plus, in the unknown-curvature mode where ``g = r_d thetadot^2 - r_d''``
is part of the disturbance (rmk:gxhx), ``r_d' thetadot^2 + 2 r_d thetadot thetadot' + r_d'''`` with
``r thetadot' = a_perp - 2 rdot thetadot`` evaluated on the circle.

Two things cap alpha1, and the report then states the smaller bound ``C`` the gains still certify.
Noise: S carries the measured ``rhodot`` one to one, so its noise is ``eps ~ sqrt(2) sigma_v`` and the
term chatters by about ``alpha1 sqrt(eps)``. Lag and delay: they make the super-twisting loop oscillate
with a command amplitude proportional to ``alpha1^2`` (:func:`sta_limit_cycle`). Each is held to
``chatter_fraction a_max``. For a given limit-cycle amplitude ``m = 2`` certifies about the largest C
(by that harmonic balance, m = 1.5, 2 and 3 certify 0.29, 0.33 and 0.28 times the allowed amplitude at
a 0.5 s lag), hence the default. In the unknown-curvature mode w starts at 0 and must grow to the steady
turn ``v_P^2 / r_d`` at the rate alpha2, so alpha2 is at least that turn over ``turn_build_s``; the
known and measured modes leave only the target's maneuver to the term.

Everything here is pure arithmetic on floats or numpy arrays (the sweep designs thousands of
engagements at once); :func:`design` is the scalar entry point with its :class:`DesignReport`.
Size: some 530 lines, one design procedure whose steps (margins, bandwidth, gains, twisting) share
their array conventions; split, each part would only be read with the others.
"""

from __future__ import annotations

import cmath
import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from companion.guidance.baselines import FeedbackLinearisingParams, VectorFieldParams
from companion.guidance.law import CURVATURE_MODES, LawParams
from companion.guidance.twisting_design import (
    certified_bound,
    disturbance_rate_bound,
    sta_gains,
    sta_limit_cycle,
)

__all__ = ["VehicleSensing", "DesignGoals", "DesignReport", "Design", "DesignError", "design",
           "design_arrays", "range_loop_margins", "range_loop_poles", "sta_gains", "disturbance_rate_bound"]

BANDWIDTH_MIN = 0.05  # rad/s: below this the loop is too slow to be worth flying
_BISECTIONS = 48      # heading-gain bisection
_NEWTON = 30          # Newton steps for the crossover cubic (monotone from above)
_GRID = 40            # logarithmic bandwidth grid, BANDWIDTH_MIN to bandwidth_max
_REFINE = 12          # bisections of the top feasible grid cell
_DAMPING_SCALES = (1.0, 1.3, 1.7, 2.2, 3.0)  # damping candidates, times DesignGoals.damping
_BLOCK_ELEMENTS = 1 << 20  # candidates x engagements evaluated as one array (bounds the memory)


class DesignError(ValueError):
    """A description no design can serve (for example a circle tighter than the vehicle can turn)."""


@dataclass(frozen=True)
class VehicleSensing:
    """The vehicle, its link and the engagement it is tuned for (SI units, as the names say).

    ``lag_s``, ``delay_s`` and ``gain`` describe how the commanded lateral acceleration is realised
    (what ``enclose identify`` fits); a telemetry rate of 0 means a report at every control step.
    The target bounds and the reference's derivative bounds size the super-twisting gains.
    """

    speed_m_s: float
    a_max_m_s2: float
    r_d_m: float
    lag_s: float = 0.0
    delay_s: float = 0.0
    gain: float = 1.0
    telemetry_rate_hz: float = 0.0
    control_rate_hz: float = 100.0
    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    target_speed_max_m_s: float = 0.0
    target_accel_max_m_s2: float = 0.0
    target_jerk_max_m_s3: float = 0.0
    target_turn_rate_max_rad_s: float = 0.0
    r_d_dot_max_m_s: float = 0.0
    r_d_dddot_max_m_s3: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise DesignError(f"{f.name} must be a finite number, got {value!r}")
            if value < 0.0:
                raise DesignError(f"{f.name} must be >= 0, got {value!r}")
        for name in ("speed_m_s", "a_max_m_s2", "r_d_m", "gain", "control_rate_hz"):
            if not getattr(self, name) > 0.0:
                raise DesignError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.target_speed_max_m_s < self.speed_m_s:
            raise DesignError(f"the target must be slower than the vehicle (v_T < v_P): "
                              f"{self.target_speed_max_m_s} m/s against {self.speed_m_s} m/s")
        turn = self.speed_m_s ** 2 / self.r_d_m
        if not turn < self.a_max_m_s2:
            raise DesignError(f"the circle needs v^2 / r_d = {turn:.3g} m/s^2 to fly, at or above "
                              f"a_max = {self.a_max_m_s2:g} m/s^2: widen r_d or slow down")

    @property
    def effective_delay_s(self) -> float:
        """Transport delay plus half a telemetry period plus half a control period (the loop's ``T``)."""
        return _effective_delay(self.delay_s, self.telemetry_rate_hz, self.control_rate_hz)

    @property
    def margin_delay_s(self) -> float:
        """``delay + 1 / (2 f_telemetry)``: what the delay margin is measured against."""
        f = self.telemetry_rate_hz if self.telemetry_rate_hz > 0.0 else self.control_rate_hz
        return self.delay_s + 0.5 / f


@dataclass(frozen=True)
class DesignGoals:
    """What the design asks of every loop (see the module docstring)."""

    phase_margin_deg: float = 45.0
    delay_margin_factor: float = 1.0
    damping: float = 0.9
    bandwidth_max_rad_s: float = 50.0
    noise_fraction: float = 0.25
    chatter_fraction: float = 0.1
    sta_margin: float = 2.0
    curvature: Literal["known", "unknown", "measured"] = "unknown"
    heading_gain_max_rad_s: float = 10.0
    turn_build_s: float = 10.0

    def __post_init__(self) -> None:
        checks = [
            (0.0 < self.phase_margin_deg < 90.0, "phase_margin_deg must be in (0, 90)"),
            (self.delay_margin_factor >= 0.0, "delay_margin_factor must be >= 0"),
            (self.damping >= math.sqrt(0.5), "damping must be >= 1/sqrt(2) (q2 >= 0)"),
            (self.bandwidth_max_rad_s > BANDWIDTH_MIN, f"bandwidth_max_rad_s must exceed {BANDWIDTH_MIN}"),
            (self.noise_fraction > 0.0 and self.chatter_fraction > 0.0, "noise fractions must be > 0"),
            (self.sta_margin > 1.0, "sta_margin must be > 1 (Levant: alpha2 > C)"),
            (self.curvature in CURVATURE_MODES, "curvature must be 'known', 'unknown' or 'measured'"),
            (self.heading_gain_max_rad_s > 0.0, "heading_gain_max_rad_s must be > 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise DesignError(f"invalid design goals: {message}")


@dataclass(frozen=True)
class DesignReport:
    """What the design predicts for the range loop of the enclosing law (rad/s, s, m/s^2)."""

    bandwidth_rad_s: float
    damping: float
    limited_by: str
    effective_delay_s: float
    crossover_rad_s: float
    phase_margin_deg: float
    delay_margin_s: float
    poles: tuple[complex, ...]
    command_noise_m_s2: float
    disturbance_rate_bound_m_s3: float
    certified_rate_bound_m_s3: float
    sta_chatter_m_s2: float
    limit_cycle_m_s2: float
    fblin_bandwidth_rad_s: float
    heading_gain_rad_s: float
    heading_phase_margin_deg: float


@dataclass(frozen=True)
class Design:
    law: LawParams
    fblin: FeedbackLinearisingParams
    vector_field: VectorFieldParams
    report: DesignReport


def _effective_delay(delay: Any, telemetry_hz: Any, control_hz: Any) -> Any:
    telemetry = np.where(np.asarray(telemetry_hz) > 0.0, telemetry_hz, control_hz)
    return delay + 0.5 / telemetry + 0.5 / np.asarray(control_hz, dtype=float)


def _crossover(k1: Any, k2: Any, a: Any, tau: Any) -> np.ndarray:
    """Frequency where ``|L(j omega)| = 1`` for the range loop.

    With ``x = omega^2``, ``|L|^2 = 1`` is the cubic ``tau^2 x^3 + (1 - 2 a tau^2) x^2 + (a^2 tau^2 - 2 a
    - k2^2) x + a^2 - k1^2 = 0``; its coefficients change sign once, so for ``k1 > a`` it has one
    positive root, which Newton's method from above reaches monotonically.
    """
    k1, k2, a, tau = (np.asarray(x, dtype=float) for x in (k1, k2, a, tau))
    t2 = tau * tau
    c3, c2, c1, c0 = t2, 1.0 - 2.0 * a * t2, a * a * t2 - 2.0 * a - k2 * k2, a * a - k1 * k1
    x = k2 * k2 + k1 + a * a + 1.0
    for _ in range(_NEWTON):
        p = ((c3 * x + c2) * x + c1) * x + c0
        dp = (3.0 * c3 * x + 2.0 * c2) * x + c1
        x = x - p / dp
    return np.sqrt(x)


def range_loop_margins(k1: Any, k2: Any, a: Any, tau: Any, delay: Any) -> tuple[Any, Any, Any]:
    """Crossover (rad/s), phase and delay margins (rad, s) of ``(k1 + k2 s) e^-sT / ((tau s + 1)(s^2 + a))``.

    ``k1``, ``k2`` are the loop gains (``gain`` times the law's). Above ``sqrt(a)``, where the loop
    crosses over, the plant's ``1 / (a - omega^2)`` has phase ``-pi``, so the margin is ``atan2(k2 w,
    k1) - atan(tau w) - w T``.
    """
    wc = _crossover(k1, k2, a, tau)
    pm = np.arctan2(k2 * wc, k1) - np.arctan(tau * wc) - wc * delay
    return wc, pm, pm / wc


def _heading_margins(k: Any, tau: Any, delay: Any) -> tuple[Any, Any, Any]:
    """The same for the heading loop ``k e^-sT / (s (tau s + 1))``: ``omega^2 (1 + tau^2 omega^2) = k^2``."""
    k, tau = np.asarray(k, dtype=float), np.asarray(tau, dtype=float)
    t2 = tau * tau
    x = np.where(t2 > 0.0, 2.0 * k * k / (1.0 + np.sqrt(1.0 + 4.0 * t2 * k * k)), k * k)
    wc = np.sqrt(x)
    pm = 0.5 * math.pi - np.arctan(tau * wc) - wc * delay
    return wc, pm, pm / wc


def _largest(ok, lo: Any, hi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Largest x in [lo, hi] with ``ok(x)`` (``ok`` true below a threshold); also whether hi itself passed."""
    lo = np.log(np.broadcast_to(np.asarray(lo, dtype=float), np.shape(hi)).copy())
    hi_log = np.log(np.asarray(hi, dtype=float))
    top = ok(np.exp(hi_log))
    a, b = lo.copy(), hi_log.copy()
    for _ in range(_BISECTIONS):
        mid = 0.5 * (a + b)
        good = ok(np.exp(mid))
        a = np.where(good, mid, a)
        b = np.where(good, b, mid)
    return np.where(top, np.exp(hi_log), np.exp(a)), top


def plant_drift(a: Any, curvature: str) -> Any:
    """``(a_plant, a_sdc)``: the range loop ``rho'' = -a_plant rho + u`` and the SDC drift of the gains.

    Without a feed-forward: the circle's linearisation (``r thetadot^2`` falls as r grows), ``a``, and
    the SDRE's ``thetadot^2`` of [augdynamics], ``a``. With the measured-drift feed-forward
    (``curvature = "measured"``) the law cancels ``r thetadot^2 - r_d''`` and the SDRE acts on the
    double integrator: 0 and 0, the loop of the feedback-linearising baseline.
    """
    return (0.0 * a, 0.0 * a) if curvature == "measured" else (a, a)


def _range_gains(w: Any, zeta: Any, a: Any, gain: Any) -> tuple[Any, Any]:
    """The law's ``(k_rho, k_rhodot)`` that give ``s^2 + 2 zeta w s + w^2`` on the plant ``s^2 + a``."""
    return (w * w - a) / gain, 2.0 * zeta * w / gain


def _slowest_decay(w: Any, zeta: Any) -> Any:
    """Decay rate of the slower root of ``s^2 + 2 zeta w s + w^2``."""
    return w * np.where(zeta >= 1.0, zeta - np.sqrt(np.maximum(zeta * zeta - 1.0, 0.0)), zeta)


def _bandwidth(a: Any, v: dict[str, Any], goals: DesignGoals,
               a_plant: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(w, zeta, limited_by)``: of the damping candidates and bandwidths meeting the margins and the
    noise rule, the pair whose slowest ideal pole decays fastest.

    With ``a > 0`` the phase margin first rises and then falls with ``w``, so for each damping the
    feasible bandwidths are found on a coarse logarithmic grid and the top of the feasible band is
    refined by bisection. Where no candidate is feasible, the one with the largest phase margin is
    kept and reported as such.
    """
    a_plant = a if a_plant is None else a_plant
    pm_min = math.radians(goals.phase_margin_deg)
    dm_min = goals.delay_margin_factor * v["margin_delay"]
    sigma_r = math.sqrt(2.0) * np.asarray(v["position_noise"], dtype=float)
    sigma_rdot = math.sqrt(2.0) * np.asarray(v["velocity_noise"], dtype=float)
    noise_max = goals.noise_fraction * np.asarray(v["a_max"], dtype=float)
    gain = np.asarray(v["gain"], dtype=float)
    shape = np.shape(a + v["lag"] + v["delay"] + sigma_r + sigma_rdot + noise_max + gain)
    a = np.broadcast_to(a, shape)
    a_plant = np.broadcast_to(a_plant, shape)

    def evaluate(w, zeta):
        k_rho, k_rhodot = _range_gains(w, zeta, a_plant, gain)
        _, pm, dm = range_loop_margins(gain * k_rho, gain * k_rhodot, a_plant, v["lag"], v["delay"])
        noise = np.hypot(k_rho * sigma_r, k_rhodot * sigma_rdot)
        # q1 = (k_rho - a)^2 - a^2 > 0 needs k_rho > 2 a: the SDRE gain cancels the SDC drift a rho
        # that the true circle does not have, so its loop is at least (1 + 2 gain) a stiff (none is
        # needed with the measured-drift feed-forward, a = a_plant = 0).
        stiff = w * w > 1.05 * (a_plant + 2.0 * gain * a)
        return pm, (pm >= pm_min) & stiff, dm >= dm_min, noise <= noise_max

    grid = np.exp(np.linspace(math.log(BANDWIDTH_MIN), math.log(goals.bandwidth_max_rad_s), _GRID))
    zetas = np.array([goals.damping * scale for scale in _DAMPING_SCALES])
    lead = (slice(None),) + (None,) * len(shape)  # a candidate axis in front of the engagements'
    # The grid is walked in blocks of candidates, each one array, in the order a loop over the dampings
    # and then the bandwidths would take: every element sees the same arithmetic, and a tie goes to the
    # earlier candidate as it would in that loop.
    block = max(1, _BLOCK_ELEMENTS // max(1, math.prod(shape)))
    top = np.full((len(zetas),) + shape, -1)
    best_pm = np.full(shape, -np.inf)
    fallback_w, fallback_zeta = np.full(shape, BANDWIDTH_MIN), np.full(shape, goals.damping)
    for i, zeta in enumerate(zetas):
        for first in range(0, _GRID, block):
            w = grid[first:first + block]
            pm, p, d, n = evaluate(w[lead], zeta)
            ok = p & d & n
            last = w.size - 1 - np.argmax(ok[::-1], axis=0)
            top[i] = np.where(ok.any(axis=0), first + last, top[i])
            pm = np.where(np.isnan(pm), -np.inf, pm)  # a NaN margin is never the better one
            j = np.argmax(pm, axis=0)
            pm_j = np.take_along_axis(pm, j[None], axis=0)[0]
            better = pm_j > best_pm
            best_pm = np.where(better, pm_j, best_pm)
            fallback_w = np.where(better, w[j], fallback_w)
            fallback_zeta = np.where(better, zeta, fallback_zeta)
    # The top feasible cell of every damping, refined by bisection, all dampings at once.
    zeta = zetas[lead]
    found = top >= 0
    lo = np.log(grid[np.maximum(top, 0)])
    hi = np.log(grid[np.minimum(top + 1, _GRID - 1)])
    for _ in range(_REFINE):
        mid = 0.5 * (lo + hi)
        _, p, d, n = evaluate(np.exp(mid), zeta)
        good = p & d & n
        lo = np.where(good, mid, lo)
        hi = np.where(good, hi, mid)
    w = np.where(top == _GRID - 1, grid[-1], np.exp(lo))
    score = np.where(found, _slowest_decay(w, zeta), -np.inf)
    score = np.where(np.isnan(score), -np.inf, score)
    i = np.argmax(score, axis=0)[None]
    best_score = np.take_along_axis(score, i, axis=0)[0]
    chosen = best_score > -np.inf
    best_w = np.where(chosen, np.take_along_axis(w, i, axis=0)[0], BANDWIDTH_MIN)
    best_zeta = np.where(chosen, zetas[i[0]], goals.damping)
    feasible = np.isfinite(best_score)
    w = np.where(feasible, best_w, fallback_w)
    zeta = np.where(feasible, best_zeta, fallback_zeta)
    _, p, d, n = evaluate(np.minimum(w * 1.02, goals.bandwidth_max_rad_s), zeta)
    limit = np.where(~feasible, "infeasible: largest phase margin",
                     np.where(w >= goals.bandwidth_max_rad_s, "bandwidth cap",
                              np.where(~p, "phase margin", np.where(~d, "delay margin",
                                                                    np.where(~n, "noise", "phase margin")))))
    return w, zeta, limit


def _as_dict(vehicle: VehicleSensing) -> dict[str, Any]:
    return {
        "speed": vehicle.speed_m_s, "a_max": vehicle.a_max_m_s2, "r_d": vehicle.r_d_m, "lag": vehicle.lag_s,
        "gain": vehicle.gain, "delay": vehicle.effective_delay_s, "margin_delay": vehicle.margin_delay_s,
        "position_noise": vehicle.position_noise_m, "velocity_noise": vehicle.velocity_noise_m_s,
        "target_speed": vehicle.target_speed_max_m_s, "target_accel": vehicle.target_accel_max_m_s2,
        "target_jerk": vehicle.target_jerk_max_m_s3, "target_turn_rate": vehicle.target_turn_rate_max_rad_s,
        "r_d_dot": vehicle.r_d_dot_max_m_s, "r_d_dddot": vehicle.r_d_dddot_max_m_s3,
    }


def design_arrays(v: dict[str, Any], goals: DesignGoals) -> dict[str, Any]:
    """The design on arrays (one element per engagement): the keys of :func:`_as_dict` in, gains out.

    Returns ``q1``, ``q2``, ``alpha1``, ``alpha2`` (with ``R = 1``), ``omega_n``, ``zeta`` (fblin-pd),
    ``heading_gain`` (lyapunov-vf) and the intermediate figures the report prints.
    """
    a_plant, a = plant_drift((v["speed"] / v["r_d"]) ** 2, goals.curvature)
    w, zeta, limit = _bandwidth(a, v, goals, a_plant)
    k_rho, k_rhodot = _range_gains(w, zeta, a_plant, v["gain"])
    root = k_rho - a
    q1 = np.maximum(root * root - a * a, 1e-12)
    q2 = np.maximum(k_rhodot * k_rhodot - 2.0 * k_rho, 0.0)

    w_fb, zeta_fb, _ = _bandwidth(0.0 * a, v, goals)
    gain = np.asarray(v["gain"], dtype=float)

    heading_noise = v["velocity_noise"] / v["speed"]
    pm_min = math.radians(goals.phase_margin_deg)
    dm_min = goals.delay_margin_factor * v["margin_delay"]

    def heading_ok(k):
        _, pm, dm = _heading_margins(gain * k, v["lag"], v["delay"])
        return (pm >= pm_min) & (dm >= dm_min) & (v["speed"] * k * heading_noise <= goals.noise_fraction
                                                  * v["a_max"])

    k_max = np.broadcast_to(np.asarray(goals.heading_gain_max_rad_s, dtype=float), np.shape(a))
    k_psi, _ = _largest(heading_ok, 1e-3, k_max)

    eps = math.sqrt(2.0) * np.asarray(v["velocity_noise"], dtype=float)
    chatter_max = goals.chatter_fraction * np.asarray(v["a_max"], dtype=float)
    noise_cap = np.where(eps > 0.0, chatter_max / np.sqrt(np.maximum(eps, 1e-300)), np.inf)
    m = goals.sta_margin
    per_alpha1_sq = sta_limit_cycle(v["lag"], v["delay"], gain, m * (m - 1.0) / (4.0 * (m + 1.0)))
    cycle_cap = np.where(per_alpha1_sq > 0.0, np.sqrt(chatter_max / np.maximum(per_alpha1_sq, 1e-300)),
                         np.inf)
    bound = disturbance_rate_bound(v, goals.curvature)
    alpha1, alpha2, certified = sta_gains(bound, m, np.minimum(noise_cap, cycle_cap))
    if goals.curvature == "unknown" and goals.turn_build_s > 0.0:
        # The twisting integral w starts at 0 and must reach the steady turn v^2 / r_d, at the rate alpha2.
        alpha2 = np.maximum(alpha2, (v["speed"] * v["speed"] / v["r_d"]) / goals.turn_build_s)
        certified = np.minimum(certified, certified_bound(alpha1, alpha2))
    return {"a": a, "a_plant": a_plant, "bandwidth": w, "limited_by": limit, "q1": q1, "q2": q2,
            "alpha1": alpha1, "alpha2": alpha2, "bound": bound, "certified": certified,
            "chatter": alpha1 * np.sqrt(eps), "limit_cycle": alpha1 * alpha1 * per_alpha1_sq,
            "omega_n": w_fb / np.sqrt(gain), "zeta": zeta_fb / np.sqrt(gain), "fblin_bandwidth": w_fb,
            "damping": zeta,
            "heading_gain": k_psi}


def range_loop_poles(k_rho: float, k_rhodot: float, a: float, gain: float, tau: float,
                     delay: float) -> tuple[complex, ...]:
    """The rightmost roots of ``(tau s + 1)(s^2 + a) + gain (k_rho + k_rhodot s) e^(-s T) = 0``.

    Seeds from the (3,3) Pade approximant of the delay, each refined by Newton's method on the exact
    quasi-polynomial; returns the three rightmost distinct roots (two without lag), by real part.
    """
    k1, k2 = gain * k_rho, gain * k_rhodot
    plant = np.polymul([tau, 1.0], [1.0, 0.0, a]) if tau > 0.0 else np.array([1.0, 0.0, a])
    ctrl = np.array([k2, k1])
    if delay > 0.0:
        x = delay
        num = np.array([-x ** 3 / 120.0, x * x / 10.0, -x / 2.0, 1.0])
        den = np.array([x ** 3 / 120.0, x * x / 10.0, x / 2.0, 1.0])
        seeds = np.roots(np.polyadd(np.polymul(plant, den), np.polymul(ctrl, num)))
    else:
        seeds = np.roots(np.polyadd(plant, ctrl))

    def f(s):
        return (tau * s + 1.0) * (s * s + a) + (k1 + k2 * s) * cmath.exp(-s * delay)

    def df(s):
        e = cmath.exp(-s * delay)
        return tau * (s * s + a) + (tau * s + 1.0) * 2.0 * s + k2 * e - delay * (k1 + k2 * s) * e

    roots: list[complex] = []
    for s in seeds:
        s = complex(s)
        for _ in range(50):
            step = f(s) / df(s)
            s -= step
            if abs(step) < 1e-13 * max(1.0, abs(s)):
                break
        distinct = all(abs(s - r) > 1e-6 * max(1.0, abs(s)) for r in roots)
        if abs(f(s)) < 1e-8 * max(1.0, abs(s) ** 3) and distinct:
            roots.append(s)
    roots.sort(key=lambda r: (-r.real, -r.imag))
    return tuple(roots[: 3 if tau > 0.0 else 2])


def design(vehicle: VehicleSensing, goals: DesignGoals | None = None,
           base: LawParams | None = None) -> Design:
    """Gains for every law for ``vehicle``; ``base`` supplies the [law] keys the design does not set.

    ``vehicle.a_max_m_s2`` is what the vehicle can apply; the laws' command limit is that over the
    response gain.
    """
    goals = goals if goals is not None else DesignGoals()
    base = base if base is not None else LawParams()
    v = _as_dict(vehicle)
    out = {k: (val.item() if isinstance(val, np.ndarray) else val)
           for k, val in design_arrays(v, goals).items()}
    # The vehicle applies gain times the command: a command limit of a_max / gain lets it reach its own
    # limit a_max (and no further).
    limit = _round(vehicle.a_max_m_s2 / vehicle.gain)
    law = dataclasses.replace(base, q1=_round(out["q1"]), q2=_round(out["q2"]), r_weight=1.0,
                              alpha1=_round(out["alpha1"]), alpha2=_round(out["alpha2"]),
                              a_max_m_s2=limit, curvature=goals.curvature, l2=1.0)
    fblin = FeedbackLinearisingParams(omega_n_rad_s=_round(out["omega_n"]), zeta=_round(out["zeta"]),
                                      a_max_m_s2=limit, min_abs_sin_look=law.min_abs_sin_look)
    vf = VectorFieldParams(heading_gain_rad_s=_round(out["heading_gain"]), a_max_m_s2=limit)
    a, a_plant = out["a"], out["a_plant"]
    k_rho = a + math.sqrt(a * a + law.q1)
    k_rhodot = math.sqrt(2.0 * k_rho + law.q2)
    g, tau, delay = vehicle.gain, vehicle.lag_s, vehicle.effective_delay_s
    wc, pm, dm = (float(x) for x in range_loop_margins(g * k_rho, g * k_rhodot, a_plant, tau, delay))
    hwc, hpm, _ = (float(x) for x in _heading_margins(g * vf.heading_gain_rad_s, tau, delay))
    noise = math.hypot(k_rho * math.sqrt(2.0) * vehicle.position_noise_m,
                       k_rhodot * math.sqrt(2.0) * vehicle.velocity_noise_m_s)
    report = DesignReport(
        bandwidth_rad_s=float(out["bandwidth"]), damping=float(out["damping"]),
        limited_by=str(out["limited_by"]), effective_delay_s=float(delay),
        crossover_rad_s=wc, phase_margin_deg=math.degrees(pm), delay_margin_s=dm,
        poles=tuple(complex(p) for p in range_loop_poles(k_rho, k_rhodot, a_plant, g, tau, delay)),
        command_noise_m_s2=noise,
        disturbance_rate_bound_m_s3=float(out["bound"]), certified_rate_bound_m_s3=float(out["certified"]),
        sta_chatter_m_s2=float(out["chatter"]), limit_cycle_m_s2=float(out["limit_cycle"]),
        fblin_bandwidth_rad_s=float(out["fblin_bandwidth"]),
        heading_gain_rad_s=vf.heading_gain_rad_s, heading_phase_margin_deg=math.degrees(hpm),
    )
    return Design(law, fblin, vf, report)


def _round(x: float) -> float:
    """Four significant figures: what the printed [law] table carries, so a re-run reproduces it."""
    return float(f"{x:.4g}")

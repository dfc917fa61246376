"""Planar engagement simulator: two constant-speed unicycles in Cartesian coordinates.

The state is integrated in Cartesian coordinates, not in the paper's polar
form, so the polar kinematics of :mod:`companion.guidance.kinematics` are
cross-checked rather than copied:

=============  ======  ==============================================
state          unit    dynamics
=============  ======  ==============================================
x_P, y_P       m       v_P (cos gamma_P, sin gamma_P)
gamma_P        rad     a_P / v_P, with a_P held between control steps
x_T, y_T       m       v_T (cos gamma_T, sin gamma_T)
gamma_T        rad     a_T(t) / v_T  (zero for a still target)
=============  ======  ==============================================

Fixed-step classical RK4; the law is evaluated every ``control_period_s`` and
its command is held (zero-order hold) until the next one. With the case's
``[sensing]`` ideal (the default) the law sees the exact state and the command
is applied at once; otherwise the law sees the reports of
:class:`sim.sensing.Sensor` and the applied acceleration lags the command
(:class:`sim.sensing.FirstOrderLag`). The recorded series and the metrics
always describe the true state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw
from companion.guidance.protocol import GuidanceLaw
from companion.guidance.reference import Reference
from companion.metrics import Metrics, compute_metrics
from sim.cases import CaseConfig
from sim.sensing import FirstOrderLag, Sensor

__all__ = ["EngagementResult", "simulate", "initial_states", "SERIES"]

SERIES = (
    "t", "pursuer_x", "pursuer_y", "pursuer_heading", "target_x", "target_y", "target_heading",
    "range", "r_d", "rho", "rhodot", "sigma", "los_rate", "a_T",
    "a_P", "a_Pn", "a_Pd", "S", "w", "saturated", "singular", "entry",
)


@dataclass
class EngagementResult:
    """Time series of one engagement, sampled at the control instants.

    Attributes are numpy arrays named by :data:`SERIES`: time ``t`` (s), both
    vehicles' positions (m) and headings (rad), the true ``range`` (m),
    ``r_d``, ``rho = range - r_d`` (m), ``rhodot`` (m/s), look angle ``sigma``
    (rad), LOS rate (rad/s), the target's ``a_T`` and the law's outputs
    ``a_P, a_Pn, a_Pd`` (m/s^2), ``S``, ``w`` and the saturation,
    singularity and entry-phase flags.
    """

    name: str
    control_period_s: float
    series: dict[str, np.ndarray] = field(repr=False)

    def __getattr__(self, key: str) -> np.ndarray:
        try:
            return self.__dict__["series"][key]
        except KeyError:
            raise AttributeError(key) from None

    def metrics(self) -> Metrics:
        s = self.series
        return compute_metrics(s["t"], s["rho"], s["a_P"], s["sigma"], s["saturated"], s["range"])

    def to_csv(self, path: str) -> None:
        table = np.column_stack([self.series[k].astype(float) for k in SERIES])
        np.savetxt(path, table, delimiter=",", header=",".join(SERIES), comments="", fmt="%.10g")


def initial_states(case: CaseConfig) -> tuple[PlanarState, PlanarState]:
    """Pursuer and target at t = 0 from the case's [engagement] table."""
    e = case.engagement
    theta0 = math.radians(e.initial_los_angle_deg)
    tx, ty = e.target_position_m
    pursuer = PlanarState(
        tx - e.initial_range_m * math.cos(theta0), ty - e.initial_range_m * math.sin(theta0),
        e.pursuer_speed_m_s, math.radians(e.pursuer_heading_deg),
    )
    target = PlanarState(tx, ty, e.target_speed_m_s, math.radians(e.target_heading_deg))
    return pursuer, target


def _rk4(state: list[float], h: float, a_stages: tuple[float, float, float],
         turn_rates: tuple[float, float, float], v_p: float, v_t: float) -> list[float]:
    """One classical RK4 step of the two unicycles.

    ``a_stages``: the applied a_P at t, t + h/2 and t + h (one value thrice when it does not lag);
    ``turn_rates``: the target's at the same instants. The stage derivatives depend on the headings
    alone, so only the headings are advanced between stages.
    """
    x_p, y_p, g_p, x_t, y_t, g_t = state
    a0, a_mid, a_end = a_stages
    w1, w2, w4 = a0 / v_p, a_mid / v_p, a_end / v_p
    r1, r2, r4 = turn_rates
    hh = 0.5 * h
    g_p2, g_t2 = g_p + hh * w1, g_t + hh * r1
    g_p3, g_t3 = g_p + hh * w2, g_t + hh * r2
    g_p4, g_t4 = g_p + h * w2, g_t + h * r2
    h6 = h / 6.0
    return [
        _rk4_sum(x_p, h6, v_p, math.cos, g_p, g_p2, g_p3, g_p4),
        _rk4_sum(y_p, h6, v_p, math.sin, g_p, g_p2, g_p3, g_p4),
        g_p + h6 * (w1 + 2.0 * w2 + 2.0 * w2 + w4),
        _rk4_sum(x_t, h6, v_t, math.cos, g_t, g_t2, g_t3, g_t4),
        _rk4_sum(y_t, h6, v_t, math.sin, g_t, g_t2, g_t3, g_t4),
        g_t + h6 * (r1 + 2.0 * r2 + 2.0 * r2 + r4),
    ]


def _rk4_sum(x: float, h6: float, v: float, trig, g1: float, g2: float, g3: float, g4: float) -> float:
    """A position's RK4 update from the headings of the four stages (speed v, cos or sin)."""
    return x + h6 * (v * trig(g1) + 2.0 * (v * trig(g2)) + 2.0 * (v * trig(g3)) + v * trig(g4))


def simulate(
    case: CaseConfig,
    law: GuidanceLaw | None = None,
    *,
    duration_s: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> EngagementResult:
    """Run one engagement of ``case`` and return its time series.

    Parameters
    ----------
    case : CaseConfig
        Geometry, reference, maneuver, law parameters and step sizes.
    law : GuidanceLaw, optional
        The law object to drive (the enclosing law or a baseline); a fresh
        :class:`EnclosingLaw` from ``case.law`` by default.
    duration_s : float, optional
        Overrides ``case.sim.duration_s``.
    progress : callable, optional
        Called with the fraction done (0..1) about a hundred times per run.
    """
    law = law if law is not None else EnclosingLaw(case.law)
    pursuer, target = initial_states(case)
    v_p, v_t = pursuer.speed_m_s, target.speed_m_s
    h = case.sim.dt_s
    per_control = case.sim.steps_per_control
    period = per_control * h
    duration = case.sim.duration_s if duration_s is None else duration_s
    n_control = int(math.floor(duration / period + 1e-9))
    reference, maneuver = case.reference, case.maneuver
    sensing = case.sensing
    sensor = None if sensing.ideal_measurement else Sensor(sensing, period)
    lag = FirstOrderLag(sensing.response_lag_s, h) if sensing.response_lag_s > 0.0 else None

    def target_turn_rate(t: float) -> float:
        return maneuver.value(t) / v_t if v_t > 0.0 else 0.0

    state = [pursuer.x_m, pursuer.y_m, pursuer.heading_rad, target.x_m, target.y_m, target.heading_rad]
    rows: list[tuple] = []
    report_every = max(1, n_control // 100)
    step_index = 0
    for k in range(n_control + 1):
        t = step_index * h
        p_state = PlanarState(state[0], state[1], v_p, state[2])
        t_state = PlanarState(state[3], state[4], v_t, state[5])
        rel = relative_state(p_state, t_state)
        # A shape needs the bearing and the target's course and turn rate (a circle ignores them); the
        # law samples it at what it measures, the record at the truth.
        a_t = maneuver.value(t)
        turn_rate = a_t / v_t if v_t > 0.0 else 0.0
        ref = reference.sample(t, rel, state[5], turn_rate)
        if sensor is None:
            measured, ref_law = rel, ref
        else:
            seen_p, seen_t = sensor.observe(k, p_state, t_state)
            measured = relative_state(seen_p, seen_t)
            ref_law = ref if isinstance(reference, Reference) else reference.sample(
                t, measured, seen_t.heading_rad, turn_rate)
        cmd = law.step(period, measured, ref_law)
        rows.append((
            t, state[0], state[1], state[2], state[3], state[4], state[5],
            rel.range_m, ref.r_d_m, rel.range_m - ref.r_d_m, rel.range_rate_m_s - ref.r_d_dot_m_s,
            rel.look_angle_rad,
            rel.los_rate_rad_s, a_t,
            cmd.lateral_accel_m_s2, cmd.nominal_accel_m_s2, cmd.robust_accel_m_s2, cmd.sliding_surface_m_s,
            cmd.twisting_integral_m_s2, cmd.saturated, cmd.singular, cmd.entry,
        ))
        if k == n_control:
            break
        a_p = cmd.lateral_accel_m_s2
        # The turn rate at the end of a step is the next step's first when the two instants are the
        # same float (the first step's, the law's).
        known_time, known_rate = t, turn_rate
        for _ in range(per_control):
            t_step = step_index * h
            r1 = known_rate if t_step == known_time else target_turn_rate(t_step)
            known_time = t_step + h
            known_rate = target_turn_rate(known_time)
            stages = (a_p, a_p, a_p) if lag is None else lag.stages(a_p)
            state = _rk4(state, h, stages, (r1, target_turn_rate(t_step + 0.5 * h), known_rate), v_p, v_t)
            step_index += 1
        if progress is not None and k % report_every == 0:
            progress(k / n_control)
    if progress is not None:
        progress(1.0)
    columns = list(zip(*rows))
    series = {name: np.asarray(col) for name, col in zip(SERIES, columns)}
    return EngagementResult(case.name, period, series)

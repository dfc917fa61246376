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
from companion.guidance.reference import Reference, SumOfSinusoids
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


def _derivative(state: list[float], t: float, a_p: float, v_p: float, v_t: float,
                maneuver: SumOfSinusoids) -> list[float]:
    gp, gt = state[2], state[5]
    turn_t = maneuver.value(t) / v_t if v_t > 0.0 else 0.0
    return [
        v_p * math.cos(gp), v_p * math.sin(gp), a_p / v_p,
        v_t * math.cos(gt), v_t * math.sin(gt), turn_t,
    ]


def _rk4(state: list[float], t: float, h: float, a_p: float, v_p: float, v_t: float,
         maneuver: SumOfSinusoids, a_stages: tuple[float, float, float] | None = None) -> list[float]:
    # a_stages: the applied a_P at t, t + h/2 and t + h when it lags the command.
    a0, a_mid, a_end = (a_p, a_p, a_p) if a_stages is None else a_stages
    k1 = _derivative(state, t, a0, v_p, v_t, maneuver)
    k2 = _derivative([s + 0.5 * h * k for s, k in zip(state, k1)], t + 0.5 * h, a_mid, v_p, v_t, maneuver)
    k3 = _derivative([s + 0.5 * h * k for s, k in zip(state, k2)], t + 0.5 * h, a_mid, v_p, v_t, maneuver)
    k4 = _derivative([s + h * k for s, k in zip(state, k3)], t + h, a_end, v_p, v_t, maneuver)
    return [s + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)]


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
        turn_rate = maneuver.value(t) / v_t if v_t > 0.0 else 0.0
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
            rel.los_rate_rad_s, maneuver.value(t),
            cmd.lateral_accel_m_s2, cmd.nominal_accel_m_s2, cmd.robust_accel_m_s2, cmd.sliding_surface_m_s,
            cmd.twisting_integral_m_s2, cmd.saturated, cmd.singular, cmd.entry,
        ))
        if k == n_control:
            break
        for _ in range(per_control):
            stages = None if lag is None else lag.stages(cmd.lateral_accel_m_s2)
            state = _rk4(state, step_index * h, h, cmd.lateral_accel_m_s2, v_p, v_t, maneuver, stages)
            step_index += 1
        if progress is not None and k % report_every == 0:
            progress(k / n_control)
    if progress is not None:
        progress(1.0)
    columns = list(zip(*rows))
    series = {name: np.asarray(col) for name, col in zip(SERIES, columns)}
    return EngagementResult(case.name, period, series)

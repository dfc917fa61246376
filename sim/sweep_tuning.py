"""Per-engagement gains for a sweep: every law tuned for the vehicle and sensing each run draws.

A sweep file with a ``[tune]`` table does not fly one [law] table over all its engagements. For each
drawn engagement it describes the vehicle and its link to :mod:`companion.guidance.tuning` -- speed,
acceleration limit, response lag, transport delay plus the telemetry and control holds, position and
velocity noise, the reference's radius and rate, the target's bounds -- and flies each law with the
gains that procedure gives it: the enclosing law's ``Q``, ``R``, ``alpha1``, ``alpha2``, the
feedback-linearising law's ``omega_n``, ``zeta`` and the vector field's heading gain. No law keeps gains
sized for another world.

``[tune]`` takes the keys of :class:`~companion.guidance.tuning.DesignGoals` and
``target_turn_rate_max_rad_s``, the bound on the target's turn rate the super-twisting gains are sized
for (the target's acceleration and jerk bounds follow from the ``[maneuver]`` ranges). The design sees
the sweep's bounds on the target, not the drawn maneuver: a designer knows the class of target, not
the one that will come.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from companion.config import ConfigError, Table
from companion.guidance.baselines import FeedbackLinearisingParams, VectorFieldParams
from companion.guidance.law import CURVATURE_MODES, LawParams
from companion.guidance.tuning import DesignError, DesignGoals, design_arrays

__all__ = ["TuneConfig", "parse_tune", "design_inputs", "tuned_params"]


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    goals: DesignGoals
    target_turn_rate_max_rad_s: float


def parse_tune(table: Table) -> TuneConfig:
    """``[tune]``: the design goals; raises :class:`ConfigError` naming the key at fault."""
    defaults = DesignGoals()
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(DesignGoals):
        default = getattr(defaults, f.name)
        if isinstance(default, str):
            kwargs[f.name] = table.string(f.name, default, choices=CURVATURE_MODES)
        else:
            kwargs[f.name] = table.number(f.name, default)
    turn = table.number("target_turn_rate_max_rad_s", 0.5, minimum=0.0)
    table.done()
    try:
        return TuneConfig(DesignGoals(**kwargs), turn)
    except DesignError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None


def design_inputs(sweep: Any, drawn: dict[str, np.ndarray]) -> dict[str, Any]:
    """The description of every drawn engagement, as arrays, in the keys :func:`design_arrays` reads."""
    control_hz = 1.0 / sweep.sim.control_period_s
    telemetry = drawn["telemetry_rate_hz"]
    held = np.where(telemetry > 0.0, telemetry, control_hz)
    amplitude = drawn["r_d_amplitude_m"]
    omega_r = sweep.reference_omega_rad_s
    a0 = max(abs(sweep.maneuver_constant_m_s2[0]), abs(sweep.maneuver_constant_m_s2[1]))
    terms = len(sweep.maneuver_omegas_rad_s)
    a_amp = sweep.maneuver_amplitude_m_s2[1]
    maneuvers = sweep.maneuver_probability > 0.0
    return {
        "speed": drawn["pursuer_speed_m_s"], "a_max": drawn["a_max_m_s2"],
        "r_d": drawn["r_d_constant_m"], "lag": drawn["response_lag_s"], "gain": 1.0,
        "delay": drawn["delay_s"] + 0.5 / held + 0.5 / control_hz,
        "margin_delay": drawn["delay_s"] + 0.5 / held,
        "position_noise": drawn["position_noise_m"], "velocity_noise": drawn["velocity_noise_m_s"],
        "target_speed": drawn["target_speed_m_s"],
        "target_accel": (a0 + terms * a_amp) if maneuvers else 0.0,
        "target_jerk": (a_amp * sum(abs(w) for w in sweep.maneuver_omegas_rad_s)) if maneuvers else 0.0,
        "target_turn_rate": sweep.tune.target_turn_rate_max_rad_s if maneuvers else 0.0,
        "r_d_dot": amplitude * abs(omega_r), "r_d_dddot": amplitude * abs(omega_r) ** 3,
    }


def tuned_params(sweep: Any, drawn: dict[str, np.ndarray], law_name: str,
                 base: Any, designed: dict[str, Any] | None = None) -> list[Any]:
    """One parameter object per drawn engagement for ``law_name``, from ``base`` and the design."""
    d = designed if designed is not None else design_arrays(design_inputs(sweep, drawn), sweep.tune.goals)
    n = len(drawn["a_max_m_s2"])
    a_max = drawn["a_max_m_s2"]

    def col(key: str) -> np.ndarray:
        return np.broadcast_to(np.asarray(d[key], dtype=float), (n,))

    if law_name == "sdre-ismc":
        if not isinstance(base, LawParams):
            raise TypeError(f"sdre-ismc is tuned from LawParams, got {type(base).__name__}")
        q1, q2, a1, a2 = col("q1"), col("q2"), col("alpha1"), col("alpha2")
        return [dataclasses.replace(base, q1=float(q1[i]), q2=float(q2[i]), r_weight=1.0, alpha1=float(a1[i]),
                                    alpha2=float(a2[i]), a_max_m_s2=float(a_max[i]), l2=1.0,
                                    curvature=sweep.tune.goals.curvature) for i in range(n)]
    if law_name == "fblin-pd":
        if not isinstance(base, FeedbackLinearisingParams):
            raise TypeError(f"fblin-pd is tuned from FeedbackLinearisingParams, got {type(base).__name__}")
        wn, zeta = col("omega_n"), col("zeta")
        return [dataclasses.replace(base, omega_n_rad_s=float(wn[i]), zeta=float(zeta[i]),
                                    a_max_m_s2=float(a_max[i])) for i in range(n)]
    if law_name == "lyapunov-vf":
        if not isinstance(base, VectorFieldParams):
            raise TypeError(f"lyapunov-vf is tuned from VectorFieldParams, got {type(base).__name__}")
        k = col("heading_gain")
        return [dataclasses.replace(base, heading_gain_rad_s=float(k[i]), a_max_m_s2=float(a_max[i]))
                for i in range(n)]
    raise ValueError(f"no design procedure for law {law_name!r}")


def feasible_radius(r_d: np.ndarray, amplitude: np.ndarray, speed: np.ndarray, target_speed: np.ndarray,
                    a_max: np.ndarray, turn_fraction: float) -> np.ndarray:
    """``r_d`` raised where the turn ``(v_P + v_T)^2 / (r_d - A)`` would exceed ``turn_fraction a_max``.

    Circling a target that moves at ``v_T`` the pursuer's turn rate about it peaks near ``(v_P + v_T)
    / r``: a circle tighter than that asks for more than the vehicle has at some point of every orbit.
    """
    if not 0.0 < turn_fraction <= 1.0 or not math.isfinite(turn_fraction):
        raise ValueError(f"turn fraction must be in (0, 1], got {turn_fraction!r}")
    fastest = speed + target_speed
    return np.maximum(r_d, fastest * fastest / (turn_fraction * a_max) + amplitude)

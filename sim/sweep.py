"""Monte Carlo sweeps: random engagements drawn from ranges, run for several laws, summarised.

A sweep file (``configs/sweeps/*.toml``) has the tables below. A *range* is
either one number (fixed) or ``[low, high]`` (uniform draw).

``[sim]``         ``dt_s``, ``control_period_s``, ``duration_s`` as in a case file.
``[engagement]``  ranges ``pursuer_speed_m_s``, ``target_speed_m_s``,
                  ``initial_range_m``, ``initial_los_angle_deg``,
                  ``pursuer_heading_deg``, ``target_heading_deg``.
``[reference]``   ``r_d(t) = c + A sin(omega t + phi)``: ranges ``constant_m``
                  (c) and ``amplitude_m`` (A), number ``omega_rad_s``; ``phi``
                  is uniform on [0, 2 pi). Or ``shape = "ellipse"``: random
                  ellipses, :mod:`sim.sweep_shapes`.
``[maneuver]``    with probability ``probability`` a target maneuvers with
                  ``a_T(t) = a0 + sum_i A_i sin(omega_i t + phi_i)``: ranges
                  ``constant_m_s2`` (a0) and ``amplitude_m_s2`` (each A_i),
                  list ``omega_rad_s`` (the omega_i); otherwise it flies straight.
``[sensing]``     ranges of the keys of :class:`~sim.sensing.SensingConfig`
                  (all default to 0, ideal); each run gets its own noise seed.
``[law]``         the enclosing law's parameters, as in a case file.
``[baselines.<name>]``  optional overrides of a baseline's tuning.
``[tune]``        optional: tune every law for each drawn engagement (:mod:`sim.sweep_tuning`);
                  then ``[engagement]`` may draw ``a_max_m_s2`` (else the [law] value) and
                  ``[reference]`` may set ``max_turn_fraction``: ``c`` is raised where the turn
                  ``(v_P + v_T)^2 / (c - A)`` would exceed that share of ``a_max``.
``[failure]``     a run fails if ``rho_rms_m`` (t >= 20 s) exceeds
                  ``rho_rms_max_m``, if the range falls below
                  ``min_range_min_m``, if ``require_settle`` and it never
                  settles, or if the law cannot act on its input.

Every draw comes from one ``numpy.random.Generator`` seeded with the sweep's
seed, in a fixed order and always for all runs (a fixed value still consumes
its draws), so the same seed gives the same engagements, and every law flies
the same engagements. The draws added later (``a_max_m_s2``) come after all the others, so a
sweep without them draws what it always drew.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import ConfigError, Table, parse_law, read_toml
from companion.guidance.law import GuidanceError, LawParams
from companion.guidance.reference import Reference, SinusoidTerm, SumOfSinusoids
from companion.guidance.registry import LAW_NAMES, baseline_params_type, make_law
from companion.metrics import STEADY_FROM_S, Metrics
from sim.cases import CaseConfig, EngagementConfig, SimConfig, parse_sim
from sim.sensing import SensingConfig
from sim.sweep_shapes import ShapeDraw, draw_shapes, parse_shape_draw, shape_of_row
from sim.sweep_tuning import TuneConfig, design_inputs, feasible_radius, parse_tune, tuned_params

__all__ = ["SweepConfig", "FailureCriteria", "load_sweep", "parse_sweep", "draw_cases", "draw_table",
           "build_cases", "slice_table", "run_sweep", "default_workers", "summarise", "SUMMARY_KEYS",
           "LawRuns"]

Range = tuple[float, float]

SUMMARY_KEYS = ("n", "failure_rate", "settle_time_s_p50", "settle_time_s_p95", "rho_rms_m_p50",
                "rho_rms_m_p95", "saturated_fraction_mean")

_ENGAGEMENT_KEYS = ("pursuer_speed_m_s", "target_speed_m_s", "initial_range_m", "initial_los_angle_deg",
                    "pursuer_heading_deg", "target_heading_deg")
_SENSING_KEYS = ("position_noise_m", "velocity_noise_m_s", "telemetry_rate_hz", "delay_s",
                 "drop_probability", "response_lag_s")


@dataclass(frozen=True)
class FailureCriteria:
    """When a run counts as failed (see the module docstring)."""

    rho_rms_max_m: float = 5.0
    min_range_min_m: float = 5.0
    require_settle: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rho_rms_max_m) and self.rho_rms_max_m > 0.0):
            raise ValueError(f"rho_rms_max_m must be a positive number, got {self.rho_rms_max_m!r}")
        if not (math.isfinite(self.min_range_min_m) and self.min_range_min_m >= 0.0):
            raise ValueError(f"min_range_min_m must be >= 0, got {self.min_range_min_m!r}")

    def failed(self, m: Metrics) -> bool:
        if m.rho_rms_m is None or not m.rho_rms_m <= self.rho_rms_max_m:
            return True
        if not m.min_range_m >= self.min_range_min_m:
            return True
        return self.require_settle and m.settle_time_s is None


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep file."""

    name: str
    sim: SimConfig
    engagement: dict[str, Range]
    reference_constant_m: Range
    reference_amplitude_m: Range
    reference_omega_rad_s: float
    maneuver_probability: float
    maneuver_constant_m_s2: Range
    maneuver_amplitude_m_s2: Range
    maneuver_omegas_rad_s: tuple[float, ...]
    sensing: dict[str, Range]
    law: LawParams
    baselines: dict[str, dict[str, Any]] = field(default_factory=dict)
    failure: FailureCriteria = field(default_factory=FailureCriteria)
    a_max_m_s2: Range | None = None
    max_turn_fraction: float | None = None
    tune: TuneConfig | None = None
    shape: ShapeDraw | None = None


def _range(table: Table, key: str, default: float | None = None, *, minimum: float | None = None,
           positive: bool = False) -> Range:
    if key not in table and default is not None:
        table.raw(key)
        return (float(default), float(default))
    value = table.raw(key)
    where = f"{table.where}.{key}"
    if value is None:
        raise ConfigError(f"{table.where}: missing required key '{key}'")
    if isinstance(value, bool) or not isinstance(value, int | float | list):
        raise ConfigError(f"{where}: expected a number or [low, high], got {value!r}")
    if isinstance(value, list):
        if len(value) != 2 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{where}: expected a number or [low, high], got {value!r}")
        lo, hi = float(value[0]), float(value[1])
    else:
        lo = hi = float(value)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ConfigError(f"{where}: values must be finite, got {value!r}")
    if lo > hi:
        raise ConfigError(f"{where}: low {lo} is above high {hi}")
    if minimum is not None and lo < minimum:
        raise ConfigError(f"{where}: must be >= {minimum}, got {value!r}")
    if positive and not lo > 0.0:
        raise ConfigError(f"{where}: must be > 0, got {value!r}")
    return lo, hi


def parse_sweep(root: Table, name: str) -> SweepConfig:
    """Read a sweep file's tables strictly; raises :class:`ConfigError` naming the key at fault."""
    root.raw("description", "")
    sim = parse_sim(root.table("sim"))
    if not sim.duration_s > STEADY_FROM_S:
        raise ConfigError(f"{root.where}.sim.duration_s: a sweep scores RMS |rho| over "
                          f"t >= {STEADY_FROM_S:g} s, "
                          f"so it must run longer than that; got {sim.duration_s} s")

    e = root.table("engagement")
    engagement = {
        "pursuer_speed_m_s": _range(e, "pursuer_speed_m_s", positive=True),
        "target_speed_m_s": _range(e, "target_speed_m_s", minimum=0.0),
        "initial_range_m": _range(e, "initial_range_m", positive=True),
        "initial_los_angle_deg": _range(e, "initial_los_angle_deg", 0.0),
        "pursuer_heading_deg": _range(e, "pursuer_heading_deg"),
        "target_heading_deg": _range(e, "target_heading_deg", 0.0),
    }
    a_max = _range(e, "a_max_m_s2", positive=True) if "a_max_m_s2" in e else None
    e.done()
    if not engagement["target_speed_m_s"][1] < engagement["pursuer_speed_m_s"][0]:
        raise ConfigError(f"{e.where}: the paper assumes v_P > v_T; the highest target speed "
                          f"{engagement['target_speed_m_s'][1]} m/s must be below the lowest pursuer speed "
                          f"{engagement['pursuer_speed_m_s'][0]} m/s")

    r = root.table("reference")
    shape = None
    if "shape" in r:  # random ellipses (sim.sweep_shapes) instead of r_d(t) circles
        shape = parse_shape_draw(r, _range)
        r = Table({"constant_m": 1.0}, r.where)
    constant = _range(r, "constant_m", positive=True)
    amplitude = _range(r, "amplitude_m", 0.0, minimum=0.0)
    omega = r.number("omega_rad_s", 1.0)
    turn_fraction = r.number("max_turn_fraction", positive=True) if "max_turn_fraction" in r else None
    if turn_fraction is not None and turn_fraction > 1.0:
        raise ConfigError(f"{r.where}.max_turn_fraction: must be in (0, 1], got {turn_fraction}")
    r.done()
    if not constant[0] > amplitude[1]:
        raise ConfigError(f"{r.where}: r_d(t) must stay positive: the lowest constant_m {constant[0]} m "
                          f"must exceed the highest amplitude_m {amplitude[1]} m")

    m = root.table("maneuver", required=False)
    probability = m.number("probability", 0.0, minimum=0.0)
    if probability > 1.0:
        raise ConfigError(f"{m.where}.probability: must be in [0, 1], got {probability}")
    man_constant = _range(m, "constant_m_s2", 0.0)
    man_amplitude = _range(m, "amplitude_m_s2", 0.0, minimum=0.0)
    omegas_raw = m.raw("omega_rad_s", [])
    if not isinstance(omegas_raw, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in omegas_raw):
        raise ConfigError(f"{m.where}.omega_rad_s: expected a list of finite numbers, got {omegas_raw!r}")
    m.done()

    s = root.table("sensing", required=False)
    sensing = {key: _range(s, key, 0.0, minimum=0.0) for key in _SENSING_KEYS}
    s.done()
    if sensing["drop_probability"][1] >= 1.0:
        raise ConfigError(f"{s.where}.drop_probability: must stay below 1, got {sensing['drop_probability']}")

    law = parse_law(root.table("law", required=False))
    tune = parse_tune(root.table("tune")) if "tune" in root else None
    if tune is not None and shape is not None:
        raise ConfigError(f"{root.where}: a sweep over shapes has fixed [law] gains; [tune] designs for "
                          "circles only")
    if tune is None and (a_max is not None or turn_fraction is not None):
        raise ConfigError(f"{root.where}: engagement.a_max_m_s2 and reference.max_turn_fraction need a "
                          "[tune] table (each run is then tuned for the limit it draws)")

    b = root.table("baselines", required=False)
    baselines: dict[str, dict[str, Any]] = {}
    for law_name in LAW_NAMES:
        if baseline_params_type(law_name) is None or law_name not in b:
            continue
        overrides = b.raw(law_name)
        if not isinstance(overrides, dict):
            raise ConfigError(f"{b.where}.{law_name}: expected a table, got {overrides!r}")
        baselines[law_name] = dict(overrides)
        try:
            make_law(law_name, law, overrides)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{b.where}.{law_name}: {exc}") from None
    b.done()

    f = root.table("failure", required=False)
    failure = FailureCriteria(
        rho_rms_max_m=f.number("rho_rms_max_m", FailureCriteria.rho_rms_max_m, positive=True),
        min_range_min_m=f.number("min_range_min_m", FailureCriteria.min_range_min_m, minimum=0.0),
        require_settle=f.boolean("require_settle", FailureCriteria.require_settle),
    )
    f.done()
    root.done()
    return SweepConfig(name, sim, engagement, constant, amplitude, omega, probability, man_constant,
                       man_amplitude, tuple(float(v) for v in omegas_raw), sensing, law, baselines, failure,
                       a_max, turn_fraction, tune, shape)


def load_sweep(path: str | Path) -> SweepConfig:
    """Read and validate a sweep file; raises :class:`ConfigError` with a clear message."""
    return parse_sweep(read_toml(path), Path(path).stem)


def draw_cases(sweep: SweepConfig, n: int, seed: int) -> tuple[list[CaseConfig], dict[str, np.ndarray]]:
    """``n`` random engagements of ``sweep`` and the table of what was drawn (one array per column)."""
    drawn = draw_table(sweep, n, seed)
    return build_cases(sweep, drawn), drawn


def draw_table(sweep: SweepConfig, n: int, seed: int) -> dict[str, np.ndarray]:
    """The table of what ``n`` runs draw (one array per column): everything random about them.

    Every row is fixed by the seed alone, so a slice of the table is the same runs whoever
    draws it and however the runs are later split (:func:`build_cases` turns rows into cases).
    """
    if n < 1:
        raise ValueError(f"need at least one run, got n = {n}")
    rng = np.random.default_rng(seed)

    def uniform(bounds: Range) -> np.ndarray:
        return rng.uniform(bounds[0], bounds[1], n)

    drawn: dict[str, np.ndarray] = {key: uniform(sweep.engagement[key]) for key in _ENGAGEMENT_KEYS}
    drawn["r_d_constant_m"] = uniform(sweep.reference_constant_m)
    drawn["r_d_amplitude_m"] = uniform(sweep.reference_amplitude_m)
    drawn["r_d_phase_rad"] = rng.uniform(0.0, 2.0 * math.pi, n)
    maneuvering = (rng.uniform(0.0, 1.0, n) < sweep.maneuver_probability) & (drawn["target_speed_m_s"] > 0.0)
    drawn["maneuvering"] = maneuvering
    drawn["a_T_constant_m_s2"] = np.where(maneuvering, uniform(sweep.maneuver_constant_m_s2), 0.0)
    amplitudes, phases = [], []
    for _ in sweep.maneuver_omegas_rad_s:
        amplitudes.append(np.where(maneuvering, uniform(sweep.maneuver_amplitude_m_s2), 0.0))
        phases.append(rng.uniform(0.0, 2.0 * math.pi, n))
    for i, (amp, ph) in enumerate(zip(amplitudes, phases, strict=True)):
        drawn[f"a_T_amplitude{i}_m_s2"] = amp
        drawn[f"a_T_phase{i}_rad"] = ph
    for key in _SENSING_KEYS:
        drawn[key] = uniform(sweep.sensing[key])
    seeds = rng.integers(0, 2**63 - 1, n)
    drawn["sensing_seed"] = seeds
    a_max = sweep.a_max_m_s2 if sweep.a_max_m_s2 is not None else (sweep.law.a_max_m_s2,) * 2
    drawn["a_max_m_s2"] = uniform(a_max)
    if sweep.max_turn_fraction is not None:
        drawn["r_d_constant_m"] = feasible_radius(drawn["r_d_constant_m"], drawn["r_d_amplitude_m"],
                                                  drawn["pursuer_speed_m_s"], drawn["target_speed_m_s"],
                                                  drawn["a_max_m_s2"], sweep.max_turn_fraction)
    if sweep.shape is not None:
        drawn.update(draw_shapes(sweep.shape, rng, n, drawn))
    return drawn


def slice_table(table: dict[str, Any], start: int, stop: int) -> dict[str, Any]:
    """Rows ``start:stop`` of a drawn (or designed) table; columns that are one shared value stay so."""
    return {k: (v[start:stop] if isinstance(v, np.ndarray) and v.ndim == 1 else v) for k, v in table.items()}


def build_cases(sweep: SweepConfig, drawn: dict[str, np.ndarray], start: int = 0,
                designed: dict[str, Any] | None = None) -> list[CaseConfig]:
    """The engagements of the rows of ``drawn``; ``start`` is the first row's run number (its name).

    ``designed``: the rows' design (:func:`~companion.guidance.tuning.design_arrays`), to skip
    designing again when the caller has it.
    """
    n = len(drawn["sensing_seed"])
    laws = tuned_params(sweep, drawn, "sdre-ismc", sweep.law, designed) if sweep.tune is not None else None
    cases = []
    omega_r = sweep.reference_omega_rad_s
    omegas = sweep.maneuver_omegas_rad_s
    amplitudes = [drawn[f"a_T_amplitude{k}_m_s2"] for k in range(len(omegas))]
    phases = [drawn[f"a_T_phase{k}_rad"] for k in range(len(omegas))]
    for i in range(n):
        engagement = EngagementConfig(**{key: float(drawn[key][i]) for key in _ENGAGEMENT_KEYS})
        amp, phase = float(drawn["r_d_amplitude_m"][i]), float(drawn["r_d_phase_rad"][i])
        terms = (SinusoidTerm(omega_r, amp * math.cos(phase), amp * math.sin(phase)),) if amp > 0.0 else ()
        if sweep.shape is not None:
            reference = shape_of_row(drawn, i)
        else:
            reference = Reference(SumOfSinusoids(float(drawn["r_d_constant_m"][i]), terms))
        if drawn["maneuvering"][i]:
            man_terms = tuple(
                SinusoidTerm(w, float(a[i]) * math.cos(float(p[i])), float(a[i]) * math.sin(float(p[i])))
                for w, a, p in zip(omegas, amplitudes, phases, strict=True)
            )
            maneuver = SumOfSinusoids(float(drawn["a_T_constant_m_s2"][i]), man_terms)
        else:
            maneuver = SumOfSinusoids(0.0)
        sensing = SensingConfig(**{key: float(drawn[key][i]) for key in _SENSING_KEYS},
                                seed=int(drawn["sensing_seed"][i]))
        cases.append(CaseConfig(f"{sweep.name}-{start + i:05d}", engagement, reference, maneuver,
                                sweep.law if laws is None else laws[i], sweep.sim, sensing))
    return cases


@dataclass
class LawRuns:
    """The outcome of one law over all runs of a sweep.

    ``metrics[i]`` is None when the law could not act on run i's input (it then
    counts as failed); ``path`` says which simulator ran it.
    """

    name: str
    metrics: list[Metrics | None]
    failed: np.ndarray
    path: str
    wall_time_s: float


def run_scalar(law: Any, cases: list[CaseConfig], params: list[Any] | None = None,
               progress: Callable[[float], None] | None = None) -> list[Metrics | None]:
    """Fly ``cases`` one at a time with the scalar simulator: the path for what the batch cannot fly.

    ``params`` (one per case, a tuned sweep's) rebuild ``law`` for each run; a run the law cannot act
    on (a :class:`GuidanceError`) gives None (the sweep counts it as failed). Any other error is a bug and
    propagates.
    """
    from sim.engagement import simulate

    metrics: list[Metrics | None] = []
    for i, case in enumerate(cases):
        if params is not None:
            law = type(law)(params[i])
        law.reset()
        try:
            metrics.append(simulate(case, law=law).metrics())
        except GuidanceError:
            metrics.append(None)
        if progress is not None:
            progress((i + 1) / len(cases))
    return metrics


def _run_law(name: str, sweep: SweepConfig, cases: list[CaseConfig], workers: int,
             progress: Callable[[float], None] | None, drawn: dict[str, np.ndarray] | None = None,
             designed: dict[str, Any] | None = None) -> LawRuns:
    from companion.guidance.batch import make_batch_law
    from sim.batch import simulate_batch

    law = make_law(name, sweep.law, sweep.baselines.get(name))
    params = None
    if sweep.tune is not None and drawn is not None:
        params = tuned_params(sweep, drawn, name, law.params, designed)
    start = time.perf_counter()
    metrics: list[Metrics | None] = []
    try:
        make_batch_law(law, 1)
        vectorised = True
    except (TypeError, ValueError):
        vectorised = False  # e.g. the scipy Riccati backend: the scalar path runs it
    if vectorised:
        try:
            metrics = list(simulate_batch(cases, law, workers=workers, progress=progress,
                                          params=params).metrics)
        except GuidanceError:
            vectorised = False  # an engagement the law cannot act on: find it one by one
    path = "batch" if vectorised else "scalar"
    if not vectorised:
        metrics = run_scalar(law, cases, params, progress)
    failed = np.array([m is None or sweep.failure.failed(m) for m in metrics], dtype=bool)
    return LawRuns(name, metrics, failed, path, time.perf_counter() - start)


# Engagements a process must have for a second one to pay. A batch's cost is a per-step overhead of
# the law and the integrator that does not depend on its size plus a share per engagement, and every
# process pays the overhead again: a 21 s paper-scale fblin-pd sweep took 1.3 s of CPU for 6 runs
# and 2.4 s for 600 (one process), so splitting fewer than a few hundred runs only repeats the
# overhead (and the pool's start) on another core.
MIN_RUNS_PER_WORKER = 500


def default_workers(n_runs: int) -> int:
    """Processes for ``n_runs`` engagements on this machine: one per MIN_RUNS_PER_WORKER, at most a
    core each."""
    return max(1, min(os.cpu_count() or 1, n_runs // MIN_RUNS_PER_WORKER))


def run_sweep(sweep: SweepConfig, n: int, seed: int, laws: list[str], *, workers: int | None = None,
              progress: Callable[[float], None] | None = None) -> tuple[dict[str, np.ndarray], list[LawRuns]]:
    """Draw ``n`` engagements with ``seed`` and fly each law over all of them."""
    for name in laws:
        if name not in LAW_NAMES:
            raise ValueError(f"unknown law {name!r}; choose from {', '.join(LAW_NAMES)}")
    cases, drawn = draw_cases(sweep, n, seed)
    designed = None
    if sweep.tune is not None:
        from companion.guidance.tuning import design_arrays

        designed = design_arrays(design_inputs(sweep, drawn), sweep.tune.goals)
    workers = workers if workers is not None else default_workers(n)
    out = []
    for k, name in enumerate(laws):
        sub = None if progress is None else (lambda f, k=k: progress((k + f) / len(laws)))
        out.append(_run_law(name, sweep, cases, workers, sub, drawn, designed))
    return drawn, out


def _percentiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float | None]:
    """Sample percentiles (inverted CDF: always a value some run had); None for an infinite one."""
    if values.size == 0:
        return [None for _ in qs]
    out = np.percentile(values, qs, method="inverted_cdf")
    return [float(v) if math.isfinite(v) else None for v in out]


def summarise(runs: LawRuns) -> dict[str, float | int | None]:
    """The per-law summary of :data:`SUMMARY_KEYS`.

    Settle-time percentiles count a run that never settles (or could not run)
    as infinitely slow, so a percentile that falls on such runs is None;
    RMS |rho| percentiles are over the runs that produced one.
    """
    ok = [m for m in runs.metrics if m is not None]
    settle = np.array([m.settle_time_s if (m is not None and m.settle_time_s is not None) else math.inf
                       for m in runs.metrics])
    rho = np.array([m.rho_rms_m for m in ok if m.rho_rms_m is not None])
    p50_s, p95_s = _percentiles(settle, (50, 95))
    p50_r, p95_r = _percentiles(rho, (50, 95))
    sat = [m.saturated_fraction for m in ok]
    return {
        "n": len(runs.metrics),
        "failure_rate": float(np.mean(runs.failed)),
        "settle_time_s_p50": p50_s,
        "settle_time_s_p95": p95_s,
        "rho_rms_m_p50": p50_r,
        "rho_rms_m_p95": p95_r,
        "saturated_fraction_mean": float(np.mean(sat)) if sat else None,
    }

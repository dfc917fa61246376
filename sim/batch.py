"""Vectorised batch simulator: N planar engagements advanced together in numpy.

The same model as :func:`sim.engagement.simulate` -- two constant-speed
unicycles in Cartesian coordinates, classical RK4 with a fixed step, the law
evaluated every control period with its command held, optional sensing and
response lag (:mod:`sim.sensing`) -- written on arrays of one value per
engagement. The engagements may differ in geometry, speeds, reference
(a circle ``r_d(t)`` or a shape ``r_d(phi, t)``, :mod:`sim.batch_reference`),
maneuver ``a_T(t)`` and sensing; they share the step sizes, the
duration and the law (one parameter set), which is one of the laws with a
vectorised version in :mod:`companion.guidance.batch` (the enclosing law and
both baselines).

Two things differ from the scalar path, both at the level of rounding:

* angles enter only through their cosine and sine. The relative state is
  formed from Cartesian components (``cos theta = dx / r``), and the RK4 stage
  headings ``gamma + delta`` are rotations of ``(cos gamma, sin gamma)`` by
  Taylor polynomials of ``delta``, exact to double precision for ``|delta| <=
  0.02`` (a 10 ms step at 10 g and 40 m/s gives 0.012); an engagement whose
  turn-rate bound exceeds that gets ``cos`` and ``sin`` directly. The
  heading's own cosine and sine are carried to the next step by the stage-4
  rotation, corrected by the step's small remainder, and recomputed with
  ``cos``/``sin`` every ``RESYNC_STEPS`` steps, so their error stays at a few
  units in the last place. Transcendental calls would otherwise dominate the
  cost;
* metrics are streamed by :class:`~companion.metrics.MetricsAccumulator`
  instead of computed from stored series.

The test suite holds batch and scalar results to 1e-9 on the paper cases and
on engagements with sensing, lag and the baselines.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any

import numpy as np

from companion.guidance.batch import BatchRelativeState, make_batch_law
from companion.guidance.law import EnclosingLaw
from companion.guidance.protocol import GuidanceLaw
from companion.metrics import Metrics, MetricsAccumulator
from sim.batch_reference import BatchReferences, BlockTable, SinusoidBank
from sim.batch_rk4 import Kinematics, Rotator, rk4_step
from sim.cases import CaseConfig
from sim.engagement import initial_states
from sim.sensing import BatchSensor, delay_steps

__all__ = ["BatchResult", "simulate_batch", "RECORDED"]

#: Series kept with ``record=True``, each of shape (samples, N).
RECORDED = ("t", "pursuer_x", "pursuer_y", "pursuer_heading", "target_x", "target_y", "target_heading",
            "range", "rho", "a_P", "saturated")

# Steps between exact recomputations of the headings' cosines and sines.
RESYNC_STEPS = 16

# Engagements per numpy pass: larger arrays spill the caches and make every
# temporary an allocation that the C library returns to the system.
CHUNK = 5000


@dataclass
class BatchResult:
    """Per-engagement metrics in input order, and the recorded series if asked for."""

    metrics: list[Metrics]
    series: dict[str, np.ndarray] | None = None


def _check_common(cases: Sequence[CaseConfig]) -> None:
    if not cases:
        raise ValueError("simulate_batch needs at least one case")
    first = cases[0].sim
    for i, case in enumerate(cases):
        if case.sim != first:
            raise ValueError(
                f"all engagements of a batch share dt, control period and duration; case {i} "
                f"({case.name}) has {case.sim}, case 0 has {first}"
            )


def simulate_batch(
    cases: Sequence[CaseConfig],
    law: GuidanceLaw | None = None,
    *,
    duration_s: float | None = None,
    record: bool = False,
    workers: int = 1,
    progress: Callable[[float], None] | None = None,
    params: Sequence[Any] | None = None,
) -> BatchResult:
    """Run ``len(cases)`` engagements at once and return their metrics.

    Parameters
    ----------
    cases : sequence of CaseConfig
        One per engagement; they must share ``[sim]``.
    law : GuidanceLaw, optional
        A scalar law object whose parameters every engagement uses (its
        vectorised counterpart is built by
        :func:`~companion.guidance.batch.make_batch_law`). Default: the
        enclosing law of ``cases[0].law``, which then must be the same in every
        case.
    duration_s : float, optional
        Overrides the shared duration.
    record : bool
        Also return the series of :data:`RECORDED` (memory grows as samples x N).
    workers : int
        Processes to split the engagements over (results do not depend on it;
        each engagement's arithmetic is element-wise).
    progress : callable, optional
        Called with the fraction done, from the first chunk of engagements.
    params : sequence, optional
        One parameter object of ``law``'s type per engagement (a sweep tunes every engagement for
        its own vehicle and sensing); ``law.params`` then only says which law flies. Numeric
        parameters that differ become arrays in the vectorised law, element by element the scalar
        law's arithmetic.
    """
    cases = list(cases)
    _check_common(cases)
    if params is not None:
        params = list(params)
        if law is None or len(params) != len(cases):
            raise ValueError("per-engagement params need the law object and one entry per case")
        for i, p in enumerate(params):
            if type(p) is not type(law.params):
                raise ValueError(f"params[{i}] is a {type(p).__name__}, the law takes "
                                 f"{type(law.params).__name__}")
    if law is None:
        for i, case in enumerate(cases):
            if case.law != cases[0].law:
                raise ValueError(f"case {i} ({case.name}) has other [law] parameters than case 0; "
                                 "pass one law object explicitly")
        law = EnclosingLaw(cases[0].law)
    make_batch_law(law, 1)  # refuse a law without a vectorised version before any work
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    workers = min(workers, len(cases))
    # Contiguous chunks of at most CHUNK engagements, dealt to the workers in turn.
    n_chunks = max(workers, -(-len(cases) // CHUNK))
    bounds = np.linspace(0, len(cases), n_chunks + 1).astype(int)
    chunks = [(cases[a:b], None if params is None else params[a:b])
              for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    mine = chunks[::workers]
    if workers == 1:
        results = [_run(chunk, law, duration_s, record, _sub_progress(progress, i, len(mine)))
                   for i, chunk in enumerate(mine)]
    else:
        ctx = get_context("fork") if "fork" in _start_methods() else None
        with ProcessPoolExecutor(max_workers=workers - 1, mp_context=ctx) as pool:
            futures = {i: pool.submit(_run_many, chunks[i::workers], law, duration_s, record)
                       for i in range(1, workers)}
            own = [_run(chunk, law, duration_s, record, _sub_progress(progress, i, len(mine)))
                   for i, chunk in enumerate(mine)]
            others = {i: f.result() for i, f in futures.items()}
        # Back to input order: chunk j was run by worker j % workers as its (j // workers)-th.
        per_worker = {0: own, **others}
        results = [per_worker[j % workers][j // workers] for j in range(len(chunks))]
    metrics = [m for r in results for m in r.metrics]
    series = None
    if record:
        series = {k: np.concatenate([r.series[k] for r in results], axis=1) for k in RECORDED}
    return BatchResult(metrics, series)


def _run_many(chunks, law, duration_s, record) -> list[BatchResult]:
    return [_run(chunk, law, duration_s, record, None) for chunk in chunks]


def _sub_progress(progress, index: int, count: int):
    if progress is None:
        return None
    return lambda fraction: progress((index + fraction) / count)


def _start_methods() -> list[str]:
    import multiprocessing

    return multiprocessing.get_all_start_methods() if os.name == "posix" else []


class StackedParams:
    """The parameter objects of N engagements seen as one: equal values stay scalars, others are arrays.

    The vectorised laws read their parameters as attributes and combine them element by element with
    arrays of shape (N,), so an array of per-engagement values broadcasts where a shared value did.
    Attributes are resolved on first use (properties such as ``kp`` included) and cached.
    """

    def __init__(self, params: Sequence[Any]) -> None:
        self._params = list(params)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        values = [getattr(p, name) for p in self._params]
        first = values[0]
        if all(v == first for v in values):
            out = first
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            out = np.array(values, dtype=float)
        else:
            raise ValueError(f"parameter {name!r} differs between engagements and is not a number")
        self.__dict__[name] = out
        return out


def _batch_law(law_proto: GuidanceLaw, params: Sequence[Any] | None, n: int):
    law = make_batch_law(law_proto, n)
    if params is None:
        return law
    return type(law)(StackedParams(params), n)


def _delay_order(cases: list[CaseConfig]) -> np.ndarray | None:
    """The order of ``cases`` by report delay in control steps, or None when they are in it already.

    In that order :class:`~sim.sensing.BatchSensor` reads each delay's reports as one slice.
    """
    period = cases[0].sim.steps_per_control * cases[0].sim.dt_s
    if all(c.sensing.ideal_measurement for c in cases):
        return None
    delays = np.array([0 if c.sensing.ideal_measurement else delay_steps(c.sensing.delay_s, period)
                       for c in cases])
    if np.all(np.diff(delays) >= 0):
        return None
    return np.argsort(delays, kind="stable")


def _run(chunk: tuple[list[CaseConfig], Sequence[Any] | None], law_proto: GuidanceLaw,
         duration_s: float | None, record: bool, progress: Callable[[float], None] | None) -> BatchResult:
    # Every engagement's arithmetic is its own, so running them in another order changes no result.
    cases, params = chunk
    order = _delay_order(cases)
    if order is None:
        return _run_in_order(cases, params, law_proto, duration_s, record, progress)
    result = _run_in_order([cases[i] for i in order], None if params is None else [params[i] for i in order],
                           law_proto, duration_s, record, progress)
    inverse = np.argsort(order)
    series = None if result.series is None else {k: v[:, inverse] for k, v in result.series.items()}
    return BatchResult([result.metrics[i] for i in inverse], series)


def _run_in_order(cases: list[CaseConfig], params: Sequence[Any] | None, law_proto: GuidanceLaw,
                  duration_s: float | None, record: bool,
                  progress: Callable[[float], None] | None) -> BatchResult:
    n = len(cases)
    sim = cases[0].sim
    h = sim.dt_s
    per_control = sim.steps_per_control
    period = per_control * h
    duration = sim.duration_s if duration_s is None else duration_s
    n_control = int(math.floor(duration / period + 1e-9))
    hh = 0.5 * h

    starts = [initial_states(c) for c in cases]
    xp = np.array([p.x_m for p, _ in starts])
    yp = np.array([p.y_m for p, _ in starts])
    gp = np.array([p.heading_rad for p, _ in starts])
    xt = np.array([q.x_m for _, q in starts])
    yt = np.array([q.y_m for _, q in starts])
    gt = np.array([q.heading_rad for _, q in starts])
    vp = np.array([p.speed_m_s for p, _ in starts])
    vt = np.array([q.speed_m_s for _, q in starts])
    moving = vt > 0.0
    vt_safe = np.where(moving, vt, 1.0)
    any_moving = bool(np.any(moving))

    reference = BatchReferences([c.reference for c in cases])
    maneuver = SinusoidBank([c.maneuver for c in cases])

    law = _batch_law(law_proto, params, n)
    law.reset()
    a_max = law.params.a_max_m_s2
    pursuer_bound = hh * a_max / vp
    target_bound = np.where(moving, hh * maneuver.bound / vt_safe, 0.0)

    sensings = [c.sensing for c in cases]
    sensor = BatchSensor(sensings, period) if any(not s.ideal_measurement for s in sensings) else None
    lag_tau = np.array([s.response_lag_s for s in sensings])
    lagged = lag_tau > 0.0
    any_lag = bool(np.any(lagged))
    all_lagged = bool(np.all(lagged))
    # The scalar simulator's math.exp, per engagement, for identical decay factors.
    decay_half = np.array([math.exp(-0.5 * h / tau) if tau > 0.0 else 0.0 for tau in lag_tau])
    decay_full = np.array([math.exp(-h / tau) if tau > 0.0 else 0.0 for tau in lag_tau])
    applied = np.zeros(n)

    t_last = (n_control * per_control) * h
    acc = MetricsAccumulator(n, 0.0, t_last)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in RECORDED} if record else {}
    report_every = max(1, n_control // 100)

    all_moving = bool(np.all(moving))

    def rate_of(accel: np.ndarray) -> np.ndarray:
        if all_moving:
            return accel / vt
        return np.where(moving, accel / vt_safe, 0.0)

    def stage_rates(first: int, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # turn_rate(ts), turn_rate(ts + 0.5 * h), turn_rate(ts + h) of the steps from `first`.
        ts = np.arange(first, first + count) * h
        rates = rate_of(maneuver.value_rows(np.concatenate((ts, ts + 0.5 * h, ts + h))))
        return rates[:count], rates[count:2 * count], rates[2 * count:]

    def control_signals(first: int, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # The references' signals and their derivatives at the control instants from `first`.
        return reference.signal.derivative_rows((np.arange(first, first + count) * per_control) * h)

    stage_table = BlockTable(stage_rates, n, 3)
    signal_table = BlockTable(control_signals, n, 3)

    # While a target moves, the pursuers' and the targets' kinematic states are stacked in arrays of
    # 2N rows (pursuers first): one numpy call per operation then serves both vehicles, and each
    # row's arithmetic is the same elementwise, so the numbers are those of separate arrays.
    if any_moving:
        g = np.concatenate((gp, gt))
        state = Kinematics(np.concatenate((xp, xt)), np.concatenate((yp, yt)), g, np.cos(g), np.sin(g),
                           np.concatenate((vp, vt)))
        rot = Rotator(np.concatenate((pursuer_bound, target_bound)))
        # The targets' turn rate varies over a step, so their rows always take the carried heading.
        carried = True if all_lagged else np.concatenate((lagged, np.ones(n, dtype=bool)))
    else:
        state = Kinematics(xp, yp, gp, np.cos(gp), np.sin(gp), vp)
        rot = Rotator(pursuer_bound)
        carried = True if all_lagged else (lagged if any_lag else None)
        cgt, sgt = np.cos(gt), np.sin(gt)
    t3_time, t3_prev = None, None
    two_n = 2 * n
    step_index = 0
    for k in range(n_control + 1):
        t = step_index * h
        xp, yp, gp, cgp, sgp = state.x[:n], state.y[:n], state.g[:n], state.cg[:n], state.sg[:n]
        if any_moving:
            xt, yt, gt, cgt, sgt = state.x[n:], state.y[n:], state.g[n:], state.cg[n:], state.sg[n:]
        rel = BatchRelativeState.from_cartesian(xp, yp, cgp, sgp, vp, xt, yt, cgt, sgt, vt)
        # A shape is sampled at the true state for the metrics, at the measured one for the law (as
        # sim.engagement.simulate does); a circle depends on the time only.
        # The last step's T3 is the turn rate now when its instant is the same float.
        turn_now = (t3_prev if t3_time == t else stage_table.at(step_index)[0]) if reference.shapes else 0.0
        signal = signal_table.at(k)
        ref = reference.sample(t, rel, turn_now, signal)
        measured = rel if sensor is None else _measured(sensor, k, rel, xp, yp, cgp, sgp, vp, xt, yt,
                                                        cgt, sgt, vt)
        ref_law = (ref if measured is rel or not reference.shapes
                   else reference.sample(t, measured, turn_now, signal))
        cmd = law.step(period, measured, ref_law)
        rho = rel.range_m - ref.r_d_m
        acc.add(t, rho, cmd.lateral_accel_m_s2, rel.sin_sigma, rel.cos_sigma, cmd.saturated, rel.range_m)
        if record:
            values = (np.full(n, t), xp, yp, gp, xt, yt, gt, rel.range_m, rho, cmd.lateral_accel_m_s2,
                      cmd.saturated)
            for key, value in zip(RECORDED, values, strict=True):
                rows[key].append(np.array(value))
        if k == n_control:
            break
        u = cmd.lateral_accel_m_s2
        if not any_lag:
            w_pursuer = u / vp  # the command, hence the rate, is held over the control period
        for _ in range(per_control):
            ts = step_index * h
            if all_lagged:
                a0 = applied
                gap = a0 - u
                a_mid = u + gap * decay_half
                a_end = u + gap * decay_full
                applied = a_end
            elif any_lag:
                a0 = np.where(lagged, applied, u)
                a_mid = np.where(lagged, u + (a0 - u) * decay_half, u)
                a_end = np.where(lagged, u + (a0 - u) * decay_full, u)
                applied = a_end
            # Pursuer: heading rates w1 (t), w2 (t + h/2, twice), w4 (t + h).
            if any_lag:
                w1 = a0 / vp
                w2 = a_mid / vp
                w4 = a_end / vp
            else:
                w1 = w2 = w4 = w_pursuer
            if any_moving:
                # Target: turn rates T1 (t), T2 (t + h/2, twice), T3 (t + h).
                # T3 of one step is T1 of the next when the two instants are the same float.
                # turn_rate(ts), turn_rate(ts + 0.5 * h), turn_rate(ts + h)
                t_start, t2, t3 = stage_table.at(step_index)
                t1 = t3_prev if t3_time == ts else t_start
                t3_time = ts + h
                t3_prev = t3
                # Stage rates of both vehicles, w1 and w2 end to end for the step's one polynomial pass.
                w1_w2 = np.concatenate((w1, t1, w2, t2))
                state = rk4_step(state, h, w1_w2[:two_n], w1_w2[two_n:], np.concatenate((w4, t3)), rot,
                                 carried, same_mid=False, w1_w2=w1_w2)
            else:
                # With neither lag nor a moving target the rate is constant over the step: stage 3 is
                # stage 2.
                state = rk4_step(state, h, w1, w2, w4, rot, carried, same_mid=not any_lag)
            step_index += 1
            if step_index % RESYNC_STEPS == 0:
                state.cg, state.sg = np.cos(state.g), np.sin(state.g)
        if progress is not None and k % report_every == 0:
            progress(k / n_control)
    if progress is not None:
        progress(1.0)
    series = {k: np.stack(v) for k, v in rows.items()} if record else None
    return BatchResult(acc.finish(), series)


def _measured(sensor: BatchSensor, k: int, rel: BatchRelativeState, xp, yp, cgp, sgp, vp, xt, yt, cgt, sgt,
              vt) -> BatchRelativeState:
    """The relative state the law sees: reports of :class:`BatchSensor`, true state where ideal."""
    true = np.stack([xp, yp, vp * cgp, vp * sgp, xt, yt, vt * cgt, vt * sgt])
    m = sensor.observe(k, true)
    v_p = np.sqrt(m[2] * m[2] + m[3] * m[3])
    v_t = np.sqrt(m[6] * m[6] + m[7] * m[7])
    # A still target reports zero velocity: its heading is then irrelevant, take +x.
    moving = v_t > 0.0
    v_t_safe = np.where(moving, v_t, 1.0)
    meas = BatchRelativeState.from_cartesian(
        m[0], m[1], m[2] / v_p, m[3] / v_p, v_p, m[4], m[5],
        np.where(moving, m[6] / v_t_safe, 1.0), np.where(moving, m[7] / v_t_safe, 0.0), v_t,
    )
    if sensor.all_active:
        return meas
    active = sensor.active
    return BatchRelativeState(*(np.where(active, getattr(meas, f), getattr(rel, f))
                                for f in BatchRelativeState.__slots__))

"""Realistic sensing and actuation for the planar simulator.

The guidance law of the paper assumes it sees the exact relative state
[engdyn] and that its lateral acceleration is applied at once. A real link
does neither. :class:`SensingConfig` describes, per scenario,

* **noise**: white Gaussian noise on each reported position (``x``, ``y``, m)
  and velocity component (m/s) of both vehicles; the law derives speeds and
  headings from the noisy velocities;
* **telemetry rate with sample-and-hold**: a report is produced at
  ``telemetry_rate_hz`` (0: at every control step); between reports the law
  sees the last one it received;
* **transport delay**: a report produced at ``t`` reaches the law at
  ``t + delay_s``, used at the first control step at or after that instant;
* **dropped messages**: each report after the first is lost with probability
  ``drop_probability``;
* **vehicle response lag**: the applied lateral acceleration follows the
  command through a first-order lag ``tau a' = a_cmd - a`` (``response_lag_s
  = tau``; 0 applies it at once).

The defaults are ideal, and an ideal configuration leaves the simulator on its
exact path (the law sees the true state). Reports are produced at control
instants: message ``j`` is emitted at control step ``k`` when the telemetry
clock ``floor(k T f)`` (period ``T``, rate ``f``) advances, and the first
message (``k = 0``) is always delivered at once, so the law starts from a
fresh fix. Randomness comes only from two numpy Generators built from
``seed``: one draws a uniform number per message (drops), the other eight
standard normals per message (noise), drawn whether or not the message is
dropped, so message ``j`` always has the same noise for the same seed and the
scalar and batch simulators draw identical streams.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from companion.guidance.kinematics import PlanarState

__all__ = ["SensingConfig", "Sensor", "FirstOrderLag", "random_streams", "delay_steps", "MESSAGE_FIELDS"]

#: The eight numbers of one report, in the order their noise is drawn.
MESSAGE_FIELDS = ("pursuer_x", "pursuer_y", "pursuer_vx", "pursuer_vy",
                  "target_x", "target_y", "target_vx", "target_vy")

# A tick exactly on a control instant must count at that instant despite rounding.
_TICK_EPS = 1e-9


@dataclass(frozen=True)
class SensingConfig:
    """Sensing and actuation imperfections of one scenario; the defaults are ideal.

    Attributes
    ----------
    position_noise_m : float
        Standard deviation of the noise on each reported position component.
    velocity_noise_m_s : float
        Standard deviation of the noise on each reported velocity component.
    telemetry_rate_hz : float
        Report rate; 0 (or any rate at or above the control rate) gives one
        report per control step.
    delay_s : float
        Transport delay of every report.
    drop_probability : float
        Probability in [0, 1) that a report after the first is lost.
    response_lag_s : float
        Time constant of the first-order lag of the applied lateral acceleration.
    seed : int
        Seed of the two random streams (drops and noise).
    """

    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    telemetry_rate_hz: float = 0.0
    delay_s: float = 0.0
    drop_probability: float = 0.0
    response_lag_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "seed":
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise ValueError(f"sensing seed must be a non-negative integer, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"sensing {f.name} must be a finite number, got {value!r}")
            if value < 0.0:
                raise ValueError(f"sensing {f.name} must be >= 0, got {value!r}")
        if not self.drop_probability < 1.0:
            raise ValueError(f"sensing drop_probability must be < 1, got {self.drop_probability!r}")

    @property
    def ideal_measurement(self) -> bool:
        """True when the law sees the exact state at every control step."""
        return (self.position_noise_m == 0.0 and self.velocity_noise_m_s == 0.0
                and self.telemetry_rate_hz == 0.0 and self.delay_s == 0.0
                and self.drop_probability == 0.0)

    @property
    def ideal(self) -> bool:
        """True when neither sensing nor actuation departs from the paper's assumptions."""
        return self.ideal_measurement and self.response_lag_s == 0.0


def random_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The drop stream and the noise stream of one engagement, independent by construction."""
    drops, noise = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(drops), np.random.default_rng(noise)


def delay_steps(delay_s: float, control_period_s: float) -> int:
    """Control steps between a report's emission and its first use (delay rounded up)."""
    return int(math.ceil(delay_s / control_period_s - _TICK_EPS))


def telemetry_ticks_per_step(config: SensingConfig, control_period_s: float) -> float:
    """``T f``: telemetry ticks per control step; values >= 1 mean a report every step."""
    if config.telemetry_rate_hz == 0.0:
        return 1.0
    return control_period_s * config.telemetry_rate_hz


def emits(k: int, ticks_per_step: float) -> bool:
    """Whether a report is produced at control step ``k``."""
    if k == 0 or ticks_per_step >= 1.0:
        return True
    return math.floor(k * ticks_per_step + _TICK_EPS) > math.floor((k - 1) * ticks_per_step + _TICK_EPS)


class Sensor:
    """What the law sees of the two vehicles, control step by control step.

    Call :meth:`observe` once per control step ``k = 0, 1, 2, ...`` with the
    true states; it returns the measured states the law acts on.
    """

    def __init__(self, config: SensingConfig, control_period_s: float) -> None:
        if not control_period_s > 0.0:
            raise ValueError(f"control period must be > 0, got {control_period_s!r}")
        self.config = config
        self.control_period_s = control_period_s
        self._ticks = telemetry_ticks_per_step(config, control_period_s)
        self._delay = delay_steps(config.delay_s, control_period_s)
        self.reset()

    def reset(self) -> None:
        self._drop_rng, self._noise_rng = random_streams(self.config.seed)
        self._message_index = 0
        self._held: tuple[float, ...] = ()
        # Newest delivered report as of each of the last delay + 1 emission steps.
        self._history: deque[tuple[float, ...]] = deque(maxlen=self._delay + 1)

    def observe(self, k: int, pursuer: PlanarState, target: PlanarState) -> tuple[PlanarState, PlanarState]:
        """Measured pursuer and target states at control step ``k``."""
        c = self.config
        if emits(k, self._ticks):
            u = float(self._drop_rng.random())
            n = self._noise_rng.standard_normal(8)
            first = self._message_index == 0
            self._message_index += 1
            if first or not u < c.drop_probability:
                sp, sv = c.position_noise_m, c.velocity_noise_m_s
                self._held = (
                    pursuer.x_m + sp * n[0], pursuer.y_m + sp * n[1],
                    pursuer.speed_m_s * math.cos(pursuer.heading_rad) + sv * n[2],
                    pursuer.speed_m_s * math.sin(pursuer.heading_rad) + sv * n[3],
                    target.x_m + sp * n[4], target.y_m + sp * n[5],
                    target.speed_m_s * math.cos(target.heading_rad) + sv * n[6],
                    target.speed_m_s * math.sin(target.heading_rad) + sv * n[7],
                )
        self._history.append(self._held)
        # history[0] is the report held delay steps ago; before that many steps have
        # passed it is the first report, which is delivered at once.
        m = self._history[0]
        return _planar(m[0], m[1], m[2], m[3]), _planar(m[4], m[5], m[6], m[7])


def _planar(x: float, y: float, vx: float, vy: float) -> PlanarState:
    return PlanarState(float(x), float(y), math.hypot(vx, vy), math.atan2(vy, vx))


class FirstOrderLag:
    """Exact first-order lag ``tau a' = u - a`` of the applied lateral acceleration.

    Over one integration step ``h`` with the command ``u`` held, ``a(c h) = u +
    (a0 - u) exp(-c h / tau)``; :meth:`stages` gives it at the three instants
    RK4 evaluates (``c = 0, 1/2, 1``), so the integrator sees the lagged input
    exactly rather than a per-step approximation.
    """

    def __init__(self, tau_s: float, h_s: float) -> None:
        if not tau_s > 0.0:
            raise ValueError(f"lag time constant must be > 0, got {tau_s!r}")
        self.decay_half = math.exp(-0.5 * h_s / tau_s)
        self.decay_full = math.exp(-h_s / tau_s)
        self.applied = 0.0

    def stages(self, command: float) -> tuple[float, float, float]:
        a0 = self.applied
        stages = (a0, command + (a0 - command) * self.decay_half, command + (a0 - command) * self.decay_full)
        self.applied = stages[2]
        return stages


class BatchSensor:
    """:class:`Sensor` for N engagements at once, one :class:`SensingConfig` each.

    Draws the same random streams as :class:`Sensor` (message ``j`` of an
    engagement gets the ``j``-th uniform and the ``j``-th row of eight normals
    of its streams), in blocks of ``block`` messages per engagement, so the two
    see identical reports. Engagements whose measurement is ideal are passed
    through untouched (see :meth:`observe`). Reports are held as (8, N)
    arrays, one contiguous row per field of :data:`MESSAGE_FIELDS`. The
    pre-drawn blocks take ``72 block`` bytes per engagement: small blocks keep
    memory low, large ones save the per-engagement refill calls.

    Engagements given in order of their delay in control steps (as :func:`sim.batch.simulate_batch`
    orders them) read their delayed reports as one slice of the history per delay; in any other
    order, by a gather.
    """

    def __init__(self, configs: list[SensingConfig], control_period_s: float, block: int = 128) -> None:
        if not control_period_s > 0.0:
            raise ValueError(f"control period must be > 0, got {control_period_s!r}")
        self.n = len(configs)
        self.active = np.array([not c.ideal_measurement for c in configs], dtype=bool)
        self.all_active = bool(np.all(self.active))
        self._ticks = np.array([telemetry_ticks_per_step(c, control_period_s) for c in configs])
        self._every = self._ticks >= 1.0
        self._delay = np.array([delay_steps(c.delay_s, control_period_s) for c in configs], dtype=np.int64)
        self._slots = int(self._delay.max(initial=0)) + 1
        self._scale = np.array([[c.position_noise_m, c.position_noise_m, c.velocity_noise_m_s,
                                 c.velocity_noise_m_s] * 2 for c in configs]).T.copy()
        self._drop = np.array([c.drop_probability for c in configs])
        self._configs = list(configs)
        self._block = block
        # Flat indices of field f of engagement e in one history slot: f N + e.
        self._field_offsets = (np.arange(8)[:, None] * self.n + np.arange(self.n)[None, :])
        self._eight = np.arange(8)[:, None]
        # Runs [a, b) of equal delay d, when the delays are in order.
        self._runs: list[tuple[int, int, int]] | None = None
        if self.n and bool(np.all(np.diff(self._delay) >= 0)):
            edges = np.flatnonzero(np.diff(self._delay)) + 1
            starts = np.r_[0, edges]
            stops = np.r_[edges, self.n]
            self._runs = [(int(self._delay[a]), int(a), int(b)) for a, b in zip(starts, stops, strict=True)]
        self.reset()

    def reset(self) -> None:
        n, b = self.n, self._block
        self._streams = [random_streams(c.seed) if active else None
                         for c, active in zip(self._configs, self.active, strict=True)]
        self._index = np.zeros(n, dtype=np.int64)
        self._uniform = np.zeros((n, b))
        self._normal = np.zeros((n, b, 8))
        self._normal_flat = self._normal.reshape(-1)
        self._held = np.zeros((8, n))
        self._history = np.zeros((self._slots, 8, n))
        self._count = np.zeros(n)

    def observe(self, k: int, true: np.ndarray) -> np.ndarray:
        """Measured reports (8, N) at control step ``k`` from the true values ``true`` (8, N).

        Rows follow :data:`MESSAGE_FIELDS`. Columns of ideal engagements are
        the true values.
        """
        # The telemetry clock floor(k T f) of this step, kept for the next: the same numbers
        # :func:`emits` forms at k and k - 1.
        count = np.floor(k * self._ticks + _TICK_EPS)
        if k == 0:
            emit = self.active.copy()
        else:
            emit = self.active & (self._every | (count > self._count))
        self._count = count
        rows = np.flatnonzero(emit)
        if rows.size:
            index = self._index[rows]
            slot = index % self._block
            for e in rows[slot == 0]:
                drop_rng, noise_rng = self._streams[e]
                drop_rng.random(out=self._uniform[e])
                noise_rng.standard_normal(out=self._normal[e])
            u = self._uniform[rows, slot]
            delivered = (index == 0) | ~(u < self._drop[rows])
            self._index[rows] = index + 1
            rows, slot = rows[delivered], slot[delivered]
            noise = np.take(self._normal_flat, (rows * self._block + slot) * 8 + self._eight)
            self._held[:, rows] = true[:, rows] + self._scale[:, rows] * noise
        self._history[k % self._slots] = self._held
        if self._runs is not None:
            measured = np.empty((8, self.n))
            for d, a, b in self._runs:
                # The report held d steps ago; before that the first one (delivered at once).
                measured[:, a:b] = self._history[(k - d) % self._slots if k >= d else 0, :, a:b]
        else:
            past = np.where(k >= self._delay, (k - self._delay) % self._slots, 0)
            measured = np.take(self._history, past[None, :] * (8 * self.n) + self._field_offsets)
        if self.all_active:
            return measured
        return np.where(self.active[None, :], measured, true)

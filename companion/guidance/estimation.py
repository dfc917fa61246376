"""Target state estimation: a constant-velocity Kalman filter with an outlier gate and re-acquisition.

The companion sees the target through messages that arrive at 1 to 20 Hz, late, noisy and sometimes
not at all; the law ([engdyn] with [rdot], [thetadot]) needs the target's position and velocity at the
instant of each vehicle position update. :class:`TargetFilter` turns the measurements into that state.

Model
-----
State per axis (x = East, y = North, guidance frame): position ``p`` (m) and velocity ``v`` (m/s),
driven by continuous white-noise acceleration of power spectral density ``q`` (m^2/s^3), the "nearly
constant velocity" model. Over ``dt`` the covariance grows by ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.
Measurements: position, with standard deviation ``position_noise_m`` per axis, and velocity, with
``velocity_noise_m_s``, when the source reports one (GLOBAL_POSITION_INT always, FOLLOW_TARGET with its
VEL bit, ADSB_VEHICLE with valid heading and velocity).

Why constant velocity, not constant acceleration or a turn model. The targets are ground vehicles and
aircraft whose lateral acceleration stays within about 1-2 m/s^2 and changes over seconds. Every
source the companion reads reports a velocity in the common case, and a measured velocity follows a
turn with no model of it: what is left for the model is the motion between the last fix and the
vehicle's instant, at most ``1 / rate + latency`` (1.3 s at 1 Hz with 0.3 s of latency), over which an
unmodelled 2 m/s^2 moves the target ``a h^2 / 2`` = 1.7 m, and 0.4 m/s^2 (the scenarios' targets) 0.3 m.
The process noise ``q`` covers that. A constant-acceleration model would have to estimate the
acceleration from metre-noise positions at 1-2 Hz, which makes it noisier than the error it removes; a
nearly-constant-turn model (or an IMM of both) is nonlinear, undefined for a stopped target, and gains
little over a measured velocity. The model is also exactly separable: with isotropic noise the two axes
are independent 2-state filters, written here in plain floats, so that a replay reproduces a live run
bit for bit on any machine (no BLAS, whose summation order is not fixed) at a few microseconds a step.

Gate
----
Each measurement's normalised innovation squared (NIS, ``y' S^-1 y``, summed over the axes; chi-square
with 2 degrees of freedom for a position, 4 with a velocity) is compared with the chi-square quantile of
``gate_probability`` (default 0.9999: one good fix in 10,000 is wrongly refused). A fix outside the gate
is rejected and counted; the track goes on predicting, and its covariance grows with the time since the
last accepted fix, so the gate widens by itself while nothing fits.

Re-acquisition
--------------
Two rules, so that a target that really moved is found again while random outliers never capture the
track:

* **consistent rejects**: the rejected fixes seed a candidate track (the same filter); a later rejected
  fix inside the candidate's gate extends it, one outside restarts it. When ``reacquire_after``
  consecutive rejected fixes agree with each other, the candidate becomes the track. Wild outliers
  (kilometres apart, or isolated) do not agree with each other and are rejected forever;
* **lost track**: when the predicted position 1-sigma at a new fix exceeds ``max_position_sigma_m`` (a
  long gap), the track is started again from that fix.

Time
----
Times are explicit arguments (seconds of the vehicle's clock, see ``companion.loop``); the filter has no
clock. A measurement older than the last update is dropped as late (its information is already
superseded); one older by more than ``CLOCK_BACK_S`` means the clock went back (an autopilot reboot)
and restarts the track. :meth:`TargetFilter.predict` does not change the filter: it extrapolates the
last update to any time.

Reported with each estimate: ``age_s``, the time since the last accepted measurement (the age of the
newest information in it), and ``sigma_position_m`` / ``sigma_velocity_m_s``, the 1-sigma of the
predicted position and velocity along the worse axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.guidance.kinematics import PlanarState

__all__ = [
    "ESTIMATOR_KINDS", "EstimatorParams", "TargetEstimate", "UpdateResult", "TargetFilter",
    "chi2_quantile", "CLOCK_BACK_S",
]

ESTIMATOR_KINDS = ("cv", "none")
CLOCK_BACK_S = 1.0  # a measurement this much older than the last update: the clock went back


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """``[target.estimator]``: the target filter's model, gate and re-acquisition.

    Attributes
    ----------
    kind : {"cv", "none"}
        ``"cv"``: the constant-velocity Kalman filter of this module. ``"none"``: no filter; the last
        fix is extrapolated at its velocity (an alpha-beta estimate where the source gives none).
    accel_psd_m2_s3 : float
        ``q``, power spectral density of the white-noise acceleration: over ``T`` seconds the velocity
        random-walks by ``sqrt(q T)`` (1-sigma). The default 1.0 keeps a target weaving at 2 m/s^2 inside
        the gate at 1 to 20 Hz, with or without a measured velocity (``tests/test_estimation.py``).
    position_noise_m, velocity_noise_m_s : float
        Measurement 1-sigma per axis.
    initial_velocity_sigma_m_s : float
        Velocity 1-sigma of a new track started from a fix without velocity (a bound on the speed).
    gate_probability : float
        Probability mass inside the chi-square gate, in [0.5, 1).
    reacquire_after : int
        Consecutive mutually consistent rejected fixes that replace the track (>= 2).
    max_position_sigma_m : float
        A track whose predicted position 1-sigma exceeds this at a new fix is started again from it.
    """

    kind: str = "cv"
    accel_psd_m2_s3: float = 1.0
    position_noise_m: float = 1.0
    velocity_noise_m_s: float = 0.3
    initial_velocity_sigma_m_s: float = 10.0
    gate_probability: float = 0.9999
    reacquire_after: int = 3
    max_position_sigma_m: float = 100.0

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATOR_KINDS:
            raise ValueError(f"kind must be one of {', '.join(ESTIMATOR_KINDS)}, got {self.kind!r}")
        for name in ("accel_psd_m2_s3", "position_noise_m", "velocity_noise_m_s",
                     "initial_velocity_sigma_m_s", "max_position_sigma_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not 0.5 <= self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in [0.5, 1), got {self.gate_probability!r}")
        if isinstance(self.reacquire_after, bool) or not isinstance(self.reacquire_after, int) \
                or self.reacquire_after < 2:
            raise ValueError(f"reacquire_after must be an integer >= 2, got {self.reacquire_after!r}")
        if not self.max_position_sigma_m > 3.0 * self.position_noise_m:
            raise ValueError(f"max_position_sigma_m ({self.max_position_sigma_m}) must exceed 3 x "
                             f"position_noise_m ({self.position_noise_m}): a new track starts there")


def chi2_quantile(probability: float, dof: int) -> float:
    """The chi-square quantile of ``probability`` for an even number of degrees of freedom.

    For ``dof = 2k`` the survival function is ``exp(-x/2) sum_{i<k} (x/2)^i / i!``; it is inverted by
    bisection (monotone), to well below 1e-9 relative.
    """
    if dof <= 0 or dof % 2:
        raise ValueError(f"dof must be a positive even number, got {dof}")
    tail = 1.0 - probability

    def survival(x: float) -> float:
        h, term, total = 0.5 * x, 1.0, 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return math.exp(-h) * total

    lo, hi = 0.0, 1.0
    while survival(hi) > tail:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if survival(mid) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


class TargetEstimate(NamedTuple):
    """The target at ``t_s``: position (m), velocity (m/s), guidance frame; age (s) and 1-sigmas."""

    t_s: float
    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    age_s: float
    sigma_position_m: float
    sigma_velocity_m_s: float
    rejected: int

    def planar_state(self) -> PlanarState:
        speed = math.hypot(self.vx_m_s, self.vy_m_s)
        heading = math.atan2(self.vy_m_s, self.vx_m_s) if speed > 1e-6 else 0.0
        return PlanarState(self.x_m, self.y_m, speed, heading)


class UpdateResult(NamedTuple):
    """What one measurement did.

    ``outcome``: ``"started"`` (first fix, or a lost track started again), ``"accepted"``,
    ``"rejected"`` (outside the gate), ``"reacquired"`` (the consistent rejects became the track),
    ``"late"`` (older than the last update), ``"invalid"`` (non-finite). ``nis`` and ``gate`` are the
    normalised innovation squared and its threshold, ``distance_m`` the distance of the measured from
    the predicted position (nan where not computed).
    """

    outcome: str
    nis: float
    gate: float
    distance_m: float


# One axis: (p, v, Ppp, Ppv, Pvv).
_Axis = tuple[float, float, float, float, float]


def _predict_axis(s: _Axis, dt: float, q: float) -> _Axis:
    p, v, a, b, c = s
    if dt <= 0.0:
        # Backwards (a fix stamped a little after the vehicle's instant): move the mean, keep the spread.
        return (p + v * dt, v, a, b, c)
    dt2 = dt * dt
    return (p + v * dt, v,
            a + 2.0 * b * dt + c * dt2 + q * dt2 * dt / 3.0,
            b + c * dt + 0.5 * q * dt2,
            c + q * dt)


def _update_position(s: _Axis, z: float, r: float) -> tuple[_Axis, float]:
    p, v, a, b, c = s
    y = z - p
    S = a + r
    k0, k1 = a / S, b / S
    return (p + k0 * y, v + k1 * y, a - k0 * a, b - k0 * b, c - k1 * b), y * y / S


def _update_velocity(s: _Axis, z: float, r: float) -> tuple[_Axis, float]:
    p, v, a, b, c = s
    y = z - v
    S = c + r
    k0, k1 = b / S, c / S
    return (p + k0 * y, v + k1 * y, a - k0 * b, b - k1 * b, c - k1 * c), y * y / S


def _update_axis(s: _Axis, z_p: float, z_v: float | None, r_p: float, r_v: float) -> tuple[_Axis, float]:
    # Sequential scalar updates equal the joint update (diagonal R), and their NIS add up to the joint one.
    s, nis = _update_position(s, z_p, r_p)
    if z_v is not None:
        s, nis_v = _update_velocity(s, z_v, r_v)
        nis += nis_v
    return s, nis


class _Track:
    """Both axes of one track at the time of its last update."""

    __slots__ = ("t_s", "x", "y", "updates", "velocity_measured")

    def __init__(self, t_s: float, x: _Axis, y: _Axis, velocity_measured: bool) -> None:
        self.t_s, self.x, self.y = t_s, x, y
        self.updates = 1
        self.velocity_measured = velocity_measured


class TargetFilter:
    """The target's state from its measurements (see the module docstring).

    ``update(t_s, x_m, y_m, velocity_m_s)`` consumes one measurement (velocity ``(vx, vy)`` or None)
    and returns an :class:`UpdateResult`; ``predict(t_s)`` returns the :class:`TargetEstimate` at any
    time (None before the first measurement). Counters: :attr:`accepted`, :attr:`rejected` (gate),
    :attr:`late`, :attr:`invalid`, :attr:`reacquisitions`, :attr:`restarts` (a lost track or a clock
    that went back), :attr:`consecutive_rejects`.
    """

    def __init__(self, params: EstimatorParams = EstimatorParams()) -> None:
        self.params = params
        self._r_p = params.position_noise_m ** 2
        self._r_v = params.velocity_noise_m_s ** 2
        self._gate = {dof: chi2_quantile(params.gate_probability, dof) for dof in (2, 4)}
        self._max_var = params.max_position_sigma_m ** 2
        self.reset()

    def reset(self) -> None:
        self._track: _Track | None = None
        self._candidate: _Track | None = None
        self._candidate_jump_m = math.nan
        self.accepted = self.rejected = self.late = self.invalid = 0
        self.reacquisitions = self.restarts = 0
        self.consecutive_rejects = 0

    @property
    def initialised(self) -> bool:
        return self._track is not None

    @property
    def ready(self) -> bool:
        """A velocity estimate exists: the track's first fix had a velocity, or it has two fixes."""
        tr = self._track
        return tr is not None and (tr.velocity_measured or tr.updates >= 2)

    @property
    def last_update_s(self) -> float | None:
        """Time of the last accepted measurement (None before any)."""
        return self._track.t_s if self._track is not None else None

    def _new_track(self, t_s: float, x_m: float, y_m: float, velocity: tuple[float, float] | None) -> _Track:
        if velocity is None:
            vx = vy = 0.0
            c = self.params.initial_velocity_sigma_m_s ** 2
        else:
            vx, vy = velocity
            c = self._r_v
        return _Track(t_s, (x_m, vx, self._r_p, 0.0, c), (y_m, vy, self._r_p, 0.0, c), velocity is not None)

    def _trial(self, track: _Track, t_s: float, x_m: float, y_m: float,
               velocity: tuple[float, float] | None) -> tuple[_Axis, _Axis, float, float]:
        """The track updated with the measurement (not stored), its NIS and the position distance."""
        q, dt = self.params.accel_psd_m2_s3, t_s - track.t_s
        return self._correct(_predict_axis(track.x, dt, q), _predict_axis(track.y, dt, q), x_m, y_m, velocity)

    def _correct(self, px: _Axis, py: _Axis, x_m: float, y_m: float,
                 velocity: tuple[float, float] | None) -> tuple[_Axis, _Axis, float, float]:
        vx, vy = velocity if velocity is not None else (None, None)
        distance = math.hypot(x_m - px[0], y_m - py[0])
        nx, nis_x = _update_axis(px, x_m, vx, self._r_p, self._r_v)
        ny, nis_y = _update_axis(py, y_m, vy, self._r_p, self._r_v)
        return nx, ny, nis_x + nis_y, distance

    def update(self, t_s: float, x_m: float, y_m: float,
               velocity_m_s: tuple[float, float] | None = None) -> UpdateResult:
        """Consume the measurement of time ``t_s`` (position, m; velocity, m/s, or None)."""
        nan = math.nan
        isfinite = math.isfinite
        try:
            finite = isfinite(t_s) and isfinite(x_m) and isfinite(y_m) and (
                velocity_m_s is None or (isfinite(velocity_m_s[0]) and isfinite(velocity_m_s[1])))
        except (TypeError, IndexError):
            finite = False
        if not finite:
            self.invalid += 1
            return UpdateResult("invalid", nan, nan, nan)
        track = self._track
        if track is not None and t_s < track.t_s:
            if t_s >= track.t_s - CLOCK_BACK_S:
                self.late += 1
                return UpdateResult("late", nan, nan, nan)
            track = None  # the clock went back: a new time base
            self.restarts += 1
        if track is not None:
            q, dt = self.params.accel_psd_m2_s3, t_s - track.t_s
            px, py = _predict_axis(track.x, dt, q), _predict_axis(track.y, dt, q)
            if max(px[2], py[2]) > self._max_var:
                track = None  # lost: nothing left to gate against
                self.restarts += 1
        if track is None:
            self._track = self._new_track(t_s, x_m, y_m, velocity_m_s)
            self._candidate = None
            self.consecutive_rejects = 0
            self.accepted += 1
            return UpdateResult("started", nan, nan, nan)
        gate = self._gate[4 if velocity_m_s is not None else 2]
        nx, ny, nis, distance = self._correct(px, py, x_m, y_m, velocity_m_s)
        if nis <= gate:
            track.t_s, track.x, track.y = t_s, nx, ny
            track.updates += 1
            track.velocity_measured = track.velocity_measured or velocity_m_s is not None
            self._candidate = None
            self.consecutive_rejects = 0
            self.accepted += 1
            return UpdateResult("accepted", nis, gate, distance)
        self.rejected += 1
        self.consecutive_rejects += 1
        return self._consider_candidate(t_s, x_m, y_m, velocity_m_s, nis, gate, distance)

    def _consider_candidate(self, t_s: float, x_m: float, y_m: float, velocity: tuple[float, float] | None,
                            nis: float, gate: float, distance: float) -> UpdateResult:
        cand = self._candidate
        if cand is not None and t_s >= cand.t_s:
            cx, cy, c_nis, _ = self._trial(cand, t_s, x_m, y_m, velocity)
            if c_nis <= gate:
                cand.t_s, cand.x, cand.y = t_s, cx, cy
                cand.updates += 1
                cand.velocity_measured = cand.velocity_measured or velocity is not None
                if cand.updates >= self.params.reacquire_after:
                    self._track, self._candidate = cand, None
                    self.reacquisitions += 1
                    self.consecutive_rejects = 0
                    return UpdateResult("reacquired", nis, gate, self._candidate_jump_m)
                return UpdateResult("rejected", nis, gate, distance)
        self._candidate = self._new_track(t_s, x_m, y_m, velocity)
        self._candidate_jump_m = distance
        return UpdateResult("rejected", nis, gate, distance)

    def predict(self, t_s: float) -> TargetEstimate | None:
        """The estimate at ``t_s`` (any time; the filter is not changed); None before any measurement."""
        track = self._track
        if track is None or not math.isfinite(t_s):
            return None
        dt = t_s - track.t_s
        q = self.params.accel_psd_m2_s3
        x, y = _predict_axis(track.x, dt, q), _predict_axis(track.y, dt, q)
        return TargetEstimate(t_s, x[0], y[0], x[1], y[1], dt, math.sqrt(max(x[2], y[2])),
                              math.sqrt(max(x[4], y[4])), self.rejected)

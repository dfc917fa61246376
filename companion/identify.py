"""Identify a vehicle's effective lateral response from a telemetry log.

The model fitted is the one the gain design needs: the lateral acceleration the vehicle achieves,
``a(t)``, against the lateral acceleration commanded, ``u(t)``, as a gain, a transport delay and a
first-order lag::

    a(t) = K x(t - d),    lag_s x'(t) + x(t) = u(t)          (order 1)
    a(t) = K x2(t - d),   lag2_s x2' + x2 = x,  lag_s x' + x = u   (order 2: two lags in cascade)

fitted by least squares: ``K`` in closed form for every (``d``, ``lag_s``) of a grid (``d`` in steps of
the resampling interval, ``lag_s`` log-spaced), then refined continuously from the best grid point.
Both signals are in the guidance convention (positive turns left, counter-clockwise).

Where they come from (:func:`lateral_series`):

* achieved: ground speed x measured course rate, ``-(v_n a_e - v_e a_n) / |v|`` from the vehicle's
  GLOBAL_POSITION_INT velocities (NED; the course rate is positive clockwise, hence the sign), or from
  HIL_STATE_QUATERNION (PX4 SIH ground truth) when the log has it and ``truth`` is asked for;
* commanded, the first of these the log holds:

  1. the velocity setpoints the companion sent (SET_POSITION_TARGET_LOCAL_NED): the acceleration
     feed-forward normal to the setpoint velocity when it is used (type mask bits 6-8 clear), else the
     setpoint's own lateral acceleration ``|v_sp| x`` (course rate of ``v_sp``);
  2. MAV_CMD_GUIDED_CHANGE_HEADING: what ArduPlane's GUIDED heading loop makes of it, the
     coordinated-turn acceleration of the bank demand ``GUIDED_P x`` (course error), limited to
     ``atan(p3 / g)``; the course error is against the vehicle's course at each instant, as the loop
     computes it, with GUIDED_P read from the log's PARAM_VALUE when it is there;
  3. the autopilot's setpoint echoes (POSITION_TARGET_LOCAL_NED), as 1., for a ground-station log;
  4. the companion's NAMED_VALUE_FLOAT ``a_P`` (2 Hz: coarse for a delay).

Messages the companion sent are dated by the record time mapped onto the vehicle's clock through the
vehicle's own position messages (so a fast-forwarded SITL is handled); echoes and named values carry
``time_boot_ms``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from companion.mavlink import profiles, units
from companion.tlog import TlogIndex

__all__ = ["ResponseFit", "LateralSeries", "VehicleTrack", "Command", "fit_response", "lateral_series",
           "vehicle_track", "companion_commands", "IdentifyError", "simulate_response"]

GRAVITY_M_S2 = 9.80665
_ACCEL_IGNORE = 64 | 128 | 256          # SET_POSITION_TARGET type mask: afx, afy, afz ignored
_VEL_IGNORE = 8 | 16 | 32
_COMPANION_TYPES = ("SET_POSITION_TARGET_LOCAL_NED", "COMMAND_INT", "COMMAND_LONG")


class IdentifyError(ValueError):
    """The log does not hold what an identification needs (said in one line)."""


@dataclass(frozen=True)
class ResponseFit:
    """A fitted lateral response (see the module docstring)."""

    gain: float
    lag_s: float
    delay_s: float
    lag2_s: float
    order: int
    fit_rms_m_s2: float
    response_rms_m_s2: float
    samples: int
    speed_m_s: float
    span_s: float
    command_source: str
    response_source: str

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LateralSeries:
    """Commanded and achieved lateral acceleration on a uniform grid of vehicle time."""

    t_s: np.ndarray
    command_m_s2: np.ndarray
    response_m_s2: np.ndarray
    speed_m_s: np.ndarray
    command_source: str
    response_source: str


def _lag(u: np.ndarray, lag_s: float, dt_s: float) -> np.ndarray:
    """First-order lag, exact for a piecewise-constant input, started at rest on ``u[0]``."""
    if lag_s <= 0.0:
        return u
    # Imported where used: scipy.signal takes half a second to import, and most importers of this
    # module only read logs with it (sim.fidelity, the tests).
    from scipy.signal import lfilter

    a = 1.0 - math.exp(-dt_s / lag_s)
    return lfilter([a], [1.0, a - 1.0], u, zi=[(1.0 - a) * u[0]])[0]


def _delayed(u: np.ndarray, delay_s: float, dt_s: float) -> np.ndarray:
    """``u(t - d)`` by linear interpolation, held at ``u[0]`` before the start."""
    k = delay_s / dt_s
    i = np.arange(len(u)) - k
    return np.interp(i, np.arange(len(u)), u)


def simulate_response(u: np.ndarray, dt_s: float, gain: float, lag_s: float, delay_s: float,
                      lag2_s: float = 0.0) -> np.ndarray:
    """The model's response to ``u`` sampled every ``dt_s`` (see the module docstring)."""
    return gain * _lag(_lag(_delayed(np.asarray(u, float), delay_s, dt_s), lag_s, dt_s), lag2_s, dt_s)


def _gain_rms(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    xx = float(np.dot(w * x, x))
    k = float(np.dot(w * x, y)) / xx if xx > 0 else 0.0
    r = y - k * x
    return k, math.sqrt(float(np.dot(w * r, r)) / float(w.sum()))


def fit_response(t_s: np.ndarray, command: np.ndarray, response: np.ndarray, *, order: int = 1,
                 max_delay_s: float = 1.5, max_lag_s: float = 3.0, skip_s: float = 20.0,
                 speed_m_s: float = float("nan"), command_source: str = "",
                 response_source: str = "") -> ResponseFit:
    """Least-squares gain, lag and delay of ``response`` against ``command`` (uniform ``t_s``).

    The first ``skip_s`` (and at least ``max_delay_s``) are simulated but not scored: the filters start
    up there, and an engagement's entry (the command at its limit, reversing faster than the vehicle
    can follow) is no small-signal response.
    """
    t = np.asarray(t_s, float)
    u, y = np.asarray(command, float), np.asarray(response, float)
    if order not in (1, 2):
        raise IdentifyError(f"order must be 1 or 2, got {order}")
    if len(t) < 50:
        raise IdentifyError(f"{len(t)} samples: too few to identify a response (at least 50)")
    dt = float(t[1] - t[0])
    w = (t >= t[0] + max(skip_s, max_delay_s)).astype(float)
    if w.sum() < 25:
        raise IdentifyError("the commanded span is shorter than the delay searched")

    def score(lag: float, delay: float, lag2: float) -> tuple[float, float]:
        return _gain_rms(simulate_response(u, dt, 1.0, lag, delay, lag2), y, w)

    lags = np.r_[0.0, np.geomspace(0.01, max_lag_s, 48)]
    lags2 = lags[::4] if order == 2 else np.array([0.0])
    best = (math.inf, 0.0, 0.0, 0.0)
    for delay in np.arange(0.0, max_delay_s + 1e-9, max(dt, 0.02)):
        ud = _delayed(u, delay, dt)
        for lag in lags:
            x1 = _lag(ud, lag, dt)
            for lag2 in lags2:
                if order == 2 and lag2 > lag:
                    continue  # the two lags are interchangeable: keep lag_s the larger
                _, rms = _gain_rms(_lag(x1, lag2, dt), y, w)
                if rms < best[0]:
                    best = (rms, lag, delay, lag2)

    def objective(p: np.ndarray) -> float:
        lag, delay, lag2 = abs(p[0]), min(abs(p[1]), max_delay_s), abs(p[2]) if order == 2 else 0.0
        return score(lag, delay, lag2)[1]

    from scipy.optimize import minimize  # as lfilter in _lag

    res = minimize(objective, np.array(best[1:]), method="Nelder-Mead",
                   options={"xatol": 1e-3, "fatol": 1e-6, "maxiter": 400})
    lag, delay = abs(float(res.x[0])), min(abs(float(res.x[1])), max_delay_s)
    lag2 = abs(float(res.x[2])) if order == 2 else 0.0
    if res.fun > best[0]:
        _, lag, delay, lag2 = best
    if order == 2 and lag2 > lag:
        lag, lag2 = lag2, lag
    gain, rms = score(lag, delay, lag2)
    scored = w > 0
    return ResponseFit(
        gain=gain, lag_s=lag, delay_s=delay, lag2_s=lag2, order=order, fit_rms_m_s2=rms,
        response_rms_m_s2=float(np.sqrt(np.mean(y[scored] ** 2))), samples=int(scored.sum()),
        speed_m_s=speed_m_s, span_s=float(t[scored][-1] - t[scored][0]),
        command_source=command_source, response_source=response_source)


# ------------------------------------------------------------------------------------------------
# From a log to the two series
# ------------------------------------------------------------------------------------------------

def _rows(index: TlogIndex, types: set[str], sysid: int | None = None) -> list:
    mask = index.of_types(types)
    if sysid is not None:
        mask &= index.sysid == sysid
    return [(e.timestamp_us * 1e-6, e.message) for e in index.messages(mask)]


def _unique_by_boot(rows: list) -> list:
    """One message per ``time_boot_ms`` (a log of several links holds each one several times)."""
    seen: set[int] = set()
    out = []
    for rec_s, m in rows:
        if m.time_boot_ms not in seen:
            seen.add(m.time_boot_ms)
            out.append((rec_s, m))
    out.sort(key=lambda r: r[1].time_boot_ms)
    return out


def _lateral_of_velocity(t: np.ndarray, vn: np.ndarray, ve: np.ndarray) -> np.ndarray:
    """Lateral acceleration (guidance convention) of a sampled NED velocity, by central differences."""
    an, ae = np.gradient(vn, t), np.gradient(ve, t)
    speed = np.maximum(np.hypot(vn, ve), 1e-3)
    return -(vn * ae - ve * an) / speed


def _setpoint_lateral(t: np.ndarray, msgs: list, feed_forward: bool = True) -> np.ndarray:
    vn = np.array([m.vx for m in msgs])
    ve = np.array([m.vy for m in msgs])
    with_accel = np.array([feed_forward and not (m.type_mask & _ACCEL_IGNORE) for m in msgs])
    speed = np.maximum(np.hypot(vn, ve), 1e-3)
    an = np.array([m.afx for m in msgs])
    ae = np.array([m.afy for m in msgs])
    ff = -(vn * ae - ve * an) / speed
    course = np.unwrap(np.arctan2(ve, vn))
    # The setpoint path's own rate, against the vehicle time each setpoint carries (the update it was
    # computed from): record times jitter with the host's scheduling, and a difference quotient
    # amplifies the jitter.
    stamp = np.array([units.ms_to_s(m.time_boot_ms) for m in msgs], dtype=float)
    base = stamp if len(stamp) > 1 and stamp[0] > 0 and np.all(np.diff(stamp) >= 0) else np.asarray(t, float)
    own = np.zeros_like(course)
    if len(base) > 1:
        _, first = np.unique(base, return_index=True)
        if len(first) > 1:
            rate = np.gradient(course[first], base[first])
            own = -speed * np.interp(base, base[first], rate)
    return np.where(with_accel, ff, own)


def _param(index: TlogIndex, name: str) -> float | None:
    value = None
    for _, m in _rows(index, {"PARAM_VALUE"}):
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        if pid.rstrip("\x00") == name:
            value = float(m.param_value)
    return value


@dataclass(frozen=True)
class VehicleTrack:
    """The vehicle's GLOBAL_POSITION_INT track, one sample per ``time_boot_ms``, in vehicle time order.

    ``record_s`` is each sample's (monotone) record time: it maps a record time of the same log onto
    the vehicle's clock (:meth:`vehicle_time`).
    """

    t_s: np.ndarray
    record_s: np.ndarray
    vn_m_s: np.ndarray
    ve_m_s: np.ndarray

    def vehicle_time(self, record_s: np.ndarray) -> np.ndarray:
        return np.interp(record_s, self.record_s, self.t_s)

    @property
    def course_ned_rad(self) -> np.ndarray:
        """Course over ground (NED), unwrapped."""
        return np.unwrap(np.arctan2(self.ve_m_s, self.vn_m_s))

    @property
    def lateral_m_s2(self) -> np.ndarray:
        return _lateral_of_velocity(self.t_s, self.vn_m_s, self.ve_m_s)


@dataclass(frozen=True)
class Command:
    """A setpoint the companion sent: its vehicle time, and the last vehicle sample it had then."""

    t_s: float
    measured_index: int
    message: object


def vehicle_track(index: TlogIndex, vehicle_sysid: int = 1) -> VehicleTrack:
    gpi = _unique_by_boot([r for r in _rows(index, {"GLOBAL_POSITION_INT"}, vehicle_sysid)
                           if r[1].get_srcComponent() == 1])
    if len(gpi) < 20:
        raise IdentifyError(f"the log has {len(gpi)} GLOBAL_POSITION_INT of system {vehicle_sysid}: "
                            "no vehicle track to identify against")
    return VehicleTrack(
        t_s=np.array([units.ms_to_s(m.time_boot_ms) for _, m in gpi]),
        record_s=np.maximum.accumulate(np.array([r for r, _ in gpi])),
        vn_m_s=np.array([units.cm_s_to_m_s(m.vx) for _, m in gpi]),
        ve_m_s=np.array([units.cm_s_to_m_s(m.vy) for _, m in gpi]))


def companion_commands(index: TlogIndex, track: VehicleTrack, vehicle_sysid: int = 1) -> list[Command]:
    """The velocity setpoints or GUIDED_CHANGE_HEADING commands the companion sent, in time order.

    Empty when the log has none (a ground-station log). Frames of the vehicle's system from another
    component than the autopilot's (1) are the companion's.
    """
    own = [r for r in _rows(index, set(_COMPANION_TYPES), vehicle_sysid) if r[1].get_srcComponent() != 1]
    sp = [r for r in own if r[1].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
          and not r[1].type_mask & _VEL_IGNORE]
    heading = [r for r in own if r[1].get_type() in ("COMMAND_INT", "COMMAND_LONG")
               and r[1].command == profiles.MAV_CMD_GUIDED_CHANGE_HEADING
               and int(round(r[1].param1)) in (0, 1)]
    rows = sp if len(sp) >= len(heading) else heading
    if not rows:
        return []
    rec = np.array([r for r, _ in rows])
    t = track.vehicle_time(rec)
    measured = np.maximum(np.searchsorted(track.record_s, rec, side="right") - 1, 0)
    out = [Command(float(ti), int(k), m) for ti, k, (_, m) in zip(t, measured, rows, strict=True)]
    out.sort(key=lambda c: c.t_s)
    return out


def lateral_series(index: TlogIndex, *, vehicle_sysid: int = 1, dt_s: float = 0.02,
                   truth: bool = False) -> LateralSeries:
    """The commanded and achieved lateral acceleration in a log (see the module docstring)."""
    track = vehicle_track(index, vehicle_sysid)
    boot, vn, ve = track.t_s, track.vn_m_s, track.ve_m_s
    response_source = "GLOBAL_POSITION_INT"
    rt, rvn, rve = boot, vn, ve
    if truth:
        seen: set[int] = set()
        hil = []
        for _, m in _rows(index, {"HIL_STATE_QUATERNION"}, vehicle_sysid):
            if m.time_usec not in seen:  # time since boot, microseconds, as PX4 stamps it
                seen.add(m.time_usec)
                hil.append((m.time_usec * 1e-6, m))
        hil.sort(key=lambda r: r[0])
        if len(hil) > 20:
            rt = np.array([r for r, _ in hil])
            rvn = np.array([units.cm_s_to_m_s(m.vx) for _, m in hil])
            rve = np.array([units.cm_s_to_m_s(m.vy) for _, m in hil])
            response_source = "HIL_STATE_QUATERNION"
    commands = companion_commands(index, track, vehicle_sysid)
    sp = [c for c in commands if c.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    heading = [c for c in commands if c.message.get_type() != "SET_POSITION_TARGET_LOCAL_NED"]
    course_ned = track.course_ned_rad
    hold = False
    if len(sp) >= 20:
        ct = np.array([c.t_s for c in sp])
        cu = _setpoint_lateral(ct, [c.message for c in sp])
        source = "SET_POSITION_TARGET_LOCAL_NED"
    elif len(heading) >= 20:
        ct = np.array([c.t_s for c in heading])
        msgs = [c.message for c in heading]
        cu = np.unwrap(np.radians([m.param2 for m in msgs]))
        source, hold = "GUIDED_CHANGE_HEADING", True
        p_cd = _param(index, "GUIDED_P")
        guided_p = math.radians(p_cd / 100.0) if p_cd else profiles.ARDUPLANE_GUIDED_P_RAD_PER_RAD
        bank_cap = np.array([math.atan(max(m.param3, 0.05) / GRAVITY_M_S2) for m in msgs])
        roll_limit = _param(index, "ROLL_LIMIT_DEG")
        if roll_limit:
            bank_cap = np.minimum(bank_cap, math.radians(roll_limit))
    else:
        echoes = _unique_by_boot([r for r in _rows(index, {"POSITION_TARGET_LOCAL_NED"}, vehicle_sysid)
                                  if not r[1].type_mask & _VEL_IGNORE])
        named = [r for r in _rows(index, {"NAMED_VALUE_FLOAT"}, vehicle_sysid)
                 if str(r[1].name).rstrip("\x00") == "a_P"]
        if len(echoes) >= 20:
            ct = np.array([units.ms_to_s(m.time_boot_ms) for _, m in echoes])
            # The echo's acceleration is the autopilot's own (PX4 reports its controller's): the
            # setpoint path's lateral acceleration is the command.
            cu = _setpoint_lateral(ct, [m for _, m in echoes], feed_forward=False)
            source = "POSITION_TARGET_LOCAL_NED"
        elif len(named) >= 20:
            ct = np.array([units.ms_to_s(m.time_boot_ms) for _, m in named])
            cu = np.array([m.value for _, m in named])
            source = "NAMED_VALUE_FLOAT a_P"
        else:
            raise IdentifyError("the log holds no commanded setpoints (SET_POSITION_TARGET_LOCAL_NED, "
                                "GUIDED_CHANGE_HEADING, POSITION_TARGET_LOCAL_NED or a_P named values)")
    order = np.argsort(ct, kind="stable")
    ct, cu = ct[order], cu[order]
    t0, t1 = max(ct[0], boot[0], rt[0]), min(ct[-1], boot[-1], rt[-1])
    if t1 - t0 < 5.0:
        raise IdentifyError(f"commands and vehicle track overlap for {max(t1 - t0, 0.0):.1f} s only")
    grid = np.arange(t0, t1, dt_s)
    speed = np.interp(grid, boot, np.hypot(vn, ve))
    if hold:
        # The firmware holds the last course target and compares it with its course at every step.
        idx = np.searchsorted(ct, grid, side="right") - 1
        cap = bank_cap[order][idx]
        err = cu[idx] - np.interp(grid, boot, course_ned)
        err = (err + math.pi) % (2.0 * math.pi) - math.pi
        # a course error to the right (clockwise) banks right: a negative lateral acceleration
        command = -GRAVITY_M_S2 * np.tan(np.clip(guided_p * err, -cap, cap))
    else:
        command = np.interp(grid, ct, cu)
    response = np.interp(grid, rt, _lateral_of_velocity(rt, rvn, rve))
    return LateralSeries(grid, command, response, speed, source, response_source)

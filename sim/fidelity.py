"""How closely a fake vehicle model answers a real vehicle's recorded setpoints.

:func:`replay_open_loop` takes a recording of the companion flying a real autopilot (its
``companion.tlog``: every setpoint it sent and every GLOBAL_POSITION_INT it received), starts the
fake's vehicle model from the recorded state at ``start_s`` and feeds it the recorded setpoints in time
order, each at the vehicle time it was sent (the record time mapped onto the vehicle's clock, see
:mod:`companion.identify`). It returns the model's lateral acceleration beside the recorded one
(ground speed x measured course rate) and how far apart they are.

Open loop *relative to the vehicle* for heading commands: the companion's GUIDED_CHANGE_HEADING
is the course it had just measured plus a lead. Fed unchanged, it would steer a model whose course
has drifted from the recording back onto the recorded course and hide any error in its turn. Each one
is therefore turned by the difference between the model's and the recorded course at the instant of
the measurement it was computed from, so that the model is asked for the lead the real vehicle was
asked for. A velocity setpoint is a path (the companion integrates its course from a_P), so it is
flown as recorded.

Firmware semantics applied, as in :mod:`sim.fake`:

* ArduCopter / PX4 SET_POSITION_TARGET_LOCAL_NED with a velocity: ``command_velocity`` with the
  acceleration feed-forward when the type mask uses it (ArduCopter 1031; PX4 1479 ignores it);
* ArduPlane MAV_CMD_GUIDED_CHANGE_HEADING: the GUIDED heading loop onto the course, bank limited to
  ``atan(p3 / g)`` and the roll limit.

Deterministic, fixed step, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.identify import Command, VehicleTrack, companion_commands, vehicle_track
from companion.tlog import scan_tlog
from sim.vehicles import GRAVITY_M_S2, CopterModel, CopterParams, PlaneModel, PlaneParams

__all__ = ["Recording", "FidelityResult", "load_recording", "replay_open_loop", "UNCALIBRATED"]

_ACCEL_IGNORE = 64 | 128 | 256

# The vehicle models as they were set by hand from firmware parameters, before calibration against
# real SITL recordings (the shipped scenarios' [vehicle] tables then). Kept to measure what the
# calibration changed.
UNCALIBRATED = {
    "arduplane": PlaneParams(airspeed_m_s=22.0, min_airspeed_m_s=12.0, max_airspeed_m_s=28.0, bank_lag_s=0.6,
                             roll_limit_deg=45.0, guided_p=0.873),
    "arducopter": CopterParams(velocity_lag_s=0.5, accel_limit_m_s2=5.0, jerk_limit_m_s3=5.0,
                               max_speed_m_s=15.0),
    "px4": CopterParams(velocity_lag_s=0.55, accel_limit_m_s2=3.0, jerk_limit_m_s3=0.0, max_speed_m_s=12.0),
}


@dataclass(frozen=True)
class Recording:
    """A recorded engagement: the vehicle's track and the companion's setpoints."""

    track: VehicleTrack
    commands: tuple[Command, ...]

    @property
    def span_s(self) -> tuple[float, float]:
        return self.commands[0].t_s, self.commands[-1].t_s


def load_recording(path, vehicle_sysid: int = 1) -> Recording:
    index = scan_tlog(path)
    track = vehicle_track(index, vehicle_sysid)
    commands = companion_commands(index, track, vehicle_sysid)
    if len(commands) < 20:
        raise ValueError(f"{path}: {len(commands)} setpoints of the companion: nothing to replay")
    return Recording(track, tuple(commands))


@dataclass(frozen=True)
class FidelityResult:
    """The model's and the recorded lateral acceleration on the recorded vehicle times.

    ``rms_error_m_s2``: RMS of their difference; ``recorded_rms_m_s2``: RMS of the recorded one;
    ``gain``: least-squares factor from the model's to the recorded response; ``best_lag_s``: the shift
    of the model's series that best aligns it with the recorded one (positive: the real vehicle answers
    later than the model); ``model_speed_m_s``/``recorded_speed_m_s``: mean ground speeds.
    """

    t_s: np.ndarray
    recorded_m_s2: np.ndarray
    model_m_s2: np.ndarray
    rms_error_m_s2: float
    recorded_rms_m_s2: float
    gain: float
    best_lag_s: float
    model_speed_m_s: float
    recorded_speed_m_s: float

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("rms_error_m_s2", "recorded_rms_m_s2", "gain", "best_lag_s",
                                              "model_speed_m_s", "recorded_speed_m_s")}


def _start_model(params, track: VehicleTrack, k: int):
    vn, ve = float(track.vn_m_s[k]), float(track.ve_m_s[k])
    course, speed = math.atan2(ve, vn), math.hypot(vn, ve)
    a_lat = float(track.lateral_m_s2[k])
    if isinstance(params, PlaneParams):
        # airspeed = the recorded ground speed (no wind), bank of the recorded lateral acceleration
        p = replace(params, airspeed_m_s=min(max(speed, params.min_airspeed_m_s), params.max_airspeed_m_s))
        model = PlaneModel(p, 0.0, 0.0, 100.0, course, p.airspeed_m_s)
        model.bank = math.atan(-a_lat / (p.turn_coordination * GRAVITY_M_S2))
        model.command_course(course)
        return model
    model = CopterModel(params, 0.0, 0.0, 30.0, course, speed)
    # the acceleration the vehicle had: along the left normal (sin course, -cos course) of its velocity
    an, ae = a_lat * math.sin(course), -a_lat * math.cos(course)
    model.an = model.dem_n = model.att_n = an
    model.ae = model.dem_e = model.att_e = ae
    if params.velocity_i_per_s2 > 0.0:
        # the integrator that was holding the vehicle against its drag
        model.vel_int_n, model.vel_int_e = params.drag_per_s * vn, params.drag_per_s * ve
    model.command_velocity(vn, ve)
    return model


def _apply(model, command: Command, turn_rad: float) -> None:
    m = command.message
    if isinstance(model, PlaneModel):
        model.command_course(math.radians(m.param2) + turn_rad, max(m.param3, 0.05))
        return
    an, ae = (m.afx, m.afy) if not m.type_mask & _ACCEL_IGNORE else (0.0, 0.0)
    model.command_velocity(m.vx, m.vy, None, an, ae)


def replay_open_loop(recording: Recording, params: PlaneParams | CopterParams, *, start_s: float,
                     end_s: float, dt_s: float = 0.01) -> FidelityResult:
    """Fly the recorded setpoints of ``[start_s, end_s]`` (vehicle time) through a model."""
    track = recording.track
    t_rec = track.t_s
    if not t_rec[0] <= start_s < end_s <= t_rec[-1]:
        raise ValueError(f"window [{start_s}, {end_s}] s is outside the recording "
                         f"[{t_rec[0]:.2f}, {t_rec[-1]:.2f}] s")
    k0 = int(np.searchsorted(t_rec, start_s))
    model = _start_model(params, track, k0)
    rec_course = track.course_ned_rad
    commands = [c for c in recording.commands if c.t_s <= end_s]
    ci = 0
    while ci < len(commands) and commands[ci].t_s < t_rec[k0]:
        ci += 1
    # the model's course (unwrapped on the recording's branch) and response at each recorded sample
    n_out = int(np.searchsorted(t_rec, end_s, side="right")) - k0
    model_course = np.empty(n_out)
    model_lat = np.empty(n_out)
    model_speed = np.empty(n_out)
    t = float(t_rec[k0])
    prev = model.course_ned_rad
    unwrapped = float(rec_course[k0])
    for j in range(n_out):
        while t < float(t_rec[k0 + j]) - 1e-9:
            while ci < len(commands) and commands[ci].t_s <= t + 1e-9:
                c = commands[ci]
                mk = c.measured_index - k0
                if not isinstance(model, PlaneModel):
                    turn = 0.0  # a velocity setpoint is a path: flown as recorded
                elif 0 <= mk < j:
                    turn = model_course[mk] - rec_course[c.measured_index]
                else:
                    turn = unwrapped - float(np.interp(t, t_rec, rec_course))
                _apply(model, c, turn)
                ci += 1
            model.step(dt_s)
            t += dt_s
            course = model.course_ned_rad
            unwrapped += (course - prev + math.pi) % (2.0 * math.pi) - math.pi
            prev = course
        model_course[j] = unwrapped
        model_lat[j] = model.lateral_accel
        model_speed[j] = model.ground_speed_m_s
    rec = track.lateral_m_s2[k0:k0 + n_out]
    ts = t_rec[k0:k0 + n_out]
    err = model_lat - rec
    xx = float(np.dot(model_lat, model_lat))
    gain = float(np.dot(model_lat, rec)) / xx if xx > 0 else 0.0
    return FidelityResult(
        t_s=ts, recorded_m_s2=rec, model_m_s2=model_lat,
        rms_error_m_s2=float(np.sqrt(np.mean(err ** 2))),
        recorded_rms_m_s2=float(np.sqrt(np.mean(rec ** 2))),
        gain=gain, best_lag_s=_best_lag(ts, model_lat, rec),
        model_speed_m_s=float(np.mean(model_speed)),
        recorded_speed_m_s=float(np.mean(np.hypot(track.vn_m_s, track.ve_m_s)[k0:k0 + n_out])))


def _best_lag(t: np.ndarray, model: np.ndarray, rec: np.ndarray, max_lag_s: float = 1.5) -> float:
    """Shift of ``model`` (s) that minimises the RMS difference with ``rec`` (after removing gains)."""
    grid = np.arange(t[0], t[-1], 0.01)
    m = np.interp(grid, t, model)
    r = np.interp(grid, t, rec)
    n = int(max_lag_s / 0.01)
    best, best_k = math.inf, 0
    for k in range(-n, n + 1):
        a, b = (m[:len(m) - k], r[k:]) if k >= 0 else (m[-k:], r[:len(r) + k])
        a, b = a[n:len(a) - n] if len(a) > 2 * n else a, b[n:len(b) - n] if len(b) > 2 * n else b
        aa = float(np.dot(a, a))
        g = float(np.dot(a, b)) / aa if aa > 0 else 0.0
        rms = float(np.mean((b - g * a) ** 2))
        if rms < best:
            best, best_k = rms, k
    return best_k * 0.01

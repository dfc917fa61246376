"""The companion loop: MAVLink messages -> vehicle and target states -> the enclosing law -> setpoints.

Data path (one road)::

    Received message --(messages.py, units.py)--> VehicleFix / target fix
        --(geodesy.py: LocalFrame about a fixed origin)--> PlanarState of both vehicles
          (the target's: guidance.estimation.TargetFilter, predicted to the vehicle's time)
        --(guidance.kinematics.relative_state)--> RelativeState
        --(guidance.law.EnclosingLaw.step(dt, rel, r_d(t)))--> Command (a_P)
        --(CourseCommand, profiles.py)--> setpoint message --> autopilot

Time. The law is stepped once per vehicle position update (GLOBAL_POSITION_INT
of the autopilot) with ``dt`` the difference of consecutive ``time_boot_ms``;
``r_d`` is evaluated at the vehicle's boot time; target fixes are stamped with
the vehicle time at receipt (:class:`~companion.mavlink.targets.VehicleClock`)
less ``[target] latency_s``, and the target estimator predicts them to the
vehicle's time; the stale check uses the age of its newest accepted fix.
The host clock only paces the 1 Hz HEARTBEAT, the status line and command
retries, so an autopilot running faster than real time needs nothing special.

Origin. The local frame's origin is the ``[origin]`` of the configuration if
given, otherwise the autopilot's HOME_POSITION if it arrived before the first
fix, otherwise the vehicle's first fix. It never moves afterwards.

Engagement and stale data: :mod:`companion.engagement` (the mode selection and its traps, what stale
data stops). Setpoint shaping: :mod:`companion.setpoints`. Configuration:
:mod:`companion.companion_config`.

The decision logic (:class:`~companion.engagement.Engagement`, :class:`~companion.engagement.StaleMonitor`,
:class:`~companion.setpoints.CourseCommand`) takes time as an argument and touches no socket;
:class:`Companion` wires them to a ``send`` callable and :func:`run_loop` to a
:class:`~companion.mavlink.link.MessageSource`. Who flies (the engagement policy) and who watches (the
observers, :mod:`companion.observers`) are constructor parameters of :class:`Companion`.

Size. This module is one class, :class:`Companion` (about 560 lines), and the pump around it. Its
handlers share the vehicle's state (clock, local frame, last fix, engagement, pacing, counters); every
decision is already delegated to the pure modules above, and splitting the class further would only
pass that shared state from module to module.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from companion.companion_config import CompanionConfig
from companion.engagement import Decision, Engagement, EngagementPolicy, StaleMonitor
from companion.guidance.estimation import UpdateResult
from companion.guidance.kinematics import PlanarState, relative_state
from companion.guidance.law import EnclosingLaw, GuidanceError
from companion.guidance.shapes import CourseRate
from companion.mavlink import units
from companion.mavlink.geodesy import GeodeticPoint, LocalFrame
from companion.mavlink.link import HeartbeatPacer, MessageSource
from companion.mavlink.messages import (
    Received,
    decode_command_ack,
    decode_global_position_int,
    decode_heartbeat,
    heartbeat_message,
    mavlink2,
    set_message_interval,
    statustext,
    time_boot_s,
)
from companion.mavlink.profiles import GuidanceSetpoint
from companion.mavlink.targets import _MESSAGE_OF_KIND as TARGET_MESSAGE_TYPES  # the one type each kind reads
from companion.mavlink.targets import TargetFix, TargetTracker, VehicleClock
from companion.mavlink.trust import FixGate, IntervalRequests, RateWatch, SequenceOrder, StepPacer
from companion.observers import CompanionObserver
from companion.setpoints import CourseCommand, along_course_accel, climb_rate

__all__ = ["Companion", "run_loop"]

# MAVLink severities (common.xml MAV_SEVERITY)
SEVERITY_WARNING = mavlink2.MAV_SEVERITY_WARNING  # 4
SEVERITY_NOTICE = mavlink2.MAV_SEVERITY_NOTICE    # 5
SEVERITY_INFO = mavlink2.MAV_SEVERITY_INFO        # 6


@dataclass
class _Status:
    positions: int = 0
    targets: int = 0
    setpoints: int = 0
    window_t0: float | None = None
    # (range, rho, a_P, commanded speed) of the last guidance step, kept from window to window.
    last_step: tuple[float, float, float, float] | None = None


class Companion:
    """One companion instance: feed it :class:`Received` messages and host-time ticks.

    Parameters
    ----------
    config : CompanionConfig
    send : callable
        Sends one pymavlink message to the autopilot.
    send_all : callable, optional
        Sends one message on every link (our HEARTBEAT); defaults to ``send``.
    log : callable, optional
        Receives human-readable log lines (already prefixed with vehicle time).
    record_latency : bool
        Keep (receipt, sent) host times of every guidance setpoint (benchmark).
    engagement : EngagementPolicy, optional
        Who flies the vehicle (:mod:`companion.engagement`); by default the live :class:`Engagement` of
        ``config.engage`` and the profile (replay of a log flown without the companion passes
        :class:`companion.replay.AlwaysEngaged`).
    observers : sequence of CompanionObserver
        Told every guidance step (its :data:`~companion.observers.CSV_COLUMNS` row, after its setpoint
        was sent), every event and every reset of the law, in this order (:mod:`companion.observers`:
        the guidance CSV, a step log; the recorder's live NAMED_VALUE_FLOAT).
    link_counts : callable, optional
        The links' drop counters (bad, junk, unsigned, badsig, impostor), shown with the companion's own
        (:meth:`counts`).
    """

    def __init__(self, config: CompanionConfig, send: Callable[[Any], None], *,
                 send_all: Callable[[Any], None] | None = None, log: Callable[[str], None] | None = None,
                 status: Callable[[str], None] | None = None,
                 record_latency: bool = False, host_clock: Callable[[], float] = time.monotonic,
                 engagement: EngagementPolicy | None = None, observers: Sequence[CompanionObserver] = (),
                 link_counts: Callable[[], dict[str, int]] | None = None) -> None:
        self.config = config
        self.profile = config.make_profile()
        self._send = send
        self._send_all = send_all or send
        self._log = log or (lambda line: None)
        self._status = status or (lambda line: None)
        self.host_clock = host_clock
        self.law = EnclosingLaw(config.law)
        self.reference = config.reference
        self._target_course_rate = CourseRate()
        self.clock = VehicleClock()
        self.tracker = TargetTracker(config.target)
        self._target_text_t = -math.inf  # vehicle time of the last STATUSTEXT about a rejected target fix
        self._target_type = TARGET_MESSAGE_TYPES[config.target.kind]
        if engagement is None:
            e = config.engage
            engagement = Engagement(
                self.profile.guided_label, engage=e.engage, confirm_s=e.confirm_s, retry_s=e.retry_s,
                max_attempts=e.max_attempts, stream_before_s=self.profile.stream_before_engage_s,
            )
        self.engagement: EngagementPolicy = engagement
        self.stale = StaleMonitor(config.stale.limit_s)
        self.course = CourseCommand(math.radians(config.vehicle.max_course_lead_deg),
                                    config.vehicle.course_reference, config.vehicle.course_lead_s)
        self.frame: LocalFrame | None = LocalFrame(config.origin) if config.origin is not None else None
        if self.frame is not None:
            self.tracker.set_frame(self.frame)
        self.home: GeodeticPoint | None = None
        self.last_fix = None
        self.last_fix_t: float | None = None
        self._last_fix_receipt: float | None = None
        self.custom_mode: int | None = None
        self.armed: bool | None = None
        self.altitude_ref_m: float | None = None
        self._law_started = False
        self._heartbeat = HeartbeatPacer(1.0)
        self._tick_due = -math.inf  # host time before which tick() has nothing to do (see tick)
        lk = config.link
        self.intervals = IntervalRequests(retry_s=1.0, max_attempts=10)
        self._pacer = StepPacer(lk.position_rate_hz)
        self._last_step_t: float | None = None
        self.rate_watch = RateWatch(lk.position_rate_hz)
        v = config.vehicle
        self._gate = FixGate(v.max_plausible_speed_m_s, v.plausible_margin_m)
        self._hb_order = SequenceOrder()
        self._last_hb: tuple[int, bytes] | None = None
        self._link_counts = link_counts
        # What the companion itself refused (the links count their own drops).
        self._counts = {"fix": 0, "hb": 0, "dup": 0}
        self._reject_streak_t: float | None = None
        self._reports: list[tuple[str, int]] = []
        self._last_fix_en: tuple[Any, float, float] | None = None  # the last accepted fix, east and north
        self._next_arm_request = 0.0
        self._next_status = 0.0
        self._status_window = _Status()
        self._observers = tuple(observers)
        self.latencies: list[tuple[float, float]] | None = [] if record_latency else None
        self.setpoints_sent = 0
        self._statustext_id = 0
        self._vehicle_ids = (config.link.vehicle_system_id, config.link.vehicle_component_id)
        self._commands_speed = self.profile.commands_speed

    # ------------------------------------------------------------------ messages
    @property
    def vehicle_ids(self) -> tuple[int, int]:
        return self._vehicle_ids

    def _say(self, text: str, severity: int = SEVERITY_NOTICE, *, send: bool = True) -> None:
        """An event: the log, the observers and (``send``) a STATUSTEXT to the vehicle."""
        t = self.clock.at(self.host_clock(), capped=True)
        stamp = f"[t {t:8.2f} s] " if t is not None else "[t      -   ] "
        self._log(stamp + text)
        t_event = t if t is not None else math.nan
        for observer in self._observers:
            observer.on_event(t_event, text)
        if not send:
            return
        try:
            self._statustext_id = self._statustext_id % 65535 + 1
            for message in statustext(f"enclose: {text}", severity, self._statustext_id):
                self._send(message)
        except Exception as exc:  # never let a report take the loop down
            self._log(f"could not send STATUSTEXT: {exc}")

    def handle(self, received: Received) -> None:
        """Consume one message (any link). Malformed or irrelevant messages are dropped."""
        msg = received.message
        try:
            mtype = msg.get_type()
            src = (msg.get_srcSystem(), msg.get_srcComponent())
        except AttributeError:
            return
        if src == self._vehicle_ids and received.link == "vehicle":
            order = self._hb_order.position(msg.get_seq(), received.receipt_s)
            if mtype == "HEARTBEAT":
                # Only the newest HEARTBEAT tells the mode: an older one (overtaken) or the same frame again
                # (a duplicate) is counted and ignored. Equal numbers on different frames mean a sender
                # that does not count its frames: taken as they come.
                last = self._last_hb
                frame = bytes(msg.get_msgbuf())
                if last is not None and (order < last[0] or (order == last[0] and frame == last[1])):
                    self._counts["hb"] += 1
                    return
                self._last_hb = (order, frame)
            if mtype == "GLOBAL_POSITION_INT":
                self._on_position(received)  # the vehicle clock observes only the positions it accepts
                return
            t_boot = time_boot_s(msg)
            if t_boot is not None:
                self.clock.observe(t_boot, received.receipt_s)
            if mtype == "HEARTBEAT":
                self._on_heartbeat(received)
                return
            if mtype == "COMMAND_ACK":
                self._on_ack(received)
                return
            if mtype == "HOME_POSITION":
                self._on_home(msg)
                return
        if mtype != self._target_type:
            return  # not the target's kind: the tracker would ignore it (and not count it as rejected)
        foreign = self.tracker.foreign
        fix = self.tracker.handle(received, self.clock.at(received.receipt_s))
        if fix is not None:
            self._status_window.targets += 1
            update = self.tracker.last_update
            if update is not None and update.outcome != "accepted":
                self._on_target_outcome(fix, update)
        elif self.tracker.foreign == 1 and foreign == 0:
            link, system, component = self.tracker.source
            msg = received.message
            self._say(f"target messages from system {msg.get_srcSystem()} component {msg.get_srcComponent()} "
                      f"on the {received.link} link ignored: the target is locked to system {system} "
                      f"component {component} on the {link} link", SEVERITY_WARNING)

    def _on_target_outcome(self, fix: TargetFix, update: UpdateResult) -> None:
        """Report what the estimator did with a fix other than accepting it (an event line each).

        Rejections go out as STATUSTEXT at most once a second of vehicle time: a source sending garbage
        at its full rate must not flood the link; the event log has every one.
        """
        est = self.tracker.estimator
        outcome = update.outcome
        if outcome == "rejected":
            text = (f"target fix rejected: {update.distance_m:.1f} m from the estimate "
                    f"(NIS {update.nis:.3g} > gate {update.gate:.3g}; {est.rejected} rejected, "
                    f"{est.consecutive_rejects} in a row)")
            send = fix.t_s - self._target_text_t >= 1.0
            if send:
                self._target_text_t = fix.t_s
            self._say(text, SEVERITY_WARNING, send=send)
        elif outcome == "reacquired":
            self._say(f"target re-acquired: {est.params.reacquire_after} consistent fixes "
                      f"{update.distance_m:.1f} m from the old track", SEVERITY_WARNING)
        elif outcome == "started" and est.accepted > 1:
            self._say("target track started again (the last one was lost or the clock went back)",
                      SEVERITY_NOTICE)
        elif outcome in ("late", "invalid"):
            self._say(f"target fix dropped ({outcome})", SEVERITY_INFO, send=False)

    def _on_home(self, msg: Any) -> None:
        if self.frame is None and self.home is None:
            try:
                lat, lon = units.deg_e7_to_deg(msg.latitude), units.deg_e7_to_deg(msg.longitude)
                alt = units.mm_to_m(msg.altitude)
            except (AttributeError, TypeError):
                return
            if -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and not (lat == 0.0 and lon == 0.0):
                self.home = GeodeticPoint(lat, lon, alt)

    def _on_heartbeat(self, received: Received) -> None:
        hb = decode_heartbeat(received.message)
        if hb is None:
            return
        first = self.custom_mode is None
        self.custom_mode, self.armed = hb.custom_mode, hb.armed
        if first:
            self._tick_due = -math.inf  # the stream-rate requests may start now
            lk = self.config.link
            # GLOBAL_POSITION_INT drives the loop; HEARTBEAT faster than 1 Hz lets a pilot's mode change be
            # seen within a control period. One request at a time (IntervalRequests).
            self.intervals.add(mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, lk.position_rate_hz,
                               "GLOBAL_POSITION_INT")
            self.intervals.add(mavlink2.MAVLINK_MSG_ID_HEARTBEAT, lk.heartbeat_rate_hz, "HEARTBEAT")
            self._say(f"autopilot found: system {hb.system_id}, {self.profile.mode_name(hb.custom_mode)}, "
                      f"{'armed' if hb.armed else 'disarmed'}", SEVERITY_INFO)
            if hb.autopilot != self.profile.autopilot:
                self._say(f"warning: HEARTBEAT autopilot {hb.autopilot} does not match profile "
                          f"{self.profile.name} (expects {self.profile.autopilot})", SEVERITY_WARNING)
        t = self.clock.at(received.receipt_s)
        t = t if t is not None else 0.0
        in_guided = self.profile.is_guided(hb.custom_mode)
        name = self.profile.mode_name(hb.custom_mode)
        # A mode lost while data is stale (the autopilot's own failsafe) or after our safe command is
        # not the pilot's doing: the companion may take the mode back once data is fresh.
        d = self.engagement.on_mode(in_guided, t, stale=not self.stale.fresh, mode_name=name)
        self._apply(d, t)

    def _on_ack(self, received: Received) -> None:
        ack = decode_command_ack(received.message)
        if ack is None:
            return
        if ack.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            note = self.intervals.on_ack(ack.accepted, self.host_clock())
            self._tick_due = -math.inf  # the next request may go now
            if note:
                self._say(note, SEVERITY_WARNING)
        if ack.command == mavlink2.MAV_CMD_DO_SET_MODE:
            t = self.clock.at(received.receipt_s) or 0.0
            self._apply(self.engagement.on_ack(ack.accepted, t), t)
            if not ack.accepted:
                self._log(f"DO_SET_MODE answered with result {ack.result}")

    def _apply(self, d: Decision, t: float) -> None:
        for text in d.messages:
            self._say(text)
        if d.reset_law:
            self._reset_guidance(engaging=True)
        if d.request_mode:
            self._send(self.profile.mode_request(*self.vehicle_ids))

    def _reset_guidance(self, engaging: bool = False) -> None:
        """Forget the law's integrators and the commanded course (see the module docstring).

        ``engaging``: the guided mode has just come on, so the profile's one-off messages (ArduPlane's
        airspeed) are sent too; they are never sent outside the guided mode.
        """
        for observer in self._observers:
            observer.on_reset(engaging)
        self.law.reset()
        self.course.reset()
        self._target_course_rate.reset()
        self._law_started = False
        self._last_step_t = None
        self.altitude_ref_m = self.last_fix.relative_alt_m if self.last_fix is not None else None
        if engaging or self.engagement.commanding:
            for m in self.profile.engage_messages(*self.vehicle_ids, self.config.vehicle.speed_m_s):
                self._send(m)

    # ------------------------------------------------------------------ the control step
    def _on_position(self, received: Received) -> None:
        fix = decode_global_position_int(received.message)
        if fix is None:
            return
        t = fix.time_boot_s
        if self.last_fix_t is not None and t <= self.last_fix_t:
            if t < self.last_fix_t - 1.0:
                self._say("vehicle time went back (autopilot reboot?): restarting guidance", SEVERITY_WARNING)
                self._on_time_reset(t)
            else:
                self._counts["dup"] += 1
                return  # duplicate or out-of-order position: no new information
        if not self._plausible(fix, t):
            return
        self.clock.observe(t, received.receipt_s)
        vehicle_age = t - self.last_fix_t if self.last_fix_t is not None else 0.0
        self.last_fix, self.last_fix_t = fix, t
        self._watch_rate(t)
        self._last_fix_receipt = received.receipt_s
        self._status_window.positions += 1
        if self.frame is None:
            origin = self.home or GeodeticPoint(fix.lat_deg, fix.lon_deg, fix.alt_msl_m - fix.relative_alt_m)
            self.frame = LocalFrame(origin)
            self.tracker.set_frame(self.frame)
            self._say(f"local origin {origin.lat_deg:.7f}, {origin.lon_deg:.7f} "
                      f"({'home' if self.home else 'first fix'})", SEVERITY_INFO)
        elif self.tracker.frame is None:
            self.tracker.set_frame(self.frame)

        # Freshness: the vehicle's own gap since the last position, and the target's age.
        self._freshness(t, vehicle_age, self.tracker.age_s(t))

        d = self.engagement.decide(t, self.stale.fresh)
        self._apply(d, t)
        # The law (and PX4's pre-stream) steps at most at position_rate_hz whatever arrives.
        if not self._pacer.due(t):
            return
        if d.prestream and self.engagement.state in ("prestream", "requested"):
            # Hold the present velocity, but never faster than the configured speed: a corrupt or
            # implausible velocity in the fix must not become a setpoint.
            vn, ve, vd = fix.velocity_ned_m_s
            scale = min(1.0, self.config.vehicle.speed_m_s / max(math.hypot(vn, ve), 1e-9))
            hold = self.profile.hold_velocity(int(round(t * 1000)), (vn * scale, ve * scale, vd),
                                              *self.vehicle_ids)
            if hold is not None:
                self._send(hold)

        if self.config.engage.arm and self.armed is False:
            now = self.host_clock()
            if now >= self._next_arm_request:
                self._next_arm_request = now + self.config.engage.retry_s
                self._say("arming (--arm)", SEVERITY_WARNING)
                self._send(self.profile.arm_request(*self.vehicle_ids))

        if not (self.engagement.commanding and self.stale.fresh):
            return
        dt = t - self._last_step_t if self._last_step_t is not None else 0.0
        self._last_step_t = t
        self._guidance_step(received, fix, t, dt)

    def _on_time_reset(self, t: float) -> None:
        """The vehicle clock went back: everything stamped with the old clock is forgotten."""
        self.last_fix_t = None
        self._last_step_t = None
        self._reject_streak_t = None
        self._pacer.reset()
        self.rate_watch.reset()
        self.tracker.reset()
        self.engagement.on_time_reset(t)
        self._reset_guidance()

    def _plausible(self, fix, t: float) -> bool:
        """The vehicle fix gate (see :class:`~companion.mavlink.trust.FixGate`); rejected fixes are counted.

        A run of rejections longer than the stale limit is a real jump (an EKF reset, a wrong first
        fix): the next fix starts a new track, the stale data having already stopped guidance.
        """
        last = self.last_fix
        if last is None or self.last_fix_t is None or self.frame is None:
            return True
        east, north, _ = self.frame.to_local(fix.lat_deg, fix.lon_deg, fix.alt_msl_m)
        if self._last_fix_en is None or self._last_fix_en[0] is not last:
            self._last_fix_en = (last, *self.frame.to_local(last.lat_deg, last.lon_deg, last.alt_msl_m)[:2])
        distance = math.hypot(east - self._last_fix_en[1], north - self._last_fix_en[2])
        speed = math.hypot(fix.velocity_ned_m_s[0], fix.velocity_ned_m_s[1])
        if self._gate.plausible(t - self.last_fix_t, distance, speed):
            self._reject_streak_t = None
            self._last_fix_en = (fix, east, north)
            return True
        if self._reject_streak_t is None:
            self._reject_streak_t = t
        if t - self._reject_streak_t > self.stale.limit_s and speed <= self._gate.max_speed_m_s:
            self._say(f"vehicle position moved {distance:.0f} m and stayed there: taken as a new track",
                      SEVERITY_WARNING)
            self._reject_streak_t = None
            self._reset_guidance()
            return True
        self._counts["fix"] += 1
        if self._counts["fix"] == 1:
            self._say(f"implausible vehicle fix rejected: {distance:.0f} m in {t - self.last_fix_t:.2f} s, "
                      f"reported {speed:.1f} m/s (bound {self._gate.max_speed_m_s:g} m/s + "
                      f"{self._gate.margin_m:g} m); further ones are counted", SEVERITY_WARNING)
        return False

    def _watch_rate(self, t: float) -> None:
        if self.intervals.queued(mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            return  # the requested rate is not in force yet
        was_low = self.rate_watch.low
        low = self.rate_watch.update(t)
        if low is None:
            return
        requested = self.config.link.position_rate_hz
        if low:
            if not was_low:
                self._say(f"position rate {self.rate_watch.rate_hz:.1f} Hz, below 70 % of the "
                          f"{requested:g} Hz requested: asking again", SEVERITY_WARNING)
            self.intervals.again(mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, requested,
                                 "GLOBAL_POSITION_INT")
            self._tick_due = -math.inf
        elif was_low:
            self._say(f"position rate back to {self.rate_watch.rate_hz:.1f} Hz", SEVERITY_NOTICE)

    def report(self, text: str, severity: int = SEVERITY_WARNING) -> None:
        """An event from outside the loop (a link's trust decision): logged and sent as STATUSTEXT at the
        next :meth:`tick`, so that nothing is sent from inside a link's read."""
        self._reports.append((text, severity))
        self._tick_due = -math.inf

    def counts(self) -> dict[str, int]:
        """Every drop counter: the links' (bad, junk, unsigned, badsig, impostor, other: another party's
        frames on a link of one party) and the companion's own (fix: implausible vehicle fixes, hb:
        duplicate or out-of-order heartbeats, dup: duplicate or out-of-order positions, tgt: the target
        from another source than the locked one, tgtfix: target fixes rejected by a target estimator's
        gate)."""
        out = dict.fromkeys(("bad", "junk", "unsigned", "badsig", "impostor", "other"), 0)
        if self._link_counts is not None:
            out.update(self._link_counts())
        out.update(self._counts)
        out["tgt"] = self.tracker.foreign  # the target from another source than the one it is locked to
        out["tgtfix"] = self.tracker.gate_rejected
        return out

    def summary(self) -> str:
        """One line of every counter, for the exit summary."""
        return "dropped: " + ", ".join(f"{k} {v}" for k, v in self.counts().items())

    def _freshness(self, t: float, vehicle_age_s: float, target_age_s: float) -> None:
        was_fresh = self.stale.fresh
        messages, became_fresh = self.stale.update(t, vehicle_age_s, target_age_s)
        if not messages:
            return  # no transition (every transition reports itself)
        for text in messages:
            self._say(text, SEVERITY_WARNING if "stale" in text else SEVERITY_NOTICE)
        if was_fresh and not self.stale.fresh and self.engagement.commanding \
                and self.config.stale_action == "safe_command":
            self._send(self.profile.safe_mode_request(*self.vehicle_ids))
            self._apply(self.engagement.relinquish(t), t)
            self._say(f"requested the safe mode ({self.profile.mode_name(self.profile.safe_custom_mode)})",
                      SEVERITY_WARNING)
        if became_fresh:
            self.engagement.on_fresh_again()
            self._reset_guidance()

    def _guidance_step(self, received: Received, fix, t: float, dt: float) -> None:
        v = self.config.vehicle
        east, north, _ = self.frame.to_local(fix.lat_deg, fix.lon_deg, fix.alt_msl_m)
        vx, vy = units.ned_velocity_to_guidance(fix.velocity_ned_m_s[0], fix.velocity_ned_m_s[1])
        ground_speed = math.hypot(vx, vy)
        course_valid = ground_speed >= v.min_speed_m_s
        if course_valid:
            course = math.atan2(vy, vx)
        elif self.course.course_rad is not None:
            course = self.course.course_rad
        elif fix.heading_ned_rad is not None:
            course = units.ned_heading_to_guidance(fix.heading_ned_rad)
        else:
            course = 0.0
        speed = max(ground_speed, v.min_speed_m_s)
        estimate = self.tracker.estimate_at(t)
        if estimate is None:
            return
        target = estimate.planar_state()
        last = self.tracker.last_fix
        pursuer = PlanarState(east, north, speed, course)
        try:
            rel = relative_state(pursuer, target)
            if not course_valid:
                # The course is the commanded one, not measured: the law holds its entry phase.
                rel = rel._replace(course_valid=False)
            # A shape needs the bearing and the target's course, a course frame its course rate too
            # (companion.guidance.shapes.CourseRate: the target filter has none); a circle ignores them.
            turn = 0.0
            if self.reference.frame == "course":
                turn = self._target_course_rate.step(dt if self._law_started else 0.0, target.heading_rad,
                                                     target.speed_m_s)
            ref = self.reference.sample(t, rel, target.heading_rad, turn)
            cmd = self.law.step(dt if self._law_started else 0.0, rel, ref)
        except GuidanceError as exc:
            # The failures the guidance core defines (companion.guidance.errors): the pursuer on the target
            # (CoincidentError), a state the law cannot act on. No setpoint this period, the law afresh
            # next time. Any other exception is a defect and is not taken for one of these.
            self._say(f"guidance step skipped: {exc}", SEVERITY_WARNING)
            self.law.reset()
            self._law_started = False
            return
        self._law_started = True
        a_p = cmd.lateral_accel_m_s2
        command_speed = v.speed_m_s
        course_cmd = self.course.step(dt, a_p, command_speed, course)
        sp = GuidanceSetpoint(
            time_boot_ms=int(round(t * 1000)),
            course_rad=course_cmd,
            measured_course_rad=course,
            speed_m_s=command_speed if self._commands_speed else speed,
            lateral_accel_m_s2=a_p,
            climb_rate_m_s=climb_rate(v, self.altitude_ref_m, fix.relative_alt_m),
            heading_ned_rad=fix.heading_ned_rad if fix.heading_ned_rad is not None
            else units.guidance_heading_to_ned(course),
            along_accel_m_s2=along_course_accel(v, a_p, ground_speed) if self._commands_speed else 0.0,
        )
        for message in self.profile.encode(sp, v.control_mode, *self.vehicle_ids):
            self._send(message)
        sent = self.host_clock()
        self.setpoints_sent += 1
        window = self._status_window
        window.setpoints += 1
        window.last_step = (rel.range_m, cmd.range_error_m, a_p, sp.speed_m_s)
        if self.latencies is not None:
            self.latencies.append((received.receipt_s, sent))
        row = (t, east, north, course, speed, target.x_m, target.y_m, target.heading_rad,
               target.speed_m_s, rel.range_m, ref.r_d_m, cmd.range_error_m, cmd.range_error_rate_m_s,
               rel.look_angle_rad, rel.los_rate_rad_s, a_p, cmd.nominal_accel_m_s2, cmd.robust_accel_m_s2,
               cmd.sliding_surface_m_s, cmd.twisting_integral_m_s2, int(cmd.saturated), int(cmd.singular),
               course_cmd, received.receipt_s, sent, sp.time_boot_ms, rel.los_angle_rad, rel.range_rate_m_s,
               sp.speed_m_s, sp.climb_rate_m_s, sp.heading_ned_rad, estimate.vx_m_s, estimate.vy_m_s,
               estimate.age_s, estimate.sigma_position_m, estimate.rejected, last.x_m, last.y_m,
               int(cmd.entry))
        for observer in self._observers:
            observer.on_step(row)

    # ------------------------------------------------------------------ host-time housekeeping
    def tick(self, host_now_s: float) -> None:
        """Heartbeat, stream-rate requests, staleness without messages, the status line.

        Called after every batch of messages; it returns at once while nothing can be due: before
        ``_tick_due`` (the earliest heartbeat, stream-rate request or status line) and while the last
        position is younger than the stale limit.
        """
        receipt = self._last_fix_receipt
        if host_now_s < self._tick_due and (receipt is None or host_now_s - receipt <= self.stale.limit_s):
            return
        while self._reports:
            self._say(*self._reports.pop(0))
        if self._heartbeat.due(host_now_s):
            self._send_all(heartbeat_message())
        interval_pending = self.custom_mode is not None and self.intervals.pending
        if interval_pending:
            request, note = self.intervals.due(host_now_s)
            if note:
                self._say(note, SEVERITY_WARNING)
            if request is not None:
                self._send(set_message_interval(*self._vehicle_ids, request.message_id, request.rate_hz))
        if self.last_fix_t is not None and self.stale.fresh and receipt is not None:
            # Staleness is decided in vehicle time at every position update. Only a silent link, where no
            # vehicle time arrives at all, is decided here, by the host time since the last position
            # (at the autopilot's real-time rate; an autopilot running faster than real time is thus
            # declared silent later in its own time, never earlier).
            silent_s = host_now_s - receipt
            if silent_s > self.stale.limit_s:
                target_age = self.tracker.age_s(self.last_fix_t) + silent_s
                self._freshness(self.last_fix_t + silent_s, silent_s, target_age)
        if host_now_s >= self._next_status:
            self._next_status = host_now_s + self.config.status_period_s
            self._status(self.status_line(self.clock.at(host_now_s, capped=True)))
        due = min(self._heartbeat.next_s, self._next_status)
        if interval_pending:
            due = min(due, self.intervals.next_s)
        self._tick_due = due

    def status_line(self, t_now: float | None) -> str:
        w = self._status_window
        span = (t_now - w.window_t0) if (t_now is not None and w.window_t0 is not None) else 0.0
        rate = (lambda n: f"{n / span:5.1f}") if span > 0 else (lambda n: "  -  ")
        mode = self.profile.mode_name(self.custom_mode) if self.custom_mode is not None else "no autopilot"
        state = self.engagement.state
        if not self.stale.fresh and self.last_fix_t is not None:
            state += ",stale"
        range_m, rho_m, a_p, speed = w.last_step if w.last_step is not None else (math.nan,) * 4
        turn_rate = math.degrees(units.lateral_accel_to_ned_yaw_rate(a_p, speed)) if speed > 0 else math.nan
        line = (f"t {t_now if t_now is not None else 0.0:8.2f} s | {mode:<9} {state:<14} | "
                f"r {range_m:7.1f} m  rho {rho_m:+7.2f} m  a_P {a_p:+6.2f} m/s^2  "
                f"yaw rate {turn_rate:+6.1f} deg/s | "
                f"pos {rate(w.positions)} Hz  tgt {rate(w.targets)} Hz  sp {rate(w.setpoints)} Hz")
        if self.rate_watch.low:
            line += " RATE LOW"
        dropped = [f"{k} {v}" for k, v in self.counts().items() if v]
        if dropped:
            line += " | dropped " + " ".join(dropped)
        self._status_window = _Status(window_t0=t_now,
                                      last_step=w.last_step if self.engagement.commanding else None)
        return line


def run_loop(companion: Companion, source: MessageSource, *, should_stop: Callable[[], bool],
             host_clock: Callable[[], float] = time.monotonic, poll_s: float = 0.02) -> None:
    """The message pump: poll the source, hand every message to the companion, tick it.

    Returns when ``should_stop()`` is true (checked at least every ``poll_s``).
    """
    handle, tick = companion.handle, companion.tick
    while not should_stop():
        for received in source.poll(poll_s):
            try:
                handle(received)
            except Exception as exc:  # a defect in one message's handling must not stop the vehicle loop
                companion._log(f"error while handling {received.message.get_type()}: {exc!r}")
        tick(host_clock())

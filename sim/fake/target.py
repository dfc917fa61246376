"""The fake autopilot's target: the scenario's target published as system 2, or an external one as truth.

Internal (``--target internal``): the scenario's target, published with the imperfections of the
scenario's ``[faults]`` (dropout, delay, noise, outliers). External (``--target external``): target
messages forwarded from a publisher (``enclose target``) become the target's truth.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from companion.mavlink.geodesy import LocalFrame
from sim.fake import convert
from sim.fake.target_codec import PublishedTarget, decode_target_message, encode_target_messages
from sim.fake.wire import ENCODER, VEHICLE_SYSID
from sim.scenario import Scenario, TargetSample, TargetTrajectory

__all__ = ["TargetPublisher", "ExternalTarget"]


class TargetPublisher:
    """The scenario's target as it is published (system 2), with the scenario's faults.

    Its own trajectory serves a late target (queried in the past, so the truth's is not disturbed);
    its noise stream and the outlier times still to come are its own.
    """

    def __init__(self, scenario: Scenario, frame: LocalFrame, form: str, step_s: float,
                 log: Callable[[str], None]) -> None:
        self.faults = scenario.faults
        self.frame = frame
        self.form = form
        self.icao = scenario.target.icao
        self.period_s = 1.0 / scenario.target.rate_hz
        self.log = log
        late = self.faults.target_delay_s
        self._published_truth = TargetTrajectory(scenario.target, step_s) if late else None
        self._noise = np.random.default_rng(self.faults.target_noise_seed)
        self._outliers = list(self.faults.target_outliers_s)
        self._next_t = 0.0

    def due(self, t: float) -> bool:
        """Whether a publication is due at ``t`` (then the next one is scheduled)."""
        if t + 1e-9 < self._next_t:
            return False
        self._next_t += self.period_s
        if self._next_t < t:
            self._next_t = t + self.period_s
        return True

    def messages(self, sample: TargetSample, t: float, n_links: int) -> list[list]:
        """The messages publishing ``sample`` (the truth at ``t``), one list per link; none in a dropout.

        Called once per publication: the noise and the outliers are drawn once for all links.
        """
        faults = self.faults
        f = faults.target_dropout_s
        if f is not None and f[0] <= t < f[1]:
            return [[] for _ in range(n_links)]
        s = sample
        stamp_ms = convert.boot_ms(t)
        if self._published_truth is not None:
            s = self._published_truth.at(t - faults.target_delay_s)
            stamp_ms = max(0, int(round(s.t_s * 1000)))  # the time of the state it carries
        if faults.target_noise_m > 0.0:
            de, dn = faults.target_noise_m * self._noise.standard_normal(2)
            s = dataclasses.replace(s, east_m=s.east_m + de, north_m=s.north_m + dn)
        if self._outliers and self._outliers[0] <= t + 1e-9:
            self._outliers.pop(0)
            s = dataclasses.replace(s, east_m=s.east_m + faults.target_outlier_m)
            self.log(f"target outlier published at {t:.2f} s: {faults.target_outlier_m:g} m east")
        return [
            encode_target_messages(ENCODER, self.frame, s, stamp_ms, self.form, self.icao)
            for _ in range(n_links)
        ]


class ExternalTarget:
    """With ``--target external``: a target message forwarded from a publisher becomes the target's truth.

    The target is what was published: the state is taken as the target's at the simulated time it
    arrives here (the moment it is forwarded, the moment the companion is given it), then moved
    along its published velocity. The publisher's stamp is only compared with this clock (the
    statistics are logged with -v); a publisher is never trusted to know this clock better than it.
    """

    def __init__(self, frame: LocalFrame, icao: int, log: Callable[[str], None]) -> None:
        self.frame = frame
        self.icao = icao
        self.log = log
        self.last: tuple[float, PublishedTarget] | None = None  # (arrival time, state)
        self.sysid: int | None = None
        self.count = 0
        self._stamp_sq = 0.0
        self._stamp_max = 0.0
        self._stamp_n = 0

    def take(self, msg, t: float) -> None:
        """Take a target message that arrived at simulated time ``t``."""
        src = msg.get_srcSystem()
        if src == VEHICLE_SYSID:
            return
        kind = msg.get_type()
        if kind != "ADSB_VEHICLE":
            if self.sysid is None:
                self.sysid = src  # the first system publishing a target is the target
            elif src != self.sysid:
                return
        fix = decode_target_message(msg, self.frame, self.icao)
        if fix is None:
            return
        if self.last is None:
            self.log(f"external target: first {kind} from system {src}; the ground truth follows it")
        else:
            last = self.last[1].stamp_s
            if fix.stamp_s is not None and last is not None and fix.stamp_s < last:
                return  # older than the state already taken (a late duplicate)
        self.last = (t, fix)
        self.count += 1
        if fix.stamp_s is not None:
            err = fix.stamp_s - t
            self._stamp_n += 1
            self._stamp_sq += err * err
            self._stamp_max = max(self._stamp_max, abs(err))

    def sample(self, t: float, previous: TargetSample) -> TargetSample:
        """The target at ``t``: the last published state moved along its velocity (``previous`` gives the
        heading of a still target that reported none)."""
        t_r, fix = self.last
        dt = t - t_r
        v_e, v_n = fix.v_east_m_s, fix.v_north_m_s
        speed = math.hypot(v_e, v_n)
        if speed > 1e-3:
            heading = math.atan2(v_n, v_e)  # guidance angle: CCW from east
        elif fix.heading_ned_rad is not None:
            heading = convert.guidance_from_ned(fix.heading_ned_rad)
        else:
            heading = previous.heading_rad
        return TargetSample(t, fix.east_m + v_e * dt, fix.north_m + v_n * dt, fix.up_m, speed, heading, 0.0)

    def stats(self) -> dict:
        """Messages taken and how their stamps compared with this clock."""
        n = self._stamp_n
        return {
            "messages": self.count,
            "system": self.sysid,
            "stamp_error_rms_s": math.sqrt(self._stamp_sq / n) if n else None,
            "stamp_error_max_s": self._stamp_max if n else None,
        }

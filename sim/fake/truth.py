"""Ground truth of the fake autopilot: the true states sampled for the report, ``truth.csv``, the metrics.

The samples are taken every ``run.truth_rate_hz`` of simulated time; the metrics are
:func:`companion.metrics.compute_metrics` of them (the keys of ``enclose sim --json``).
"""

from __future__ import annotations

import math
from typing import TextIO

import numpy as np

from companion.guidance.kinematics import PlanarState, relative_state
from companion.metrics import compute_metrics
from sim.fake import convert
from sim.scenario import TargetSample

__all__ = ["TRUTH_COLUMNS", "TRUTH_FLUSH_WALL_S", "GroundTruth", "rho_m"]

# truth.csv (--out): one row per ground-truth sample (run.truth_rate_hz of simulated time), the samples
# the report is computed from. Positions in the local frame about the origin (east, north, up), altitude
# above the origin, courses NED in [0, 2 pi), lateral acceleration positive to the left, rho = range - r_d,
# sigma the look angle from the pursuer's course, mode the firmware's mode name, saturated 0 or 1.
TRUTH_COLUMNS = (
    "t_s",
    "time_boot_ms",
    "pursuer_east_m",
    "pursuer_north_m",
    "pursuer_alt_m",
    "pursuer_course_ned_rad",
    "pursuer_speed_m_s",
    "pursuer_lateral_accel_m_s2",
    "target_east_m",
    "target_north_m",
    "target_course_ned_rad",
    "target_speed_m_s",
    "range_m",
    "r_d_m",
    "rho_m",
    "sigma_rad",
    "mode",
    "saturated",
)
TRUTH_FLUSH_WALL_S = 0.5  # truth.csv reaches the operating system at least this often (wall time)


def rho_m(reference, t: float, vehicle, target: TargetSample) -> tuple[float, float, float]:
    """(range, r_d, rho) at ``t``; r_d of the shape at the true bearing of the vehicle from the target."""
    rng = math.hypot(target.east_m - vehicle.east, target.north_m - vehicle.north)
    r_d = reference.range_at(
        t, math.atan2(vehicle.north - target.north_m, vehicle.east - target.east_m), target.heading_rad
    )
    return rng, r_d, rng - r_d


class GroundTruth:
    """The sampled true states; ``sink`` (an open text file, or None) receives them as ``truth.csv`` rows."""

    def __init__(self, reference, sink: TextIO | None = None) -> None:
        self.reference = reference
        self._rows: list[tuple] = []
        self.sink: TextIO | None = None
        if sink is not None:
            self.attach(sink)

    def attach(self, sink: TextIO | None) -> None:
        """Write the rows from now on to ``sink`` (None: stop), starting with the header line."""
        self.sink = sink
        if sink is not None:
            sink.write(",".join(TRUTH_COLUMNS) + "\n")

    def sample(self, t: float, vehicle, target: TargetSample, mode: str) -> None:
        v, s = vehicle, target
        speed = v.ground_speed_m_s
        gamma_p = convert.guidance_from_ned(v.course_ned_rad)
        pursuer = PlanarState(v.east, v.north, max(speed, 1e-6), gamma_p)
        tgt = PlanarState(s.east_m, s.north_m, s.speed_m_s, s.heading_rad)
        rng, r_d, rho = rho_m(self.reference, t, v, s)
        sigma = relative_state(pursuer, tgt).look_angle_rad if rng > 1e-6 else 0.0
        a_p, sat = v.lateral_accel, bool(v.saturated)
        self._rows.append((t, rho, a_p, sigma, sat, rng))
        if self.sink is not None:
            two_pi = 2.0 * math.pi
            # repr: the shortest text that reads back as the same float, so metrics recomputed from the
            # file equal the report's
            row = (
                repr(t),
                str(convert.boot_ms(t)),
                repr(v.east),
                repr(v.north),
                repr(v.up),
                repr(v.course_ned_rad % two_pi),
                repr(speed),
                repr(a_p),
                repr(s.east_m),
                repr(s.north_m),
                repr(convert.ned_from_guidance(s.heading_rad) % two_pi),
                repr(s.speed_m_s),
                repr(rng),
                repr(r_d),
                repr(rho),
                repr(sigma),
                mode,
                "1" if sat else "0",
            )
            self.sink.write(",".join(row) + "\n")

    def metrics(self) -> dict | None:
        """Ground-truth metrics with the keys of ``enclose sim --json`` (without the wall time); None before
        two samples exist."""
        if len(self._rows) < 2:
            return None
        cols = list(zip(*self._rows, strict=True))
        t, rho, a_p, sigma, sat, rng = (np.asarray(c) for c in cols)
        return compute_metrics(t, rho, a_p, sigma, sat, rng).as_dict()

    @property
    def columns(self) -> dict[str, np.ndarray]:
        names = ("t", "rho", "a_P", "sigma", "saturated", "range")
        cols = list(zip(*self._rows, strict=True)) if self._rows else [()] * len(names)
        return {n: np.asarray(c) for n, c in zip(names, cols, strict=True)}

"""The earliest a multicopter of the demo could be on its circle: a lower bound on the demo's settle time.

    python benchmarks/approach_bound.py

A point mass with no lag or delay starts at the engagement instant at the scenario's range, flying
straight at the target at the speed it has then, and speeds up along its course to the commanded speed
with the vehicle's jerk and acceleration limits (the along-course share of the acceleration budget is
what the lateral command leaves). At a switch instant it turns away at a constant lateral acceleration
(jerk-limited too) until the range stops closing. The search over the switch instant and the turn's
acceleration returns the earliest instant at which the range rate is back to zero with ``|rho| < 1 m``:
no guidance law on the real vehicle can settle earlier, since the settle band must be reached and the
closing stopped. The target moves as in the scenario (speed, and its heading relative to the initial
line of sight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Start:
    name: str
    engaged_s: float        # first guidance step after the engagement
    range_m: float          # range then
    speed_m_s: float        # ground speed then (toward the target)
    target_speed_m_s: float
    target_off_los_deg: float  # target heading relative to the initial LOS (0: straight away)
    r_d_m: float
    cruise_m_s: float       # the commanded speed (the vehicle's, drag-limited on PX4)
    lateral_max_m_s2: float  # the law's command limit
    accel_max_m_s2: float   # the vehicle's horizontal acceleration limit
    jerk_max_m_s3: float    # 0: none


# The demo scenarios (configs/scenarios/*-maneuvering.toml) at the engagement instants of the demo runs:
# ArduCopter engaged at 4.05 s (its initialisation ends at 4 s and drops a mode asked for before), the
# copter then about 60 m out and drifting; PX4 engaged at about 2.8 s from a hover 60 m out, its speed
# limited to about 7.7 m/s by drag against MPC_ACC_HOR.
STARTS = (
    Start("arducopter", 4.05, 60.0, 1.0, 2.0, 8.4, 35.0, 8.0, 3.96, 5.0, 4.4),
    Start("px4", 2.8, 60.0, 0.0, 1.5, 40.0, 40.0, 7.7, 3.0, 3.0, 0.0),
)


def arrival(s: Start, switch_s: float, turn_m_s2: float, dt: float = 0.005) -> tuple[float, float] | None:
    """(instant, rho) when the range stops closing after the turn starts at ``switch_s``; None if never."""
    jerk = s.jerk_max_m_s3 if s.jerk_max_m_s3 > 0.0 else 1e6
    px, py, hx, hy = -s.range_m, 0.0, 1.0, 0.0
    off = math.radians(s.target_off_los_deg)
    tvx, tvy = s.target_speed_m_s * math.cos(off), s.target_speed_m_s * math.sin(off)
    tx = ty = 0.0
    v, along, lateral, t = s.speed_m_s, 0.0, 0.0, s.engaged_s
    while t < s.engaged_s + 30.0:
        want = turn_m_s2 if t >= switch_s else 0.0
        lateral += max(-jerk * dt, min(jerk * dt, want - lateral))
        room = math.sqrt(max(0.0, s.accel_max_m_s2 ** 2 - lateral ** 2))
        error = s.cruise_m_s - v
        target_along = min(room, math.sqrt(2.0 * jerk * max(error, 0.0)))
        along += max(-jerk * dt, min(jerk * dt, target_along - along))
        v = min(s.cruise_m_s, v + along * dt)
        turn = lateral / max(v, 0.5) * dt
        hx, hy = hx * math.cos(turn) - hy * math.sin(turn), hx * math.sin(turn) + hy * math.cos(turn)
        px, py = px + v * hx * dt, py + v * hy * dt
        tx, ty = tx + tvx * dt, ty + tvy * dt
        t += dt
        rx, ry = px - tx, py - ty
        r = math.hypot(rx, ry)
        if t >= switch_s and (rx * (v * hx - tvx) + ry * (v * hy - tvy)) / r >= 0.0:
            return t, r - s.r_d_m
    return None


def earliest(s: Start) -> tuple[float, float, float]:
    """(instant, switch instant, turn acceleration) of the earliest arrival inside the 1 m band."""
    best: tuple[float, float, float] | None = None
    for turn in np.arange(1.0, s.lateral_max_m_s2 + 1e-9, 0.1):
        for switch in np.arange(s.engaged_s, s.engaged_s + 12.0, 0.02):
            hit = arrival(s, float(switch), float(turn))
            if hit is not None and abs(hit[1]) < 1.0:
                if best is None or hit[0] < best[0]:
                    best = (hit[0], float(switch), float(turn))
                break
    if best is None:
        raise SystemExit(f"{s.name}: no arrival inside the band")
    return best


def main() -> int:
    for s in STARTS:
        t, switch, turn = earliest(s)
        print(f"{s.name}: engaged {s.engaged_s:g} s at {s.range_m:g} m; earliest on the circle {t:.2f} s "
              f"(straight until {switch:.2f} s, then {turn:.1f} m/s^2)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

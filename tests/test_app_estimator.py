"""The companion with its target estimator, in process: outliers rejected and reported, the stale check on the
estimate's age, and the estimate in the guidance rows."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from test_app import CONFIGS, World

from companion.companion_config import load_companion_config
from companion.guidance.estimation import EstimatorParams
from companion.observers import CSV_COLUMNS

COL = {name: i for i, name in enumerate(CSV_COLUMNS)}


class DisturbedWorld(World):
    """The in-process world whose published target is displaced by ``offset(t) -> (dx, dy) or None``."""

    def __init__(self, config, offset) -> None:
        super().__init__(config)
        self.offset = offset

    def position_message(self, x, y, gamma, v, alt=20.0):
        if alt == 10.0:  # the target's messages (World publishes the target at 10 m)
            d = self.offset(self.t)
            if d is not None:
                x, y = x + d[0], y + d[1]
        return super().position_message(x, y, gamma, v, alt)


def _config():
    return load_companion_config(CONFIGS / "fake-arducopter.toml")


def test_a_10_km_outlier_is_rejected_reported_and_invisible_to_the_law():
    hit = {"t": None}

    def once_at_40(t):
        if t >= 40.0 and hit["t"] is None:
            hit["t"] = t
            return (10_000.0, 0.0)
        return None

    world = DisturbedWorld(_config(), once_at_40)
    world.run(60.0)
    events = [text for _, text in world.steps.events if "target fix rejected" in text]
    assert len(events) == 1 and events[0].startswith("target fix rejected: 1000")
    assert any("target fix rejected" in text for text in world.statustexts())
    rows = world.steps.rows
    near = [r for r in rows if 38.0 <= r[0] <= 42.0]
    # The outlier reached the companion (the last fix), not the estimate.
    assert any(r[COL["target_fix_x_m"]] - r[COL["target_x_m"]] > 9_000.0 for r in near)
    steps = np.abs(np.diff([r[COL["range_m"]] for r in near]))
    assert steps.max() < 1.0  # 8 m/s around a 2 m/s target, 20 Hz: the range the law sees moves smoothly
    assert rows[-1][COL["target_rejected"]] == 1
    late = [abs(r[COL["rho_m"]]) for r in rows if r[0] > 50.0]
    assert max(late) < 1.0


def test_a_source_sending_only_outliers_goes_stale_and_is_reported_at_most_once_a_second():
    rng = np.random.default_rng(5)

    def garbage_30_to_35(t):
        return tuple(rng.uniform(-20_000.0, 20_000.0, 2)) if 30.0 <= t < 35.0 else None

    world = DisturbedWorld(_config(), garbage_30_to_35)
    world.run(60.0)
    rejected = [t for t, text in world.steps.events if "target fix rejected" in text]
    assert len(rejected) >= 45  # every one of the 10 Hz fixes is an event line
    sent = [text for text in world.statustexts() if "target fix rejected" in text]
    assert 4 <= len(sent) <= 6  # but a STATUSTEXT at most once a second
    assert any("target stale" in text for text in world.statustexts())
    sps = [t for t, _ in world.setpoints()]
    assert not [t for t in sps if 31.0 + 0.05 + 1e-6 < t < 35.0], "setpoints on an estimate older than 1 s"
    assert any(t > 35.2 for t in sps) and any("resumes" in text for text in world.statustexts())
    assert not any("re-acquired" in text for _, text in world.steps.events)


def test_the_rows_carry_the_estimate_and_the_off_switch_gives_the_last_fix():
    world = World(_config())
    world.run(20.0)
    rows = world.steps.rows
    r = rows[-1]
    assert 0.0 <= r[COL["target_age_s"]] <= 0.2 and 0.0 < r[COL["target_sigma_m"]] < 1.0
    speed = np.float64(r[COL["target_speed_m_s"]])
    assert math.hypot(r[COL["target_vx_m_s"]], r[COL["target_vy_m_s"]]) == speed

    cfg = _config()
    none = EstimatorParams(kind="none")
    off = dataclasses.replace(cfg, target=dataclasses.replace(cfg.target, estimator=none))
    world = World(off)
    world.run(20.0)
    r = world.steps.rows[-1]
    assert math.isnan(r[COL["target_sigma_m"]]) and r[COL["target_rejected"]] == 0
    # Without the filter the target is the last fix moved along its reported velocity.
    age = r[COL["target_age_s"]]
    assert r[COL["target_x_m"]] == r[COL["target_fix_x_m"]] + r[COL["target_vx_m_s"]] * age

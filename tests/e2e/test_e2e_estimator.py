"""End to end: the target estimator against a late, noisy, slow target, and against a 10 km outlier.

The fake ArduCopter publishes its scenario's target as configured in the scenario's ``[faults]``
(sim/fake/target.py): at 2 Hz, each message carrying the state of 300 ms earlier, with 1 m of seeded
Gaussian noise on each position component. The companion flies it with the estimator (told the 300 ms
latency, ``[target] latency_s``) and, for comparison, without (``kind = "none"``, the last fix
extrapolated at its velocity). Metrics are the fake's ground truth (settle: |rho| < 1 m from then on;
RMS |rho| over t >= 20 s). A second run injects one fix 10 km away: it must be rejected (an event line),
and the range the law sees must not jump.

Bounds come from seven runs on a two-core machine shared with other work (load average 9-11;
docs/companion.md, "Target estimator"). The estimate's own error against the true target was
0.361-0.374 m RMS with the estimator and 1.43-1.45 m without it, in every run: asserted as <= 0.5 m and
at most half of the error without it. The law's enclosure with the estimator: truth RMS |rho| 0.40-0.46 m
and settle 22.9-43.1 s in six runs; in the seventh the law fell into the saturated limit cycle of the
shipped ArduCopter gains (RMS 1.52 m, settle 62.1 s), which it also enters at times on the exact 10 Hz
target with or without the estimator (and without the estimator here in three runs of seven, RMS
2.9-3.1 m). Asserted from that spread: settle <= 80 s, RMS <= 2.0 m. The run without the estimator is
printed, not asserted.

The outlier run asserts what the estimator owns (the rejection, the range, the estimate against the true
target) and prints the enclosure, for the same reason.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from harness import COMPANION_CONFIGS, LOCKSTEP_SPEEDUP, SCENARIOS, run_engagement, scenario_with_faults

from sim.scenario import TargetTrajectory, load_scenario

LATE_NOISY = "target_delay_s = 0.3\ntarget_noise_m = 1.0\ntarget_noise_seed = 1"
BOUND_SETTLE_S, BOUND_RMS_M, BOUND_ESTIMATE_M = 80.0, 2.0, 0.5  # measured: see the module docstring


def _companion_config(out: Path, name: str, target_lines: str) -> Path:
    """fake-arducopter.toml with lines added to its [target] table (after its ``link`` key)."""
    text = (COMPANION_CONFIGS / "fake-arducopter.toml").read_text()
    anchor = 'link = "any"\n'
    assert text.count(anchor) == 1
    path = out / f"{name}.toml"
    path.write_text(text.replace(anchor, anchor + target_lines + "\n"))
    return path


def _slow_scenario(out: Path, faults: str) -> Path:
    base = (SCENARIOS / "arducopter-maneuvering.toml").read_text()
    assert base.count("rate_hz = 10.0") == 1
    slow = out / "arducopter-2hz.toml"
    slow.write_text(base.replace("rate_hz = 10.0", "rate_hz = 2.0"))
    return scenario_with_faults(slow, out, faults)


def _seen_rms(rows, t0=20.0) -> float:
    x = [r["rho_m"] for r in rows if r["t_s"] >= t0]
    return math.sqrt(sum(v * v for v in x) / len(x))


def _estimate_error_rms(rows, scenario: Path, t0=20.0) -> float:
    """RMS distance of the target the law ran on from the true target at the step's vehicle time."""
    s = load_scenario(scenario)
    truth = TargetTrajectory(s.target, s.run.step_s)
    err = []
    for r in rows:
        if r["t_s"] >= t0:
            sample = truth.at(r["t_s"])  # the fake's simulated time is the vehicle's time_boot_ms
            err.append(math.hypot(r["target_x_m"] - sample.east_m, r["target_y_m"] - sample.north_m))
    return math.sqrt(sum(e * e for e in err) / len(err))


def test_a_late_noisy_2_hz_target_is_still_enclosed_with_the_estimator(e2e_out):
    out = e2e_out("e2e-estimator-late-noisy")
    scenario = _slow_scenario(out, LATE_NOISY)
    runs = {}
    for name, lines in (("estimator", "latency_s = 0.3"), ("none", '\n[target.estimator]\nkind = "none"')):
        config = _companion_config(out, name, lines)
        runs[name] = run_engagement("arducopter", out / name, scenario=scenario, companion_config=config,
                                    speedup=LOCKSTEP_SPEEDUP["arducopter"])
    error = {name: _estimate_error_rms(result.csv_rows, scenario) for name, result in runs.items()}
    for name, result in runs.items():
        r = result.report
        print(f"\n2 Hz, 300 ms late, 1 m noise, {name}: truth settle {r['settle_time_s']} s, "
              f"RMS |rho| {r['rho_rms_m']:.3f} m, max {r['rho_max_m']:.2f} m after 20 s; companion's view "
              f"RMS {_seen_rms(result.csv_rows):.3f} m; saturated {r['saturated_fraction']:.3f}; "
              f"target estimate error RMS {error[name]:.3f} m")
    assert error["estimator"] <= BOUND_ESTIMATE_M and error["estimator"] <= 0.5 * error["none"]
    est = runs["estimator"]
    assert est.companion_rc == 0, est.companion_log[-2000:]
    assert est.report["settle_time_s"] is not None and est.report["settle_time_s"] <= BOUND_SETTLE_S
    assert est.report["rho_rms_m"] <= BOUND_RMS_M
    rows = [r for r in est.csv_rows if r["t_s"] >= 20.0]
    # The filter says what it knows: fixes are at most 0.5 s + 0.3 s old, position 1-sigma below the noise.
    assert max(r["target_age_s"] for r in rows) < 1.0
    assert max(r["target_sigma_m"] for r in rows) < 1.0
    assert est.replay is not None and est.replay["setpoints_bit_exact"] == est.replay["setpoints_recorded"]


def test_a_10_km_outlier_is_rejected_and_the_range_the_law_sees_does_not_jump(e2e_out):
    out = e2e_out("e2e-estimator-outlier")
    t_out = 50.0
    scenario = scenario_with_faults(SCENARIOS / "arducopter-maneuvering.toml", out,
                                    f"target_outliers_s = [{t_out}]\ntarget_outlier_m = 10000.0",
                                    duration_s=70.0)
    result = run_engagement("arducopter", out, scenario=scenario, speedup=LOCKSTEP_SPEEDUP["arducopter"])
    rejected = [line for line in result.companion_log.splitlines() if "target fix rejected" in line]
    assert len(rejected) == 1, rejected
    distance_m = float(re.search(r"rejected: ([0-9.]+) m from the estimate", rejected[0]).group(1))
    assert 9_900.0 < distance_m < 10_100.0, rejected[0]
    rows = result.csv_rows
    near = [r for r in rows if t_out - 2.0 <= r["t_s"] <= t_out + 2.0]
    assert near, "no guidance steps around the outlier"
    assert any(r["target_fix_x_m"] - r["target_x_m"] > 9_000.0 for r in near), "the outlier did not arrive"
    assert all(r["target_rejected"] <= 1 for r in rows) and rows[-1]["target_rejected"] == 1
    steps = [abs(b["range_m"] - a["range_m"]) for a, b in zip(near, near[1:])]
    # 20 Hz steps of an 8 m/s vehicle around a 2 m/s target: the range moves by well under 1 m a step.
    assert max(steps) < 1.0, max(steps)
    # The target the law ran on stayed on the true target through the outlier (measured: 2-5 cm RMS over
    # whole runs; the bound leaves room for the vehicle-clock jitter of a stalled host at 10x).
    error = _estimate_error_rms(near, scenario, t0=t_out - 2.0)
    assert error < 0.5, error
    print(f"\n10 km outlier at {t_out} s: {rejected[0]}; largest range step around it {max(steps):.3f} m; "
          f"estimate error RMS around it {error:.3f} m; truth settle {result.report['settle_time_s']} s, "
          f"RMS |rho| {result.report['rho_rms_m']:.3f} m (the law's, printed: see the module docstring)")

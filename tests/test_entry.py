"""The law's entry phase: through the look-angle singularity without chatter, and a clean hand-over."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import ConfigError, Table, parse_law
from companion.guidance.kinematics import relative_state_from_polar
from companion.guidance.law import EnclosingLaw, LawParams
from companion.guidance.reference import Reference, SinusoidTerm, SumOfSinusoids
from companion.metrics import saturated_reversals
from sim.batch import simulate_batch
from sim.cases import load_case, make_sim_config
from sim.engagement import simulate
from sim.sensing import SensingConfig

# The [law] table of configs/companion/fake-arducopter.toml: a copter at 8 m/s, a_max = 4 m/s^2.
COPTER = LawParams(q1=0.2401, q2=0.6076, r_weight=1.0, alpha1=0.7, alpha2=0.3, a_max_m_s2=4.0,
                   curvature="unknown")
NOISY = SensingConfig(position_noise_m=0.3, velocity_noise_m_s=0.15, telemetry_rate_hz=20.0, delay_s=0.05,
                      response_lag_s=0.4, seed=7)


def _singular_start(case, heading_offset_deg: float):
    """``case`` with the pursuer heading along the initial LOS plus ``heading_offset_deg``."""
    e = case.engagement
    return dataclasses.replace(case, engagement=dataclasses.replace(
        e, pursuer_heading_deg=e.initial_los_angle_deg + heading_offset_deg))


def _copter_case(case, heading_offset_deg: float, params: LawParams = COPTER, duration_s: float = 40.0):
    """The copter's engagement (60 m out, r_d = 35 m, target at 2 m/s or still) with its law and sensing."""
    e = case.engagement
    moving = e.target_speed_m_s > 0.0
    engagement = dataclasses.replace(e, pursuer_speed_m_s=8.0, target_speed_m_s=2.0 if moving else 0.0,
                                     initial_range_m=60.0,
                                     pursuer_heading_deg=e.initial_los_angle_deg + heading_offset_deg)
    return dataclasses.replace(case, engagement=engagement, reference=Reference.constant(35.0), law=params,
                               sensing=NOISY, sim=make_sim_config(0.01, 0.05, duration_s))


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("offset_deg", [0.0, 179.0, 180.0])
def test_the_paper_pursuer_flies_through_the_singularity_without_chatter(case_path, n, offset_deg):
    res = simulate(_singular_start(load_case(case_path(n)), offset_deg), duration_s=20.0)
    assert abs(math.sin(res.sigma[0])) < 0.02 and res.series["entry"][0]
    assert saturated_reversals(res.t, res.a_P, res.saturated) <= 2
    m = res.metrics()
    # The straight-at-the-target start settled within 5 s before the entry phase: it still does.
    assert m.settle_time_s is not None and m.settle_time_s <= (5.0 if offset_deg == 0.0 else 8.0), m


@pytest.mark.parametrize("n", [2, 4])
@pytest.mark.parametrize("offset_deg", [0.0, 180.0])
@pytest.mark.parametrize("fraction", [0.5, 1.0])
def test_a_copter_with_noise_and_lag_enters_cleanly_where_the_bare_law_chatters(case_path, n,
                                                                                     offset_deg, fraction):
    params = dataclasses.replace(COPTER, entry_accel_fraction=fraction)
    case = _copter_case(load_case(case_path(n)), offset_deg, params)
    res = simulate(case)
    reversals = saturated_reversals(res.t, res.a_P, res.saturated)
    assert reversals <= 2
    bare = simulate(dataclasses.replace(case, law=dataclasses.replace(COPTER, entry_mode="off")))
    # The bare law bang-bangs on the sign of a noisy sin(sigma_P) (the test could fail).
    assert saturated_reversals(bare.t, bare.a_P, bare.saturated) > reversals + 1
    m, m_bare = res.metrics(), bare.metrics()
    assert m.settle_time_s is not None
    if fraction == 1.0:
        # This simulated copter flies at its cruise speed from the start: with the full limit for the
        # turn (only its sense held) the entry costs the enclosing little, its steady RMS |rho| within
        # a quarter (plus 5 cm) of the bare law's under the same noise. (Half the limit, the default,
        # suits a vehicle engaged from a hover; here it turns round from sigma_P = pi too slowly.)
        assert m.rho_rms_m <= 1.25 * m_bare.rho_rms_m + 0.05, (m, m_bare)


@pytest.mark.parametrize("curvature, anti_windup", [("known", "freeze"), ("unknown", "freeze"),
                                                    ("known", "none")])
def test_the_hand_over_has_no_jump_and_the_integrators_wait(case_path, curvature, anti_windup):
    params = dataclasses.replace(load_case(case_path(4)).law, curvature=curvature, anti_windup=anti_windup)
    case = dataclasses.replace(_singular_start(load_case(case_path(4)), 0.0), law=params)
    res = simulate(case, duration_s=6.0)
    entry = res.series["entry"].astype(bool)
    first_blend = int(np.flatnonzero(~entry)[0]) if not entry.all() else None
    assert first_blend is not None
    # The phase (entry, then blend) ends once; the law commands alone after it.
    assert entry[:first_blend].all() and not entry[first_blend:].any()
    dt = res.t[1] - res.t[0]
    # While the entry commands, S and w are frozen at zero whatever the anti-windup: the law has not
    # started learning.
    assert np.all(res.S[:first_blend] == 0.0) and np.all(res.w[:first_blend] == 0.0)
    # Every step of the phase after the first, the hand-over step (the blend's first) among them,
    # moves the command by at most (1 + entry_accel_fraction) a_max dt / entry_blend_s; during the
    # blend, by at most that plus the law's own change.
    band = np.abs(np.sin(res.sigma)) < params.entry_exit_abs_sin
    handover = int(np.flatnonzero(~band[1:] & band[:-1])[0]) + 1
    assert 0 < handover < first_blend
    bound = (1.0 + params.entry_accel_fraction) * params.a_max_m_s2 * dt / params.entry_blend_s
    assert bound == pytest.approx(1.5 * 98.1 * 0.001 / 0.5)  # 0.29 m/s^2 at the paper's 1 kHz
    steps = np.abs(np.diff(res.a_P))
    assert np.max(steps[:handover]) <= bound * (1 + 1e-12), (np.max(steps[:handover]), bound)
    a_law = np.clip(res.a_Pn + res.a_Pd, -params.a_max_m_s2, params.a_max_m_s2)
    law_steps = np.abs(np.diff(a_law))
    blend = slice(handover, first_blend - 1)
    assert np.all(steps[blend] <= bound * (1 + 1e-12) + law_steps[blend])


def test_the_hysteresis_holds_under_noisy_look_angle():
    """sigma_P = 0 plus seeded noise: one entry phase, no saturated reversal, one turn sense."""
    rng = np.random.default_rng(15)
    ref = Reference.constant(35.0).at(0.0)
    for params in (COPTER, dataclasses.replace(COPTER, entry_mode="off")):
        law = EnclosingLaw(params)
        commands = []
        for k in range(400):
            look = float(rng.normal(0.0, 0.05))  # |sin| mostly below 0.15, never near the exit at 0.3
            rel = relative_state_from_polar(50.0 - 0.02 * k, 0.7, 0.7 + look, 0.0, 8.0, 0.0)
            commands.append(law.step(0.05, rel, ref))
        a = np.array([c.lateral_accel_m_s2 for c in commands])
        sat = np.array([c.saturated for c in commands])
        t = 0.05 * np.arange(a.size)
        if params.entry_mode == "off":
            assert saturated_reversals(t, a, sat) > 50  # what the phase prevents
            continue
        assert all(c.entry for c in commands)
        assert saturated_reversals(t, a, sat) == 0
        assert np.max(np.abs(a)) <= params.entry_accel_fraction * params.a_max_m_s2
        turning = np.abs(a) > 0.5 * params.entry_accel_fraction * params.a_max_m_s2
        assert turning.any() and len(set(np.sign(a[turning]))) == 1


def test_the_turn_sense_is_against_the_los_rotation():
    ref = Reference.constant(35.0).at(0.0)
    for target_heading, sense in ((math.pi / 2, -1.0), (-math.pi / 2, 1.0)):
        # Target crossing to the left (LOS turning counter-clockwise): turn right, and vice versa.
        law = EnclosingLaw(COPTER)
        rel = relative_state_from_polar(40.0, 0.0, 0.0, target_heading, 8.0, 2.0)
        assert math.copysign(1.0, rel.los_rate_rad_s) == -sense
        cmds = [law.step(0.05, rel, ref) for _ in range(3)]
        assert all(c.entry for c in cmds) and math.copysign(1.0, cmds[-1].lateral_accel_m_s2) == sense


def test_a_course_not_measured_holds_the_phase_and_freezes_the_integrators():
    ref = Reference.constant(35.0).at(0.0)
    law = EnclosingLaw(COPTER)
    moving = relative_state_from_polar(60.0, 0.0, 1.0, 0.5, 8.0, 2.0)
    slow = moving._replace(course_valid=False)
    cmds = [law.step(0.05, slow, ref) for _ in range(20)]
    # Outside the band the law commands, but it learns nothing from an assumed course.
    assert all(c.entry for c in cmds) and all(c.sliding_surface_m_s == 0.0 and c.twisting_integral_m_s2 == 0.0
                                              for c in cmds)
    assert cmds[-1].lateral_accel_m_s2 == max(-4.0, min(4.0, cmds[-1].nominal_accel_m_s2))
    # Entered on a singular look angle, the phase does not end while the course is assumed, even
    # with sigma_P out of the band; with a measured course it ends, through the blend.
    ahead = relative_state_from_polar(60.0, 0.0, 0.0, 0.5, 8.0, 2.0)._replace(course_valid=False)
    held, ended = EnclosingLaw(COPTER), EnclosingLaw(COPTER)
    first = held.step(0.05, ahead, ref)
    assert first.entry and ended.step(0.05, ahead, ref) == first
    still = held.step(0.05, slow, ref)
    # Still the phase's command: it moves at the phase's rate, not to the law's saturated one.
    assert still.entry
    assert abs(still.lateral_accel_m_s2 - first.lateral_accel_m_s2) <= 1.5 * 4.0 * 0.05 / 0.5 + 1e-12
    assert max(-4.0, min(4.0, still.nominal_accel_m_s2)) == -4.0 != still.lateral_accel_m_s2
    handed = ended.step(0.05, moving, ref)
    law_cmd = max(-4.0, min(4.0, handed.nominal_accel_m_s2 + handed.robust_accel_m_s2))
    assert handed.entry and handed.lateral_accel_m_s2 == pytest.approx(
        first.lateral_accel_m_s2 + 0.05 / 0.5 * (law_cmd - first.lateral_accel_m_s2), rel=1e-12)


def _agree(cases, law_factory, tol=1e-9):
    batch = simulate_batch(cases, law_factory(cases[0]), record=True)
    for j, case in enumerate(cases):
        scalar = simulate(case, law=law_factory(case))
        for key in ("pursuer_x", "pursuer_y", "pursuer_heading", "range", "rho"):
            assert np.max(np.abs(scalar.series[key] - batch.series[key][:, j])) <= tol, (case.name, key)
        scale = max(1.0, float(np.max(np.abs(scalar.a_P))))
        assert np.max(np.abs(scalar.a_P - batch.series["a_P"][:, j])) <= tol * scale, case.name
        assert np.array_equal(scalar.saturated, batch.series["saturated"][:, j])


@pytest.mark.slow
def test_the_batch_law_runs_the_same_entry(case_path):
    paper = [_singular_start(load_case(case_path(n)), off) for n, off in ((2, 0.0), (3, 179.0), (4, 0.0),
                                                                         (4, 180.0))]
    paper = [dataclasses.replace(c, sim=make_sim_config(c.sim.dt_s, c.sim.control_period_s, 4.0))
             for c in paper]
    _agree(paper, lambda case: EnclosingLaw(case.law))
    copter = [_copter_case(load_case(case_path(n)), off, duration_s=15.0)
              for n, off in ((2, 0.0), (4, 0.0), (4, 180.0))]
    copter = [dataclasses.replace(c, sensing=SensingConfig(response_lag_s=0.4)) for c in copter]
    _agree(copter, lambda case: EnclosingLaw(case.law))


def test_parse_law_reads_and_checks_the_entry_keys():
    table = Table({"entry_mode": "off", "entry_enter_abs_sin": 0.05, "entry_exit_abs_sin": 0.2,
                   "entry_accel_fraction": 1.0, "entry_look_gain_per_s": 0.5, "entry_blend_s": 0.0}, "law")
    p = parse_law(table)
    assert (p.entry_mode, p.entry_enter_abs_sin, p.entry_exit_abs_sin, p.entry_accel_fraction,
            p.entry_look_gain_per_s, p.entry_blend_s) == ("off", 0.05, 0.2, 1.0, 0.5, 0.0)
    for bad, message in (({"entry_enter_abs_sin": 0.4}, "entry band"),
                         ({"entry_enter_abs_sin": 0.01}, "entry band"),
                         ({"entry_accel_fraction": 1.5}, "entry_accel_fraction"),
                         ({"entry_blend_s": -1.0}, "entry_blend_s"),
                         ({"entry_mode": "on"}, "entry_mode")):
        with pytest.raises(ConfigError, match=message):
            parse_law(Table(bad, "law"))


def test_saturated_reversals_counts_sign_changes_between_saturated_samples():
    t = np.arange(10) * 0.05
    a = np.array([4.0, -4.0, 4.0, 1.0, -2.0, -4.0, -4.0, 3.0, 4.0, -4.0])
    sat = np.abs(a) >= 4.0
    # Saturated: +, -, +, -, -, +, -  -> 5 sign changes (the unsaturated ones in between are skipped).
    assert saturated_reversals(t, a, sat) == 5
    assert saturated_reversals(t, a, sat, window_s=0.12) == 2
    assert saturated_reversals(t, np.full(10, 4.0), np.ones(10, dtype=bool)) == 0


def test_the_entry_decides_from_the_nominal_command_not_the_frozen_twisting_integral(case_path):
    """A default-sweep engagement (copter at 8.2 m/s, 0.48 s lag, unknown curvature) that, with the
    decision taken from the whole command, held the course at the target on the frozen ``w`` and ran
    through the circle to within 0.39 m of it; decided from the nominal command it turns out in time."""
    case = load_case(case_path(3))
    engagement = dataclasses.replace(case.engagement, pursuer_speed_m_s=8.1669, target_speed_m_s=0.2426,
                                     initial_range_m=103.96, initial_los_angle_deg=-35.707,
                                     pursuer_heading_deg=64.457, target_heading_deg=-158.66)
    reference = Reference(SumOfSinusoids(36.498, (SinusoidTerm(0.2, -2.7299, 1.8141),)))
    maneuver = SumOfSinusoids(-0.2746, (SinusoidTerm(0.1 * math.pi, -0.2361, -0.04868),
                                        SinusoidTerm(0.3 * math.pi, -0.02731, 0.07947)))
    sensing = SensingConfig(position_noise_m=0.0914, velocity_noise_m_s=0.0644, telemetry_rate_hz=14.39,
                            delay_s=0.0315, drop_probability=0.0014, response_lag_s=0.4834, seed=4033)
    law = LawParams(q1=0.03837, q2=0.475, r_weight=1.0, alpha1=1.176, alpha2=0.2305, a_max_m_s2=3.548,
                    curvature="unknown")
    sweep_case = dataclasses.replace(case, engagement=engagement, reference=reference, maneuver=maneuver,
                                     law=law, sensing=sensing, sim=make_sim_config(0.01, 0.05, 40.0))
    res = simulate(sweep_case)
    m = res.metrics()
    assert res.series["entry"].any()  # the phase ran
    assert m.min_range_m > 25.0 and m.rho_rms_m < 1.0, m

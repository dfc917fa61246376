"""Configuration files: shipped cases load; mistakes get clear messages."""

from __future__ import annotations

import pytest

from companion.config import ConfigError
from sim.cases import load_case

GOOD = """
[engagement]
pursuer_speed_m_s = 40.0
target_speed_m_s = 20.0
initial_range_m = 100.0
initial_los_angle_deg = 0.0
pursuer_heading_deg = 20.0
target_heading_deg = 40.0

[reference]
constant_m = 75.0

[maneuver]
kind = "paper"

[sim]
dt_s = 0.001
duration_s = 60.0
"""


def _write(tmp_path, text):
    path = tmp_path / "case.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_the_paper_cases_load_with_the_paper_parameters(case_path, n):
    case = load_case(case_path(n))
    law = case.law
    assert (law.q1, law.q2, law.r_weight, law.alpha1, law.alpha2, law.beta) == (1e8, 1e8, 4e4, 10, 10, 0.5)
    assert law.a_max_m_s2 == pytest.approx(98.1)
    assert (law.lam, law.eta0, law.l1, law.l2) == (0.01, 1.0, 0.0, 1.0)
    assert case.engagement.pursuer_speed_m_s == 40.0 and case.engagement.initial_range_m == 100.0
    assert case.sim.dt_s == 0.001 and case.sim.duration_s == 60.0
    assert case.engagement.target_speed_m_s == (0.0 if n == 4 else 20.0)
    assert case.reference.minimum_m == pytest.approx(75.0 if n in (3, 4) else 75.0 - 229**0.5)


def test_a_minimal_case_uses_documented_defaults(tmp_path):
    case = load_case(_write(tmp_path, GOOD))
    assert case.law.curvature == "known" and case.law.riccati == "closed_form"
    assert case.sim.control_period_s == case.sim.dt_s


@pytest.mark.parametrize(
    "edit, message",
    [
        (("[sim]", "[sim]\nstep = 1"), r"\[?sim: unknown key\(s\) 'step'"),
        (("kind = \"paper\"", "kind = \"zigzag\""), "maneuver.kind: must be one of"),
        (("constant_m = 75.0", "constant_m = 10.0\nterms = [{ omega_rad_s = 1.0, cos_m = 15.0 }]"),
         "r_d falls to -5 m"),
        (("pursuer_speed_m_s = 40.0", "pursuer_speed_m_s = \"fast\""), "expected a number"),
        (("target_speed_m_s = 20.0", "target_speed_m_s = 50.0"), "v_P > v_T"),
        (("duration_s = 60.0", "duration_s = 60.0\ncontrol_period_s = 0.0015"), "integer multiple"),
        (("[sim]", "[law]\nalpha1 = -1\n[sim]"), "alpha1 and alpha2 must be > 0"),
        (("[sim]", "[law]\nq = [1.0]\n[sim]"), "list of 2 numbers"),
        (("initial_range_m = 100.0\n", ""), "missing required key 'initial_range_m'"),
    ],
)
def test_mistakes_are_reported_with_where_and_why(tmp_path, edit, message):
    old, new = edit
    assert old in GOOD
    with pytest.raises(ConfigError, match=message):
        load_case(_write(tmp_path, GOOD.replace(old, new, 1)))


def test_a_still_target_cannot_maneuver(tmp_path):
    text = GOOD.replace("target_speed_m_s = 20.0", "target_speed_m_s = 0.0")
    with pytest.raises(ConfigError, match="still target"):
        load_case(_write(tmp_path, text))


def test_missing_and_malformed_files_are_reported(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_case(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_case(_write(tmp_path, "[engagement\n"))


@pytest.mark.parametrize(
    "reference, message",
    [
        ({"constant_m": 1e-300}, r"constant_m: must be >= 1 and <= 100000 m, got 1e-300"),
        ({"constant_m": 1e300}, r"constant_m: must be >= 1 and <= 100000 m, got 1e\+300"),
        ({"constant_m": 0.5}, r"constant_m: must be >= 1"),
        ({"constant_m": float("nan")}, r"constant_m: must be >= 1"),
        ({"constant_m": 10**400}, r"constant_m: must be >= 1"),
        ({"constant_m": 99_990.0, "terms": [{"omega_rad_s": 1.0, "sin_m": 20.0}]}, r"r_d reaches 100010 m"),
        ({"constant_m": 20.0, "terms": [{"omega_rad_s": 1.0, "cos_m": 19.5}]}, r"r_d falls to 0.5 m"),
        ({"constant_m": 50.0, "terms": [{"omega_rad_s": 1e6, "cos_m": 1.0}]}, r"omega_rad_s: must be >= -1"),
    ],
)
def test_the_desired_range_is_kept_within_1_m_and_100_km(reference, message):
    from companion.config import Table, parse_reference

    with pytest.raises(ConfigError, match=message):
        parse_reference(Table(reference, "reference"))


def test_the_bounds_of_the_desired_range_are_accepted():
    from companion.config import Table, parse_reference

    assert parse_reference(Table({"constant_m": 1.0}, "reference")).minimum_m == 1.0
    wide = parse_reference(Table({"constant_m": 50_000.0, "terms": [{"omega_rad_s": 0.1, "sin_m": 49_999.0}]},
                                 "reference"))
    assert wide.minimum_m == pytest.approx(1.0)


@pytest.mark.parametrize("folder", ["../../../x", "/tmp/x", "runs/../../x", "a/../.."])
def test_the_record_folder_cannot_leave_the_run_folder(folder):
    from companion.companion_config import _parse_log
    from companion.config import Table

    with pytest.raises(ConfigError, match="log.folder: .* leaves the run folder"):
        _parse_log(Table({"folder": folder}, "log"))


def test_a_record_folder_with_subfolders_is_accepted():
    from companion.companion_config import _parse_log
    from companion.config import Table

    assert _parse_log(Table({"folder": "%Y/%m/%dT%H-%M-%S"}, "log")).folder == "%Y/%m/%dT%H-%M-%S"

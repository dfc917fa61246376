"""companion.identify and ``enclose identify``: the fit on known responses, the log paths, the errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.identify import IdentifyError, fit_response, lateral_series, simulate_response
from companion.mavlink.messages import mavlink2
from companion.tlog import TlogWriter, scan_tlog
from enclose.cli import main

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "sitl"


def _excitation(dt: float = 0.02, duration_s: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration_s, dt)
    u = 1.5 * np.sin(0.4 * t) + 0.8 * np.sin(1.3 * t + 0.5) + np.where((t % 17.0) < 8.5, -1.0, 1.0)
    return t, u


@pytest.mark.parametrize(("gain", "lag_s", "delay_s"),
                         [(0.73, 0.05, 0.25), (1.02, 0.3, 0.1), (0.8, 0.6, 0.0)])
def test_fit_recovers_a_known_first_order_response(gain, lag_s, delay_s):
    t, u = _excitation()
    rng = np.random.default_rng(3)
    y = simulate_response(u, 0.02, gain, lag_s, delay_s) + rng.normal(0.0, 0.05, len(t))
    f = fit_response(t, u, y)
    assert f.gain == pytest.approx(gain, rel=0.02)
    assert f.lag_s == pytest.approx(lag_s, abs=0.02)
    assert f.delay_s == pytest.approx(delay_s, abs=0.02)
    assert f.fit_rms_m_s2 == pytest.approx(0.05, rel=0.2)


@pytest.mark.slow
def test_second_order_option_separates_two_lags():
    t, u = _excitation()
    y = simulate_response(u, 0.02, 1.0, 0.5, 0.1, lag2_s=0.2)
    one = fit_response(t, u, y)
    two = fit_response(t, u, y, order=2)
    assert two.fit_rms_m_s2 < 0.3 * one.fit_rms_m_s2
    assert (two.lag_s, two.lag2_s, two.delay_s) == pytest.approx((0.5, 0.2, 0.1), abs=0.03)


def test_too_short_a_series_is_refused():
    t, u = _excitation(duration_s=0.5)
    with pytest.raises(IdentifyError, match="too few"):
        fit_response(t, u, u)


@pytest.mark.parametrize("profile", ["arduplane", "arducopter", "px4"])
def test_series_of_a_real_recording(profile):
    s = lateral_series(scan_tlog(DATA / profile / "companion.tlog"))
    expected = "GUIDED_CHANGE_HEADING" if profile == "arduplane" else "SET_POSITION_TARGET_LOCAL_NED"
    assert s.command_source == expected
    assert s.t_s[-1] - s.t_s[0] > 50.0
    assert np.all(np.isfinite(s.command_m_s2)) and np.all(np.isfinite(s.response_m_s2))
    # both turn the same way on average: the vehicle flies the circle the companion asks for
    assert np.sign(np.mean(s.command_m_s2[-1000:])) == np.sign(np.mean(s.response_m_s2[-1000:]))


def test_cli_json_keys(capsys):
    assert main(["identify", str(DATA / "arducopter" / "companion.tlog"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("gain", "lag_s", "delay_s", "fit_rms_m_s2", "samples", "speed_m_s"):
        assert key in out
    # the real ArduCopter: the feed-forward arrives whole, a tenth of a second late
    assert 0.95 < out["gain"] < 1.1 and 0.05 < out["delay_s"] < 0.15


def test_cli_text_output(capsys):
    assert main(["identify", str(DATA / "arduplane" / "companion.tlog")]) == 0
    text = capsys.readouterr().out
    assert "GUIDED_CHANGE_HEADING" in text and "delay d" in text


def test_cli_missing_log_is_one_line(capsys, tmp_path):
    assert main(["identify", str(tmp_path / "nope.tlog")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("enclose identify: error:") and "\n" not in err


def test_cli_log_without_setpoints_is_one_line(capsys, tmp_path):
    path = tmp_path / "track.tlog"
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(path) as out:
        for k in range(200):
            msg = mav.global_position_int_encode(k * 50, 0, 0, 0, 0, 500, 0, 0, 0)
            out.write(msg.pack(mav), 1.0e9 + k * 0.05)
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no commanded setpoints" in err and "\n" not in err


def test_cli_bad_option_values(capsys):
    log = str(DATA / "px4" / "companion.tlog")
    assert main(["identify", log, "--skip", "-1"]) == 2
    assert main(["identify", log, "--vehicle-sysid", "300"]) == 2
    assert "error" in capsys.readouterr().err

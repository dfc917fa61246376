"""Every user mistake on the command line ends in one line naming it and exit status 2, never a traceback.

Two rows of the original error table run as real processes (what a user sees: the executable's exit
status and stderr); the rest of the table and the systematic sweep of every subcommand with a bad path or
value run in-process through :func:`enclose.cli.main`, which the executable only calls.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from enclose.cli import main

ROOT = Path(__file__).resolve().parents[1]
COPTER = ROOT / "configs" / "companion" / "fake-arducopter.toml"
SCENARIO = ROOT / "configs" / "scenarios" / "arducopter-maneuvering.toml"
CASE = ROOT / "configs" / "cases" / "case1.toml"
GOLDEN = ROOT / "tests" / "data" / "golden" / "companion.tlog"


@pytest.fixture
def files(tmp_path):
    """Paths a user may get wrong: a folder, a plain file, a non-UTF-8 file, bad TOML, bad values."""
    folder = tmp_path / "folder"
    folder.mkdir()
    plain = tmp_path / "plain.txt"
    plain.write_text("not a folder\n")
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(b"description = \"caf\xe9\"\n")
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[link\nconnect = \n")
    text = COPTER.read_text()

    def variant(name: str, old: str, new: str) -> Path:
        assert old in text
        path = tmp_path / name
        path.write_text(text.replace(old, new, 1))
        return path

    return {
        "folder": folder, "plain": plain, "latin1": latin1, "bad_toml": bad_toml,
        "missing": tmp_path / "missing.toml",
        "rd_tiny": variant("rd_tiny.toml", "constant_m = 35.0", "constant_m = 1e-300"),
        "rd_huge": variant("rd_huge.toml", "constant_m = 35.0", "constant_m = 1e300"),
        "rd_term": variant("rd_term.toml", "constant_m = 35.0",
                           "constant_m = 35.0\nterms = [{ omega_rad_s = 1.0, sin_m = 40.0 }]"),
        "rate0": variant("rate0.toml", "position_rate_hz = 20.0", "position_rate_hz = 0"),
        "rate_high": variant("rate_high.toml", "position_rate_hz = 20.0", "position_rate_hz = 1000"),
        "speed": variant("speed.toml", "speed_m_s = 8.0", "speed_m_s = 1e9"),
        "escape": variant("escape.toml", "[reference]", '[log]\nfolder = "../../../x"\n\n[reference]'),
        "absolute": variant("absolute.toml", "[reference]", '[log]\nfolder = "/tmp/x"\n\n[reference]'),
    }


def _one_line(stderr: str, code: int, *names: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2, f"exit status {code}: {stderr}"
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1, f"expected one line on stderr, got {lines}"
    for name in names:
        assert name in lines[0], f"{name!r} not named in {lines[0]!r}"
    return lines[0]


# ----------------------------------------------------------------------------------------------------
# The table: real processes
# ----------------------------------------------------------------------------------------------------

# Two rows as the real executable: a config file and an output folder refused by the process a user
# starts (the interpreter's own exit status and stderr); the table's other rows run in-process below.
TABLE = [
    (["run", "{latin1}"], ["{latin1}", "UTF-8"]),
    (["replay", str(GOLDEN), "--out", "{plain}"], ["--out", "not a folder"]),
]


@pytest.mark.parametrize("argv, names", TABLE, ids=[" ".join(a[:1] + a[-2:])[:60] for a, _ in TABLE])
def test_each_mistake_of_the_table_is_one_line_and_exit_2(files, tmp_path, argv, names):
    fill = {k: str(v) for k, v in files.items()}
    argv = [a.format(**fill) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "enclose", *argv], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    _one_line(proc.stderr, proc.returncode, *[n.format(**fill) for n in names])
    assert not (tmp_path / "runs").exists(), "a refused run left a record behind"


# ----------------------------------------------------------------------------------------------------
# Every subcommand with a bad path or value: in-process
# ----------------------------------------------------------------------------------------------------

CASES = [
    # run: the rows of the original table
    (["run", "{folder}"], ["{folder}", "folder"]),
    (["run", str(COPTER), "--no-record", "--connect", "udpout:no-such-host.invalid:24000"],
     ["no-such-host.invalid", "resolve"]),
    (["run", str(COPTER), "--no-record", "--connect", "/dev/null"], ["/dev/null", "serial"]),
    (["run", str(COPTER), "--no-record", "--connect", "udpin:127.0.0.1:9", "--latency",
      "{folder}"], ["--latency", "folder"]),
    (["run", "{missing}"], ["{missing}", "no such"]),
    (["run", "{bad_toml}"], ["{bad_toml}", "TOML"]),
    (["run", "{rd_tiny}"], ["constant_m", ">= 1", "<= 100000 m"]),
    (["run", "{rd_huge}"], ["constant_m", ">= 1", "<= 100000 m"]),
    (["run", "{escape}"], ["folder", "../../../x"]),
    # run
    (["run", "{rate0}"], ["position_rate_hz", "> 0", "<= 100 Hz"]),
    (["run", "{rate_high}"], ["position_rate_hz", "<= 100 Hz"]),
    (["run", "{speed}"], ["speed_m_s", "<= 200 m/s"]),
    (["run", "{rd_term}"], ["r_d falls to", "1 m to 100000 m"]),
    (["run", "{absolute}"], ["folder", "/tmp/x"]),
    (["run", str(COPTER), "--out", "{plain}"], ["--out", "not a folder"]),
    (["run", str(COPTER), "--no-record", "--csv", "{folder}"], ["--csv", "folder"]),
    (["run", str(COPTER), "--no-record", "--log", "{plain}/events.log"], ["--log", "not a folder"]),
    (["run", str(COPTER), "--wall-seconds", "-1"], ["--wall-seconds"]),
    (["run", str(COPTER), "--wall-seconds", "nan"], ["--wall-seconds"]),
    (["run", str(COPTER), "--connect", "bogus"], ["bogus"]),
    (["run", str(COPTER), "--connect", "tcp:127.0.0.1:99999"], ["port 99999"]),
    (["run", str(COPTER), "--no-record", "--connect", "tcp:no-such-host.invalid:5760"],
     ["no-such-host.invalid"]),
    (["run", str(COPTER), "--no-record", "--connect", "{folder}/tty"], ["{folder}/tty"]),
    (["run"], ["CONFIG"]),
    (["run", str(COPTER), "--wall-seconds", "soon"], ["--wall-seconds", "soon"]),
    # replay
    (["replay", "{missing}"], ["{missing}", "no such"]),
    (["replay", "{folder}"], ["{folder}", "folder"]),
    (["replay", "{plain}"], ["{plain}", "not a telemetry log"]),
    (["replay", str(GOLDEN), "{missing}"], ["{missing}", "no such"]),
    (["replay", str(GOLDEN), "{folder}"], ["{folder}", "folder"]),
    (["replay", str(GOLDEN), "{latin1}"], ["UTF-8"]),
    (["replay", str(GOLDEN), "{rd_huge}"], ["constant_m"]),
    (["replay", str(GOLDEN), "--csv", "{folder}"], ["--csv", "folder"]),
    (["replay", str(GOLDEN), "--out", "{plain}/figures"], ["--out", "not a folder"]),
    (["replay", str(GOLDEN), "--vehicle-sysid", "0"], ["--vehicle-sysid", "1..255"]),
    (["replay", str(GOLDEN), "--engaged", "sometimes"], ["--engaged", "sometimes"]),
    # sim
    (["sim", "{missing}"], ["{missing}", "no such"]),
    (["sim", "{folder}"], ["{folder}", "folder"]),
    (["sim", "{latin1}"], ["UTF-8"]),
    (["sim", str(CASE), "--out", "{plain}"], ["--out", "not a folder"]),
    (["sim", str(CASE), "--csv", "{folder}"], ["--csv", "folder"]),
    (["sim", str(CASE), "--dt", "0"], ["--dt"]),
    (["sim", str(CASE), "--sim-seconds", "-5"], ["--sim-seconds"]),
    (["sim", str(CASE), "--law", "nope"], ["--law", "nope"]),
    # bench
    (["bench", "--steps", "5"], ["--steps"]),
    (["bench", "{missing}"], ["{missing}"]),
    # fake-autopilot
    (["fake-autopilot", "{missing}", "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9"],
     ["{missing}"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "bogus"],
     ["--listen", "bogus"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9",
      "--speedup", "0"], ["--speedup"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9",
      "--no-record"], ["--no-record", "--out"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9",
      "--out", "{plain}"], ["--out", "not a folder"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arduplane", "--listen", "tcpin:127.0.0.1:9"],
     ["copter", "arduplane"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "betaflight", "--listen", "tcpin:127.0.0.1:9"],
     ["--profile", "betaflight"]),
    # target
    (["target", "{missing}", "--connect", "udpout:127.0.0.1:9", "--origin=0,0,0"], ["{missing}"]),
    (["target", str(SCENARIO), "--connect", "bogus", "--origin=0,0,0"], ["--connect", "bogus"]),
    (["target", str(SCENARIO), "--connect", "udpout:no-such-host.invalid:9", "--origin=0,0,0"],
     ["--connect", "no-such-host.invalid"]),
    (["target", str(SCENARIO), "--connect", "udpout:127.0.0.1:9", "--origin=abc"], ["--origin"]),
    (["target", str(SCENARIO), "--connect", "udpout:127.0.0.1:9", "--origin=0,0,0",
      "--target-sysid", "300"], ["--target-sysid"]),
    (["target", str(SCENARIO), "--connect", "udpout:127.0.0.1:9", "--origin=0,0,0", "--rate",
      "0"], ["--rate"]),
    # demo, sweep
    (["demo", "--speedup", "0"], ["--speedup"]),
    (["demo", "--sim-seconds", "-3"], ["--sim-seconds"]),
    (["demo", "--out", "{plain}"], ["--out", "not a folder"]),
    (["sweep", "{missing}"], ["{missing}"]),
    (["sweep", "{folder}"], ["{folder}", "folder"]),
    (["sweep", "--n", "0"], ["--n"]),
    (["sweep", "--out", "{plain}", "--n", "1"], ["--out", "not a folder"]),
    # no command at all
    (["fly"], ["fly"]),
]

# The spellings the one convention replaced (config positional, outputs in --out DIR, simulated and wall
# seconds named apart): each is refused in one line that names what replaced it, before anything runs.
REMOVED = [
    (["run", "--config", str(COPTER)], ["--config", "removed", "enclose run CONFIG"]),
    (["run", str(COPTER), "--log-dir", "{folder}"], ["--log-dir", "removed", "--out DIR"]),
    (["run", str(COPTER), "--duration", "5"], ["--duration", "removed", "--wall-seconds S"]),
    (["sim", str(CASE), "--plot", "{folder}"], ["--plot", "removed", "--out DIR"]),
    (["sim", str(CASE), "--duration", "5"], ["--duration", "removed", "--sim-seconds S"]),
    (["replay", str(GOLDEN), "--config", str(COPTER)], ["--config", "removed", "enclose replay LOG CONFIG"]),
    (["replay", str(GOLDEN), "--plot", "{folder}"], ["--plot", "removed", "--out DIR"]),
    (["identify", str(GOLDEN), "--config", str(COPTER)], ["--config", "removed", "LOG CONFIG"]),
    (["tune", "--config", str(COPTER)], ["--config", "removed", "enclose tune CONFIG"]),
    (["bench", "--case", str(CASE)], ["--case", "removed", "enclose bench CASE"]),
    (["fake-autopilot", "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9", "--scenario",
      str(SCENARIO)], ["--scenario", "removed", "enclose fake-autopilot SCENARIO"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9",
      "--report", "{folder}/r.json"], ["--report", "removed", "report.json in --out DIR"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9",
      "--log-dir", "{folder}"], ["--log-dir", "removed", "--out DIR"]),
    (["fake-autopilot", str(SCENARIO), "--profile", "arducopter", "--listen", "tcpin:127.0.0.1:9",
      "--duration", "5"], ["--duration", "removed", "--sim-seconds S"]),
    (["target", "--scenario", str(SCENARIO), "--connect", "udpout:127.0.0.1:9", "--origin=0,0,0"],
     ["--scenario", "removed", "enclose target SCENARIO"]),
    (["target", str(SCENARIO), "--connect", "udpout:127.0.0.1:9", "--origin=0,0,0", "--duration=5"],
     ["--duration", "removed", "--sim-seconds S"]),
    (["target", str(SCENARIO), "--connect", "udpout:127.0.0.1:9", "--origin=0,0,0", "--sysid", "2"],
     ["--sysid", "removed", "--target-sysid N"]),
    (["demo", "--duration", "5"], ["--duration", "removed", "--sim-seconds S"]),
    (["demo", "--config", str(COPTER)], ["--config", "removed", "enclose demo SCENARIO CONFIG"]),
]


@pytest.fixture
def keep_signal_handlers():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


@pytest.mark.parametrize("argv, names", CASES, ids=[" ".join(a)[:70] for a, _ in CASES])
def test_every_subcommand_refuses_a_bad_path_or_value_in_one_line(files, tmp_path, monkeypatch, capsys,
                                                                  keep_signal_handlers, argv, names):
    monkeypatch.chdir(tmp_path)  # anything a refused command wrongly wrote would land here
    fill = {k: str(v) for k, v in files.items()}
    argv = [a.format(**fill) for a in argv]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    captured = capsys.readouterr()
    line = _one_line(captured.err, code, *[n.format(**fill) for n in names])
    assert line.startswith("enclose"), line
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("argv, names", REMOVED, ids=[" ".join(a)[:70] for a, _ in REMOVED])
def test_a_removed_spelling_is_refused_naming_its_replacement(files, tmp_path, monkeypatch, capsys,
                                                              argv, names):
    monkeypatch.chdir(tmp_path)
    fill = {k: str(v) for k, v in files.items()}
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(SystemExit) as exc:
        main([a.format(**fill) for a in argv])
    line = _one_line(capsys.readouterr().err, exc.value.code, *names)
    assert line.startswith(f"enclose {argv[0]}: error: "), line
    assert sorted(p.name for p in tmp_path.rglob("*")) == before, "a refused command wrote something"

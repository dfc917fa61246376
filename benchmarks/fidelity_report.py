"""The fake autopilot against real SITL: fidelity, identification and prediction tables.

    python benchmarks/fidelity_report.py [--data tests/data/sitl] [--runs 1] [--speedup 10]
                                         [--no-predict] [--json-out FILE]

For each profile (arduplane, arducopter, px4) with a recording in ``--data`` (a folder per profile
holding ``companion.tlog``, ``config.toml`` and ``metrics.json``: the trimmed copies in tests/data/sitl,
or the full recordings' ``companion/`` folders laid out the same way):

1. fidelity: the recorded setpoints flown open loop through the vehicle model before calibration
   (sim.fidelity.UNCALIBRATED) and after (configs/scenarios/sitl-PROFILE-recorded.toml), over the entry
   (3-25 s after the first setpoint) and the steady engagement (25 s to the end): RMS error of the
   lateral acceleration against the recorded RMS, gain, best-aligning lag, mean speed;
2. identification: ``companion.identify`` on the recording and on each model's open-loop response;
3. prediction (unless ``--no-predict``): ``--runs`` closed-loop engagements of the fake with the
   recorded scenario and the recording's companion config (enclose fake-autopilot + enclose run
   --engage on loopback at ``--speedup``), scored as the recording was (ground truth, RMS |rho| over
   the last half, settle = first time after which |rho| < 2 m holds), beside the recorded figures; and
   ``companion.identify`` on each run's recording by the fake (``fake-PROFILE.tlog``).

``--json-out`` writes the numbers as one JSON object (per profile: real, fake_before, fake_after,
params, fidelity, prediction).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.identify import fit_response, lateral_series  # noqa: E402
from companion.tlog import scan_tlog  # noqa: E402
from sim.fidelity import UNCALIBRATED, load_recording, replay_open_loop  # noqa: E402
from sim.loopback import record_engagement  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

PROFILES = ("arduplane", "arducopter", "px4")
KEYS = ("gain", "lag_s", "delay_s", "fit_rms_m_s2", "samples", "speed_m_s")


def _fit(series_t, command, response, speed) -> dict:
    f = fit_response(series_t, command, response, speed_m_s=float(np.median(speed)), skip_s=25.0)
    return {k: getattr(f, k) for k in KEYS}


def _identify_models(path: Path, params: dict) -> dict:
    """identify on the recording, and on each model's open-loop response to the same commands."""
    series = lateral_series(scan_tlog(path))
    out = {"real": _fit(series.t_s, series.command_m_s2, series.response_m_s2, series.speed_m_s)}
    rec = load_recording(path)
    t0, t1 = rec.span_s
    for name, p in params.items():
        r = replay_open_loop(rec, p, start_s=t0 + 0.5, end_s=t1 - 0.5)
        keep = (series.t_s >= r.t_s[0]) & (series.t_s <= r.t_s[-1])
        model = np.interp(series.t_s[keep], r.t_s, r.model_m_s2)
        out[name] = _fit(series.t_s[keep], series.command_m_s2[keep], model, series.speed_m_s[keep])
    return out


def _fidelity(path: Path, params: dict) -> dict:
    rec = load_recording(path)
    t0, t1 = rec.span_s
    out = {}
    for name, p in params.items():
        for window, (a, b) in (("entry", (t0 + 3.0, t0 + 25.0)), ("steady", (t0 + 25.0, t1 - 1.0))):
            out[f"{name}/{window}"] = replay_open_loop(rec, p, start_s=a, end_s=b).as_dict()
    return out


def score_truth(truth_csv: Path, duration_s: float, band_m: float = 2.0) -> dict:
    """The recordings' scoring on a fake run's truth.csv: RMS |rho| over the last half, settle time."""
    with open(truth_csv, newline="") as fh:
        rows = [(float(r["t_s"]), float(r["rho_m"])) for r in csv.DictReader(fh)]
    t = np.array([r[0] for r in rows])
    rho = np.array([r[1] for r in rows])
    last = t >= duration_s / 2.0
    outside = np.flatnonzero(np.abs(rho) >= band_m)
    settle = float(t[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(t) else (
        float(t[0]) if not len(outside) else None)
    return {"rms_abs_rho_last_half_m": float(np.sqrt(np.mean(rho[last] ** 2))),
            "max_abs_rho_last_half_m": float(np.max(np.abs(rho[last]))), "settle_time_s": settle}


def _predict(profile: str, data: Path, runs: int, speedup: float, work: Path) -> dict:
    scenario = ROOT / "configs" / "scenarios" / f"sitl-{profile}-recorded.toml"
    duration = load_scenario(scenario).run.duration_s
    results = []
    for k in range(runs):
        run_dir = work / f"{profile}-{k}"
        record_engagement(run_dir / "record", duration, speedup, log_dir=None, profile=profile,
                                 scenario=scenario, companion_config=data / profile / "config.toml",
                                 truth_dir=run_dir / "fake")
        score = score_truth(run_dir / "fake" / "truth.csv", duration)
        # the fake's own recording: its receipt of each setpoint is on its clock, without the link's
        # latency that the companion's record times carry (ten times as long at a speed-up of 10)
        series = lateral_series(scan_tlog(run_dir / "fake" / f"fake-{profile}.tlog"))
        f = fit_response(series.t_s, series.command_m_s2, series.response_m_s2,
                         speed_m_s=float(np.median(series.speed_m_s)))
        score["identify"] = {k2: getattr(f, k2) for k2 in KEYS}
        results.append(score)
    return {"runs": results, "recorded": json.loads((data / profile / "metrics.json").read_text())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT / "tests" / "data" / "sitl")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--no-predict", action="store_true")
    ap.add_argument("--json-out", type=Path)
    args = ap.parse_args()
    report = {}
    print("fidelity: recorded setpoints flown open loop through the model (lateral acceleration)")
    print(f"{'profile':<11} {'model':<7} {'window':<7} {'RMS err':>8} {'rec RMS':>8} {'err %':>6} "
          f"{'gain':>6} {'lag s':>6} {'v model':>8} {'v rec':>6}")
    for profile in PROFILES:
        path = args.data / profile / "companion.tlog"
        if not path.is_file():
            continue
        after = load_scenario(ROOT / "configs" / "scenarios" / f"sitl-{profile}-recorded.toml").vehicle_params
        params = {"before": UNCALIBRATED[profile], "after": after}
        fid = _fidelity(path, params)
        for key, r in fid.items():
            model, window = key.split("/")
            err, rec_rms = r["rms_error_m_s2"], r["recorded_rms_m_s2"]
            print(f"{profile:<11} {model:<7} {window:<7} {err:8.3f} {rec_rms:8.3f} "
                  f"{100 * err / rec_rms:6.1f} {r['gain']:6.3f} "
                  f"{r['best_lag_s']:+6.2f} {r['model_speed_m_s']:8.2f} {r['recorded_speed_m_s']:6.2f}")
        ident = _identify_models(path, params)
        report[profile] = {"real": ident["real"], "fake_before": ident["before"],
                           "fake_after": ident["after"], "params": dataclasses.asdict(after), "fidelity": fid}
    print("\nidentify (gain K, lag, delay of the lateral response; steady engagement, 25 s on)")
    print(f"{'profile':<11} {'source':<12} {'gain':>6} {'lag s':>6} {'delay s':>8} {'fit RMS':>8}")
    for profile, r in report.items():
        for name in ("real", "fake_before", "fake_after"):
            f = r[name]
            print(f"{profile:<11} {name:<12} {f['gain']:6.3f} {f['lag_s']:6.3f} {f['delay_s']:8.3f} "
                  f"{f['fit_rms_m_s2']:8.3f}")
    if not args.no_predict:
        print(f"\nprediction: the fake with the recorded scenario and config, {args.runs} run(s) at "
              f"{args.speedup:g}x, ground truth")
        print(f"{'profile':<11} {'recorded RMS':>12} {'fake RMS':>18} {'ratio':>6} {'rec settle':>10} "
              f"{'fake settle':>16}   identify on the fake run (gain/lag/delay)")
        with tempfile.TemporaryDirectory(prefix="fidelity-") as tmp:
            for profile in report:
                pred = _predict(profile, args.data, args.runs, args.speedup, Path(tmp))
                report[profile]["prediction"] = pred
                rec = pred["recorded"]
                rms = [r["rms_abs_rho_last_half_m"] for r in pred["runs"]]
                st = [r["settle_time_s"] for r in pred["runs"]]
                ids = " ".join(f"{r['identify']['gain']:.2f}/{r['identify']['lag_s']:.3f}/"
                               f"{r['identify']['delay_s']:.3f}" for r in pred["runs"])
                st_text = ",".join("-" if s is None else f"{s:.1f}" for s in st)
                rec_rms = rec["rms_abs_rho_last_half_m"]
                print(f"{profile:<11} {rec_rms:12.3f} "
                      f"{min(rms):8.3f}-{max(rms):<8.3f} {np.median(rms) / rec_rms:6.2f} "
                      f"{rec['settle_time_s']:10.1f} {st_text:>16}   {ids}")
    if args.json_out:
        args.json_out.write_text(json.dumps(report, indent=1))
        print(f"\nwrote {args.json_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The two PX4 edges on the same scenario: ground truth of ``enclose run --backend pymavlink|mavsdk``.

Each run: ``enclose fake-autopilot --profile px4`` on the PX4 maneuvering-target scenario (100 s of
simulated time at 5x, in lockstep so that a busy host does not change the loop flown) with two TCP ports,
the vehicle link on the first and the internal target read from the second (the mavsdk backend takes the
target from its own link; the pymavlink one is given the same, with ``[target] link = "target"`` so that
it ignores the copy the fake also sends on the vehicle link, which MAVSDK does not pass on), and
``enclose run configs/companion/fake-px4.toml --backend B --engage`` against it. Printed per run:
the fake's report (settle time, RMS |rho| after 20 s, max |rho|) and whether ``enclose replay`` of the
companion's record reproduces its setpoints; then the median and range per backend.

    python benchmarks/compare_backends.py                 # 5 runs of each backend
    python benchmarks/compare_backends.py --runs 3 mavsdk
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.loopback import free_port, stop_processes, wait_tcp_listening  # noqa: E402

SCENARIO = ROOT / "configs" / "scenarios" / "px4-maneuvering.toml"
CONFIG = ROOT / "configs" / "companion" / "fake-px4.toml"
SPEEDUP = 5.0


def one_run(backend: str, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    config = out / "fake-px4-target-link.toml"
    text = CONFIG.read_text()
    assert 'link = "any"' in text
    text = text.replace('link = "any"', 'link = "target"', 1)
    # [target] link = "target" needs a target link in the file; the command line gives the real one.
    config.write_text(text.replace("[link]\n", '[link]\ntarget_connect = "tcp:127.0.0.1:1"\n', 1))
    enclose = [sys.executable, "-m", "enclose"]
    vehicle_port, target_port = free_port(), free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    files = [open(out / "fake.err", "w"), open(out / "companion.err", "w")]
    procs: list[subprocess.Popen] = []
    try:
        fake = subprocess.Popen(enclose + [
            "fake-autopilot", "--profile", "px4", "--listen", f"tcpin:127.0.0.1:{vehicle_port}",
            "--listen", f"tcpin:127.0.0.1:{target_port}", str(SCENARIO),
            "--speedup", f"{SPEEDUP:g}", "--lockstep", "--out", str(out), "--no-record"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=files[0], start_new_session=True)
        procs.append(fake)
        if not (wait_tcp_listening(vehicle_port, 10.0) and wait_tcp_listening(target_port, 10.0)):
            raise RuntimeError(f"the fake autopilot did not start; see {out / 'fake.err'}")
        companion = subprocess.Popen(enclose + [
            "run", str(config), "--backend", backend,
            "--connect", f"tcp:127.0.0.1:{vehicle_port}", "--target-connect", f"tcp:127.0.0.1:{target_port}",
            "--engage", "--quiet",
            "--out", str(out / "record")],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=files[1], start_new_session=True)
        procs.append(companion)
        deadline = time.monotonic() + 300.0
        while fake.poll() is None:
            if companion.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the companion stopped early or the run hung; see {out}")
            time.sleep(0.2)
        os.killpg(companion.pid, signal.SIGINT)
        companion.wait(10.0)
    finally:
        stop_processes(procs, files)
    report = json.loads((out / "report.json").read_text())
    from enclose.cli import main

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        main(["replay", str(out / "record" / "companion.tlog"), "--json"])
    replayed = json.loads(text.getvalue())
    report["replay_exact"] = (replayed["setpoints_recorded"] > 0
                              and replayed["setpoints_matched"] == replayed["setpoints_recorded"]
                              and replayed["max_setpoint_rel_diff"] == 0.0)
    report["setpoints"] = replayed["setpoints_recorded"]
    return report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("backends", nargs="*", default=["pymavlink", "mavsdk"], help="pymavlink, mavsdk")
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    if set(args.backends) - {"pymavlink", "mavsdk"} or args.runs < 1:
        ap.error("backends are pymavlink and mavsdk; --runs is at least 1")
    base = Path(tempfile.mkdtemp(prefix="enclose-backends-"))
    results: dict[str, list[dict]] = {}
    print("| backend | run | settle (s) | RMS abs(rho) after 20 s (m) | max abs(rho) (m) | setpoints | "
          "replay exact |")
    print("| --- | --- | --- | --- | --- | --- | --- |", flush=True)
    for backend in args.backends:
        for run in range(1, args.runs + 1):
            r = one_run(backend, base / f"{backend}-{run}")
            results.setdefault(backend, []).append(r)
            settle = "-" if r["settle_time_s"] is None else f"{r['settle_time_s']:.2f}"
            print(f"| {backend} | {run} | {settle} | {r['rho_rms_m']:.3f} | {r['rho_max_m']:.3f} | "
                  f"{r['setpoints']} | {'yes' if r['replay_exact'] else 'NO'} |", flush=True)
    for backend, rs in results.items():
        settles = [r["settle_time_s"] for r in rs if r["settle_time_s"] is not None]
        rms = [r["rho_rms_m"] for r in rs]
        print(f"{backend}: settle median {statistics.median(settles):.2f} s "
              f"({min(settles):.2f}-{max(settles):.2f}, {len(settles)}/{len(rs)} settled), RMS median "
              f"{statistics.median(rms):.3f} m ({min(rms):.3f}-{max(rms):.3f})" if settles else
              f"{backend}: no run settled")
    print(f"runs in {base}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Link probes: the fake ArduCopter and ``enclose run`` through a faulty UDP link, with hostile senders.

Each probe flies the maneuvering-target scenario (60 s of simulated time at 10x unless told otherwise)
with the fake autopilot pushing to a :class:`sim.link_faults.FaultyProxy` and the companion listening
behind it, and prints one line: setpoints sent, setpoints that reached a hostile sender, the law's rate
(mean over the run, busiest second), the ground truth (settle time, RMS |rho| after 20 s) and the
companion's drop counters (its exit summary).

    python benchmarks/link_probes.py                 # every probe
    python benchmarks/link_probes.py impostor loss   # some of them
    python benchmarks/link_probes.py --seeds 5 loss  # 20 % loss over seeds 1..5

Probes: impostor (a second sender claiming system 1 / component 1, positions 283 m off), signed-impostor
(the same signed with an unknown key, both links signed), target-impostor (a second sender as system 2,
500 m away), jump (a forged copy of every position 10 km away, 25 ms after it), flood (nine forged
positions between two real ones), garbage (~500 random datagrams per second), loss (20 % of datagrams
lost each way), dupreorder (30 % duplicated and 30 % reordered), signing (both links signed),
wrong-key (the companion's key is not the autopilot's).
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.link_faults import Faults, config_with_link_keys, run_probe, write_key  # noqa: E402
from sim.loopback import ROOT, free_port  # noqa: E402

KEY = bytes(range(1, 33))
UNKNOWN_KEY = bytes(range(101, 133))
CONFIG = ROOT / "configs" / "companion" / "fake-arducopter.toml"


def _signed_setup(work: Path, companion_key: bytes, fake_key: bytes) -> dict:
    """Both links signed: the vehicle link through the proxy, and a second link carrying the target."""
    target_port = free_port(socket.SOCK_DGRAM)
    ckey = write_key(work / "companion.key", companion_key)
    fkey = write_key(work / "fake.key", fake_key)
    path = config_with_link_keys(CONFIG, work / "signed.toml", signing_key_file=ckey,
                                 target_signing_key_file=ckey,
                                 target_connect=f"udpin:127.0.0.1:{target_port}")
    text = Path(path).read_text().replace('link = "any"', 'link = "target"')
    Path(path).write_text(text)
    return {"companion_config": path, "fake_key": fkey,
            "fake_listen_extra": (f"udpout:127.0.0.1:{target_port}",)}


def probe(name: str, work: Path, seed: int, duration_s: float, speedup: float) -> dict:
    out = work / f"{name}-{seed}"
    out.mkdir(parents=True, exist_ok=True)
    kw: dict = {"duration_s": duration_s, "speedup": speedup}
    if name == "impostor":
        kw["hostile"] = ({"kind": "autopilot", "offset_m": 283.0, "rate_hz": 100.0},)
    elif name == "signed-impostor":
        kw.update(_signed_setup(out, KEY, KEY))
        kw["hostile"] = ({"kind": "autopilot", "offset_m": 283.0, "rate_hz": 100.0,
                          "signing_key": UNKNOWN_KEY},)
    elif name == "target-impostor":
        kw["hostile"] = ({"kind": "target", "system_id": 2, "offset_m": 500.0, "rate_hz": 50.0},)
    elif name == "jump":
        kw["faults"] = Faults(jump_m=10_000.0, seed=seed)
    elif name == "flood":
        kw["faults"] = Faults(flood=9, seed=seed)
    elif name == "garbage":
        kw["hostile"] = ({"kind": "garbage", "rate_hz": 500.0, "seed": seed},)
    elif name == "loss":
        kw["faults"] = Faults(loss=0.2, seed=seed)
    elif name == "dupreorder":
        kw["faults"] = Faults(duplicate=0.3, reorder=0.3, seed=seed)
    elif name == "signing":
        kw.update(_signed_setup(out, KEY, KEY))
    elif name == "wrong-key":
        kw.update(_signed_setup(out, KEY, UNKNOWN_KEY))
    else:
        raise SystemExit(f"unknown probe {name!r}")
    result = run_probe(out, **kw)
    result.pop("events")
    return result


def line(name: str, seed: int, r: dict) -> str:
    rep, rate, counts = r["report"], r["law_rate"], r["counts"]
    to_hostile = sum(h["setpoints_received"] for h in r["hostile"])
    heard = sum(sum(h["received"].values()) for h in r["hostile"])

    def f(x, fmt):
        return format(x, fmt) if isinstance(x, int | float) else "-"

    dropped = " ".join(f"{k} {v}" for k, v in counts.items() if v) or "none"
    return (f"{name:<16} seed {seed}  setpoints {f(r['setpoints'], 'd'):>5}  to hostile {to_hostile} "
            f"(frames {heard})  law {f(rate['mean_hz'], '5.1f')} Hz mean, {f(rate['max_1s_hz'], '3.0f')} "
            f"busiest s  settle {f(rep.get('settle_time_s'), '5.1f')} s  "
            f"RMS {f(rep.get('rho_rms_m'), '5.2f')} m (own view after 40 s {f(r['own_rms_m'], '4.2f')} m)  "
            f"dropped: {dropped}")


ALL = ("impostor", "signed-impostor", "target-impostor", "jump", "flood", "garbage", "loss", "dupreorder",
       "signing", "wrong-key")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("probes", nargs="*", default=list(ALL), help=f"some of: {', '.join(ALL)}")
    parser.add_argument("--seeds", type=int, default=1, help="run each probe with seeds 1..N (default 1)")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    parser.add_argument("--speedup", type=float, default=10.0, help="simulated seconds per wall second")
    parser.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON too")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.out) if args.out else Path(tmp)
        results = []
        for name in args.probes:
            for seed in range(1, args.seeds + 1):
                r = probe(name, work, seed, args.duration, args.speedup)
                print(line(name, seed, r), flush=True)
                results.append({"probe": name, "seed": seed, **r})
        if args.json:
            print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

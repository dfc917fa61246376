"""Fuzz the companion's input path at length (a benchmark, not a test): ``--frames`` hostile frames.

Five companions (the shipped fake-autopilot configurations of ArduCopter, ArduPlane and PX4, and PX4 /
ArduCopter with an ADS-B / FOLLOW_TARGET target) each fly a vehicle about a target (:class:`sim.fuzz.FuzzRig`:
real link decoding, ``Companion.handle`` and ``tick``, every sent message packed and checked) while they
are fed, per 50 ms of vehicle time, the valid traffic, eight mutated frames of the message types the
companion reads (:func:`sim.fuzz.mutate`) and one datagram of random bytes; now and then a burst of
garbage. Printed: frames fed, frames per second, exceptions escaping the handling, messages with a
non-finite field or a setpoint beyond its limits, and the setpoints sent. Exit status 1 if any
exception or bad setpoint was seen.

Usage: ``python benchmarks/fuzz_inputs.py [--frames 1000000] [--seed 0]``
"""

from __future__ import annotations

import argparse
import random
import sys
import time
import traceback
from pathlib import Path

from companion.companion_config import load_companion_config
from sim.fuzz import FuzzRig, SetpointViolation, mutate, sample_frames

ROOT = Path(__file__).resolve().parents[1]
RIGS = (("arducopter", None), ("arduplane", None), ("px4", None), ("px4", "adsb"),
        ("arducopter", "follow_target"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000, help="frames to feed in all (default 1e6)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    seeds = list(sample_frames().values())
    rigs = []
    for profile, form in RIGS:
        rig = FuzzRig(load_companion_config(ROOT / "configs" / "companion" / f"fake-{profile}.toml"),
                      target_form=form)
        rig.drive(40)
        rigs.append(rig)
    exceptions, violations, shown = 0, 0, 0
    fed = 0
    start = time.perf_counter()
    next_report = start + 10.0
    for index, rig in enumerate(rigs):
        while fed < (index + 1) * args.frames // len(rigs):
            before = rig.frames
            try:
                rig.drive(1)
                for _ in range(8):
                    rig.feed(mutate(rng.choice(seeds), rng))
                rig.feed(rng.randbytes(rng.randrange(1, 280)))
                if rng.random() < 0.01:
                    for _ in range(rng.randrange(10, 100)):
                        rig.feed(rng.randbytes(rng.randrange(1, 64)))
            except SetpointViolation as exc:
                violations += 1
                if shown < 5:
                    shown += 1
                    print(f"bad setpoint ({RIGS[index]}): {exc}", file=sys.stderr)
            except Exception:
                exceptions += 1
                if shown < 5:
                    shown += 1
                    traceback.print_exc()
            fed += rig.frames - before
            if time.perf_counter() >= next_report:
                next_report += 10.0
                print(f"  {fed:,} frames, {fed / (time.perf_counter() - start):,.0f} frames/s", flush=True)
    wall = time.perf_counter() - start
    setpoints = sum(r.check.setpoints for r in rigs)
    bad = sum(r.link.bad_messages for r in rigs)
    print(f"frames {fed:,} in {wall:.1f} s: {fed / wall:,.0f} frames/s; exceptions {exceptions}; "
          f"non-finite or out-of-limit messages {violations}; setpoints sent {setpoints:,}; "
          f"bad frames dropped by the link {bad:,}")
    return 1 if exceptions or violations else 0


if __name__ == "__main__":
    sys.exit(main())

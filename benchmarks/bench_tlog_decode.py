"""Decoding speed of the generated tlog decoder against pymavlink's own (a benchmark, not a test).

    python benchmarks/bench_tlog_decode.py [--repeats 7] [--passes 20] [LOG ...]

Decodes every record of each log (default: the recorded logs under ``tests/data/``) from one index
(:func:`companion.tlog.scan_tlog`, made once, not timed), ``--passes`` times per repeat, two ways:

* generated: :meth:`TlogIndex.messages` with the generated decoders (what the readers use);
* pymavlink: the same with ``BY_PYMAVLINK``, ``MAVLink.decode`` frame by frame.

Both make the same messages (``tests/test_tlog_decode.py`` checks it type by type). Each decoder is
used once before the timing (the generated one checks itself against pymavlink then). Prints, per log
and for all together, the median over ``--repeats`` of the messages per second and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.tlog import BY_PYMAVLINK, GENERATED, Decoders, TlogIndex, scan_tlog  # noqa: E402


def decode_seconds(index: TlogIndex, decoders: Decoders, passes: int) -> float:
    start = time.perf_counter()
    for _ in range(passes):
        for _entry in index.messages(decoders=decoders):
            pass
    return time.perf_counter() - start


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="*", type=Path, help="telemetry logs (default: tests/data/**/*.tlog)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--passes", type=int, default=20, help="decodings of each log per repeat (default 20)")
    args = ap.parse_args()
    paths = args.logs or sorted((ROOT / "tests" / "data").rglob("*.tlog"))
    indexes = [scan_tlog(p) for p in paths]
    for index in indexes:  # the decoders are made (and the generated ones checked) before the timing
        decode_seconds(index, GENERATED, 1)
        decode_seconds(index, BY_PYMAVLINK, 1)
    times = {id(ix): ([], []) for ix in indexes}
    for _ in range(args.repeats):
        for index in indexes:  # interleaved, so that a change of the machine's load hits both alike
            ours, theirs = times[id(index)]
            ours.append(decode_seconds(index, GENERATED, args.passes))
            theirs.append(decode_seconds(index, BY_PYMAVLINK, args.passes))
    print(f"{'log':44s} {'messages':>8s} {'generated msg/s':>16s} {'pymavlink msg/s':>16s} {'ratio':>6s}")
    total = [0, [0.0] * args.repeats, [0.0] * args.repeats]
    for path, index in zip(paths, indexes):
        n = int(index.known.sum()) * args.passes
        ours, theirs = times[id(index)]
        g, p = n / statistics.median(ours), n / statistics.median(theirs)
        name = str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)
        print(f"{name:44s} {n // args.passes:8d} {g:16,.0f} {p:16,.0f} {g / p:5.2f}x")
        total[0] += n
        total[1] = [a + b for a, b in zip(total[1], ours)]
        total[2] = [a + b for a, b in zip(total[2], theirs)]
    g, p = total[0] / statistics.median(total[1]), total[0] / statistics.median(total[2])
    print(f"{'all':44s} {total[0] // args.passes:8d} {g:16,.0f} {p:16,.0f} {g / p:5.2f}x")
    print(f"medians of {args.repeats} repeats of {args.passes} passes; generated decoder "
          f"{g / p:.2f}x pymavlink's MAVLink.decode (min/max ratio over repeats "
          f"{min(a / b for a, b in zip(total[2], total[1])):.2f}/"
          f"{max(a / b for a, b in zip(total[2], total[1])):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Shared fixtures (config paths), the e2e and slow marks of tests/e2e/, one BLAS thread."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# One BLAS thread, for this process and every process a test starts (they inherit the environment).
# OpenBLAS's threaded kernels cost more than they give on the 2x2 to 4x4 problems the suite solves: on a
# loaded two-core host scipy.linalg.solve_continuous_are takes 20 ms a call with two threads and 2.3 ms
# with one (solve_triangular: 2.3 ms against 0.05 ms), which made a 2-engagement scalar sweep take 200 s.
# Set before numpy is first imported, which is when OpenBLAS reads it.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "configs" / "cases"
E2E = Path(__file__).resolve().parent / "e2e"


# Fixtures computed once and shared by several tests: an engagement flown (e2e), the recordings of
# test_fidelity, the paper's cases run, the fuzz configs, the Dask cluster. With ``--dist loadgroup``
# (pyproject's addopts) the tests that share one run on one worker, so it is computed once; every other
# test goes to whichever worker is free.
SHARED_FIXTURES = frozenset({"engagement", "recording", "paper_runs", "config_dir", "dask_client"})


def pytest_collection_modifyitems(config, items):
    paced, e2e, rest = [], [], []
    for item in items:
        # Every test under tests/e2e/ starts separate processes and flies an engagement of tens of
        # simulated seconds: e2e and slow by where it lives, so that no file there can forget the marks.
        if E2E in item.path.parents:
            item.add_marker(pytest.mark.e2e)
            item.add_marker(pytest.mark.slow)
            (paced if item.get_closest_marker("paced") else e2e).append(item)
        else:
            rest.append(item)
        shared = SHARED_FIXTURES.intersection(item.fixturenames)
        if shared:
            item.add_marker(pytest.mark.xdist_group(f"{item.module.__name__}:{min(shared)}"))
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller deals tests in this order
        items[:] = _spread(paced + e2e, rest)


def _spread(spaced: list, rest: list, until: float = 0.7) -> list:
    """``rest`` in its order with ``spaced`` dealt evenly among its first ``until`` fraction.

    Collected in file order, the end-to-end tests would all come first: the workers would then wait on
    simulated time together while the numeric tests queue behind them. Spread out, each of them runs
    beside CPU-bound work; the paced ones (``paced``: their wall time is their simulated time over a
    fixed speedup) come first among them, and the last of them is dealt before the short numeric tests
    at the end, which then fill the workers as they finish rather than leave a tail of waiting runs.
    (Tests that share a fixture are one xdist_group, dealt as a unit wherever its first test lands, so
    no fixture is computed twice.)
    """
    span = max(1, int(len(rest) * until))
    out, j = [], 0
    for i, item in enumerate(rest):
        while j < len(spaced) and j * span <= i * len(spaced):
            out.append(spaced[j])
            j += 1
        out.append(item)
    return out + spaced[j:]


@pytest.fixture(scope="session")
def case_path():
    def _path(n: int) -> Path:
        return CASES / f"case{n}.toml"

    return _path

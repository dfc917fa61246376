"""Shared fixtures: paths to the shipped configs; the ``e2e`` and ``slow`` markers of tests/e2e/."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "configs" / "cases"
E2E = Path(__file__).resolve().parent / "e2e"


def pytest_collection_modifyitems(config, items):
    # Every test under tests/e2e/ starts separate processes and flies an engagement of tens of simulated
    # seconds: e2e and slow by where it lives, so that no file there can forget the marks.
    for item in items:
        if E2E in item.path.parents:
            item.add_marker(pytest.mark.e2e)
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def case_path():
    def _path(n: int) -> Path:
        return CASES / f"case{n}.toml"

    return _path

"""Shared fixtures: paths to the shipped configs."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "configs" / "cases"


@pytest.fixture(scope="session")
def case_path():
    def _path(n: int) -> Path:
        return CASES / f"case{n}.toml"

    return _path

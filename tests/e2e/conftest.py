"""End-to-end tests: separate processes over loopback (see harness.py); shared fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def e2e_out(tmp_path_factory):
    """``e2e_out(name)``: a folder for one run's figures and logs, under $ENCLOSE_E2E_OUT if set (kept
    for a look afterwards), else under pytest's temporary directory."""
    root = os.environ.get("ENCLOSE_E2E_OUT")

    def _out(name: str) -> Path:
        if root:
            path = Path(root) / name
            path.mkdir(parents=True, exist_ok=True)
            return path
        return tmp_path_factory.mktemp(name)

    return _out

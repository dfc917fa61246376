"""End-to-end tests: separate processes over loopback (see harness.py)."""

from __future__ import annotations


def pytest_configure(config):
    config.addinivalue_line("markers", "e2e: end-to-end test with the fake autopilot as a separate process")

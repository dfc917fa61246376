"""Sweeps on a Dask cluster on 127.0.0.1: the single-process result bit for bit, a lost worker retried."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from enclose.cli import main
from sim.cases import make_sim_config
from sim.distributed import run_sweep_distributed, run_sweeps_distributed
from sim.grid import load_grid, run_cells
from sim.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = ROOT / "configs" / "sweeps"
LAWS = ["sdre-ismc", "lyapunov-vf", "fblin-pd"]


def short(sweep, duration_s: float = 21.0):
    """A sweep cut to just over the 20 s steady-state window."""
    return dataclasses.replace(sweep, sim=make_sim_config(sweep.sim.dt_s, sweep.sim.control_period_s,
                                                          duration_s))


def assert_same(expected, got):
    drawn_a, runs_a = expected
    drawn_b, runs_b = got
    assert list(drawn_a) == list(drawn_b)
    for key in drawn_a:
        assert np.array_equal(drawn_a[key], drawn_b[key]), key
    assert [r.name for r in runs_a] == [r.name for r in runs_b]
    for a, b in zip(runs_a, runs_b, strict=True):
        assert a.path == b.path, a.name
        assert a.metrics == b.metrics, a.name  # every field of every run, exactly
        assert np.array_equal(a.failed, b.failed), a.name


def test_without_distributed_the_scheduler_option_is_one_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # what an install without the extra has
    assert main(["sweep", str(SWEEPS / "default.toml"), "--n", "2", "--scheduler", "local"]) == 2
    err = capsys.readouterr().err
    assert "needs the optional 'distributed' package" in err and "Traceback" not in err


@pytest.mark.parametrize("option", [["--chunk", "1"], ["--workers", "1"], ["--scheduler-timeout", "1"]])
def test_chunk_workers_and_the_timeout_need_a_scheduler(capsys, option):
    assert main(["sweep", str(SWEEPS / "default.toml"), "--n", "2", *option]) == 2
    assert "--chunk, --workers and --scheduler-timeout need --scheduler" in capsys.readouterr().err


@pytest.mark.parametrize("seconds", ["0", "-1", "nan", "inf"])
def test_the_scheduler_timeout_is_a_positive_number_of_seconds(capsys, seconds):
    assert main(["sweep", str(SWEEPS / "default.toml"), "--n", "2", "--scheduler", "local",
                 f"--scheduler-timeout={seconds}"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler-timeout must be a positive number of seconds" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def dask_client():
    """A ``distributed.Client`` on one local cluster for this module: two single-threaded worker
    processes behind nannies, on 127.0.0.1 only, started as ``enclose sweep --scheduler local`` starts
    its own (sim.distributed.connect). Closed, workers and all, after the module's last test: idle, the
    five processes of a cluster take about a seventh of a core between them."""
    pytest.importorskip("distributed", reason="the optional 'distributed' extra is not installed")
    from sim.distributed import connect

    with connect("local", workers=2, timeout_s=60.0) as client:
        client.wait_for_workers(2, timeout=60)
        yield client


needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="the optional 'distributed' extra is not installed")


@pytest.mark.slow
def test_the_cluster_gives_the_single_process_result_bit_for_bit(dask_client):
    client = dask_client
    sweep = short(load_sweep(SWEEPS / "default.toml"))  # drawn sensing, lag and tuning: every path
    # Three runs in chunks of two: a full chunk and a short last one per law, six tasks spread over both
    # workers. Seed 16 draws as its second run a slow target with a strong maneuver (the batch's
    # direct-rotation path), beside one without it in the full chunk.
    expected = run_sweep(sweep, 3, 16, LAWS)
    fractions = []
    got = run_sweep_distributed(sweep, 3, 16, LAWS, client, chunk=2, progress=fractions.append)
    assert_same(expected, got)
    # Progress after every chunk: 2 chunks of 2 and 1 runs per law.
    assert len(fractions) == 6 and fractions == sorted(fractions) and fractions[-1] == 1.0


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_costs_only_its_chunks(dask_client):
    client = dask_client
    sweep = short(load_sweep(SWEEPS / "default.toml"))
    # Six one-run chunks: while the first comes back, both workers hold others.
    expected = run_sweep(sweep, 6, 9, ["fblin-pd"])
    before = client.run(os.getpid)
    killed = []

    def kill_a_busy_worker(fraction):
        if killed or fraction >= 1.0:
            return
        busy = [addr for addr, keys in client.processing().items() if keys and addr in before]
        if busy:
            os.kill(before[busy[0]], signal.SIGKILL)
            killed.append(before[busy[0]])

    got = run_sweep_distributed(sweep, 6, 9, ["fblin-pd"], client, chunk=1, progress=kill_a_busy_worker)
    assert killed, "no worker was busy to kill"
    assert_same(expected, got)
    # The nanny started a new worker process in the dead one's place.
    client.wait_for_workers(2, timeout=60)
    assert killed[0] not in client.run(os.getpid).values()


@pytest.mark.slow
def test_a_law_the_batch_cannot_fly_goes_scalar_as_in_one_process(dask_client):
    client = dask_client
    sweep = short(load_sweep(SWEEPS / "default.toml"))
    scipy = dataclasses.replace(sweep, law=dataclasses.replace(sweep.law, riccati="scipy"))
    expected = run_sweep(scipy, 2, 2, ["sdre-ismc"])
    got = run_sweep_distributed(scipy, 2, 2, ["sdre-ismc"], client, chunk=1)  # two scalar chunks
    assert got[1][0].path == "scalar"
    assert_same(expected, got)


@pytest.mark.slow
def test_grid_cells_on_the_cluster_equal_the_cells_alone(dask_client):
    client = dask_client
    grid = load_grid(SWEEPS / "grid-default.toml")
    cells = [short(c) for c in grid.cells[:3]]
    # Two runs a cell in tasks of up to five runs: one task holds the rows of two cells, one of the third.
    # The cells flown together in one process equal each cell alone (test_grid); here the tasks that mix
    # cells on the cluster equal them.
    together = run_sweeps_distributed(cells, 2, 1, ["sdre-ismc", "fblin-pd"], client, chunk=5)
    here = run_cells(cells, 2, 1, ["sdre-ismc", "fblin-pd"])
    for a, b in zip(together, here, strict=True):
        assert_same(b, a)


@pytest.mark.slow
def test_the_command_line_on_a_local_cluster_prints_the_single_process_json(dask_client, tmp_path, capsys):
    config = tmp_path / "short.toml"
    config.write_text((SWEEPS / "default.toml").read_text().replace("duration_s = 60.0", "duration_s = 21.0"))
    args = ["sweep", str(config), "--n", "3", "--seed", "3", "--law", "fblin-pd", "--json"]
    assert main(args) == 0
    alone = json.loads(capsys.readouterr().out)
    out = tmp_path / "out"
    # The session's cluster by its address (what --scheduler local starts is what dask_client is).
    address = dask_client.scheduler.address
    assert main([*args, "--scheduler", address, "--chunk", "2", "--out", str(out)]) == 0
    spread = json.loads(capsys.readouterr().out)
    alone.pop("wall_time_s"), spread.pop("wall_time_s")
    assert spread == alone
    assert (out / "runs.csv").read_text().count("\n") == 4 and (out / "scatter_outcomes.png").stat().st_size


@needs_dask
def test_an_unreachable_scheduler_is_one_clear_error_after_the_timeout(capsys):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.monotonic()
    assert main(["sweep", str(SWEEPS / "default.toml"), "--n", "2", "--scheduler",
                 f"tcp://127.0.0.1:{port}", "--scheduler-timeout", "0.5"]) == 2
    waited_s = time.monotonic() - start
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler" in err and "Traceback" not in err
    # The client kept trying for the time it was given before it gave up (a lower bound only: a busy
    # machine may take longer to give up, never less).
    assert waited_s >= 0.5, waited_s

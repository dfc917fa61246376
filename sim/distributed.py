"""Monte Carlo sweeps on a Dask distributed cluster (the optional ``distributed`` package).

The client draws the whole table of runs (:func:`sim.sweep.draw_table`) and designs every run's
gains, exactly as the single-process sweep does; the tasks are chunks of consecutive runs, each given
its rows of the table and of the design, and each flies one law over them with the batch simulator
(:func:`sim.batch.simulate_batch`, one process). A run's arithmetic is element-wise, so its metrics
do not depend on which chunk it is in or on which worker runs the chunk: the result is the one of
:func:`sim.sweep.run_sweep` with the same seed, bit for bit.

When a chunk meets an engagement the law cannot act on, the single-process sweep flies that law's
every run through the scalar simulator; here too, as a second round of chunks, so the two agree.

A worker that dies takes only the chunks it held: the scheduler sees its connection close and
hands those chunks to the remaining workers (up to ``distributed.scheduler.allowed-failures``
deaths per chunk). An exception inside a chunk is the code's, not the cluster's, and is raised.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from companion.guidance.law import GuidanceError
from companion.guidance.registry import LAW_NAMES, make_law
from companion.metrics import Metrics
from sim.sweep import LawRuns, SweepConfig, build_cases, draw_table, slice_table
from sim.sweep_tuning import design_inputs, tuned_params

__all__ = ["DistributedUnavailable", "SchedulerError", "connect", "chunk_bounds", "run_sweep_distributed",
           "run_chunk"]

# Largest chunk: the batch simulator's own pass size (sim.batch.CHUNK), past which a task only
# takes longer to lose.
MAX_CHUNK = 5000
# Chunks per worker and law: enough that a slow or lost worker leaves little to wait for.
CHUNKS_PER_WORKER = 4


class DistributedUnavailable(RuntimeError):
    """The ``distributed`` package is not installed."""


class SchedulerError(RuntimeError):
    """The scheduler cannot be reached or started."""


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise DistributedUnavailable(
            "--scheduler needs the optional 'distributed' package: pip install -e '.[distributed]'"
        ) from None
    return distributed


@contextlib.contextmanager
def connect(address: str, *, workers: int | None = None, timeout_s: float = 20.0) -> Iterator[Any]:
    """A ``distributed.Client`` for ``address``, or on a new local cluster for ``"local"``.

    The local cluster listens on 127.0.0.1 only, with ``workers`` single-threaded worker processes
    (default: one per core) and no dashboard; it is closed on exit.
    """
    distributed = _import_distributed()
    if address == "local":
        n = workers if workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise ValueError(f"a local cluster needs at least one worker, got {n}")
        try:
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                               silence_logs=logging.ERROR)
        except OSError as exc:
            raise SchedulerError(f"cannot start a local cluster: {exc}") from None
        try:
            with distributed.Client(cluster, timeout=f"{timeout_s}s") as client:
                yield client
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None
    try:
        yield client
    finally:
        client.close()


def chunk_bounds(n: int, chunk: int) -> list[tuple[int, int]]:
    """Consecutive ``[start, stop)`` ranges of at most ``chunk`` runs covering ``0..n``."""
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1 run, got {chunk}")
    return [(a, min(a + chunk, n)) for a in range(0, n, chunk)]


def default_chunk(n: int, workers: int) -> int:
    return max(1, min(MAX_CHUNK, math.ceil(n / (CHUNKS_PER_WORKER * max(1, workers)))))


def run_chunk(sweep: SweepConfig, name: str, drawn: dict[str, Any], designed: dict[str, Any] | None,
              start: int, path: str) -> tuple[str, list[Metrics | None]]:
    """One task: law ``name`` over the rows ``drawn`` (run numbers from ``start``) on ``path``.

    ``path`` is ``"batch"`` or ``"scalar"``, as :func:`sim.sweep.run_sweep` would choose. Returns
    the path taken and one entry per row (None: the law could not act on that run); a batch chunk
    that meets such a run returns ``("scalar-needed", [])`` and the whole law goes scalar.
    """
    from companion.guidance.batch import make_batch_law
    from sim.batch import simulate_batch
    from sim.engagement import simulate

    cases = build_cases(sweep, drawn, start, designed)
    law = make_law(name, sweep.law, sweep.baselines.get(name))
    params = tuned_params(sweep, drawn, name, law.params, designed) if sweep.tune is not None else None
    if path == "batch":
        try:
            make_batch_law(law, 1)
        except (TypeError, ValueError):
            return "scalar-needed", []
        try:
            return "batch", list(simulate_batch(cases, law, workers=1, params=params).metrics)
        except GuidanceError:
            return "scalar-needed", []
    metrics: list[Metrics | None] = []
    for i, case in enumerate(cases):
        if params is not None:
            law = type(law)(params[i])
        law.reset()
        try:
            metrics.append(simulate(case, law=law).metrics())
        except (GuidanceError, ValueError):
            metrics.append(None)
    return "scalar", metrics


def run_sweep_distributed(sweep: SweepConfig, n: int, seed: int, laws: list[str], client: Any, *,
                          chunk: int | None = None,
                          progress: Callable[[float], None] | None = None,
                          ) -> tuple[dict[str, np.ndarray], list[LawRuns]]:
    """:func:`sim.sweep.run_sweep` on the cluster behind ``client``: the same draws, the same result.

    ``chunk``: runs per task (default: about four tasks per worker and law, at most
    :data:`MAX_CHUNK`). ``progress`` is called with the fraction of tasks done as each completes.
    ``LawRuns.wall_time_s`` is the time from the first task's submission to the law's last result.
    """
    distributed = _import_distributed()
    for name in laws:
        if name not in LAW_NAMES:
            raise ValueError(f"unknown law {name!r}; choose from {', '.join(LAW_NAMES)}")
    drawn = draw_table(sweep, n, seed)
    designed = None
    if sweep.tune is not None:
        from companion.guidance.tuning import design_arrays

        designed = design_arrays(design_inputs(sweep, drawn), sweep.tune.goals)
    workers = len(client.scheduler_info().get("workers", {})) or 1
    bounds = chunk_bounds(n, chunk if chunk is not None else default_chunk(n, workers))
    rows = [(a, slice_table(drawn, a, b), None if designed is None else slice_table(designed, a, b))
            for a, b in bounds]
    # Every chunk's rows are sent once and shared by the laws' tasks on them.
    rows_f = [(a, *client.scatter([d, g] if g is not None else [d])) for a, d, g in rows]
    rows_f = [(r[0], r[1], r[2] if len(r) > 2 else None) for r in rows_f]

    start = time.perf_counter()
    results: dict[tuple[str, int], list[Metrics | None]] = {}
    paths = {name: "batch" for name in laws}
    finished: dict[str, float] = {}
    pending = {name: len(bounds) for name in laws}
    futures: dict[Any, tuple[str, int]] = {}

    def submit(name: str, path: str) -> list[Any]:
        new = [client.submit(run_chunk, sweep, name, d, g, a, path, pure=False) for a, d, g in rows_f]
        for k, f in enumerate(new):
            futures[f] = (name, k)
        return new

    queue = distributed.as_completed([f for name in laws for f in submit(name, "batch")])
    submitted, resolved = len(futures), 0
    for future in queue:
        if future not in futures:
            continue  # cancelled when its law went scalar
        name, k = futures.pop(future)
        path, metrics = future.result()
        future.release()
        resolved += 1
        if path == "scalar-needed":
            if paths[name] == "batch":
                # As run_sweep: an engagement the batch law cannot act on sends the law's every run
                # through the scalar simulator; its batch chunks still out are cancelled.
                paths[name] = "scalar"
                stale = [f for f, (law_name, _) in futures.items() if law_name == name]
                for f in stale:
                    futures.pop(f)
                    f.cancel()
                resolved += len(stale)
                for key in [key for key in results if key[0] == name]:
                    del results[key]
                pending[name] = len(bounds)
                new = submit(name, "scalar")
                submitted += len(new)
                queue.update(new)
        else:
            results[(name, k)] = metrics
            pending[name] -= 1
            if pending[name] == 0:
                finished[name] = time.perf_counter() - start
        if progress is not None:
            progress(resolved / submitted)
    out = []
    for name in laws:
        metrics = [m for k in range(len(bounds)) for m in results[(name, k)]]
        failed = np.array([m is None or sweep.failure.failed(m) for m in metrics], dtype=bool)
        out.append(LawRuns(name, metrics, failed, paths[name], finished[name]))
    return drawn, out

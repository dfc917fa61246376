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
from sim.sweep import LawRuns, SweepConfig, build_cases, draw_table, run_scalar, slice_table
from sim.sweep_tuning import design_inputs, tuned_params

__all__ = ["DistributedUnavailable", "SchedulerError", "connect", "chunk_bounds", "run_sweep_distributed",
           "run_sweeps_distributed", "run_segments"]

# Largest chunk: the batch simulator's own pass size (sim.batch.CHUNK), past which a task only
# takes longer to lose.
MAX_CHUNK = 5000
# Seconds the client waits for a scheduler to answer: enough for one across a slow network, or a local
# cluster starting on a loaded machine.
CONNECT_TIMEOUT_S = 10.0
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
def connect(address: str, *, workers: int | None = None,
            timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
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


Segment = tuple  # (SweepConfig, drawn rows, designed rows or None, first run number)


def _segment_law(sweep: SweepConfig, name: str, drawn: dict[str, Any], designed: dict[str, Any] | None):
    law = make_law(name, sweep.law, sweep.baselines.get(name))
    params = tuned_params(sweep, drawn, name, law.params, designed) if sweep.tune is not None else None
    return law, params


def _scalar(sweep, name, drawn, designed, start) -> list[Metrics | None]:
    law, params = _segment_law(sweep, name, drawn, designed)
    return run_scalar(law, build_cases(sweep, drawn, start, designed), params)


def _batch(segments: list[Segment], name: str, workers: int) -> list[list[Metrics | None] | None]:
    """Law ``name`` over the segments in one batch; None for a segment the batch law cannot fly."""
    from companion.guidance.batch import make_batch_law
    from sim.batch import simulate_batch

    cases, params, laws = [], [], []
    for sweep, drawn, designed, start in segments:
        law, p = _segment_law(sweep, name, drawn, designed)
        try:
            make_batch_law(law, 1)
        except (TypeError, ValueError):
            return [None] * len(segments) if len(segments) == 1 else \
                [x for seg in segments for x in _batch([seg], name, workers)]
        seg_cases = build_cases(sweep, drawn, start, designed)
        cases += seg_cases
        params += list(p) if p is not None else [law.params] * len(seg_cases)
        laws.append(law)
    if len(segments) == 1 and segments[0][0].tune is None:
        params = None  # as run_sweep flies an untuned law
    try:
        metrics = list(simulate_batch(cases, laws[0], workers=workers, params=params).metrics)
    except GuidanceError:
        if len(segments) == 1:
            return [None]
        # Find the segment at fault: one at a time.
        return [x for seg in segments for x in _batch([seg], name, workers)]
    except ValueError:
        if len(segments) == 1:
            raise  # as run_sweep: a sweep the batch refuses is an error, not a case for the scalar path
        # Sweeps whose [sim] or non-numeric parameters differ cannot share a batch: one at a time.
        return [x for seg in segments for x in _batch([seg], name, workers)]
    out, k = [], 0
    for _, drawn, _, _ in segments:
        rows = len(drawn["sensing_seed"])
        out.append(metrics[k:k + rows])
        k += rows
    return out


def run_segments(segments: list[Segment], name: str, path: str, workers: int = 1,
                 ) -> list[tuple[str, list[Metrics | None]]]:
    """One task: law ``name`` over ``segments`` (rows of one or several sweeps) on ``path``.

    ``path`` is ``"batch"`` or ``"scalar"``, as :func:`sim.sweep.run_sweep` would choose. Per
    segment, returns the path taken and one entry per row (None: the law could not act on that run);
    a batch segment that meets such a run returns ``("scalar-needed", [])``: as in
    :func:`sim.sweep.run_sweep`, its whole sweep then goes scalar for that law.
    """
    if path == "scalar":
        return [("scalar", _scalar(sweep, name, drawn, designed, start))
                for sweep, drawn, designed, start in segments]
    return [("batch", m) if m is not None else ("scalar-needed", []) for m in _batch(segments, name, workers)]


def run_sweeps_distributed(sweeps: list[SweepConfig], n: int, seed: int, laws: list[str], client: Any, *,
                           chunk: int | None = None, progress: Callable[[float], None] | None = None,
                           ) -> list[tuple[dict[str, np.ndarray], list[LawRuns]]]:
    """:func:`run_sweep_distributed` for several sweeps at once (the cells of a grid): their tasks
    share the cluster, and a task may hold rows of several sweeps, flown as one batch.
    """
    distributed = _import_distributed()
    for name in laws:
        if name not in LAW_NAMES:
            raise ValueError(f"unknown law {name!r}; choose from {', '.join(LAW_NAMES)}")
    tables = []
    for sweep in sweeps:
        drawn = draw_table(sweep, n, seed)
        designed = None
        if sweep.tune is not None:
            from companion.guidance.tuning import design_arrays

            designed = design_arrays(design_inputs(sweep, drawn), sweep.tune.goals)
        tables.append((drawn, designed))
    workers = len(client.scheduler_info().get("workers", {})) or 1
    size = chunk if chunk is not None else default_chunk(n * len(sweeps), workers)
    # Pieces of at most `size` rows of one sweep, packed in order into tasks of at most `size` rows.
    tasks: list[list[tuple[int, int, int]]] = [[]]
    filled = 0
    for c in range(len(sweeps)):
        for a, b in chunk_bounds(n, size):
            if filled + (b - a) > size and tasks[-1]:
                tasks.append([])
                filled = 0
            tasks[-1].append((c, a, b))
            filled += b - a
    # The rows travel inside each task, not scattered ahead: the scheduler keeps a task until it is
    # done, so a task whose worker died can run again elsewhere; scattered data would die with it.
    def rows(c: int, a: int, b: int):
        drawn, designed = tables[c]
        return slice_table(drawn, a, b), None if designed is None else slice_table(designed, a, b)

    def segments(task):
        return [(sweeps[c], *rows(c, a, b), a) for c, a, b in task]

    start = time.perf_counter()
    results: dict[tuple[str, int, int], list[Metrics | None]] = {}
    paths = {(name, c): "batch" for name in laws for c in range(len(sweeps))}
    pending = {name: n * len(sweeps) for name in laws}
    finished: dict[str, float] = {}
    futures: dict[Any, tuple[str, list[tuple[int, int, int]]]] = {}

    def submit(name: str, path: str, task_list) -> list[Any]:
        new = []
        for task in task_list:
            f = client.submit(run_segments, segments(task), name, path, pure=False)
            futures[f] = (name, task)
            new.append(f)
        return new

    queue = distributed.as_completed([f for name in laws for f in submit(name, "batch", tasks)])
    submitted, resolved = len(futures), 0
    for future in queue:
        if future not in futures:
            continue  # cancelled when its sweep went scalar
        name, task = futures.pop(future)
        outcome = future.result()
        future.release()
        resolved += 1
        for (c, a, b), (path, metrics) in zip(task, outcome, strict=True):
            if paths[(name, c)] == "scalar" and path != "scalar":
                continue  # a batch piece of a sweep that went scalar
            if path == "scalar-needed":
                # As run_sweep: an engagement the batch law cannot act on sends the law's every run of
                # that sweep through the scalar simulator.
                paths[(name, c)] = "scalar"
                for key in [key for key in results if key[:2] == (name, c)]:
                    pending[name] += len(results.pop(key))
                new = submit(name, "scalar", [[(c, a2, b2)] for a2, b2 in chunk_bounds(n, size)])
                submitted += len(new)
                queue.update(new)
                continue
            results[(name, c, a)] = metrics
            pending[name] -= b - a
        if pending[name] == 0 and name not in finished:
            finished[name] = time.perf_counter() - start
        if progress is not None:
            progress(resolved / submitted)
    out = []
    for c, sweep in enumerate(sweeps):
        runs = []
        for name in laws:
            metrics = [m for a, _ in chunk_bounds(n, size) for m in results[(name, c, a)]]
            failed = np.array([m is None or sweep.failure.failed(m) for m in metrics], dtype=bool)
            runs.append(LawRuns(name, metrics, failed, paths[(name, c)], finished[name]))
        out.append((tables[c][0], runs))
    return out


def run_sweep_distributed(sweep: SweepConfig, n: int, seed: int, laws: list[str], client: Any, *,
                          chunk: int | None = None,
                          progress: Callable[[float], None] | None = None,
                          ) -> tuple[dict[str, np.ndarray], list[LawRuns]]:
    """:func:`sim.sweep.run_sweep` on the cluster behind ``client``: the same draws, the same result.

    ``chunk``: runs per task (default: about four tasks per worker and law, at most
    :data:`MAX_CHUNK`). ``progress`` is called with the fraction of tasks done as each completes.
    ``LawRuns.wall_time_s`` is the time from the first task's submission to the law's last result.
    """
    return run_sweeps_distributed([sweep], n, seed, laws, client, chunk=chunk, progress=progress)[0]

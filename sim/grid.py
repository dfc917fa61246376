"""Parameter grids: one sub-sweep per cell of a grid over a sweep file's parameters.

A sweep file's ``[grid]`` table names parameters of the other tables by ``"table.key"`` (e.g.
``"tune.bandwidth_max_rad_s"``, ``"engagement.a_max_m_s2"``, ``"sensing.telemetry_rate_hz"``,
``"law.beta"``) and gives each a list of values. Every combination is a cell: the sweep with those
keys set to those values (a number fixes a range), validated as any sweep file. Every cell draws
with the same seed, and a fixed value still consumes its draws, so all cells fly the same
engagements apart from the parameters the grid sets: cells differ by those alone.
"""

from __future__ import annotations

import copy
import itertools
import math
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import ConfigError, Table, read_toml
from sim.sweep import SweepConfig, parse_sweep

__all__ = ["GridAxis", "SweepGrid", "load_grid", "run_cells", "MAX_CELLS", "MAX_AXES"]

MAX_AXES = 3
MAX_CELLS = 1000


@dataclass(frozen=True)
class GridAxis:
    """One parameter of the grid: ``table.key`` and its values."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class SweepGrid:
    """A grid of sweeps: ``cells[i]`` is the sweep at ``values[i]`` (one value per axis)."""

    name: str
    axes: tuple[GridAxis, ...]
    values: tuple[tuple[Any, ...], ...]
    cells: tuple[SweepConfig, ...]


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _value_ok(v: Any) -> bool:
    if isinstance(v, bool) or isinstance(v, str):
        return True
    return isinstance(v, int | float) and math.isfinite(v)


def load_grid(path: str | Path) -> SweepGrid | None:
    """The grid of the sweep file at ``path``, or None when it has no ``[grid]`` table."""
    read_toml(path)  # every way the file can be unreadable, as one clear error
    with Path(path).open("rb") as fh:
        data = tomllib.load(fh)
    if "grid" not in data:
        return None
    name = Path(path).stem
    where = f"{name}.grid"
    raw = data.pop("grid")
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f"{where}: expected a table of 'table.key' = [values], got {raw!r}")
    axes = []
    for key, values in _flatten(raw).items():
        if "." not in key:
            raise ConfigError(f"{where}.{key}: name a key of another table, e.g. 'tune.bandwidth_max_rad_s'")
        if not isinstance(values, list) or not values or not all(_value_ok(v) for v in values):
            raise ConfigError(f"{where}.{key}: expected a non-empty list of values, got {values!r}")
        if len(set(map(repr, values))) != len(values):
            raise ConfigError(f"{where}.{key}: a value is listed twice in {values!r}")
        axes.append(GridAxis(key, tuple(values)))
    if len(axes) > MAX_AXES:
        raise ConfigError(f"{where}: at most {MAX_AXES} parameters, got {len(axes)}")
    combos = list(itertools.product(*(a.values for a in axes)))
    if len(combos) > MAX_CELLS:
        raise ConfigError(f"{where}: {len(combos)} cells, more than {MAX_CELLS}")
    cells = []
    for combo in combos:
        cell = copy.deepcopy(data)
        for axis, value in zip(axes, combo, strict=True):
            *tables, leaf = axis.key.split(".")
            node = cell
            for t in tables:
                node = node.setdefault(t, {})
                if not isinstance(node, dict):
                    raise ConfigError(f"{where}.{axis.key}: {t!r} is not a table of the sweep file")
            node[leaf] = value
        label = ", ".join(f"{a.key} = {v}" for a, v in zip(axes, combo, strict=True))
        try:
            cells.append(parse_sweep(Table(cell, name), name))
        except ConfigError as exc:
            raise ConfigError(f"{where} cell ({label}): {exc}") from None
    return SweepGrid(name, tuple(axes), tuple(combos), tuple(cells))


def run_cells(sweeps: list[SweepConfig], n: int, seed: int, laws: list[str], *, workers: int | None = None,
              progress: Callable[[float], None] | None = None) -> list[tuple[dict[str, np.ndarray], list]]:
    """Every sweep of ``sweeps`` (a grid's cells) on this machine: per law, all cells in one batch.

    Each cell's runs are those :func:`sim.sweep.run_sweep` gives it alone (a run's arithmetic is its
    own, whatever else is in its batch); flying the cells together spares the per-step cost of many
    small batches.
    """
    from companion.guidance.tuning import design_arrays
    from sim.distributed import run_segments
    from sim.sweep import LawRuns, default_workers, draw_table
    from sim.sweep_tuning import design_inputs

    tables = []
    for sweep in sweeps:
        drawn = draw_table(sweep, n, seed)
        designed = design_arrays(design_inputs(sweep, drawn), sweep.tune.goals) if sweep.tune else None
        tables.append((drawn, designed))
    workers = workers if workers is not None else default_workers(n * len(sweeps))
    runs: list[list] = [[] for _ in sweeps]
    for k, name in enumerate(laws):
        start = time.perf_counter()
        segments = [(s, drawn, designed, 0) for s, (drawn, designed) in zip(sweeps, tables, strict=True)]
        outcome = run_segments(segments, name, "batch", workers)
        for c, (path, metrics) in enumerate(outcome):
            if path == "scalar-needed":
                path, metrics = run_segments([segments[c]], name, "scalar")[0]
            failed = np.array([m is None or sweeps[c].failure.failed(m) for m in metrics], dtype=bool)
            runs[c].append(LawRuns(name, metrics, failed, path, time.perf_counter() - start))
        if progress is not None:
            progress((k + 1) / len(laws))
    return [(drawn, r) for (drawn, _), r in zip(tables, runs, strict=True)]

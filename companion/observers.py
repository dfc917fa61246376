"""What watches the companion: the observer protocol, the guidance row and two observers.

:class:`~companion.loop.Companion` takes its observers as a constructor parameter and tells each of them
every guidance step (its row of :data:`CSV_COLUMNS`, after the setpoint was sent), every event line and
every reset of the law's integrators. What the observers do with that is theirs: :class:`GuidanceCsv`
writes ``guidance.csv``, :class:`StepLog` keeps the rows and the resets in memory (replay, tests), and
:class:`companion.recording.NamedValuePublisher` sends a few internals to a ground station. The
companion itself keeps no row.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from typing import Any, Protocol, TextIO

__all__ = ["COLUMNS", "CSV_COLUMNS", "by_symbol", "CompanionObserver", "GuidanceCsv", "StepLog"]

# The columns of a guidance row: (symbol, unit). The CSV header is the symbol with its unit appended
# (rho_m, a_P_m_s2); the simulator's series (sim.engagement.SERIES) and the plots use the bare symbols
# (by_symbol). Flags and counts have no unit.
COLUMNS = (
    ("t", "s"), ("pursuer_x", "m"), ("pursuer_y", "m"), ("pursuer_heading", "rad"), ("pursuer_speed", "m_s"),
    ("target_x", "m"), ("target_y", "m"), ("target_heading", "rad"), ("target_speed", "m_s"),
    ("range", "m"), ("r_d", "m"), ("rho", "m"), ("rhodot", "m_s"), ("sigma", "rad"), ("los_rate", "rad_s"),
    ("a_P", "m_s2"), ("a_Pn", "m_s2"), ("a_Pd", "m_s2"), ("S", "m_s"), ("w", "m_s2"), ("saturated", ""),
    ("singular", ""), ("course_cmd", "rad"), ("receipt", "s"), ("sent", "s"),
    # Appended (older readers index by name): the vehicle clock of the step, the rest of the relative
    # state, and the profile-independent setpoint that was encoded and sent.
    ("time_boot", "ms"), ("los_angle", "rad"), ("range_rate", "m_s"), ("sp_speed", "m_s"),
    ("sp_climb_rate", "m_s"), ("sp_heading_ned", "rad"),
    # The target estimate the law ran on (target_x, ... above): its velocity, age (s since the last
    # accepted fix), position 1-sigma and the count of fixes its gate rejected; and the last fix received.
    ("target_vx", "m_s"), ("target_vy", "m_s"), ("target_age", "s"), ("target_sigma", "m"),
    ("target_rejected", ""), ("target_fix_x", "m"), ("target_fix_y", "m"),
    # 1 while the law's entry phase (or its hand-over blend) commands, or the course was not measured.
    ("entry", ""),
)
CSV_COLUMNS = tuple(f"{symbol}_{unit}" if unit else symbol for symbol, unit in COLUMNS)
_SYMBOL_OF = {column: symbol for column, (symbol, _) in zip(CSV_COLUMNS, COLUMNS)}


def by_symbol(series: Mapping[str, Any]) -> dict[str, Any]:
    """The same series keyed by the bare symbols (``rho``, ``a_P``) that the plots and the simulator use."""
    return {_SYMBOL_OF.get(name, name): values for name, values in series.items()}


_RECEIPT_COLUMN, _SENT_COLUMN = CSV_COLUMNS.index("receipt_s"), CSV_COLUMNS.index("sent_s")


class CompanionObserver(Protocol):
    """What the companion tells its observers (it calls them in the order given, from its own loop)."""

    def on_step(self, row: tuple) -> None:
        """One guidance step: its :data:`CSV_COLUMNS` row, after its setpoint was sent."""

    def on_event(self, t_s: float, text: str) -> None:
        """An event line at vehicle time ``t_s`` (nan before the vehicle clock is known)."""

    def on_reset(self, engaging: bool) -> None:
        """The law's integrators and the commanded course were reset (``engaging``: the mode came on)."""


class GuidanceCsv:
    """Writes ``guidance.csv``: the header at once, then one row of :data:`CSV_COLUMNS` per step."""

    def __init__(self, file: TextIO) -> None:
        self._writer = csv.writer(file)
        self._writer.writerow(CSV_COLUMNS)

    def on_step(self, row: tuple) -> None:
        out = [f"{x:.9g}" if isinstance(x, float) else x for x in row]
        # Host times are Unix seconds: nine significant digits would keep whole seconds only.
        out[_RECEIPT_COLUMN], out[_SENT_COLUMN] = f"{row[_RECEIPT_COLUMN]:.6f}", f"{row[_SENT_COLUMN]:.6f}"
        self._writer.writerow(out)

    def on_event(self, t_s: float, text: str) -> None:
        pass  # the event log is the recorder's

    def on_reset(self, engaging: bool) -> None:
        pass  # a reset shows in the rows (S and w start again)


class StepLog:
    """Every guidance row, the row count at every reset and every event, in memory.

    :meth:`segments` cuts the rows into engagements: the runs of steps between resets of the law (every
    (re)engagement and every recovery from stale data resets it, see :mod:`companion.engagement`).
    """

    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.resets: list[int] = []
        self.events: list[tuple[float, str]] = []

    def on_step(self, row: tuple) -> None:
        self.rows.append(row)

    def on_event(self, t_s: float, text: str) -> None:
        self.events.append((t_s, text))

    def on_reset(self, engaging: bool) -> None:
        self.resets.append(len(self.rows))

    def segments(self) -> list[tuple[int, int]]:
        """(first, end) row indices of each engagement with at least one step."""
        bounds = sorted(set([0] + self.resets + [len(self.rows)]))
        return [(a, b) for a, b in zip(bounds, bounds[1:]) if b > a]

"""References of N engagements for the batch simulator: circles ``r_d(t)`` and shapes ``r_d(phi, t)``.

:class:`SinusoidBank` evaluates N sums of sinusoids at one shared time, or at
each of a block of times (the circles' ``r_d(t)``, the shapes' time scales
``k(t)``, the targets' maneuvers); :class:`BlockTable` keeps such rows for a
block of steps, so the step loop pays a call's cost once a block.
:class:`BatchReferences` gives what :meth:`ShapeReference.sample` gives for one
engagement -- ``r_d``, ``r_d'``, the acceleration-free part of ``r_d''`` and the
input gain's slope ``r_d,phi / r`` ([shape_eddot], docs/shapes.md) -- for all N
at once, each row by its own kind: a circle row is its signal and its
derivatives, exactly as before; a superellipse or ellipse row evaluates the
closed form from ``cos phi`` and ``sin phi``, which the batch relative state
gives as products of cosines and sines (no ``atan2``); a spline or racetrack
row evaluates its periodic spline, rows sharing one spline in one pass. The
batch and the scalar simulator then agree to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.guidance.batch import BatchReference, BatchRelativeState
from companion.guidance.reference import Reference, SumOfSinusoids
from companion.guidance.shapes import ShapeReference, SplineProfile, SuperellipseBank, SuperellipseProfile

__all__ = ["SinusoidBank", "BlockTable", "BatchReferences"]


class SinusoidBank:
    """N sums of sinusoids ``c0 + sum s sin(w t) + c cos(w t)`` evaluated at one shared time.

    Terms are padded with zeros to a common count, which adds exact zeros.
    A term whose frequency is the same in every engagement is evaluated with
    one scalar ``math.sin``/``math.cos``, as the scalar simulator does.
    """

    def __init__(self, signals: Sequence[SumOfSinusoids]) -> None:
        n = len(signals)
        k = max((len(s.terms) for s in signals), default=0)
        self.constant = np.array([s.constant for s in signals], dtype=float)
        self.omega = np.zeros((k, n))
        self.sin = np.zeros((k, n))
        self.cos = np.zeros((k, n))
        for j, s in enumerate(signals):
            for i, term in enumerate(s.terms):
                self.omega[i, j] = term.omega_rad_s
                self.sin[i, j], self.cos[i, j] = term.sin_coeff, term.cos_coeff
        # A zero term (padding, or a still target's maneuver) adds exactly zero at any
        # frequency: give it its column's frequency so the column stays uniform.
        self.uniform = []
        for i in range(k):
            live = (self.sin[i] != 0.0) | (self.cos[i] != 0.0)
            freqs = np.unique(self.omega[i][live])
            if freqs.size <= 1:
                self.omega[i][~live] = freqs[0] if freqs.size else 0.0
            self.uniform.append(freqs.size <= 1)
        self.bound = np.abs(self.constant) + np.sum(np.hypot(self.sin, self.cos), axis=0)
        # Constant across calls: the zero start of the derivatives' sums, and per term its shared
        # frequency (a float, or None when the rows differ) with its rows, unpacked once.
        self._zeros = np.zeros_like(self.constant)
        self._terms = [(float(self.omega[i, 0]) if self.uniform[i] else None, self.omega[i], self.sin[i],
                        self.cos[i], self.omega[i] * self.omega[i]) for i in range(k)]

    def value_rows(self, times: np.ndarray) -> np.ndarray:
        """The N sums at each of ``times``, one row each (shape ``(len(times), N)``).

        Term by term in order, every row's numbers those of that time alone: a batch evaluates a
        block of steps at once instead of paying each call's cost.
        """
        out = self.constant
        for (_, _, a, b, _), (sn, cs) in zip(self._terms, self._trig_rows(times), strict=True):
            out = out + (a * sn + b * cs)
        return np.broadcast_to(out, (times.size, self.constant.size))

    def derivatives(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The N sums at time ``t`` and their first two time derivatives."""
        return tuple(x[0] for x in self.derivative_rows(np.array([t])))

    def derivative_rows(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`derivatives` at each of ``times``, one row each, as :meth:`value_rows`."""
        v, d1, d2 = self.constant, self._zeros, self._zeros
        for (_, w, a, b, w_sq), (sn, cs) in zip(self._terms, self._trig_rows(times), strict=True):
            term = a * sn + b * cs
            v = v + term
            d1 = d1 + w * (a * cs - b * sn)
            d2 = d2 - w_sq * term
        shape = (times.size, self.constant.size)
        return np.broadcast_to(v, shape), np.broadcast_to(d1, shape), np.broadcast_to(d2, shape)

    def _trig_rows(self, times: np.ndarray):
        """Per term, ``sin`` and ``cos`` of ``omega t`` for each of ``times`` (a row each): scalar
        ``math`` calls for a frequency every engagement shares, as the scalar simulator makes."""
        column = times[:, None]
        for shared_omega, omega, _, _, _ in self._terms:
            if shared_omega is not None:
                wt = [shared_omega * t for t in times.tolist()]
                yield (np.array([math.sin(x) for x in wt])[:, None],
                       np.array([math.cos(x) for x in wt])[:, None])
            else:
                wt = omega * column
                yield np.sin(wt), np.cos(wt)


class BlockTable:
    """Rows of ``fill(first, count)`` (a tuple of arrays of ``count`` rows each) for the indices of a
    run, computed ``count`` indices at a time.

    A batch evaluates functions of the time alone (the targets' turn rates at the RK4 stage times,
    the references' signals at the control instants) a block at a time instead of paying each call's
    cost; ``fill`` forms the times as the step loop does and evaluates every row by the operations of
    one call, so the numbers are those of one call per instant. A block holds about ``BLOCK_VALUES``
    values, so a large batch takes an index or a few at a time.
    """

    BLOCK_VALUES = 3072

    def __init__(self, fill, width: int, arrays: int) -> None:
        self._fill = fill
        self._count = max(1, min(128, self.BLOCK_VALUES // (arrays * width)))
        self._first = 0
        self._rows: tuple[np.ndarray, ...] = (np.empty((0, width)),)

    def at(self, index: int) -> tuple[np.ndarray, ...]:
        """Row ``index`` of every array."""
        i = index - self._first
        if not 0 <= i < len(self._rows[0]):
            self._first, self._rows, i = index, self._fill(index, self._count), 0
        return tuple(x[i] for x in self._rows)


class BatchReferences:
    """The references of N engagements, each a :class:`Reference` (circle) or a :class:`ShapeReference`.

    Raises
    ------
    TypeError
        For a reference of another type or a shape whose profile has no vectorised form.
    """

    def __init__(self, references: Sequence[Reference | ShapeReference]) -> None:
        signals = []
        for i, ref in enumerate(references):
            if isinstance(ref, Reference):
                signals.append(ref.signal)
            elif isinstance(ref, ShapeReference):
                if not isinstance(ref.profile, SuperellipseProfile | SplineProfile):
                    raise TypeError(f"engagement {i}: no vectorised form of a {type(ref.profile).__name__}")
                signals.append(ref.scale)
            else:
                raise TypeError(f"engagement {i}: no batch form of a {type(ref).__name__} reference")
        # r_d(t) of a circle row, k(t) of a shape row.
        self.signal = SinusoidBank(signals)
        shape_rows = [i for i, ref in enumerate(references) if isinstance(ref, ShapeReference)]
        self.shapes = bool(shape_rows)
        if not self.shapes:
            return
        self.rows = _as_index(shape_rows, len(references))
        self.all_rows = len(shape_rows) == len(references)
        shapes = [references[i] for i in shape_rows]
        self.course = np.array([s.frame == "course" for s in shapes])
        # The frame of every row, when they share one: then one branch of each np.where is taken.
        self.frame = shapes[0].frame if len({s.frame for s in shapes}) == 1 else None
        self.all_conic = all(isinstance(s.profile, SuperellipseProfile) for s in shapes)
        self.cos_psi0 = np.array([math.cos(s.orientation_rad) for s in shapes])
        self.sin_psi0 = np.array([math.sin(s.orientation_rad) for s in shapes])
        conic = [j for j, s in enumerate(shapes) if isinstance(s.profile, SuperellipseProfile)]
        self.conic = np.array(conic, dtype=int)
        self.conic_axes = tuple(np.array([getattr(shapes[j].profile, key) for j in conic], dtype=float)
                                for key in ("semi_axis_x_m", "semi_axis_y_m", "exponent"))
        self.conic_bank = SuperellipseBank(*self.conic_axes)
        # Rows that share one spline object are evaluated together.
        splines: dict[int, tuple[SplineProfile, list[int]]] = {}
        for j, s in enumerate(shapes):
            if isinstance(s.profile, SplineProfile):
                splines.setdefault(id(s.profile), (s.profile, []))[1].append(j)
        self.splines = [(profile, np.array(rows)) for profile, rows in splines.values()]

    def sample(self, t: float, rel: BatchRelativeState, target_turn_rate_rad_s: np.ndarray | float,
               signal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> BatchReference:
        """:meth:`ShapeReference.sample` (or :meth:`Reference.at`) of every row at time ``t``.

        ``signal``, optional, is ``self.signal.derivatives(t)`` when the caller has it (tabulated).
        """
        r_d, r_d1, r_d2 = self.signal.derivatives(t) if signal is None else signal
        if not self.shapes:
            return BatchReference(r_d, r_d1, r_d2)
        i = self.rows
        cp, sp = self.cos_psi0, self.sin_psi0
        if self.all_rows:  # every row a shape: the arrays themselves, no views to make
            k, k1, k2 = r_d, r_d1, r_d2
            r, rdot, thetadot = rel.range_m, rel.range_rate_m_s, rel.los_rate_rad_s
            ct, st, ca, sa = rel.cos_theta, rel.sin_theta, rel.cos_aspect, rel.sin_aspect
        else:
            k, k1, k2 = r_d[i], r_d1[i], r_d2[i]
            r, rdot, thetadot = rel.range_m[i], rel.range_rate_m_s[i], rel.los_rate_rad_s[i]
            ct, st = rel.cos_theta[i], rel.sin_theta[i]
            ca, sa = rel.cos_aspect[i], rel.sin_aspect[i]
        # phi = theta + pi - psi_0 (fixed) or pi - psi_0 - (gamma_T - theta) (course), by its cosine and sine.
        # Rows sharing one frame compute only its branch (the values np.where would select).
        if self.frame == "course":
            cos_phi, sin_phi = -(cp * ca - sp * sa), sp * ca + cp * sa
        elif self.frame == "fixed":
            cos_phi, sin_phi = -(ct * cp + st * sp), -(st * cp - ct * sp)
        else:
            cos_phi = np.where(self.course, -(cp * ca - sp * sa), -(ct * cp + st * sp))
            sin_phi = np.where(self.course, sp * ca + cp * sa, -(st * cp - ct * sp))
        if isinstance(target_turn_rate_rad_s, np.ndarray):
            turn = target_turn_rate_rad_s if self.all_rows else target_turn_rate_rad_s[i]
        else:
            turn = float(target_turn_rate_rad_s)
        if self.frame == "course":
            phidot = thetadot - turn
        elif self.frame == "fixed":
            phidot = thetadot - 0.0
        else:
            phidot = thetadot - np.where(self.course, turn, 0.0)
        if self.all_conic:
            f, f1, f2 = self.conic_bank.evaluate(cos_phi, sin_phi)
        else:
            f, f1, f2 = np.empty_like(r), np.empty_like(r), np.empty_like(r)
            if self.conic.size:
                j = self.conic
                f[j], f1[j], f2[j] = self.conic_bank.evaluate(cos_phi[j], sin_phi[j])
            for profile, j in self.splines:
                f[j], f1[j], f2[j] = profile.evaluate_array(np.arctan2(sin_phi[j], cos_phi[j]))
        r_phi = k * f1
        phiddot_known = -2.0 * rdot * thetadot / r  # [shape_thetaddot] without a_P, a_T
        shape_r = k * f
        shape_r1 = k1 * f + r_phi * phidot
        shape_r2 = k2 * f + 2.0 * k1 * f1 * phidot + k * f2 * phidot * phidot + r_phi * phiddot_known
        shape_slope = r_phi / r
        if self.all_rows:
            return BatchReference(shape_r, shape_r1, shape_r2, shape_slope)
        out_r, out_r1, out_r2 = r_d.copy(), r_d1.copy(), r_d2.copy()
        out_r[i], out_r1[i], out_r2[i] = shape_r, shape_r1, shape_r2
        slope = np.zeros_like(r_d)
        slope[i] = shape_slope
        return BatchReference(out_r, out_r1, out_r2, slope)


def _as_index(rows: list[int], n: int) -> slice | np.ndarray:
    """The rows as a slice when they are consecutive (a view, no gather per use), else an index array."""
    if rows == list(range(rows[0], rows[-1] + 1)):
        return slice(rows[0], rows[-1] + 1)
    return np.array(rows)

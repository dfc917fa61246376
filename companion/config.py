"""TOML configuration -> frozen, validated dataclasses: the strict reader and the shared tables.

Every table is read strictly: an unknown key is an error naming the file, the
table and the keys that are allowed, so a typo never silently falls back to a
default. Values are checked for type and range where they are read.

This module owns the tables that the simulator, the fake autopilot and the
companion share: ``[law]`` (:func:`parse_law`) and ``[reference]``
(:func:`parse_reference`), and the companion's ``[target.estimator]`` (:func:`parse_estimator`).
Simulator case files are read by :mod:`sim.cases`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

from companion.guidance.estimation import ESTIMATOR_KINDS, EstimatorParams
from companion.guidance.law import LawParams
from companion.guidance.reference import InvalidReferenceError, Reference, SinusoidTerm, SumOfSinusoids

__all__ = ["ConfigError", "Table", "read_toml", "parse_law", "parse_reference", "parse_terms",
           "parse_estimator",
           "R_D_MIN_M", "R_D_MAX_M", "OMEGA_MAX_RAD_S", "A_MAX_LIMIT_M_S2"]

# Physical bounds of the shared tables. A value outside them is a typo or a unit mistake, never a
# configuration to fly: the desired range of an enclosing engagement (1 m to 100 km), the frequency of a
# reference or maneuver term (a period of 0.06 s or longer), the saturation limit of the law (about 100 g).
R_D_MIN_M = 1.0
R_D_MAX_M = 100_000.0
OMEGA_MAX_RAD_S = 100.0
A_MAX_LIMIT_M_S2 = 1000.0


class ConfigError(ValueError):
    """A configuration file that cannot be used, with the reason and where."""


class Table:
    """A TOML table read key by key; :meth:`done` rejects the keys nobody asked for."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        self._data = dict(data)
        self._seen: set[str] = set()
        self.where = where

    def __contains__(self, key: str) -> bool:
        return key in self._data

    def _get(self, key: str, default: Any, required: bool) -> Any:
        self._seen.add(key)
        if key in self._data:
            return self._data[key]
        if required:
            raise ConfigError(f"{self.where}: missing required key '{key}'")
        return default

    def number(self, key: str, default: float | None = None, *, required: bool = False,
               minimum: float | None = None, positive: bool = False, maximum: float | None = None,
               unit: str = "") -> float:
        """A finite number; ``positive``: > 0; ``minimum`` / ``maximum``: inclusive bounds (in ``unit``)."""
        value = self._get(key, default, required or default is None)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self.where}.{key}: expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # a TOML integer beyond the range of a double
            value = math.inf
        low_ok = (value > 0 if positive else True) and (minimum is None or value >= minimum)
        if not math.isfinite(value) or not low_ok or (maximum is not None and value > maximum):
            bounds = []
            if positive and (minimum is None or minimum <= 0):
                bounds.append("> 0")
            elif minimum is not None:
                bounds.append(f">= {minimum:g}")
            if maximum is not None:
                bounds.append(f"<= {maximum:g}")
            accepted = " and ".join(bounds) if bounds else "finite"
            suffix = f" {unit}" if unit and bounds else ""
            raise ConfigError(f"{self.where}.{key}: must be {accepted}{suffix}, got {value!r}")
        return value

    def string(self, key: str, default: str | None = None, *, choices: tuple[str, ...] = ()) -> str:
        value = self._get(key, default, default is None)
        if not isinstance(value, str):
            raise ConfigError(f"{self.where}.{key}: expected a string, got {value!r}")
        if choices and value not in choices:
            raise ConfigError(f"{self.where}.{key}: must be one of {', '.join(choices)}; got {value!r}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self._get(key, default, False)
        if not isinstance(value, bool):
            raise ConfigError(f"{self.where}.{key}: expected true or false, got {value!r}")
        return value

    def integer(self, key: str, default: int | None = None, *, minimum: int | None = None,
                maximum: int | None = None) -> int:
        value = self._get(key, default, default is None)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self.where}.{key}: expected an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise ConfigError(f"{self.where}.{key}: must be >= {minimum}, got {value!r}")
        if maximum is not None and value > maximum:
            raise ConfigError(f"{self.where}.{key}: must be <= {maximum}, got {value!r}")
        return value

    def numbers(self, key: str, length: int, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        value = self._get(key, default, default is None)
        if (
            not isinstance(value, list | tuple) or len(value) != length
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            raise ConfigError(f"{self.where}.{key}: expected a list of {length} numbers, got {value!r}")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise ConfigError(f"{self.where}.{key}: values must be finite, got {value!r}")
        return out

    def table(self, key: str, *, required: bool = True) -> Table:
        value = self._get(key, {}, required)
        return Table(value, f"{self.where}.{key}" if self.where else key)

    def tables(self, key: str) -> list[Table]:
        value = self._get(key, [], False)
        if not isinstance(value, list):
            raise ConfigError(f"{self.where}.{key}: expected an array of tables, got {value!r}")
        return [Table(v, f"{self.where}.{key}[{i}]") for i, v in enumerate(value)]

    def raw(self, key: str, default: Any = None) -> Any:
        return self._get(key, default, False)

    def done(self) -> None:
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            allowed = ", ".join(sorted(self._seen)) or "none"
            raise ConfigError(
                f"{self.where}: unknown key(s) {', '.join(repr(k) for k in unknown)} (allowed: {allowed})"
            )


def read_toml(path: str | Path) -> Table:
    """The top table of a TOML file; every way the file can be unusable is a :class:`ConfigError`."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a configuration file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file in UTF-8 (byte {exc.start}); TOML files are UTF-8") \
            from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the configuration: {exc.strerror or exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None
    return Table(data, str(path))


def parse_terms(table: Table, sin_key: str, cos_key: str, *, max_coeff: float | None = None,
                unit: str = "") -> tuple[SinusoidTerm, ...]:
    """``terms = [{omega_rad_s, SIN_KEY, COS_KEY}, ...]``.

    ``|omega| <= OMEGA_MAX_RAD_S``; ``|coefficient| <= max_coeff`` when given.
    """
    terms = []
    low = -max_coeff if max_coeff is not None else None
    for term in table.tables("terms"):
        terms.append(
            SinusoidTerm(
                term.number("omega_rad_s", minimum=-OMEGA_MAX_RAD_S, maximum=OMEGA_MAX_RAD_S, unit="rad/s"),
                term.number(sin_key, 0.0, minimum=low, maximum=max_coeff, unit=unit),
                term.number(cos_key, 0.0, minimum=low, maximum=max_coeff, unit=unit),
            )
        )
        term.done()
    return tuple(terms)


def parse_reference(table: Table) -> Reference:
    """``[reference]``: ``r_d(t) = constant_m + sum of terms`` (``omega_rad_s``, ``sin_m``, ``cos_m``).

    ``r_d`` stays within :data:`R_D_MIN_M` .. :data:`R_D_MAX_M` at all times. Or
    ``shape = {kind = ...}`` alone: an enclosing shape, :func:`companion.shape_config.parse_shape`.
    """
    if "shape" in table:
        from companion.shape_config import parse_shape

        shape = parse_shape(table.table("shape"))
        table.done()
        return shape
    constant = table.number("constant_m", minimum=R_D_MIN_M, maximum=R_D_MAX_M, unit="m")
    terms = parse_terms(table, "sin_m", "cos_m", max_coeff=R_D_MAX_M, unit="m")
    table.done()
    signal = SumOfSinusoids(constant, terms)
    peak = constant + sum(t.amplitude for t in terms)
    if peak > R_D_MAX_M:
        raise ConfigError(f"{table.where}: r_d reaches {peak:g} m (constant_m + the amplitudes of the "
                          f"terms); the accepted range is {R_D_MIN_M:g} m to {R_D_MAX_M:g} m")
    lowest = signal.infimum()
    if not lowest >= R_D_MIN_M:
        raise ConfigError(f"{table.where}: r_d falls to {lowest:.6g} m (constant_m minus the amplitudes of "
                          f"the terms); the accepted range is {R_D_MIN_M:g} m to {R_D_MAX_M:g} m")
    try:
        return Reference(signal)
    except InvalidReferenceError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None


def parse_law(table: Table) -> LawParams:
    """``[law]``: the keys of :class:`LawParams`, with ``q = [q1, q2]`` and ``L = [l1, l2]``."""
    defaults = LawParams()
    kwargs: dict[str, Any] = {}
    q = table.numbers("q", 2, (defaults.q1, defaults.q2))
    ell = table.numbers("L", 2, (defaults.l1, defaults.l2))
    kwargs.update(q1=q[0], q2=q[1], l1=ell[0], l2=ell[1])
    for f in fields(LawParams):
        if f.name in ("q1", "q2", "l1", "l2"):
            continue
        default = getattr(defaults, f.name)
        if isinstance(default, str):
            kwargs[f.name] = table.string(f.name, default)
        elif f.name == "a_max_m_s2":
            kwargs[f.name] = table.number(f.name, default, positive=True, maximum=A_MAX_LIMIT_M_S2,
                                          unit="m/s^2")
        else:
            kwargs[f.name] = table.number(f.name, default)
    table.done()
    try:
        return LawParams(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None


def parse_estimator(table: Table) -> EstimatorParams:
    """``[target.estimator]``: the keys of :class:`~companion.guidance.estimation.EstimatorParams`."""
    d = EstimatorParams()
    kwargs: dict[str, Any] = dict(
        kind=table.string("kind", d.kind, choices=ESTIMATOR_KINDS),
        accel_psd_m2_s3=table.number("accel_psd_m2_s3", d.accel_psd_m2_s3, positive=True),
        position_noise_m=table.number("position_noise_m", d.position_noise_m, positive=True),
        velocity_noise_m_s=table.number("velocity_noise_m_s", d.velocity_noise_m_s, positive=True),
        initial_velocity_sigma_m_s=table.number("initial_velocity_sigma_m_s", d.initial_velocity_sigma_m_s,
                                                positive=True),
        gate_probability=table.number("gate_probability", d.gate_probability, positive=True),
        reacquire_after=table.integer("reacquire_after", d.reacquire_after, minimum=2),
        max_position_sigma_m=table.number("max_position_sigma_m", d.max_position_sigma_m, positive=True),
    )
    table.done()
    try:
        return EstimatorParams(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{table.where}: {exc}") from None

"""Guidance laws by name: the enclosing law and the baselines, as the command line names them.

========================  ====================================================
name                      law
========================  ====================================================
``sdre-ismc``             :class:`~companion.guidance.law.EnclosingLaw` (the
                          paper's SDRE nominal input plus super-twisting ISMC)
``lyapunov-vf``           :class:`~companion.guidance.baselines.LyapunovVectorFieldLaw`
``fblin-pd``              :class:`~companion.guidance.baselines.FeedbackLinearisingRangeLaw`
========================  ====================================================

The baselines take the enclosing law's acceleration limit ``a_max`` (and the
feedback-linearising law its ``min_abs_sin_look``), so every law flies under
the same limit; their own tuning can be overridden key by key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from companion.guidance.baselines import (
    FeedbackLinearisingParams,
    FeedbackLinearisingRangeLaw,
    LyapunovVectorFieldLaw,
    VectorFieldParams,
)
from companion.guidance.law import EnclosingLaw, LawParams
from companion.guidance.protocol import GuidanceLaw

__all__ = ["LAW_NAMES", "make_law", "baseline_params_type"]

LAW_NAMES = ("sdre-ismc", "lyapunov-vf", "fblin-pd")


def baseline_params_type(name: str) -> type | None:
    """The parameter dataclass a baseline's overrides are checked against (None for sdre-ismc)."""
    return {"lyapunov-vf": VectorFieldParams, "fblin-pd": FeedbackLinearisingParams}.get(name)


def make_law(name: str, law_params: LawParams, overrides: Mapping[str, Any] | None = None) -> GuidanceLaw:
    """A fresh law object named ``name``.

    Raises
    ------
    ValueError
        For an unknown name, an override of an unknown parameter, or an invalid value.
    """
    overrides = dict(overrides or {})
    if name == "sdre-ismc":
        if overrides:
            raise ValueError("sdre-ismc takes its parameters from the [law] table, not overrides")
        return EnclosingLaw(law_params)
    params_type = baseline_params_type(name)
    if params_type is None:
        raise ValueError(f"unknown law {name!r}; choose from {', '.join(LAW_NAMES)}")
    allowed = {f.name for f in dataclasses.fields(params_type)}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise ValueError(f"{name}: unknown parameter(s) {', '.join(unknown)} "
                         f"(allowed: {', '.join(sorted(allowed))})")
    base: dict[str, Any] = {"a_max_m_s2": law_params.a_max_m_s2}
    if name == "fblin-pd":
        base["min_abs_sin_look"] = law_params.min_abs_sin_look
    base.update(overrides)
    params = params_type(**base)
    return LyapunovVectorFieldLaw(params) if name == "lyapunov-vf" else FeedbackLinearisingRangeLaw(params)

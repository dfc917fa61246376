"""The interface every guidance law offers to the simulator, the sweep and the companion.

A guidance law is a stateful object with two methods:

* ``reset()`` forgets all history, so the next step starts a new engagement;
* ``step(dt_s, rel, ref)`` advances the law by ``dt_s`` seconds on the measured
  relative state ``rel`` [engdyn] and the reference sample ``ref`` and returns a
  :class:`~companion.guidance.law.Command`.

:class:`~companion.guidance.law.EnclosingLaw` and the baselines of
:mod:`companion.guidance.baselines` satisfy it, so every tool runs any of them
unchanged.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from companion.guidance.kinematics import RelativeState
from companion.guidance.law import Command
from companion.guidance.reference import ReferenceSample

__all__ = ["GuidanceLaw"]


@runtime_checkable
class GuidanceLaw(Protocol):
    """Structural type of a guidance law: ``reset()`` and ``step(dt_s, rel, ref) -> Command``."""

    def reset(self) -> None:
        """Forget all history; the next :meth:`step` starts a new engagement."""
        ...

    def step(self, dt_s: float, rel: RelativeState, ref: ReferenceSample) -> Command:
        """Advance by ``dt_s`` seconds and return the command for the new measured state."""
        ...

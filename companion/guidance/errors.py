"""The guidance core's defined failures: the errors a caller may catch and act on.

Both are :class:`ValueError` subclasses (the input is what is wrong). A caller that skips a control step
on them (:class:`companion.loop.Companion`) catches exactly these, so that any other exception, a defect,
is not mistaken for a state the law cannot act on.
"""

from __future__ import annotations

__all__ = ["GuidanceError", "CoincidentError"]


class GuidanceError(ValueError):
    """Input the law cannot act on (non-finite state, bad step) or an unrecoverable solver failure."""


class CoincidentError(GuidanceError):
    """The pursuer is on the target (range zero or not a number): no line of sight, no relative state."""

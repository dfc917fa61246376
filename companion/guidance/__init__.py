"""The guidance core: pure numerics, no I/O, no clocks."""

from companion.guidance.kinematics import PlanarState, RelativeState, relative_state
from companion.guidance.law import Command, EnclosingLaw, GuidanceError, LawParams
from companion.guidance.reference import Reference, ReferenceSample, SinusoidTerm, SumOfSinusoids

__all__ = [
    "PlanarState", "RelativeState", "relative_state", "Command", "EnclosingLaw", "GuidanceError",
    "LawParams", "Reference", "ReferenceSample", "SumOfSinusoids", "SinusoidTerm",
]

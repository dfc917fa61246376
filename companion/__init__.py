"""enclose: robust near-optimal target enclosing guidance as a MAVLink companion.

The guidance law works on its own, without MAVLink, a clock or the simulator: build it once, step it at
each new measurement with the time since the last one, the relative state and the desired range, and
read the lateral acceleration to command. An 8 m/s vehicle on a 35 m circle around a still target, flying
along it (east, the target due north), is asked for the circle's own turn, about ``v^2 / r_d`` to the
left (positive is counter-clockwise; angles in radians, counter-clockwise from +x):

>>> from companion import EnclosingLaw, LawParams, PlanarState, Reference, relative_state
>>> pursuer = PlanarState(x_m=0.0, y_m=0.0, speed_m_s=8.0, heading_rad=0.0)
>>> target = PlanarState(x_m=0.0, y_m=35.0, speed_m_s=0.0, heading_rad=0.0)
>>> law = EnclosingLaw(LawParams(a_max_m_s2=4.0))
>>> cmd = law.step(0.05, relative_state(pursuer, target), Reference.constant(35.0).at(0.0))
>>> print(f"{cmd.lateral_accel_m_s2:.3f} m/s^2, saturated {cmd.saturated}")
1.830 m/s^2, saturated False

:class:`LawParams` defaults are the paper's (section Simulations); ``enclose tune`` sizes them for a
vehicle. :class:`Command` carries the law's internals beside the command (``nominal_accel_m_s2``,
``sliding_surface_m_s``, ...). Importing this package loads the guidance core only (numpy, no plotting, no
MAVLink, nothing of the simulator).
"""

from companion.guidance.kinematics import (
    PlanarState,
    RelativeState,
    relative_state,
    relative_state_from_polar,
)
from companion.guidance.law import Command, EnclosingLaw, GuidanceError, LawParams
from companion.guidance.reference import (
    Reference,
    ReferenceSample,
    SinusoidTerm,
    SumOfSinusoids,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "EnclosingLaw", "LawParams", "Command", "GuidanceError",
    "PlanarState", "RelativeState", "relative_state", "relative_state_from_polar",
    "Reference", "ReferenceSample", "SumOfSinusoids", "SinusoidTerm",
]

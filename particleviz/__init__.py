"""particleviz: Witkin's particle-system dynamics, made fast and inspectable.

The public API (see README.md and the docs/ site): build a :class:`ParticleSystem`, add forces and
colliders, step it with a :class:`Simulation` and stream frames to sinks from :mod:`particleviz.record`.
"""

from . import record
from .colliders import Box, Collider, Plane, Sphere
from .constraints import Constraint, ConstraintSolver, OnCircle, Pins, Rods
from .emitters import Emitter, cone, point, uniform_box, uniform_disc
from .errors import RecordingError, StabilityError
from .forces import (
    DampedSprings,
    Force,
    ForceField,
    Gravity,
    MouseSpring,
    NBodyGravity,
    SoftSpheres,
    ViscousDrag,
)
from .integrators import (
    DOP853,
    INTEGRATORS,
    RK4,
    RK23,
    RK45,
    Euler,
    ImplicitEuler,
    Integrator,
    Midpoint,
    SymplecticEuler,
    Verlet,
    make_integrator,
)
from .kernels import get_threads, set_threads
from .simulation import RunSummary, Simulation
from .system import ParticleSystem

__version__ = "0.1.0"

__all__ = [
    "Box", "Collider", "cone", "Constraint", "ConstraintSolver", "DampedSprings", "DOP853", "Emitter",
    "Euler", "Force", "ForceField", "get_threads", "Gravity", "ImplicitEuler", "Integrator",
    "INTEGRATORS", "make_integrator", "Midpoint", "MouseSpring", "NBodyGravity", "OnCircle",
    "ParticleSystem", "Pins", "Plane", "point", "record", "RK23", "RecordingError", "RK4", "RK45",
    "Rods", "RunSummary", "set_threads", "Simulation", "SoftSpheres", "Sphere", "StabilityError",
    "SymplecticEuler", "uniform_box", "uniform_disc", "Verlet", "ViscousDrag",
]

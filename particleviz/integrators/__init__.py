"""ODE solvers behind Witkin's solver interface.

Generic explicit methods (Euler, midpoint, RK4, the adaptive embedded pairs) only ever ask the system for
the derivative of a phase-space state. The split methods (symplectic Euler, velocity Verlet) use the
positions and the accelerations separately, and implicit Euler also uses the springs' Jacobian products.
:mod:`.base` holds the contract every integrator follows (a checklist for writing one).

| name               | order | stable on the undamped oscillator for | module          |
|--------------------|-------|---------------------------------------|-----------------|
| euler              | 1     | never (energy grows every step)       | explicit        |
| symplectic_euler   | 1     | omega * h < 2 (energy bounded)        | symplectic      |
| midpoint           | 2     | never without damping (slow growth)   | explicit        |
| verlet             | 2     | omega * h < 2 (energy bounded)        | symplectic      |
| rk4                | 4     | omega * h < 2 sqrt(2) ~ 2.83          | explicit        |
| implicit_euler     | 1     | any h (damps)                         | implicit        |
| rk23, rk45, dop853 | 3,5,8 | error-controlled                      | embedded        |
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import (
    ALIASES,
    FUSED_KINDS,
    INTEGRATORS,
    FusedCollider,
    FusedColliders,
    Integrator,
    make_integrator,
    register,
    stamp_valid,
)
from .embedded import DOP853, RK23, RK45, EmbeddedRK
from .explicit import RK4, Euler, Midpoint
from .implicit import ImplicitEuler
from .symplectic import SymplecticEuler, Verlet

# every module of this package registers its integrators: a new module needs no line here
for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")

__all__ = [
    "ALIASES", "DOP853", "EmbeddedRK", "Euler", "FUSED_KINDS", "FusedCollider", "FusedColliders",
    "INTEGRATORS", "ImplicitEuler", "Integrator",
    "Midpoint", "RK23", "RK4", "RK45", "SymplecticEuler", "Verlet", "make_integrator", "register",
    "stamp_valid",
]

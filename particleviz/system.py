"""ParticleSystem: the state arrays, the forces and colliders acting on them, and Witkin's solver interface.

State is structure-of-arrays: one phase-space buffer ``(2, dim, capacity)`` float64 holding positions
(``[0]``) and velocities (``[1]``), each coordinate a contiguous run. Only the first ``n`` columns are
live; the capacity grows geometrically so adding particles between steps costs amortised O(1) per
particle, and removal compacts in place (order preserved).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import kernels
from .indices import as_indices
from .state import ParticleState
from .validation import as_bool_per_particle, as_masses, as_points

if TYPE_CHECKING:  # pragma: no cover
    from .constraints import ConstraintSolver
    from .contact import ContactPass


@dataclass
class ForcePlan:
    """What the force pass has to do, decided once per change of the scene (not per step).

    Attributes:
        g: (dim,) sum of all uniform gravitational accelerations, m/s^2 (folded out of the force loop).
        drag_k: sum of all uniform viscous drag coefficients, kg/s (folded out of the force loop).
        accumulating: the force objects that still add into the accumulator each evaluation.
        velocity_dependent: True when any force reads velocities (drag, damped springs, fields...).
        uniform: every live particle is free and all masses are equal (no per-particle reads needed).
        inv_m0: the common inverse mass when ``uniform``.
        mass_code: what the fused step must read per particle: 1 nothing (``uniform``), 2 the inverse
            masses only (every particle free), 0 the inverse masses and the free flags (some are pinned).
        constrained: the system has constraints: every force evaluation ends with the constraint solve,
            which adds the constraint forces into the accumulator (so ``eval_forces`` always returns
            True), and the forces are velocity dependent (J-dot q-dot, kd C-dot). A compiled path that
            bypasses ``eval_forces`` must fall back to it when this is set.
    """

    g: np.ndarray
    drag_k: float
    accumulating: list
    velocity_dependent: bool
    uniform: bool
    inv_m0: float
    constrained: bool = False
    mass_code: int = 0


@dataclass(frozen=True)
class StateBuffers:
    """The state buffers integrators and colliders work on (views, not copies; only ``[..., :n]`` live).

    Attributes:
        y: ``(2, dim, capacity)`` phase space, ``y[0]`` positions (m), ``y[1]`` velocities (m/s).
        force: ``(dim, capacity)`` force accumulator (N), filled by ``eval_forces``.
        mass, inv_mass: ``(capacity,)`` kg and 1/kg.
        free: ``(capacity,)`` 1.0 for a moving particle, 0.0 for a pinned one.
        n: live particles.
    """

    y: np.ndarray
    force: np.ndarray
    mass: np.ndarray
    inv_mass: np.ndarray
    free: np.ndarray
    n: int

    @property
    def positions(self) -> np.ndarray:
        """``(dim, capacity)`` positions buffer (``y[0]``)."""
        return self.y[0]

    @property
    def velocities(self) -> np.ndarray:
        """``(dim, capacity)`` velocities buffer (``y[1]``)."""
        return self.y[1]


class ParticleSystem:
    """A set of point masses with the forces and colliders acting on them.

    Args:
        dim: spatial dimension, 2 or 3.
        capacity: initial number of particle slots (grows automatically).

    The public arrays are views into the state buffers: ``positions`` and ``velocities`` are
    ``(N, dim)`` (metres, metres/second), ``masses`` ``(N,)`` kilograms (read-only view; change with
    :meth:`set_masses`), ``fixed`` ``(N,)`` bool (read-only; change with :meth:`set_fixed`). ``time`` is
    the simulated time in seconds.
    """

    # the state arrays (see _alloc): (2, dim, capacity) phase space, (dim, capacity) forces, (capacity,) rest
    _y: np.ndarray
    _f: np.ndarray
    _mass: np.ndarray
    _inv_mass: np.ndarray
    _free: np.ndarray
    _death: np.ndarray

    def __init__(self, dim: int = 3, capacity: int = 16) -> None:
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or int(dim) not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 0:
            raise ValueError(f"ParticleSystem: capacity must be an integer >= 0, got {capacity!r}")
        self.dim = int(dim)
        self.time = 0.0
        self.forces: list = []
        self.colliders: list = []
        #: constraint objects (see :mod:`particleviz.constraints`), solved in every force evaluation
        self.constraints: list = []
        #: the :class:`~particleviz.contact.ContactPass` of the simulation stepping this system (its
        #: sustained-contact forces enter every force evaluation), or None
        self.contact: ContactPass | None = None
        self._constraint_solver: ConstraintSolver | None = None
        self._n = 0
        self._alloc(max(int(capacity), 1))
        # bumped whenever particles, forces or colliders change: the simulation re-plans on change
        self.version = 0
        # bumped whenever the state is overwritten from outside the integrator (set_state, setters,
        # collision responses): integrators that cache derivatives check it
        self.edits = 0
        self._plan: ForcePlan | None = None
        self._plan_version = -1
        self._state_buffers: StateBuffers | None = None
        #: number of force-pass evaluations so far (for work–precision benchmarks)
        self.force_evaluations = 0

    # ------------------------------------------------------------------ storage
    def _alloc(self, cap: int) -> None:
        old_n = self._n
        y = np.zeros((2, self.dim, cap))
        f = np.zeros((self.dim, cap))
        mass = np.ones(cap)
        inv_mass = np.zeros(cap)
        free = np.zeros(cap)
        death = np.full(cap, np.inf)
        if hasattr(self, "_y"):
            y[:, :, :old_n] = self._y[:, :, :old_n]
            mass[:old_n] = self._mass[:old_n]
            inv_mass[:old_n] = self._inv_mass[:old_n]
            free[:old_n] = self._free[:old_n]
            death[:old_n] = self._death[:old_n]
        self._y, self._f = y, f
        self._mass, self._inv_mass, self._free, self._death = mass, inv_mass, free, death
        self.capacity = cap

    def _ensure_capacity(self, n: int) -> None:
        if n > self.capacity:
            self._alloc(max(n, 2 * self.capacity))

    # ------------------------------------------------------------------ particles
    @property
    def n(self) -> int:
        """Number of live particles."""
        return self._n

    def __len__(self) -> int:
        return self._n

    def add_particles(
        self,
        positions,
        velocities=None,
        masses=1.0,
        fixed=False,
        lifetime: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """Append particles and return their indices (int64 array).

        Args:
            positions: ``(K, dim)`` metres (a single ``(dim,)`` point is accepted).
            velocities: ``(K, dim)`` m/s, default zero. Fixed particles always get zero velocity.
            masses: scalar or ``(K,)`` kilograms, each > 0 and finite.
            fixed: scalar or ``(K,)`` bool; fixed (pinned) particles never move.
            lifetime: optional seconds from now after which the particles are removed (emitters).
        """
        x = as_points(positions, self.dim, "positions")
        k = x.shape[0]
        v = np.zeros_like(x) if velocities is None else as_points(velocities, self.dim, "velocities", k)
        m = as_masses(masses, k, "masses")
        fx = as_bool_per_particle(fixed, k, "fixed")
        if lifetime is not None:
            life = np.asarray(lifetime, dtype=np.float64)
            if life.shape not in ((), (k,)):
                raise ValueError(f"lifetime must be a scalar or have shape ({k},), got {life.shape}")
            if not np.all(np.isfinite(life)) or np.any(life <= 0):
                raise ValueError("lifetime must be finite and > 0 seconds")
        start = self._n
        self._ensure_capacity(start + k)
        sl = slice(start, start + k)
        self._y[0, :, sl] = x.T
        self._y[1, :, sl] = np.where(fx[:, None], 0.0, v).T
        self._mass[sl] = m
        self._free[sl] = np.where(fx, 0.0, 1.0)
        self._inv_mass[sl] = 1.0 / m
        self._death[sl] = np.inf if lifetime is None else self.time + life
        self._n = start + k
        self.version += 1
        return np.arange(start, start + k, dtype=np.int64)

    def remove_particles(self, indices) -> None:
        """Remove particles by index or boolean mask of length N; the rest keep their order (indices above
        shift down).

        Forces holding particle indices (springs) are told the new numbering; springs touching a removed
        particle are removed with it.
        """
        idx = as_indices(indices, self._n, "indices")
        if idx.size == 0:
            return
        keep = np.ones(self._n, dtype=bool)
        keep[idx] = False
        self._compact(keep)

    def remove_expired(self) -> int:
        """Remove particles whose lifetime has ended (death time <= ``time``); returns how many."""
        n = self._n
        dead = self._death[:n] <= self.time
        count = int(np.count_nonzero(dead))
        if count:
            self._compact(~dead)
        return count

    def _compact(self, keep: np.ndarray) -> None:
        n = self._n
        m = int(np.count_nonzero(keep))
        old_to_new = np.full(n, -1, dtype=np.int64)
        old_to_new[keep] = np.arange(m)
        for arr in (self._mass, self._inv_mass, self._free, self._death):
            arr[:m] = arr[:n][keep]
        self._y[:, :, :m] = self._y[:, :, :n][:, :, keep]
        self._n = m
        for force in self.forces:
            force.on_reindex(old_to_new)
        for constraint in self.constraints:
            constraint.on_reindex(old_to_new)
        self.version += 1

    @property
    def positions(self) -> np.ndarray:
        """``(N, dim)`` view of the positions in metres (writes go to the state).

        Assigning ``system.positions = ...`` is always seen by the integrators. After writing into the
        view in place between steps outside a simulation controller, call :meth:`touch` so integrators
        that cache derivatives (Verlet, the adaptive ones) re-evaluate them.
        """
        return self._y[0, :, : self._n].T

    @positions.setter
    def positions(self, value) -> None:
        self._y[0, :, : self._n] = as_points(value, self.dim, "positions", self._n).T
        self.edits += 1

    @property
    def velocities(self) -> np.ndarray:
        """``(N, dim)`` view of the velocities in m/s (writes go to the state)."""
        return self._y[1, :, : self._n].T

    @velocities.setter
    def velocities(self, value) -> None:
        self._y[1, :, : self._n] = as_points(value, self.dim, "velocities", self._n).T
        self.edits += 1

    @property
    def masses(self) -> np.ndarray:
        """``(N,)`` read-only view of the masses in kg."""
        view = self._mass[: self._n]
        view.flags.writeable = False
        return view

    def set_masses(self, masses, indices=None) -> None:
        """Set masses (kg, > 0) of all particles or of ``indices`` (integer indices or a boolean mask of
        length N); a per-particle ``masses`` array must not name a particle twice."""
        if indices is None:
            idx = np.arange(self._n)
        else:
            idx = as_indices(indices, self._n, "indices", unique=np.ndim(masses) > 0)
        m = as_masses(masses, idx.size, "masses")
        self._mass[idx] = m
        self._inv_mass[idx] = 1.0 / m
        self.version += 1

    @property
    def fixed(self) -> np.ndarray:
        """``(N,)`` read-only bool array: True for pinned particles (change with :meth:`set_fixed`)."""
        out = self._free[: self._n] == 0.0
        out.flags.writeable = False
        return out

    def set_fixed(self, indices, fixed: bool = True) -> None:
        """Pin (``fixed=True``) or release particles given by index or boolean mask of length N; pinned
        particles get zero velocity."""
        idx = as_indices(indices, self._n, "indices")
        if not isinstance(fixed, (bool, np.bool_)):
            raise TypeError(f"fixed must be True or False, got {type(fixed).__name__}")
        self._free[idx] = 0.0 if fixed else 1.0
        if fixed:
            self._y[1, :, idx] = 0.0
        self.version += 1

    @property
    def force_accumulator(self) -> np.ndarray:
        """``(N, dim)`` view of the force accumulator (newtons) as left by the last :meth:`derivative`."""
        return self._f[:, : self._n].T

    def touch(self) -> None:
        """Note that a force's parameters changed between steps (invalidates cached derivatives)."""
        self.edits += 1

    # ------------------------------------------------------------------ scene
    def add_force(self, force):
        """Add a force object (see :mod:`particleviz.forces`); returns it."""
        if isinstance(force, type):
            raise TypeError(f"add_force: got the class {force.__name__}, not a force object; "
                            f"call it first, e.g. add_force({force.__name__}(...))")
        if any(f is force for f in self.forces):
            raise ValueError(f"add_force: this {type(force).__name__} object is already in the system "
                             "(adding it twice would apply it twice)")
        from .forces import Force

        if not isinstance(force, Force):
            raise TypeError(f"{type(force).__name__} is not a particleviz force: subclass particleviz.Force "
                            "(its docstring lists the protocol; only accumulate is required)")
        force.bind(self)
        self.forces.append(force)
        self.version += 1
        return force

    def remove_force(self, force) -> None:
        self.forces.remove(force)
        self.version += 1

    def add_collider(self, collider):
        """Add a collider (see :mod:`particleviz.colliders`); returns it."""
        if isinstance(collider, type):
            raise TypeError(f"add_collider: got the class {collider.__name__}, not a collider object")
        from .colliders import Collider

        if not isinstance(collider, Collider):
            raise TypeError(f"{type(collider).__name__} is not a particleviz collider: subclass "
                            "particleviz.Collider")
        collider.check_dim(self.dim)
        self.colliders.append(collider)
        self.version += 1
        return collider

    def add_constraint(self, constraint):
        """Add a constraint object (:class:`~particleviz.Rods`, :class:`~particleviz.OnCircle`,
        :class:`~particleviz.Pins` or a :class:`~particleviz.Constraint` subclass); returns it.

        From then on every force evaluation solves for the constraint forces, and a simulation projects
        the state back onto the constraints after each step (see :attr:`constraint_solver` for the
        tolerances, the iteration caps and the last solve's and projection's figures).
        """
        from .constraints import Constraint

        if isinstance(constraint, type):
            raise TypeError(f"add_constraint: got the class {constraint.__name__}, not a constraint object")
        if not isinstance(constraint, Constraint):
            raise TypeError(f"{type(constraint).__name__} is not a particleviz constraint: subclass "
                            "particleviz.Constraint")
        if any(c is constraint for c in self.constraints):
            raise ValueError(f"add_constraint: this {type(constraint).__name__} object is already in the "
                             "system")
        constraint.bind(self)
        self.constraints.append(constraint)
        self.version += 1
        return constraint

    def remove_constraint(self, constraint) -> None:
        """Remove a constraint object added with :meth:`add_constraint`."""
        if not any(c is constraint for c in self.constraints):
            raise ValueError("remove_constraint: this constraint is not in the system")
        self.constraints = [c for c in self.constraints if c is not constraint]
        self.version += 1

    @property
    def constraint_solver(self):
        """The :class:`~particleviz.constraints.ConstraintSolver` (settings ``tolerance``,
        ``max_iterations``, ``warm_start``, ``method``, ``projection``, ``projection_tolerance``,
        ``projection_max_iterations``; the last solve's ``iterations``, ``residual``, ``max_violation``
        and the last projection's figures, all in ``stats()``)."""
        if self._constraint_solver is None:
            from .constraints import ConstraintSolver

            self._constraint_solver = ConstraintSolver()
        return self._constraint_solver

    @constraint_solver.setter
    def constraint_solver(self, solver) -> None:
        from .constraints import ConstraintSolver

        if not isinstance(solver, ConstraintSolver):
            raise TypeError(f"constraint_solver must be a ConstraintSolver, got {type(solver).__name__}")
        self._constraint_solver = solver
        self.edits += 1

    def projecting_solver(self):
        """The :attr:`constraint_solver` when the system has constraints and its projection is on (the
        step then projects the state back onto them), else None."""
        if not self.constraints:
            return None
        solver = self.constraint_solver
        return solver if solver.projection else None

    def snapshot(self) -> ParticleState:
        """A copy of everything about the particles that changes as the system runs (state, masses, pins,
        lifetimes, time); :meth:`restore` puts it back."""
        n = self._n
        return ParticleState(self._y[:, :, :n].copy(), self._mass[:n].copy(), self._free[:n].copy(),
                             self._death[:n].copy(), float(self.time))

    def restore(self, state: ParticleState) -> None:
        """Put back a :meth:`snapshot`: the particles (their number too), masses, pins, lifetimes and the
        time. Forces and constraints are restored by their own ``restore``."""
        n = state.n
        self._ensure_capacity(n)
        self._n = n
        self._y[:, :, :n] = state.y
        self._mass[:n] = state.mass
        self._inv_mass[:n] = 1.0 / state.mass
        self._free[:n] = state.free
        self._death[:n] = state.death
        self.time = state.time
        self.version += 1
        self.edits += 1

    # ------------------------------------------------------------------ Witkin's solver interface
    def state_size(self) -> int:
        """Length of the phase-space vector: 2 * dim * N."""
        return 2 * self.dim * self._n

    def get_state(self) -> np.ndarray:
        """Copy of the phase-space state, flat ``(2 * dim * N,)``: all x coordinates then all v."""
        return self._y[:, :, : self._n].copy().reshape(-1)

    def set_state(self, y) -> None:
        """Overwrite positions and velocities from a flat state vector (see :meth:`get_state`)."""
        y = np.asarray(y, dtype=np.float64)
        if y.size != self.state_size():
            raise ValueError(f"state must have {self.state_size()} entries, got {y.size}")
        self._y[:, :, : self._n] = y.reshape(2, self.dim, self._n)
        self.edits += 1

    def derivative(self) -> np.ndarray:
        """Witkin's derivEval: clear forces, let every force add in place, gather ``[v, f/m]``.

        Returns a new flat array of the same layout as :meth:`get_state`. Fixed particles get zero.
        """
        n = self._n
        self._f[:, :n] = 0.0
        for force in self.forces:
            force.accumulate(self._y[0], self._y[1], self.time, self._f, n, self)
        if self.constraints:  # nothing folded here: the applied force Q is all in the accumulator
            self.constraint_solver.solve(self, self._y, self._f, np.zeros(self.dim), 0.0)
        self.force_evaluations += 1
        out = np.empty((2, self.dim, n))
        free = self._free[:n] > 0.0
        # a select, not a multiply by the mask: a fixed particle ignores even a non-finite force
        out[0] = np.where(free, self._y[1, :, :n], 0.0)
        out[1] = np.where(free, self._f[:, :n] * self._inv_mass[:n], 0.0)
        return out.reshape(-1)

    # ------------------------------------------------------------------ fast internal evaluation
    def plan(self) -> ForcePlan:
        """The force plan for the current scene, rebuilt only when the scene changed."""
        if self._plan is None or self._plan_version != self.version:
            self._plan = self._make_plan()
            self._plan_version = self.version
        return self._plan

    def _make_plan(self) -> ForcePlan:
        g = np.zeros(self.dim)
        drag_k = 0.0
        accumulating = []
        velocity_dependent = False
        for force in self.forces:
            folded = force.folded()
            if folded is not None and folded[0] == "gravity":
                g += folded[1]
            elif folded is not None and folded[0] == "drag":
                drag_k += folded[1]
                velocity_dependent = True
            else:
                accumulating.append(force)
                velocity_dependent |= bool(force.depends_on_velocity)
        n = self._n
        all_free = bool(n == 0 or np.all(self._free[:n] == 1.0))
        uniform = all_free and bool(n == 0 or np.all(self._mass[:n] == self._mass[0]))
        mass_code = 1 if uniform else (2 if all_free else 0)
        inv_m0 = float(self._inv_mass[0]) if n else 1.0
        constrained = bool(self.constraints)
        # constraint forces read velocities (J-dot q-dot, kd C-dot): cached accelerations would be stale
        return ForcePlan(g, drag_k, accumulating, velocity_dependent or constrained, uniform, inv_m0,
                         constrained, mass_code)

    def eval_forces(self, Y: np.ndarray, t: float) -> bool:
        """Clear the accumulator and add the non-folded forces at state buffer ``Y``, then (with
        constraints) the constraint forces, solved against all applied forces including the folded
        gravity and drag, or (without) the sustained-contact forces of :attr:`contact`;
        returns use_f (whether the accumulator was written)."""
        plan = self.plan()
        self.force_evaluations += 1
        if plan.constrained:
            self._f[:, : self._n] = 0.0
            for force in plan.accumulating:
                force.accumulate(Y[0], Y[1], t, self._f, self._n, self)
            self.constraint_solver.solve(self, Y, self._f, plan.g, plan.drag_k)
            return True
        use_f = self._accumulate(Y, t, plan)
        if self.contact is not None:
            use_f = self.contact.forces(Y, self._f, self._inv_mass, self._free, plan.g, plan.drag_k, self._n,
                                        use_f)
        return use_f

    def _accumulate(self, Y: np.ndarray, t: float, plan: ForcePlan) -> bool:
        if not plan.accumulating:
            return False
        n = self._n
        first = plan.accumulating[0]
        assign = getattr(first, "assign", None)
        if assign is not None:  # the first force overwrites the accumulator: no clearing pass
            assign(Y[0], Y[1], t, self._f, n, self)
        else:
            self._f[:, :n] = 0.0
            first.accumulate(Y[0], Y[1], t, self._f, n, self)
        for force in plan.accumulating[1:]:
            force.accumulate(Y[0], Y[1], t, self._f, n, self)
        return True

    def eval_derivative(self, Y: np.ndarray, t: float, DY: np.ndarray) -> None:
        """DY = d/dt Y at time t for a ``(2, dim, capacity)`` state buffer, with folded forces."""
        plan = self.plan()
        use_f = self.eval_forces(Y, t)
        kernels.gather_derivative(Y, self._f, self._inv_mass, self._free, plan.g, plan.drag_k, DY,
                                  self._n, use_f)

    def buffers(self) -> StateBuffers:
        """The live state buffers (views; valid until particles are added beyond the capacity)."""
        b = self._state_buffers
        # every buffer is reallocated together with _y (see _alloc), so (_y, n) identifies the view
        if b is None or b.y is not self._y or b.n != self._n:
            b = self._state_buffers = StateBuffers(self._y, self._f, self._mass, self._inv_mass, self._free,
                                                   self._n)
        return b

    def new_buffer(self) -> np.ndarray:
        """A zeroed ``(2, dim, capacity)`` scratch state buffer."""
        return np.zeros_like(self._y)

    # ------------------------------------------------------------------ energy
    def kinetic_energy(self) -> float:
        """Sum of 1/2 m |v|^2 in joules."""
        return float(kernels.kinetic_energy(self._y, self._mass, self._n))

    def potential_energy(self) -> float:
        """Sum of the potential energies of every force that has one, in joules."""
        total = 0.0
        for force in self.forces:
            total += float(force.potential_energy(self._y[0], self._n, self))
        return total

    def frame_state(self, out: np.ndarray) -> tuple[float, float]:
        """One pass over the state for a recorded frame: packs the positions into ``out`` ((>= N, 3)
        float32, z = 0 in 2-D) and returns ``(kinetic, potential)`` energies in joules.

        Equal to :meth:`kinetic_energy` / :meth:`potential_energy` up to rounding (other summation
        order): uniform gravity's energy comes from the mass moment sum m x of the same pass; other
        forces' energies from their own ``potential_energy``. One pass instead of two energy passes and a
        numpy float32 conversion (docs/speed.md has the figures).
        """
        ke, sx, sy, sz = kernels.frame_pass(self._y, self._mass, self._n, out)
        plan = self.plan()  # folded gravity is plan.g; folded drag has no energy; the rest accumulate
        moment = (sx, sy, sz)
        pe = -sum(float(plan.g[d]) * moment[d] for d in range(self.dim))
        for force in plan.accumulating:
            pe += float(force.potential_energy(self._y[0], self._n, self))
        return float(ke), pe

    def total_energy(self) -> float:
        return self.kinetic_energy() + self.potential_energy()

    def momentum(self) -> np.ndarray:
        """Total linear momentum (dim,) kg m/s."""
        n = self._n
        return (self._y[1, :, :n] * self._mass[:n]).sum(axis=1)

    def center_of_mass(self) -> np.ndarray:
        n = self._n
        return (self._y[0, :, :n] * self._mass[:n]).sum(axis=1) / self._mass[:n].sum()

    def fixed_indices(self) -> np.ndarray:
        return np.flatnonzero(self._free[: self._n] == 0.0)

    def iter_forces(self, kind: type) -> Iterable:
        return (f for f in self.forces if isinstance(f, kind))

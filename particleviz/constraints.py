"""Constraints by Witkin's Lagrange-multiplier method (*Constrained Dynamics*, SIGGRAPH course notes).

Each constraint object holds many scalar constraints ``C(q) = 0`` (one :class:`Rods` holds all M rods).
Every derivative evaluation, after the applied forces ``Q`` are in the accumulator, the
:class:`ConstraintSolver` solves

    J W J^T lam = -Jdot qdot - J W Q - ks C - kd Cdot

(``J = dC/dq``, ``W`` the inverse masses, 0 for fixed particles) and adds the constraint force
``Q^ = J^T lam``. On an exact solve ``Cddot = -ks C - kd Cdot``: the feedback ``(ks, kd)`` (1/s^2, 1/s)
pulls a drifted state back like a critically damped oscillator for ``kd = 2 sqrt(ks)``; ``(0, 0)`` only
keeps ``Cddot = 0``, so round-off and truncation drift stays. Constraint forces do no work on an exact
solution (``Q^ . qdot = lam . J qdot = lam . Cdot = 0``), so energies need no constraint term.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from . import kernels
from .indices import as_indices
from .sink import ColliderInfo
from .validation import as_int, as_points, as_positive_per_particle, as_real, as_vector


def _feedback(value) -> tuple[float, float]:
    try:
        ks, kd = value
    except (TypeError, ValueError):
        raise ValueError(f"feedback must be a pair (ks, kd) in 1/s^2 and 1/s, got {value!r}") from None
    return as_real(ks, "feedback ks", nonnegative=True), as_real(kd, "feedback kd", nonnegative=True)


class Constraint:
    """Base class for constraint objects: the protocol every solver layer relies on.

    - ``bind(system)``: called once by ``system.add_constraint``: validate indices and geometry against
      the system, fill defaults from the current state.
    - ``rows`` (int): how many scalar constraints the object holds now.
    - ``fill(X, V, off, idx, J, C, rhs)`` (required): for the ``(dim, capacity)`` position and velocity
      buffers, write rows ``off .. off + rows``: ``idx[r]`` the (at most two) particles of row ``r``
      (-1: none), ``J[r, k]`` the ``(dim,)`` Jacobian block dC_r/dx of particle ``idx[r, k]``, ``C[r]``
      the constraint value and ``rhs[r] = -Jdot qdot - ks C - kd Cdot``. Vectorised (compiled) over all
      rows; the solver subtracts ``J W Q`` itself.
    - ``feedback``: ``(ks, kd)``, 1/s^2 and 1/s, >= 0 (see the module docstring).
    - what to draw: ``segments()`` ``(M, 2)`` particle pairs drawn as lines (rods; default None) and
      ``guides()`` static :class:`~particleviz.sink.ColliderInfo` primitives (``"polyline"`` wires,
      ``"markers"`` pins; default none).
    - ``on_reindex(old_to_new)``: particles were removed (-1 = removed); drop what touched them.
    - ``snapshot()`` / ``restore(state, n)``: what a simulation's reset puts back (the attributes named in
      ``indexed``: what reindexing or a controller changes).
    """

    rows: int = 0
    #: the array attributes that removing particles (or a controller) changes: a reset restores them
    indexed: tuple[str, ...] = ()

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the :attr:`indexed` attributes."""
        return {name: np.array(getattr(self, name), copy=True) for name in self.indexed}

    def restore(self, state: dict[str, np.ndarray], n: int) -> None:
        """Put back a :meth:`snapshot` (``n``: the particles after the reset)."""
        for name, value in state.items():
            setattr(self, name, np.ascontiguousarray(value.copy()))

    def __init__(self, feedback=(0.0, 0.0)) -> None:
        self.feedback = feedback

    @property
    def feedback(self) -> tuple[float, float]:
        """``(ks, kd)`` in 1/s^2 and 1/s, both >= 0; may be assigned between steps."""
        return self._feedback

    @feedback.setter
    def feedback(self, value) -> None:
        self._feedback = _feedback(value)
        system = getattr(self, "_system", None)
        if system is not None:
            system.touch()

    def bind(self, system) -> None:
        self.dim = system.dim
        self._system = system

    def fill(self, X, V, off, idx, J, C, rhs) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def segments(self) -> np.ndarray | None:
        return None

    def guides(self) -> list[ColliderInfo]:
        return []

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        pass

    def values(self, positions) -> np.ndarray:
        """``(rows,)`` constraint values C (m) at ``(N, dim)`` positions (m), e.g. ``system.positions``."""
        X = np.ascontiguousarray(np.asarray(positions, dtype=np.float64).T)
        m = self.rows
        idx, J = np.zeros((m, 2), np.int64), np.zeros((m, 2, X.shape[0]))
        C, rhs = np.zeros(m), np.zeros(m)
        self.fill(X, np.zeros_like(X), 0, idx, J, C, rhs)
        return C


def _particles(value, n: int, name: str) -> np.ndarray:
    idx = as_indices(value, n, name, unique=True)
    return np.ascontiguousarray(idx, dtype=np.int64)


class Rods(Constraint):
    """Rigid rods: ``|x_a - x_b| = L`` for each pair (massless, inextensible, free to turn).

    Args:
        pairs: ``(M, 2)`` particle indices (a, b), a != b, both already in the system.
        lengths: L in metres, scalar or ``(M,)``, > 0; None = each pair's distance when added.
        feedback: ``(ks, kd)`` drift feedback, 1/s^2 and 1/s.
    """

    def __init__(self, pairs, lengths=None, feedback=(0.0, 0.0)) -> None:
        super().__init__(feedback)
        arr = np.asarray(pairs)
        if arr.size == 0:
            arr = arr.reshape(0, 2)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"Rods pairs must have shape (M, 2), got {arr.shape}")
        if not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f"Rods pairs must be integer particle indices, got {arr.dtype}")
        self._pairs_raw = arr.astype(np.int64)
        self._lengths_raw = None if lengths is None else self._checked_lengths(lengths, arr.shape[0])

    @staticmethod
    def _checked_lengths(value, m: int) -> np.ndarray:
        return np.ascontiguousarray(as_positive_per_particle(value, m, "Rods lengths"))

    def bind(self, system) -> None:
        super().bind(system)
        p, n = self._pairs_raw, system.n
        if p.size and (p.min() < 0 or p.max() >= n):
            bad = int(np.flatnonzero((p < 0).any(axis=1) | (p >= n).any(axis=1))[0])
            raise ValueError(f"Rods pairs: rod {bad} = {p[bad].tolist()} has a particle index out of range "
                             f"0..{n - 1}")
        loops = np.flatnonzero(p[:, 0] == p[:, 1])
        if loops.size:
            raise ValueError(f"Rods pairs: rod {loops[0]} connects particle {p[loops[0], 0]} to itself")
        self.a, self.b = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        if self._lengths_raw is None:
            X = system.buffers().y[0]
            lengths = np.sqrt(((X[:, self.a] - X[:, self.b]) ** 2).sum(axis=0))
            if np.any(lengths <= 0):
                bad = int(np.flatnonzero(lengths <= 0)[0])
                raise ValueError(f"Rods: rod {bad} joins two particles at the same point; give lengths")
            self._lengths = np.ascontiguousarray(lengths)
        else:
            self._lengths = self._lengths_raw.copy()
        self._segments: np.ndarray | None = None

    @property
    def rows(self) -> int:  # type: ignore[override]
        return int(self.a.size)

    @property
    def lengths(self) -> np.ndarray:
        """``(M,)`` rod lengths in metres; assign a new array to change them between steps."""
        return self._lengths

    @lengths.setter
    def lengths(self, value) -> None:
        self._lengths = self._checked_lengths(value, self.a.size)
        self._system.touch()

    @property
    def pairs(self) -> np.ndarray:
        return np.stack([self.a, self.b], axis=1)

    def fill(self, X, V, off, idx, J, C, rhs) -> None:
        ks, kd = self.feedback
        kernels.rod_rows(X, V, self.a, self.b, self._lengths, ks, kd, off, idx, J, C, rhs)

    def segments(self) -> np.ndarray:
        if self._segments is None:
            self._segments = self.pairs
        return self._segments

    indexed = ("a", "b", "_lengths")

    def restore(self, state: dict[str, np.ndarray], n: int) -> None:
        super().restore(state, n)
        self._segments = None

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        a, b = old_to_new[self.a], old_to_new[self.b]
        keep = (a >= 0) & (b >= 0)
        self.a, self.b = np.ascontiguousarray(a[keep]), np.ascontiguousarray(b[keep])
        self._lengths = np.ascontiguousarray(self._lengths[keep])
        self._segments = None

    def stretch(self, positions) -> np.ndarray:
        """``(M,)`` relative length errors ``|x_a - x_b| / L - 1`` at ``(N, dim)`` positions (m), e.g.
        ``system.positions``."""
        x = np.asarray(positions, dtype=np.float64)
        return np.sqrt(((x[self.a] - x[self.b]) ** 2).sum(axis=1)) / self._lengths - 1.0


class OnCircle(Constraint):
    """Beads on a circular wire: each particle stays on the circle of ``radius`` about ``center``.

    In 3-D the circle lies in the plane through ``center`` with normal ``normal`` (two scalar constraints
    per bead: on the sphere ``|x - c| = R`` and in the plane ``n . (x - c) = 0``); in 2-D it is the
    circle in the plane (one constraint per bead) and ``normal`` must be None.

    Args:
        particles: indices or a boolean mask; each bead once.
        center: ``(dim,)`` metres. radius: R > 0, metres. normal: ``(3,)`` non-zero (3-D only).
        feedback: ``(ks, kd)`` drift feedback, 1/s^2 and 1/s.
    """

    def __init__(self, particles, center, radius: float, normal=None, feedback=(0.0, 0.0)) -> None:
        super().__init__(feedback)
        self._particles_raw = particles
        self._center_raw = center
        self.radius = as_real(radius, "OnCircle radius", positive=True)
        self._normal_raw = normal

    def bind(self, system) -> None:
        super().bind(system)
        self.p = _particles(self._particles_raw, system.n, "OnCircle particles")
        self.center = np.ascontiguousarray(as_vector(self._center_raw, system.dim, "OnCircle center"))
        if system.dim == 3:
            if self._normal_raw is None:
                raise ValueError("OnCircle normal is required in 3-D: the normal of the wire's plane")
            nrm = as_vector(self._normal_raw, 3, "OnCircle normal")
            length = float(np.linalg.norm(nrm))
            if length == 0.0:
                raise ValueError("OnCircle normal must be non-zero")
            self.normal = np.ascontiguousarray(nrm / length)
        else:
            if self._normal_raw is not None:
                raise ValueError("OnCircle normal must be None in 2-D (the wire lies in the plane)")
            self.normal = np.zeros(2)
        r = system.buffers().y[0][:, self.p] - self.center[:, None]
        if np.any(np.sqrt((r**2).sum(axis=0)) == 0.0):
            raise ValueError("OnCircle: a bead sits at the circle's centre (its direction is undefined)")

    @property
    def rows(self) -> int:  # type: ignore[override]
        return int(self.p.size) * (2 if self.dim == 3 else 1)

    def fill(self, X, V, off, idx, J, C, rhs) -> None:
        ks, kd = self.feedback
        kernels.circle_rows(X, V, self.p, self.center, self.normal, self.radius, ks, kd, off, idx, J, C, rhs)

    def circle_points(self, count: int = 96) -> np.ndarray:
        """``(count, dim)`` points around the wire (metres), for drawing."""
        phi = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
        if self.dim == 2:
            e1, e2 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        else:
            n = self.normal
            e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(n, e1)
        return self.center + self.radius * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)

    def guides(self) -> list[ColliderInfo]:
        return [ColliderInfo("polyline", {"points": self.circle_points().tolist(), "closed": True})]

    indexed = ("p",)

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        q = old_to_new[self.p]
        self.p = np.ascontiguousarray(q[q >= 0])


class Pins(Constraint):
    """Pins: each particle held at a point (``dim`` scalar constraints per particle).

    Unlike ``set_fixed`` the particle keeps its mass in the dynamics: the pin's force is what holds it,
    and a pinned particle can be released by removing the constraint.

    Args:
        particles: indices or a boolean mask; each particle once.
        points: ``(K, dim)`` metres; None = where the particles are now.
        feedback: ``(ks, kd)`` drift feedback, 1/s^2 and 1/s.
    """

    def __init__(self, particles, points=None, feedback=(0.0, 0.0)) -> None:
        super().__init__(feedback)
        self._particles_raw = particles
        self._points_raw = points

    def bind(self, system) -> None:
        super().bind(system)
        self.p = _particles(self._particles_raw, system.n, "Pins particles")
        if self._points_raw is None:
            pts = system.buffers().y[0][:, self.p]
        else:
            pts = as_points(self._points_raw, system.dim, "Pins points", self.p.size).T
        self.points = np.ascontiguousarray(pts, dtype=np.float64)

    @property
    def rows(self) -> int:  # type: ignore[override]
        return int(self.p.size) * self.dim

    def fill(self, X, V, off, idx, J, C, rhs) -> None:
        ks, kd = self.feedback
        kernels.pin_rows(X, V, self.p, self.points, ks, kd, off, idx, J, C, rhs)

    def guides(self) -> list[ColliderInfo]:
        return [ColliderInfo("markers", {"points": self.points.T.tolist()})]

    indexed = ("p", "points")

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        q = old_to_new[self.p]
        keep = q >= 0
        self.p = np.ascontiguousarray(q[keep])
        self.points = np.ascontiguousarray(self.points[:, keep])


class ConstraintSolver:
    """The Lagrange-multiplier solve for all constraints of a system (``system.constraint_solver``).

    Args:
        tolerance: CG stops when ``|r| <= tolerance |b|`` (2-norms of the residual and the right-hand
            side ``-Jdot qdot - J W Q - ks C - kd Cdot``).
        max_iterations: CG iteration cap per solve; a solve that stops there warns once.
        warm_start: start CG from the previous solve's multipliers while the state has not been edited
            from outside the integrator (deterministic: the same history gives the same start).

    After each solve: ``iterations``, ``residual`` (relative, ``|r|/|b|``), ``max_violation`` (largest
    ``|C|`` at the evaluated state, metres), ``solves`` and ``total_iterations``.
    """

    def __init__(self, tolerance: float = 1e-10, max_iterations: int = 1000, warm_start: bool = True) -> None:
        self.tolerance = as_real(tolerance, "tolerance", positive=True)
        self.max_iterations = as_int(max_iterations, "max_iterations", minimum=1)
        if not isinstance(warm_start, bool):
            raise TypeError(f"warm_start must be True or False, got {warm_start!r}")
        self.warm_start = warm_start
        self.iterations = 0
        self.residual = 0.0
        self.max_violation = 0.0
        self.solves = 0
        self.total_iterations = 0
        self._key: tuple | None = None
        self._stamp: tuple | None = None
        self._lam = np.zeros(0)
        self._warned = False

    def _layout(self, system) -> int:
        key = (system.version, system.capacity, tuple(c.rows for c in system.constraints))
        if key != self._key:
            m = sum(c.rows for c in system.constraints)
            self._idx = np.full((m, 2), -1, np.int64)
            self._J = np.zeros((m, 2, system.dim))
            self._C, self._rhs = np.zeros(m), np.zeros(m)
            self._work = np.zeros((5, m))
            self._U = np.zeros((system.dim, system.capacity))
            if self._lam.size != m:
                self._lam = np.zeros(m)
            self._stamp = None
            self._key = key
        return self._idx.shape[0]

    def solve(self, system, Y, F, g, drag_k) -> None:
        """Add the constraint forces ``J^T lam`` into ``F`` for the state buffer ``Y``; ``F`` holds the
        accumulated applied forces, ``g`` (dim,) and ``drag_k`` the plan's folded gravity and drag."""
        m = self._layout(system)
        if m == 0:
            return
        X, V = Y[0], Y[1]
        off = 0
        for c in system.constraints:
            c.fill(X, V, off, self._idx, self._J, self._C, self._rhs)
            off += c.rows
        stamp = (system.version, system.edits)
        if not (self.warm_start and self._stamp == stamp):
            self._lam[:] = 0.0
        b = system.buffers()
        it, res, nb = kernels.constraint_pcg(self._J, self._idx, self._rhs, Y, F, b.inv_mass,
                                             b.free, g, float(drag_k), self._lam, self.tolerance,
                                             self.max_iterations, m, self._U, self._work)
        self._stamp = stamp
        kernels.apply_constraint_forces(self._J, self._idx, self._lam, F, m)
        self.iterations = int(it)
        self.residual = float(res / nb) if nb > 0 else 0.0
        self.max_violation = float(np.max(np.abs(self._C))) if m else 0.0
        self.solves += 1
        self.total_iterations += int(it)
        if it >= self.max_iterations and self.residual > self.tolerance and not self._warned:
            self._warned = True
            warnings.warn(f"constraint solve stopped at max_iterations={self.max_iterations} with relative "
                          f"residual {self.residual:.3g} > tolerance {self.tolerance:g}; raise "
                          "system.constraint_solver.max_iterations", RuntimeWarning, stacklevel=2)

    def multipliers(self) -> np.ndarray:
        """``(rows,)`` the last solve's multipliers (newtons for rods and pins, in row order)."""
        return self._lam.copy()

    def stats(self) -> dict[str, Any]:
        """The last solve's figures, JSON-serialisable."""
        return {"iterations": self.iterations, "residual": self.residual,
                "max_violation": self.max_violation, "solves": self.solves,
                "total_iterations": self.total_iterations}


__all__ = ["Constraint", "ConstraintSolver", "OnCircle", "Pins", "Rods"]

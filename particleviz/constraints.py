"""Constraints by Witkin's Lagrange-multiplier method (*Constrained Dynamics*, SIGGRAPH course notes).

Each constraint object holds many scalar constraints ``C(q) = 0`` (one :class:`Rods` holds all M rods).
Every derivative evaluation, after the applied forces ``Q`` are in the accumulator, the
:class:`ConstraintSolver` solves

    J W J^T lam = -Jdot qdot - J W Q - ks C - kd Cdot

(``J = dC/dq``, ``W`` the inverse masses, 0 for fixed particles) and adds the constraint force
``Q^ = J^T lam``. On an exact solve ``Cddot = -ks C - kd Cdot``. Imposed at the acceleration level only,
round-off and truncation drift would stay, so after each simulation step the state is projected back
(on by default, :meth:`ConstraintSolver.project`): Newton steps on ``C(x) = 0`` along the mass-weighted
``W J^T``, then ``J v = 0`` (RATTLE inside velocity Verlet, SHAKE-style for symplectic and implicit
Euler, an orthogonal projection for the others). The feedback ``(ks, kd)`` (1/s^2, 1/s), default (0, 0),
stays available: it pulls a drifted state back like a critically damped oscillator for ``kd = 2
sqrt(ks)``, which the projection makes unnecessary. Constraint forces do no work on an exact solution
(``Q^ . qdot = lam . J qdot = lam . Cdot = 0``), so energies need no constraint term.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import kernels
from .constraint_factor import RowFactor, Singular
from .errors import ConstraintError
from .indices import as_indices
from .kernels.constraints import constraint_health
from .sink import ColliderInfo
from .validation import as_int, as_points, as_positive_per_particle, as_real, as_vector


def _feedback(value) -> tuple[float, float]:
    try:
        ks, kd = value
    except (TypeError, ValueError):
        raise ValueError(f"feedback must be a pair (ks, kd) in 1/s^2 and 1/s, got {value!r}") from None
    return as_real(ks, "feedback ks", nonnegative=True), as_real(kd, "feedback kd", nonnegative=True)


#: a solve is singular or ill-conditioned when a row's force exceeds this many times the load the
#: constraints carry (the applied forces on their particles plus the velocity and feedback terms);
#: measured: <= 27 on the built-in scenes and the tests, >= 1e6 on collinear rods between pins
FORCE_RATIO_LIMIT = 1e4
#: the state is diverging when a row's |C| exceeds this fraction of its length scale (rod length,
#: wire radius, the scene's size for pins), or twice its value when the constraint was added if larger;
#: measured: <= 1e-3 on the built-in scenes and the tests, the failing runs pass 1 within a few steps
VIOLATION_LIMIT = 0.5


def _safe_unit(vector: np.ndarray, name: str) -> np.ndarray:
    """``vector / |vector|`` without overflow or underflow (scaled by its largest component first)."""
    big = float(np.max(np.abs(vector)))
    if not np.isfinite(big):
        raise ValueError(f"{name} must be finite, got {vector.tolist()}")
    if big == 0.0:
        raise ValueError(f"{name} must be non-zero")
    scaled = vector / big
    return scaled / float(np.sqrt(scaled @ scaled))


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

    def bind(self, system: Any) -> None:
        other = getattr(self, "_system", None)
        if other is not None and other is not system and any(c is self for c in other.constraints):
            raise ValueError(f"add_constraint: this {type(self).__name__} object is already in another "
                             "system (one object holds one system's rows); make a new one or remove it "
                             "from the other system first")
        self.dim = system.dim
        self._system = system

    def violation_limit(self) -> np.ndarray | None:
        """``(rows,)`` the largest ``|C|`` per row (metres) the solver accepts before it stops the run as
        diverging (:class:`~particleviz.errors.ConstraintError`); None (the default): no bound."""
        return None

    def length_scale(self) -> np.ndarray | None:
        """``(rows,)`` each row's length scale (metres): the projection's tolerance is relative to it;
        None (the default): 1 m."""
        return None

    def describe_rows(self, rows: np.ndarray) -> str:
        """The object's own ``rows`` in words, for error messages (default: row numbers)."""
        return "row(s) " + ", ".join(str(int(r)) for r in rows[:8]) + (" ..." if len(rows) > 8 else "")

    def fill(self, X: np.ndarray, V: np.ndarray, off: int, idx: np.ndarray, J: np.ndarray, C: np.ndarray,
             rhs: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def fill_values(self, X: np.ndarray, off: int, C: np.ndarray) -> None:
        """``C[off:off + rows]`` alone at ``(dim, N)`` positions ``X``, as :meth:`fill` writes it (the
        projection's Newton iterations need no ``J`` while they hold the Jacobian at the start).
        Default: :meth:`fill` into scratch rows."""
        m = self.rows
        idx, J, rhs = np.zeros((m, 2), np.int64), np.zeros((m, 2, X.shape[0])), np.zeros(m)
        self.fill(X, np.zeros_like(X), 0, idx, J, C[off:off + m], rhs)

    def segments(self) -> np.ndarray | None:
        return None

    def guides(self) -> list[ColliderInfo]:
        return []

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        pass

    def values(self, positions) -> np.ndarray:
        """``(rows,)`` constraint values C (m) at ``(N, dim)`` positions (m), e.g. ``system.positions``."""
        C = np.zeros(self.rows)
        self.fill_values(np.ascontiguousarray(np.asarray(positions, dtype=np.float64).T), 0, C)
        return C


def _relative_violation(values: np.ndarray) -> float:
    return float(np.max(np.abs(values))) if values.size else 0.0


def _limit(baseline: float) -> float:
    """The relative violation bound of an object whose violation was ``baseline`` when it was added."""
    return max(VIOLATION_LIMIT, 2.0 * baseline)


def _where(system, constraint) -> str:
    index = next((k for k, c in enumerate(system.constraints) if c is constraint), len(system.constraints))
    return f"{type(constraint).__name__} (system.constraints[{index}])"


def _refuse_duplicate_rods(pairs: np.ndarray, lengths: np.ndarray | None, system) -> None:
    """Two rods on the same pair are contradictory (different lengths) or redundant (the same: J W J^T is
    singular): refused, naming both (within this object and against the system's other Rods)."""
    key = np.sort(pairs, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    same = np.flatnonzero((np.diff(key[order], axis=0) == 0).all(axis=1))
    if same.size:
        r1, r2 = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        a, b = key[r1]
        if lengths is not None and lengths[r1] != lengths[r2]:
            why = (f"contradictory: lengths {lengths[r1]:g} and {lengths[r2]:g} m cannot both hold")
        else:
            why = "redundant: the same length twice makes J W J^T singular"
        raise ValueError(f"Rods pairs: rods {r1} and {r2} both join particles {a} and {b} ({why}); "
                         "give each pair once")
    mine = {(int(a), int(b)): r for r, (a, b) in enumerate(key)}
    for c in system.constraints:
        if isinstance(c, Rods) and c.rows:
            for r, (a, b) in enumerate(np.sort(c.pairs, axis=1)):
                hit = mine.get((int(a), int(b)))
                if hit is not None:
                    raise ValueError(f"Rods pairs: rod {hit} joins particles {a} and {b}, already joined by "
                                     f"rod {r} of {_where(system, c)} (a second rod on a pair is "
                                     "contradictory or redundant: J W J^T singular); give each pair once")


def _refuse_double_pins(particles: np.ndarray, system) -> None:
    """A particle pinned by two Pins objects has dependent rows (J W J^T singular): refused."""
    for c in system.constraints:
        if isinstance(c, Pins):
            both = np.intersect1d(particles, c.p)
            if both.size:
                raise ValueError(f"Pins particles: particle {int(both[0])} is already pinned by "
                                 f"{_where(system, c)} (two pins on a particle are contradictory or "
                                 "redundant: J W J^T singular)")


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
        if arr.size == 0 and arr.ndim <= 2 and (arr.ndim < 2 or arr.shape[1] in (0, 2)):
            arr = np.zeros((0, 2), np.int64)  # no rods: [] (a float array to numpy) is zero pairs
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
        _refuse_duplicate_rods(p, self._lengths_raw, system)
        self.a, self.b = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        if self._lengths_raw is None:
            X = system.buffers().y[0]
            lengths = np.sqrt(((X[:, self.a] - X[:, self.b]) ** 2).sum(axis=0))
            if np.any(lengths <= 0):
                bad = int(np.flatnonzero(lengths <= 0)[0])
                raise ValueError(f"Rods: rod {bad} joins two particles at the same point; give lengths")
            self._lengths = np.ascontiguousarray(lengths)
        else:
            X = system.buffers().y[0]
            same = np.flatnonzero((X[:, self.a] == X[:, self.b]).all(axis=0))
            if same.size:  # J = (x_a - x_b) / |x_a - x_b| is undefined: the solve would drop the row
                raise ValueError(f"Rods: rod {int(same[0])} joins particles {int(self.a[same[0]])} and "
                                 f"{int(self.b[same[0]])} at the same point (its direction is undefined); "
                                 "move them apart first")
            self._lengths = self._lengths_raw.copy()
        self._segments: np.ndarray | None = None
        self._baseline = _relative_violation(self.stretch(system.positions))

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
        self._baseline = _relative_violation(self.stretch(self._system.positions))
        self._system.touch()

    @property
    def pairs(self) -> np.ndarray:
        return np.stack([self.a, self.b], axis=1)

    def fill(self, X, V, off, idx, J, C, rhs) -> None:
        ks, kd = self.feedback
        kernels.rod_rows(X, V, self.a, self.b, self._lengths, ks, kd, off, idx, J, C, rhs)

    def fill_values(self, X, off, C) -> None:
        kernels.rod_values(X, self.a, self.b, self._lengths, off, C)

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

    def violation_limit(self) -> np.ndarray:
        return _limit(self._baseline) * self._lengths

    def length_scale(self) -> np.ndarray:
        return self._lengths

    def describe_rows(self, rows: np.ndarray) -> str:
        return "rod(s) " + ", ".join(f"{int(r)} ({int(self.a[r])}-{int(self.b[r])}, "
                                     f"L = {self._lengths[r]:.4g} m)" for r in rows[:8]) + (
            " ..." if len(rows) > 8 else "")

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
            self.normal = np.ascontiguousarray(_safe_unit(nrm, "OnCircle normal"))
        else:
            if self._normal_raw is not None:
                raise ValueError("OnCircle normal must be None in 2-D (the wire lies in the plane)")
            self.normal = np.zeros(2)
        r = system.buffers().y[0][:, self.p] - self.center[:, None]
        if np.any(np.sqrt((r**2).sum(axis=0)) == 0.0):
            raise ValueError("OnCircle: a bead sits at the circle's centre (its direction is undefined)")
        self._baseline = _relative_violation(self.values(system.positions) / self.radius)

    @property
    def rows(self) -> int:  # type: ignore[override]
        return int(self.p.size) * (2 if self.dim == 3 else 1)

    def fill(self, X, V, off, idx, J, C, rhs) -> None:
        ks, kd = self.feedback
        kernels.circle_rows(X, V, self.p, self.center, self.normal, self.radius, ks, kd, off, idx, J, C, rhs)

    def violation_limit(self) -> np.ndarray:
        return np.full(self.rows, _limit(self._baseline) * self.radius)

    def length_scale(self) -> np.ndarray:
        return np.full(self.rows, self.radius)

    def describe_rows(self, rows: np.ndarray) -> str:
        per = 2 if self.dim == 3 else 1
        what = ("sphere", "plane")
        return "bead(s) " + ", ".join(f"{int(r) // per} (particle {int(self.p[int(r) // per])}"
                                      + (f", {what[int(r) % per]} row)" if per == 2 else ")")
                                      for r in rows[:8]) + (" ..." if len(rows) > 8 else "")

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
        _refuse_double_pins(self.p, system)
        # the length scale of a pin's drift: the scene's size (all particles and the pin points)
        every = np.concatenate([system.positions, self.points.T]) if system.n else self.points.T
        extent = float(np.linalg.norm(np.ptp(every, axis=0))) if every.size else 0.0
        self._scale = extent if extent > 0.0 else 1.0
        self._baseline = _relative_violation(self.values(system.positions) / self._scale)

    @property
    def rows(self) -> int:  # type: ignore[override]
        return int(self.p.size) * self.dim

    def fill(self, X, V, off, idx, J, C, rhs) -> None:
        ks, kd = self.feedback
        kernels.pin_rows(X, V, self.p, self.points, ks, kd, off, idx, J, C, rhs)

    def guides(self) -> list[ColliderInfo]:
        return [ColliderInfo("markers", {"points": self.points.T.tolist()})]

    def violation_limit(self) -> np.ndarray:
        return np.full(self.rows, _limit(self._baseline) * self._scale)

    def length_scale(self) -> np.ndarray:
        return np.full(self.rows, self._scale)

    def describe_rows(self, rows: np.ndarray) -> str:
        pins = sorted({int(r) // self.dim for r in rows})
        return "pin(s) " + ", ".join(f"{q} (particle {int(self.p[q])})" for q in pins[:8]) + (
            " ..." if len(pins) > 8 else "")

    indexed = ("p", "points")

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        q = old_to_new[self.p]
        keep = q >= 0
        self.p = np.ascontiguousarray(q[keep])
        self.points = np.ascontiguousarray(self.points[:, keep])


#: ``method="auto"`` runs CG and switches to the direct factorisation (sparse L D L^T) for the scene's
#: topology once a CG solve needs more than this many iterations or misses its tolerance (measured by
#: ``particleviz bench constraints --only solvers``, see docs/constraints.md: at 34-44 iterations the
#: direct step is already 2-4x faster on 112-1,012 rods, while a double pendulum's 1-3 iterations stay
#: cheaper than a factorisation's fixed cost)
AUTO_CG_ITERATIONS = 20
#: a direct solve is singular when its relative residual stays above this after its refinements
#: (round-off on an ill-conditioned but regular J W J^T, e.g. a 10^5-rod chain, is far below it)
DIRECT_SINGULAR = 1e-6
METHODS = ("auto", "cg", "direct")
#: the projection's target |C| never goes below this many ulps of the largest coordinate (round-off)
ROUND_OFF_ULPS = 16
#: a step whose end state (before the projection) has a row's |C| beyond this many times the row's
#: violation bound stopped resolving the constrained motion: stopped as diverging (measured, before the
#: projection: <= 0.05 of the bound on the built-in scenes at steps `particleviz check` calls stable,
#: <= 4.1 on runs that still end on their constraints at steps it calls unstable; 10^4 and more on the
#: runs whose velocities the projection then left off the constraints, J v != 0)
PROJECTION_START_LIMIT = 10.0
#: a SHAKE iteration that shrinks the worst violation by less than this factor per step falls back to the
#: Jacobian at the current point (counted in ``projection_fallbacks``)
SHAKE_CONTRACTION = 0.5


class ConstraintSolver:
    """The Lagrange-multiplier solve and the projection for all constraints of a system
    (``system.constraint_solver``).

    Args:
        tolerance: a linear solve (the multipliers, each projection step) stops when
            ``|r| <= tolerance |b|`` (2-norms of the residual and the right-hand side).
        max_iterations: CG iteration cap per linear solve; a solve that reaches it without meeting the
            tolerance stops the run (:class:`~particleviz.errors.ConstraintError`, ``kind="unconverged"``).
        warm_start: start CG from the previous solve's multipliers (deterministic: the same history gives
            the same start).
        method: ``"cg"`` (Jacobi-preconditioned conjugate gradients on the matrix-free J W J^T),
            ``"direct"`` (a compiled sparse L D L^T of the assembled J W J^T, its order and pattern analysed
            once per topology, one factorisation shared by the solves at the same state) or ``"auto"``
            (CG, switching to direct for the scene's topology once a CG solve needs more than
            :data:`AUTO_CG_ITERATIONS` iterations or misses the tolerance).
        projection: after each simulation step, move the state back onto the constraints (see
            :meth:`project`); on by default.
        projection_tolerance: the projection's Newton iterations stop when every row's ``|C|`` is at most
            this fraction of its length scale (rod length, wire radius, the scene's size for pins).
        projection_max_iterations: Newton iteration cap; a projection that does not reach its tolerance
            stops the run (``kind="unconverged"``).

    After each solve: ``iterations``, ``residual`` (relative, ``|r|/|b|``), ``max_violation`` (largest
    ``|C|`` at the evaluated state, metres), ``force_ratio`` (the largest row force over the load the
    constraints carry), ``solves`` and ``total_iterations``; ``peak_force_ratio`` over all solves. After
    each projection: ``projection_iterations`` (Newton iterations), ``projection_violation`` (largest
    ``|C|`` after it, metres), ``velocity_violation`` (largest ``|J v|`` after it, m/s), ``projections``.

    Every solve is checked before its forces are applied; :class:`~particleviz.errors.ConstraintError`
    (a :class:`~particleviz.errors.StabilityError`) names the constraint object, its rows and particles,
    the step and the time when

    - a multiplier, a constraint value or the residual is not finite (``kind="non-finite"``);
    - a row's force exceeds :data:`FORCE_RATIO_LIMIT` times the load on the constrained particles: the
      system is singular or ill-conditioned, e.g. two collinear rods between pins (``"singular"``);
    - a row's ``|C|`` exceeds the object's :meth:`Constraint.violation_limit` (by default
      :data:`VIOLATION_LIMIT` of its length scale): the state is diverging (``"diverging"``);
    - a linear solve or the projection does not reach its tolerance within its cap (``"unconverged"``).
    """

    def __init__(self, tolerance: float = 1e-10, max_iterations: int = 1000, warm_start: bool = True, *,
                 method: str = "auto", projection: bool = True, projection_tolerance: float = 1e-12,
                 projection_max_iterations: int = 50) -> None:
        self.tolerance = as_real(tolerance, "tolerance", positive=True)
        self.max_iterations = as_int(max_iterations, "max_iterations", minimum=1)
        if not isinstance(warm_start, bool):
            raise TypeError(f"warm_start must be True or False, got {warm_start!r}")
        self.warm_start = warm_start
        self.method = method
        if not isinstance(projection, bool):
            raise TypeError(f"projection must be True or False, got {projection!r}")
        self.projection = projection
        self.projection_tolerance = as_real(projection_tolerance, "projection_tolerance", positive=True)
        self.projection_max_iterations = as_int(projection_max_iterations, "projection_max_iterations",
                                                minimum=1)
        #: the weight of each row's velocity and feedback terms in the multiplier solve's right-hand side
        #: (1: the constrained dynamics; the simulation sets its integrator's ``shake_rhs_weight`` during
        #: a step that the SHAKE projection ends, where the multipliers only choose the projection's start)
        self.rhs_weight = 1.0
        self.iterations = 0
        self.residual = 0.0
        self.max_violation = 0.0
        self.solves = 0
        self.total_iterations = 0
        self.projection_iterations = 0
        self.projection_violation = 0.0
        self.velocity_violation = 0.0
        self.projections = 0
        self.projection_fallbacks = 0
        self._jacobian_current = False
        self._fills = 0
        self._filled: dict[int, int] = {}
        self._x_of_J = np.zeros((0, 0))
        self._x_of_J_n = -1
        self._key: tuple | None = None
        self._w_key: tuple | None = None  # the layout key W's diagonal (self._w) was computed for
        self._stamp: tuple | None = None
        self._lam = np.zeros(0)
        self.force_ratio = 0.0
        self.peak_force_ratio = 0.0
        self._limit = np.zeros(0)
        self._limit_stamp: tuple | None = None
        self._scale = np.zeros(0)
        self._factor = RowFactor()
        self._auto_key: tuple | None = None  # the topology for which "auto" chose the direct solve
        self._last_residual = (0.0, 0.0)
        self._checked_factorisation = -1  # the factorisation (by its count) a checked solve last used

    @property
    def method(self) -> str:
        """``"auto"``, ``"cg"`` or ``"direct"`` (see the class docstring)."""
        return self._method

    @method.setter
    def method(self, value: str) -> None:
        if value not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {value!r}")
        self._method = value

    def _direct(self, m: int) -> bool:
        """Whether the solves of the current topology run the direct factorisation."""
        return self._method == "direct" or (self._method == "auto" and self._auto_key == self._key)

    def _layout(self, system) -> int:
        key = (system.version, system.capacity, tuple(c.rows for c in system.constraints))
        if key != self._key:
            m = sum(c.rows for c in system.constraints)
            self._idx = np.full((m, 2), -1, np.int64)
            self._J = np.zeros((m, 2, system.dim))
            self._C, self._rhs = np.zeros(m), np.zeros(m)
            self._work = np.zeros((5, m))
            self._aa, self._aa_step = np.zeros((5, m)), np.zeros(m)  # (anderson_step's history, its step)
            self._U = np.zeros((system.dim, system.capacity))
            self._zero_f = np.zeros((system.dim, system.capacity))
            self._w = np.zeros(system.capacity)
            self._w_key = None
            self._gzero = np.zeros(system.dim)
            self._mu, self._b = np.zeros(m), np.zeros(m)
            self._J0, self._idx0 = np.zeros((m, 2, system.dim)), np.full((m, 2), -1, np.int64)
            self._C0, self._rhs0 = np.zeros(m), np.zeros(m)
            if self._lam.size != m:
                self._lam = np.zeros(m)
            self._stamp = None
            self._key = key
            self._factor.forget()
            self._filled = {}  # (new buffers may reuse an old one's id)
            self._x_of_J_n = -1
        return self._idx.shape[0]

    def _fill(self, system, X, V, idx, J, C, rhs) -> None:
        off = 0
        for c in system.constraints:
            c.fill(X, V, off, idx, J, C, rhs)
            off += c.rows
        self._fills += 1  # the factorisation's token for what J and idx now hold
        self._filled[id(J)] = self._fills
        if J is self._J:  # where self._J was taken (the projection's start may reuse it)
            n = system.n
            if self._x_of_J.shape != X.shape:
                self._x_of_J = np.empty_like(X)
            np.copyto(self._x_of_J[:, :n], X[:, :n])
            self._x_of_J_n = n

    def _fill_values(self, system, X, C) -> None:
        off = 0
        for c in system.constraints:
            c.fill_values(X, off, C)
            off += c.rows

    def _weights(self, system) -> np.ndarray:
        """``(capacity,)`` W's diagonal: 1/m, 0 for a fixed particle (and beyond ``n``)."""
        if self._w_key != self._key:  # (masses and fixed flags change only with system.version, in the key)
            b = system.buffers()
            np.multiply(b.inv_mass, b.free, out=self._w)
            self._w[b.n:] = 0.0
            self._w_key = self._key
        return self._w

    def _linear(self, system, J, idx, b: np.ndarray, out: np.ndarray, m: int, what: str) -> int:
        """``out = (J W J^T)^-1 b`` by the chosen method (``out`` holds CG's start); returns the CG
        iterations (0 for the direct solve). A solve short of the tolerance stops the run."""
        buf = system.buffers()
        if not self._direct(m):
            it, res, nb = kernels.constraint_pcg(J, idx, b, buf.y, self._zero_f, buf.inv_mass, buf.free,
                                                 self._g0(system), 0.0, out, self.tolerance,
                                                 self.max_iterations, m, self._U, self._work)
            missed = nb > 0.0 and not res <= self.tolerance * nb * (1.0 + 1e-9)
            if self._method == "auto" and (it > AUTO_CG_ITERATIONS or missed):
                self._auto_key = self._key  # from now on this topology is solved directly
                if missed:
                    return self._linear(system, J, idx, b, out, m, what)
            self._unconverged(system, what, float(res), float(nb), int(it), self._work[1], m)
            return int(it)
        self._factored(system, J, idx, m, what)
        # a projection step corrects its own error: it needs no refinement, and the factorisation's
        # residual check is made by the first solve with it
        checked = self._checked_factorisation == self._factor.factorisations
        refine = not (checked and what == "projection solve")
        res, nb = self._factor.solve(b, out, self.tolerance, refine)
        if not refine:
            return 0
        if not (math.isfinite(res) and math.isfinite(nb)):
            raise self._error(system, "non-finite", np.array([0]), f"the {what} went non-finite",
                              "the state or the feedback gains overflowed: see the step size and (ks, kd)")
        if nb > 0.0 and res > DIRECT_SINGULAR * nb:
            raise self._error(system, "singular", np.array([0]),
                              f"the {what} is singular: the factorised J W J^T leaves the relative "
                              f"residual {res / nb:.3g}",
                              "the constraints are redundant or cannot hold in this configuration "
                              "(e.g. collinear rods between pins, a particle held twice)")
        self._last_residual = (res, nb)
        self._checked_factorisation = self._factor.factorisations
        return 0

    def _residual(self, m: int, nb: float) -> float:
        """|r| of the last linear solve (CG leaves its residual in the work rows; direct: kept)."""
        if self._direct(m):
            return self._last_residual[0]
        return float(np.sqrt(self._work[1, :m] @ self._work[1, :m]))

    def _factored(self, system, J, idx, m: int, what: str) -> None:
        """The L D L^T factorisation of J W J^T (reused at the same state); singular: ConstraintError."""
        try:
            self._factor.matrix(J, idx, self._weights(system), m, (system.version, system.n),
                                (id(J), self._filled.get(id(J), -1)), weights_token=self._w_key)
        except Singular:
            raise self._error(system, "singular", np.array([0]),
                              f"the {what} is singular: J W J^T has a pivot <= 0 in its L D L^T",
                              "the constraints are redundant or cannot hold in this configuration "
                              "(e.g. collinear rods between pins, a particle held twice)") from None

    def _g0(self, system) -> np.ndarray:
        """A zero gravity for the kernels' applied-acceleration argument (a pure linear solve)."""
        return self._gzero

    def _unconverged(self, system, what: str, res: float, nb: float, it: int, resid: np.ndarray,
                     m: int) -> None:
        if not (math.isfinite(res) and math.isfinite(nb)):
            raise self._error(system, "non-finite", np.array([0]), f"the {what} went non-finite",
                              "the state or the feedback gains overflowed: see the step size and (ks, kd)")
        if nb > 0.0 and res > self.tolerance * nb * (1.0 + 1e-9):
            rows = np.array([int(np.argmax(np.abs(resid[:m])))]) if m else np.array([0])
            if it < self.max_iterations:  # CG broke down (p.Ap <= 0): J W J^T is singular
                raise self._error(system, "singular", rows,
                                  f"the {what} is singular: J W J^T has no inverse (relative residual "
                                  f"{res / nb:.3g})",
                                  "the constraints are redundant or cannot hold in this configuration "
                                  "(e.g. collinear rods between pins, a particle held twice)")
            raise self._error(system, "unconverged", rows,
                              f"the {what} did not converge: CG stopped at max_iterations="
                              f"{self.max_iterations} with relative residual {res / nb:.3g} > "
                              f"tolerance {self.tolerance:g}",
                              "raise system.constraint_solver.max_iterations, or set its method to "
                              "'direct' (a sparse factorisation, for large or chain-like systems)")

    def solve(self, system, Y, F, g, drag_k) -> None:
        """Add the constraint forces ``J^T lam`` into ``F`` for the state buffer ``Y``; ``F`` holds the
        accumulated applied forces, ``g`` (dim,) and ``drag_k`` the plan's folded gravity and drag."""
        m = self._layout(system)
        if m == 0:
            return
        X, V = Y[0], Y[1]
        self._fill(system, X, V, self._idx, self._J, self._C, self._rhs)
        if self.rhs_weight != 1.0:
            self._rhs[:m] *= self.rhs_weight
        stamp = (system.version, system.edits)
        if not (self.warm_start and self._stamp == stamp):
            self._lam[:] = 0.0
        b = system.buffers()
        nb = kernels.reduced_rhs(self._J, self._idx, self._rhs, Y, F, b.inv_mass, b.free, g, float(drag_k), m,
                                 self._b, self._work[2])
        it = self._linear(system, self._J, self._idx, self._b, self._lam, m, "constraint solve")
        res = self._residual(m, nb)
        self._stamp = stamp
        self._check(system, Y, F, g, float(drag_k), m, float(res), float(nb))
        kernels.apply_constraint_forces(self._J, self._idx, self._lam, F, m)
        self.iterations = int(it)
        self.residual = float(res / nb) if nb > 0 else 0.0
        self.max_violation = float(np.max(np.abs(self._C))) if m else 0.0
        self.solves += 1
        self.total_iterations += int(it)

    def _scales(self, system, m: int) -> np.ndarray:
        """``(m,)`` every row's length scale (m), rebuilt with the violation bounds."""
        self._limits(system, m)
        return self._scale

    def project(self, system, start: np.ndarray | None = None, h: float | None = None) -> None:
        """Move the state onto the constraints: :meth:`project_positions`, then :meth:`project_velocities`.

        Positions: Newton steps ``dx = -W J^T (J W J^T)^-1 C(x)`` until every ``|C_r|`` is within
        ``projection_tolerance`` of its length scale. With ``start`` (the ``(dim, capacity)`` positions at
        the start of the step) ``J`` is taken there and held (SHAKE; the Newton iteration is then the
        simplified one, with the matrix at the start) and with ``h`` each position correction also
        corrects the velocity by ``dx / h`` (the velocity the drift ``x += h v`` used). Without ``start``,
        ``J`` is taken at the current point (an orthogonal projection in the mass metric). Velocities: one
        solve ``dv = -W J^T (J W J^T)^-1 J v`` at the projected positions, so ``C-dot = J v = 0`` (the
        built-in constraints do not depend on time). Fixed particles (``set_fixed``) do not move (W = 0);
        a pin row puts its particle back on the pin exactly, so pinned particles act as infinitely heavy
        for the other rows.

        The state changed: ``system.edits`` is bumped (integrators drop derivatives cached at the
        unprojected state), the warm start of the multipliers is kept.
        """
        if self.project_positions(system, start, h):
            self._project_velocities(system, refill=not self._jacobian_current)

    def project_positions(self, system, start: np.ndarray | None = None, h: float | None = None) -> bool:
        """The position half of :meth:`project` (velocity Verlet calls it between its drift and its
        closing kick: RATTLE); returns False when there are no constraint rows."""
        m = self._layout(system)
        if m == 0:
            return False
        b = system.buffers()
        X, V = b.y[0], b.y[1]
        scale = self._scales(system, m)
        Jd, idd = self._J, self._idx
        if start is not None:  # SHAKE: the Newton steps along J at the start
            self._jacobian_at_start(system, start, V)
            Jd, idd = self._J0, self._idx0
        mu, C, live = self._mu, self._C, self._b
        # the target per row: projection_tolerance of its length scale, but not below the round-off of
        # the coordinates themselves (a few ulps of the largest)
        floor = ROUND_OFF_ULPS * np.finfo(np.float64).eps * float(np.abs(X[:, :b.n]).max(initial=0.0))
        inv_scale = 1.0 / np.maximum(self.projection_tolerance * scale, floor)
        newton, previous = 0, math.inf
        movable = None
        accelerated = 0  # the corrections along J(start) so far (anderson_step's count)
        while True:
            filled = Jd is self._J  # with J held at the start, J here is needed only once converged
            if filled:
                self._fill(system, X, V, self._idx, self._J, C, self._rhs)
            else:
                self._fill_values(system, X, C)
            if movable is None or filled:
                # the rows the projection can move (a row on fixed particles only is inert)
                kernels.reduced_rhs(Jd, idd, C, b.y, self._zero_f, b.inv_mass, b.free,
                                    self._g0(system), 0.0, m, live, self._work[2])
                movable = self._work[2] != 0.0
            worst = float(kernels.projection_worst(C, movable, inv_scale, live, m))  # <= 1: converged
            if not math.isfinite(worst):
                rel = np.abs(live) * inv_scale
                raise self._error(system, "non-finite", np.array([int(np.argmax(~np.isfinite(rel)))]),
                                  "the projection onto the constraints went non-finite",
                                  "the state overflowed: see the step size")
            if newton == 0:
                self._check_start(system, C, live, inv_scale, m)
            if worst <= 1.0:
                # converged at the round-off floor of where the projection started; a step that flung a
                # particle far off its constraint set that floor far above the projected coordinates'
                now = ROUND_OFF_ULPS * np.finfo(np.float64).eps * float(np.abs(X[:, :b.n]).max(initial=0.0))
                if now >= floor:
                    break
                floor = now
                inv_scale = 1.0 / np.maximum(self.projection_tolerance * scale, floor)
                worst = float(kernels.projection_worst(C, movable, inv_scale, live, m))
                previous = math.inf
                if worst <= 1.0:
                    break
            if Jd is self._J0 and worst > SHAKE_CONTRACTION * previous:
                # the simplified (SHAKE) iteration along J(start) stops contracting where the step turned
                # a row far (a whipping chain's end): go on with J at the current point
                Jd, idd = self._J, self._idx
                self.projection_fallbacks += 1
            previous = worst
            if newton >= self.projection_max_iterations:
                rel = np.abs(live) * inv_scale
                rows = np.flatnonzero(rel > 1.0)
                rows = rows[np.argsort(-rel[rows], kind="stable")]
                r = int(rows[0])
                raise self._error(system, "unconverged", rows,
                                  f"the projection onto the constraints did not converge: after "
                                  f"{newton} Newton iterations |C| = {float(np.abs(live[r])):.3g} m, "
                                  f"{float(np.abs(live[r]) / scale[r]):.3g} of the row's length scale "
                                  f"(projection_tolerance {self.projection_tolerance:g})",
                                  "the step is too long for the constrained motion (see `particleviz "
                                  "check SCENE --dt DT`), or raise system.constraint_solver."
                                  "projection_max_iterations")
            mu[:] = 0.0
            self._linear(system, Jd, idd, live, mu, m, "projection solve")
            v_scale = 1.0 / h if h is not None and start is not None else 0.0
            step = mu
            if Jd is self._J0:  # the fixed-point iteration along J(start): accelerated
                accelerated = kernels.anderson_step(mu, self._aa, accelerated, m, self._aa_step)
                step = self._aa_step
            kernels.apply_correction(Jd, idd, step, b.inv_mass, b.free, X, 1.0, V, v_scale, m)
            newton += 1
        self._jacobian_current = filled  # J (self._J) was filled at the projected point
        self.projection_iterations = newton
        self.projection_violation = float(np.abs(live).max())
        self._edited(system)
        return True

    def _jacobian_at_start(self, system, start: np.ndarray, V: np.ndarray) -> None:
        """``self._J0`` and ``self._idx0`` at the positions ``start`` ``(dim, capacity)``: the Jacobian the
        last solve left in ``self._J`` when it was taken there (symplectic Euler's solve at the start of
        its step, velocity Verlet's at the end of the step before: the buffers swap), else filled."""
        n = system.n
        if self._x_of_J_n == n and np.array_equal(self._x_of_J[:, :n], start[:, :n]):
            self._J, self._J0 = self._J0, self._J
            np.copyto(self._idx0, self._idx)  # (the rows' particles: the same for every fill)
            self._x_of_J_n = -1
        else:
            self._fill(system, start, V, self._idx0, self._J0, self._C0, self._rhs0)
            np.copyto(self._idx, self._idx0)  # (what the error messages name, whatever filled it last)

    def _check_start(self, system, C: np.ndarray, live: np.ndarray, inv_scale: np.ndarray, m: int) -> None:
        """Before the projection moves anything: stop on a step that left the constraints far beyond the
        bound the solve allows (``diverging``), and on a row on fixed particles only that does not hold:
        nothing can move it (the projection and the solve drop such rows), and the run went on silently
        off the constraint."""
        far = np.flatnonzero(~(np.abs(live[:m]) <= PROJECTION_START_LIMIT * self._limit[:m]))
        if far.size:
            r = int(far[np.argmax(np.abs(live[far]) / self._limit[far])])
            raise self._error(system, "diverging", far,
                              f"the step left the constraints before the projection: |C| = "
                              f"{abs(float(live[r])):.3g} m, more than {PROJECTION_START_LIMIT:g}x the bound "
                              f"{float(self._limit[r]):.3g} m",
                              "the step is too long for the constrained motion (see `particleviz check "
                              "SCENE --dt DT`)")
        stuck = np.flatnonzero((live[:m] == 0.0) & ~(np.abs(C[:m]) * inv_scale <= 1.0))
        if stuck.size:
            idx = self._idx[stuck]
            moves = system.buffers().free[np.where(idx >= 0, idx, 0)] * (idx >= 0)
            stuck = stuck[~moves.any(axis=1)]  # (a free particle with an undefined J: the solve's to name)
        if stuck.size:
            r = int(stuck[0])
            raise self._error(system, "singular", stuck,
                              f"a row on fixed particles only does not hold: |C| = {abs(float(C[r])):.3g} m, "
                              "and no free particle can move to satisfy it",
                              "give lengths or points that hold where the fixed particles are, or free one "
                              "of them (system.set_fixed(indices, False))")

    def project_velocities(self, system) -> None:
        """The velocity half of :meth:`project`: ``J v = 0`` at the current positions."""
        self._project_velocities(system, refill=True)

    def _project_velocities(self, system, refill: bool) -> None:
        m = self._layout(system)
        if m == 0:
            return
        b = system.buffers()
        X, V = b.y[0], b.y[1]
        if refill:
            self._fill(system, X, V, self._idx, self._J, self._C, self._rhs)
        mu, cdot = self._mu, self._b
        kernels.row_velocities(self._J, self._idx, V, m, cdot)
        mu[:] = 0.0
        self._linear(system, self._J, self._idx, cdot, mu, m, "velocity projection")
        kernels.apply_correction(self._J, self._idx, mu, b.inv_mass, b.free, V, 1.0, V, 0.0, m)
        kernels.row_velocities(self._J, self._idx, V, m, cdot)
        self.velocity_violation = float(np.abs(cdot[:m]).max())
        if not math.isfinite(self.velocity_violation):
            # J is undefined at the projected positions: a row's linear solve dropped it (no diagonal)
            rows = np.flatnonzero(~np.isfinite(cdot[:m]))
            raise self._error(system, "non-finite", rows,
                              "the velocity projection went non-finite: the row's Jacobian is undefined at "
                              "the projected positions (e.g. a rod too short for the coordinates to resolve "
                              "collapsed to zero length)",
                              "give lengths well above the coordinates' round-off (~1e-16 of their size)")
        self.projections += 1
        self._edited(system)

    def _edited(self, system) -> None:
        """Bump ``system.edits`` for a state the solver itself moved, keeping what it cached current."""
        current = self._stamp == (system.version, system.edits)
        limits = self._limit_stamp == (self._key, system.edits)
        system.edits += 1
        if current:
            self._stamp = (system.version, system.edits)
        if limits:
            self._limit_stamp = (self._key, system.edits)

    def _limits(self, system, m: int) -> np.ndarray:
        """``(m,)`` every row's violation bound (inf: none), rebuilt when the scene or a length changed."""
        stamp = (self._key, system.edits)
        if stamp != self._limit_stamp or self._limit.size != m:
            parts, scales = [], []
            for c in system.constraints:
                lim = c.violation_limit()
                parts.append(np.full(c.rows, np.inf) if lim is None else np.asarray(lim, dtype=np.float64))
                sc = c.length_scale()
                scales.append(np.ones(c.rows) if sc is None else np.asarray(sc, dtype=np.float64))
            self._limit = np.ascontiguousarray(np.concatenate(parts)) if parts else np.zeros(0)
            self._scale = np.ascontiguousarray(np.concatenate(scales)) if scales else np.zeros(0)
            self._limit_stamp = stamp
        return self._limit

    def _check(self, system, Y, F, g, drag_k: float, m: int, res: float, nb: float) -> None:
        """Stop on a non-finite, singular or diverging solve (see the class docstring)."""
        b = system.buffers()
        bad, fmax, frow, load, over = constraint_health(self._J, self._idx, self._lam, self._C, self._rhs,
                                                        self._limits(system, m), Y, F, b.inv_mass, b.free,
                                                        g, drag_k, m)
        ratio = fmax / load if load > 0.0 else (0.0 if fmax == 0.0 else math.inf)
        self.force_ratio = ratio
        self.peak_force_ratio = max(self.peak_force_ratio, ratio)
        if bad >= 0 or not (math.isfinite(res) and math.isfinite(nb)):
            row = int(bad) if bad >= 0 else 0
            raise self._error(system, "non-finite", np.array([row]),
                              "the constraint solve went non-finite (NaN or inf multipliers or values)",
                              "the state or the feedback gains overflowed: see the step size and (ks, kd)")
        if ratio > FORCE_RATIO_LIMIT:
            J, lam = self._J, self._lam
            force = np.abs(lam[:m]) * np.sqrt((J[:m] ** 2).sum(axis=2)).max(axis=1)
            rows = np.flatnonzero(force > FORCE_RATIO_LIMIT * load)
            if rows.size == 0:
                rows = np.array([frow])
            raise self._error(system, "singular", rows,
                              f"the constraint solve is singular or ill-conditioned: {fmax:.3g} N on one "
                              f"row, "
                              f"{ratio:.3g}x the load {load:.3g} N on the constrained particles "
                              f"(limit {FORCE_RATIO_LIMIT:g}x)",
                              "the constraints are redundant or cannot hold the load in this configuration "
                              "(e.g. collinear rods between pins, a particle held twice)")
        if over >= 0:
            C, lim = np.abs(self._C[:m]), self._limit
            rows = np.flatnonzero(C > lim)
            r = int(over)
            raise self._error(system, "diverging", rows,
                              f"the state is leaving the constraints: |C| = {C[r]:.3g} m "
                              f"(bound {lim[r]:.3g} m)",
                              "the step is too long for the constrained motion or the drift feedback "
                              "(ks, kd) "
                              "is unstable at this dt (keep sqrt(ks) dt well below the integrator's limit, "
                              "~2 to 2.8); see `particleviz check SCENE --dt DT`")

    def _error(self, system, kind: str, rows: np.ndarray, what: str, hint: str) -> ConstraintError:
        """The :class:`ConstraintError` for global ``rows`` (named by the object holding the first)."""
        off, first = 0, int(rows[0])
        obj, index = system.constraints[0], 0
        for index, obj in enumerate(system.constraints):  # noqa: B007
            if first < off + obj.rows:
                break
            off += obj.rows
        local = rows[(rows >= off) & (rows < off + obj.rows)] - off
        others = sorted({k for k, c in enumerate(system.constraints) for r in rows
                         if sum(x.rows for x in system.constraints[:k]) <= r
                         < sum(x.rows for x in system.constraints[:k + 1])} - {index})
        particles = np.unique(self._idx[rows[(rows >= off) & (rows < off + obj.rows)]])
        particles = particles[particles >= 0]
        also = (" (also " + ", ".join(f"{type(system.constraints[k]).__name__} (system.constraints[{k}])"
                                      for k in others) + ")") if others else ""
        ks, kd = obj.feedback
        detail = (f"{type(obj).__name__} (system.constraints[{index}]) {obj.describe_rows(local)}, "
                  f"feedback (ks, kd) = ({ks:g}, {kd:g}){also}: {what}; {hint}")
        # the simulation stepping the system names the step (ConstraintError.locate)
        return ConstraintError(detail, kind, obj, index, local, particles, -1, float(system.time))

    def multipliers(self) -> np.ndarray:
        """``(rows,)`` the last solve's multipliers (newtons for rods and pins, in row order)."""
        return self._lam.copy()

    def stats(self) -> dict[str, Any]:
        """The last solve's figures, JSON-serialisable."""
        return {"iterations": self.iterations, "residual": self.residual,
                "max_violation": self.max_violation, "force_ratio": self.force_ratio,
                "peak_force_ratio": self.peak_force_ratio, "solves": self.solves,
                "total_iterations": self.total_iterations, "method": self.method,
                "projection_iterations": self.projection_iterations,
                "projection_violation": self.projection_violation,
                "velocity_violation": self.velocity_violation, "projections": self.projections,
                "projection_fallbacks": self.projection_fallbacks,
                "factorisations": self._factor.factorisations}


__all__ = ["Constraint", "ConstraintSolver", "OnCircle", "Pins", "Rods"]

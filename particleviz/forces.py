"""Force objects: black boxes that add their contribution into the force accumulator.

Every force is vectorised over everything it acts on (one :class:`DampedSprings` holds all M springs).
Writing a force is writing one class: :class:`Force` lists the whole protocol, and every method but
``accumulate`` has a default that does nothing, so a force implements only what it has. No other layer
tests for a concrete force type.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from . import kernels
from .indices import as_indices
from .records import MouseRecord, SpringSet, own_methods
from .validation import as_nonnegative_per_item, as_real, as_vector

if TYPE_CHECKING:  # pragma: no cover
    from .system import ParticleSystem


class SpringTerms(NamedTuple):
    """A force's stiffness written as springs, for implicit Euler and the stability advisor.

    ``si``, ``sj`` ``(M,)`` int64 endpoints; ``ks`` N/m, ``kd`` kg/s and ``rest`` m, ``(M,)`` each. The
    force on ``si`` is Witkin's damped spring; its Jacobian (one implementation, in
    :mod:`particleviz.jacobian`) is what the implicit solve and the fastest-mode estimate use.
    """

    si: np.ndarray
    sj: np.ndarray
    ks: np.ndarray
    kd: np.ndarray
    rest: np.ndarray


class Force:
    """Base class for force objects: the protocol, with no-op defaults.

    - ``bind(system)``: called once by ``system.add_force``: validate against the system, precompute.
    - ``accumulate(X, V, t, F, n, system)`` (required): add forces (newtons) into ``F`` for the first
      ``n`` particles; ``X``, ``V``, ``F`` are ``(dim, capacity)`` coordinate-major buffers.
    - ``potential_energy(X, n, system)``: joules, where the force is conservative (default 0); set
      ``has_potential = True`` when it has one (recorders plot a potential only then).
    - ``folded()``: ``("gravity", g)`` or ``("drag", k)`` lets the system fold a uniform force into
      per-step coefficients instead of looping over it in the force pass (default None).
    - ``spring_terms()``: the force as :class:`SpringTerms`, if its Jacobian is that of springs (implicit
      Euler solves with it; the stability advisor estimates the fastest mode from it). Default None:
      implicit Euler takes the force explicitly, the advisor by finite differences.
    - ``segments()``: ``(M, 2)`` particle index pairs to draw as lines (default None: nothing to draw).
    - ``on_reindex(old_to_new)``: particles were removed; ``old_to_new`` maps old indices to new ones
      (-1 for removed).
    - ``snapshot()`` / ``restore(state, n)``: what ``Simulation.reset`` must put back (default: nothing).
    - ``release()``: let go of whatever the user grabbed (called on reset).
    - ``compiled(n)``: the force as a record the compiled multi-step loops evaluate
      (:mod:`particleviz.compiled_run`), or None (default): then runs with this force step in Python.
    - ``depends_on_velocity`` / ``depends_on_time``: what the force reads.
    """

    depends_on_velocity: bool = True
    depends_on_time: bool = False
    #: True when ``potential_energy`` reports one (recorders plot potential and total energy only then)
    has_potential: bool = False

    def bind(self, system: ParticleSystem) -> None:
        self.dim = system.dim

    def accumulate(self, X: np.ndarray, V: np.ndarray, t: float, F: np.ndarray, n: int,
                   system: ParticleSystem) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def potential_energy(self, X: np.ndarray, n: int, system: ParticleSystem) -> float:
        return 0.0

    def folded(self) -> tuple[str, Any] | None:
        return None

    def spring_terms(self) -> SpringTerms | None:
        return None

    def segments(self) -> np.ndarray | None:
        return None

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        pass

    def snapshot(self) -> Any:
        return None

    def restore(self, state: Any, n: int) -> None:
        pass

    def release(self) -> None:
        pass

    def compiled(self, n: int) -> SpringSet | MouseRecord | None:
        """A record for the compiled loops (see :mod:`particleviz.compiled_run`) for ``n`` live particles;
        None: this force runs in Python (the default: user forces)."""
        return None


class Gravity(Force):
    """Uniform gravity f = m g.

    Args:
        g: acceleration vector in m/s^2, length ``dim`` (e.g. ``(0, 0, -9.81)``).
    """

    has_potential = True

    depends_on_velocity = False

    def __init__(self, g=(0.0, 0.0, -9.81)) -> None:
        self._g_raw = g

    #: the largest acceleration accepted, m/s^2 per component: far beyond any physical field, and small
    #: enough that m g stays finite for every mass a scene uses (4.5e307 m/s^2 on a 4 kg particle overflowed)
    G_MAX = 1e100

    def bind(self, system) -> None:
        super().bind(system)
        g = as_vector(self._g_raw, system.dim, "g")
        if np.any(np.abs(g) > self.G_MAX):
            raise ValueError(f"Gravity: g must be at most {self.G_MAX:g} m/s^2 in each component (m g would "
                             f"overflow), got {g.tolist()}")
        self.g = g

    def accumulate(self, X, V, t, F, n, system) -> None:
        kernels.accumulate_gravity(F, system.buffers().mass, self.g, n)

    def potential_energy(self, X, n, system) -> float:
        """-sum m g . x (zero at the origin), joules."""
        return float(kernels.gravity_energy(X, system.buffers().mass, self.g, n))

    def folded(self):
        return ("gravity", self.g)


class ViscousDrag(Force):
    """Viscous drag f = -k v, k in kg/s (the same k for every particle: heavier particles slow less)."""

    def __init__(self, k: float = 0.1) -> None:
        self.k = as_real(k, "k", nonnegative=True)

    def accumulate(self, X, V, t, F, n, system) -> None:
        kernels.accumulate_drag(F, V, self.k, n)

    def folded(self):
        return ("drag", self.k)


class ForceField(Force):
    """A user force field ``fn(x, v, t) -> (N, dim)`` newtons, with x, v ``(N, dim)`` views and t seconds.

    Args:
        fn: the field. It must not keep or modify ``x`` and ``v``.
        depends_on_velocity: False if ``fn`` ignores ``v`` (lets integrators skip velocity work).
        potential: optional ``potential(x) -> float`` joules, for energy reporting.
    """

    def __init__(self, fn: Callable, depends_on_velocity: bool = True, depends_on_time: bool = True,
                 potential: Callable | None = None) -> None:
        if not callable(fn):
            raise TypeError("ForceField fn must be callable fn(x, v, t) -> (N, dim) array")
        self.fn = fn
        #: recorders plot a potential energy only when some force has one
        self.has_potential = potential is not None
        self.depends_on_velocity = bool(depends_on_velocity)
        self.depends_on_time = bool(depends_on_time)
        self._potential = potential

    def accumulate(self, X, V, t, F, n, system) -> None:
        out = np.asarray(self.fn(X[:, :n].T, V[:, :n].T, t), dtype=np.float64)
        if out.shape != (n, X.shape[0]):
            raise ValueError(f"ForceField fn returned shape {out.shape}, expected ({n}, {X.shape[0]})")
        F[:, :n] += out.T

    def potential_energy(self, X, n, system) -> float:
        return float(self._potential(X[:, :n].T)) if self._potential is not None else 0.0


class DampedSprings(Force):
    """M damped springs (Witkin's model), held as index arrays.

    f_a = -[ks (|dx| - r) + kd (dv . dx)/|dx|] dx/|dx|,  f_b = -f_a,  dx = x_a - x_b, dv = v_a - v_b.

    Args:
        pairs: ``(M, 2)`` particle indices (a, b), a != b, both already in the system.
        stiffness: ks, N/m, scalar or ``(M,)``, >= 0.
        damping: kd, kg/s, scalar or ``(M,)``, >= 0.
        rest_lengths: r, metres, scalar or ``(M,)`` >= 0; None = the length when added.

    ``rest`` may be changed between steps (e.g. muscles): assign a new ``(M,)`` array to ``rest``.

    Speed depends on the order of ``pairs``: in a set of 4,096 springs or more (3-D), where both ends
    go up by one from one spring to the next (a grid's rows, columns and diagonals listed row by row, as
    ``np.stack([idx[:-1], idx[1:]], 1)`` gives), the forces are evaluated run by run, in vectorised
    passes; smaller sets and pairs in no such order take a per-spring pass. The results are the same
    bits either way.
    """

    has_potential = True

    def __init__(self, pairs, stiffness=100.0, damping=1.0, rest_lengths=None) -> None:
        arr = np.asarray(pairs)
        if arr.size == 0:
            arr = arr.reshape(0, 2)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"pairs must have shape (M, 2), got {arr.shape}")
        if not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f"pairs must be integer particle indices, got {arr.dtype}")
        self._pairs_raw = arr.astype(np.int64)
        m = arr.shape[0]
        self.ks = as_nonnegative_per_item(stiffness, m, "stiffness")
        self.kd = as_nonnegative_per_item(damping, m, "damping")
        self._rest_raw = None if rest_lengths is None else as_nonnegative_per_item(rest_lengths, m,
                                                                                    "rest_lengths")

    @property
    def depends_on_velocity(self) -> bool:  # type: ignore[override]
        return bool(np.any(self.kd > 0))

    def bind(self, system) -> None:
        super().bind(system)
        p = self._pairs_raw
        if p.size and (p.min() < 0 or p.max() >= system.n):
            bad = int(np.flatnonzero((p < 0).any(axis=1) | (p >= system.n).any(axis=1))[0])
            raise ValueError(f"pairs: spring {bad} = {p[bad].tolist()} has a particle index out of range "
                             f"0..{system.n - 1}")
        self_loops = np.flatnonzero(p[:, 0] == p[:, 1])
        if self_loops.size:
            raise ValueError(f"pairs: spring {self_loops[0]} connects particle {p[self_loops[0], 0]} "
                             "to itself")
        self.si = np.ascontiguousarray(p[:, 0])
        self.sj = np.ascontiguousarray(p[:, 1])
        if self._rest_raw is None:
            X = system.buffers().y[0]
            self.rest = np.sqrt(((X[:, self.si] - X[:, self.sj]) ** 2).sum(axis=0))
        else:
            self.rest = self._rest_raw.copy()
        self._rebuild(system.n)
        self._system = system

    @property
    def rest(self) -> np.ndarray:
        """``(M,)`` rest lengths in metres; assign a new array to change them between steps."""
        return self._rest

    @rest.setter
    def rest(self, value) -> None:
        r = as_nonnegative_per_item(value, self.si.size, "rest")
        self._rest = np.ascontiguousarray(r)
        system = getattr(self, "_system", None)
        if system is not None:
            system.touch()

    def _rebuild(self, n: int) -> None:
        """CSR adjacency: for particle i, the springs at i and the sign (+1 for end a, -1 for end b)."""
        m = self.si.size
        self._segments: np.ndarray | None = None
        ends = np.concatenate([self.si, self.sj])
        springs = np.concatenate([np.arange(m), np.arange(m)])
        signs = np.concatenate([np.ones(m), -np.ones(m)])
        # by particle, then by spring: each particle's springs in ascending spring order, the order in
        # which the one-thread scatter (kernels.scatter_spring_forces) adds them, so the two agree bitwise
        order = np.lexsort((springs, ends))
        self.csr_spring = np.ascontiguousarray(springs[order])
        self.csr_sign = np.ascontiguousarray(signs[order])
        self.csr_ptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(ends, minlength=n), out=self.csr_ptr[1:])
        self._fs = np.zeros((self.dim, m))
        self._damped = bool(np.any(self.kd > 0))
        # 3-D path: per-spring scalars, then a per-particle gather over (neighbour, spring) in CSR order
        others = np.concatenate([self.sj, self.si])
        self._nbr = np.ascontiguousarray(others[order].astype(np.int32))
        self._spr = np.ascontiguousarray(self.csr_spring.astype(np.int32))
        self._scalars = np.zeros(m)
        self._uniform_k = m == 0 or bool(np.all(self.ks == self.ks[0]) and np.all(self.kd == self.kd[0]))
        self._ks0 = float(self.ks[0]) if m else 0.0
        self._kd0 = float(self.kd[0]) if m else 0.0
        # 3-D springs mostly in runs (a grid cloth's rows and columns): the run-by-run pass
        self._run_starts, self._run_lengths = kernels.spring_runs(self.si, self.sj)
        in_runs = int(self._run_lengths[self._run_lengths >= kernels.SHORT_RUN].sum())
        self._by_runs = m >= kernels.RUN_MIN_SPRINGS and in_runs >= kernels.RUN_SHARE * m
        self._run_sum: np.ndarray | None = None  # (dim, n) scratch when the springs add to other forces

    @property
    def pairs(self) -> np.ndarray:
        """``(M, 2)`` current particle index pairs."""
        return np.stack([self.si, self.sj], axis=1)

    def spring_terms(self) -> SpringTerms:
        return SpringTerms(self.si, self.sj, self.ks, self.kd, self._rest)

    def segments(self) -> np.ndarray:
        if self._segments is None:  # cached: sinks ask every frame whether the topology changed
            self._segments = self.pairs
        return self._segments

    def snapshot(self) -> tuple:
        return (self.si.copy(), self.sj.copy(), self.ks.copy(), self.kd.copy(), self._rest.copy())

    def restore(self, state: tuple, n: int) -> None:
        si, sj, ks, kd, rest = state
        self.si, self.sj, self.ks, self.kd = si.copy(), sj.copy(), ks.copy(), kd.copy()
        self._rest = rest.copy()
        self._rebuild(n)

    def __len__(self) -> int:
        return int(self.si.size)

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        a, b = old_to_new[self.si], old_to_new[self.sj]
        keep = (a >= 0) & (b >= 0)
        self.si, self.sj = np.ascontiguousarray(a[keep]), np.ascontiguousarray(b[keep])
        self.ks, self.kd, self._rest = self.ks[keep], self.kd[keep], self._rest[keep]
        self._rebuild(int((old_to_new >= 0).sum()))

    def accumulate(self, X, V, t, F, n, system) -> None:
        self._forces(X, V, F, n, assign=False)

    def assign(self, X, V, t, F, n, system) -> None:
        """Like :meth:`accumulate` but overwrites ``F[:, :n]`` (saves the accumulator's clearing pass)."""
        self._forces(X, V, F, n, assign=True)

    def _forces(self, X, V, F, n, assign: bool) -> None:
        if self.csr_ptr.size != n + 1:  # particles were appended after the springs
            self._rebuild(n)
        if X.shape[0] == 3:
            if self._by_runs:
                self._forces_by_runs(X, V, F, n, assign)
                return
            if assign and not kernels.runs_parallel(n):  # the gather would run serially: scatter
                kernels.scatter_spring_forces[(self._damped, self._uniform_k)].serial(
                    X, V, self.si, self.sj, self._rest, self.ks, self.kd, self._ks0, self._kd0, F, n)
                return
            kernels.spring_scalars[(self._damped, self._uniform_k)](
                X, V, self.si, self.sj, self._rest, self.ks, self.kd, self._ks0, self._kd0, self._scalars)
            kernels.gather_spring_scalars[(assign,)](X, F, self.csr_ptr, self._nbr, self._spr,
                                                     self._scalars, n)
            return
        if assign:
            F[:, :n] = 0.0
        kernels.spring_forces_per_spring(X, V, self.si, self.sj, self.ks, self.kd, self.rest, self._fs,
                                         self._damped)
        kernels.gather_spring_forces(self._fs, F, self.csr_ptr, self.csr_spring, self.csr_sign, n)

    def _forces_by_runs(self, X, V, F, n, assign: bool) -> None:
        """:func:`kernels.run_spring_forces` into F, or (``assign`` False) into a scratch then added: the
        springs' sum is formed first, as the CSR gather forms it, so every path gives the same bits."""
        parallel = kernels.runs_parallel(n)
        kernel = kernels.run_spring_forces[(self._damped, self._uniform_k)]
        out = F
        if not assign:
            if self._run_sum is None or self._run_sum.shape[1] < n:
                self._run_sum = np.empty((3, n))
            out = self._run_sum
        (kernel.parallel if parallel else kernel.serial)(
            X, V, self.si, self.sj, self._rest, self.ks, self.kd, self._ks0, self._kd0, self._run_starts,
            self._run_lengths, out, n, kernels.get_threads() if parallel else 1)
        if not assign:
            F[:, :n] += out[:, :n]

    def potential_energy(self, X, n, system) -> float:
        return float(kernels.spring_energy(X, self.si, self.sj, self.ks, self.rest))

    def compiled(self, n: int):
        """The springs as a :class:`~particleviz.records.SpringSet` (views of this object's arrays)."""
        if not own_methods(self, DampedSprings, "accumulate", "assign", "_forces"):
            return None
        if self.csr_ptr.size != n + 1:  # particles were appended after the springs
            self._rebuild(n)
        return SpringSet(self.si, self.sj, self._rest, self.ks, self.kd, self._damped, self._uniform_k,
                         self._ks0, self._kd0, self.csr_ptr, self._nbr, self._spr, self.csr_spring,
                         self.csr_sign)

    def lengths(self, X) -> np.ndarray:
        """``(M,)`` current spring lengths in metres for a ``(dim, capacity)`` position buffer."""
        return np.sqrt(((X[:, self.si] - X[:, self.sj]) ** 2).sum(axis=0))


class MouseSpring(Force):
    """Witkin's mouse spring: one particle pulled towards a movable anchor point.

    f = ks (anchor - x) - kd v on the grabbed particle; nothing when no particle is grabbed.
    Thread-safe enough for a GUI thread to call :meth:`grab`, :meth:`move`, :meth:`release`.
    """

    depends_on_time = False

    def __init__(self, stiffness: float = 50.0, damping: float = 2.0) -> None:
        self.stiffness = as_real(stiffness, "stiffness", nonnegative=True)
        self.damping = as_real(damping, "damping", nonnegative=True)
        self._index: int | None = None
        self._anchor: np.ndarray | None = None

    def bind(self, system) -> None:
        super().bind(system)
        self._system = system

    @property
    def grabbed(self) -> int | None:
        return self._index

    @property
    def anchor(self) -> np.ndarray | None:
        return None if self._anchor is None else self._anchor.copy()

    def grab(self, index: int, anchor) -> None:
        if np.ndim(index) != 0:
            raise ValueError(f"index must be one particle index, got {index!r}")
        index = int(as_indices(index, self._system.n, "index")[0])
        self._anchor = as_vector(anchor, self.dim, "anchor")
        self._index = index
        self._system.touch()

    def move(self, anchor) -> None:
        self._anchor = as_vector(anchor, self.dim, "anchor")
        self._system.touch()

    def release(self) -> None:
        self._index = None
        self._system.touch()

    def on_reindex(self, old_to_new: np.ndarray) -> None:
        if self._index is not None:
            new = int(old_to_new[self._index])
            self._index = new if new >= 0 else None

    def accumulate(self, X, V, t, F, n, system) -> None:
        i, a = self._index, self._anchor
        if i is None or a is None or i >= n:
            return
        F[:, i] += self.stiffness * (a - X[:, i]) - self.damping * V[:, i]

    def compiled(self, n: int):
        """The spring as a :class:`~particleviz.records.MouseRecord` (as it is now: a grab or a move
        touches the system, so the compiled program is rebuilt)."""
        if not own_methods(self, MouseSpring, "accumulate"):
            return None
        i, a = self._index, self._anchor
        if i is None or a is None:
            return MouseRecord(-1, np.zeros(self.dim), float(self.stiffness), float(self.damping))
        return MouseRecord(int(i), a.copy(), float(self.stiffness), float(self.damping))


class NBodyGravity(Force):
    """Mutual gravitation with Plummer softening: f_i = sum_j G m_i m_j r_ij / (|r_ij|^2 + eps^2)^(3/2).

    Args:
        G: gravitational constant in scene units (N m^2 / kg^2).
        softening: eps in metres (> 0 avoids the singularity at close encounters; with eps = 0 a pair
            at exactly the same position contributes nothing).
        method: ``"direct"`` (default): every pair, O(N^2), a blocked sum in a fixed order that
            vectorises (float64 to round-off); ``"barnes_hut"``: an octree (quadtree in 2-D) with opening
            angle ``theta``, O(N log N), force error ~1e-3 at theta = 0.5 in 3-D; ``"auto"``: direct
            below :attr:`AUTO_TREE_N` particles, Barnes-Hut from there on.
        theta: Barnes-Hut opening angle, 0 < theta <= 1 (smaller: more accurate and slower; -> 0 gives
            the direct sum). Ignored by ``"direct"``.

    Every method is deterministic: forces are bit-identical for any thread count. The potential energy
    uses the same method (and tree) as the forces. Use :class:`SoftSpheres` for local interactions,
    which are O(N).
    """

    has_potential = True

    depends_on_velocity = False

    METHODS = ("direct", "barnes_hut", "auto")
    #: particles from which ``method="auto"`` uses the tree. Measured (1 thread, theta = 0.5, best of 5):
    #: the tree overtook the direct sum at ~500 bodies on the galaxy scene and at 3,000-4,000 on a Plummer
    #: cluster with far outliers; from 5,000 on it was ahead on both
    AUTO_TREE_N = 5000

    def __init__(self, G: float = 1.0, softening: float = 0.05, method: str = "direct",
                 theta: float = 0.5) -> None:
        self.G = as_real(G, "G", nonnegative=True)
        self.softening = as_real(softening, "softening", nonnegative=True)
        if not isinstance(method, str) or method not in self.METHODS:
            raise ValueError(f"NBodyGravity method must be one of {', '.join(self.METHODS)}, got {method!r}")
        self.method = method
        self.theta = as_real(theta, "theta", positive=True)
        if self.theta > 1.0:
            raise ValueError(f"theta must be in (0, 1] (the Barnes-Hut opening angle), got {self.theta}")

    def uses_tree(self, n: int) -> bool:
        """Whether an evaluation with ``n`` particles uses the Barnes-Hut tree."""
        return self.method == "barnes_hut" or (self.method == "auto" and n >= self.AUTO_TREE_N)

    def accumulate(self, X, V, t, F, n, system) -> None:
        if self.uses_tree(n):
            kernels.nbody_tree(X, system.buffers().mass, self.G, self.softening**2, self.theta, F, n)
        else:
            kernels.nbody_direct(X, system.buffers().mass, self.G, self.softening**2, F, n)

    def potential_energy(self, X, n, system) -> float:
        mass = system.buffers().mass
        if self.uses_tree(n):
            return kernels.nbody_tree_energy(X, mass, self.G, self.softening**2, self.theta, n)
        return kernels.nbody_direct_energy(X, mass, self.G, self.softening**2, n)


class SoftSpheres(Force):
    """Local repulsion between particles of radius ``radius`` that overlap (penalty contact).

    f_i = sum_j [k (2R - r) - c (dv . u)] u for r < 2R, u = (x_i - x_j)/r. Neighbours are found with a
    spatial hash grid of cell size 2R rebuilt every evaluation: O(N) work for bounded density.

    Args:
        radius: R in metres (> 0). stiffness: k in N/m. damping: c in kg/s.
    """

    has_potential = True

    def __init__(self, radius: float, stiffness: float = 1e3, damping: float = 0.0) -> None:
        self.radius = as_real(radius, "radius", positive=True)
        self.stiffness = as_real(stiffness, "stiffness", nonnegative=True)
        self.damping = as_real(damping, "damping", nonnegative=True)
        self._last_energy = 0.0

    @property
    def depends_on_velocity(self) -> bool:  # type: ignore[override]
        return self.damping > 0

    def accumulate(self, X, V, t, F, n, system) -> None:
        if n == 0:
            return
        cell = 2.0 * self.radius
        table = 1 << max(4, int(np.ceil(np.log2(2 * n))))
        start, order, keys = kernels.build_cell_list(X, n, cell, table)
        self._last_energy = kernels.soft_sphere_forces(X, V, start, order, keys, cell, table,
                                                       self.stiffness, self.damping, cell, F, n)

    def potential_energy(self, X, n, system) -> float:
        scratch = np.zeros((X.shape[0], max(n, 1)))
        self.accumulate(X, np.zeros_like(X), 0.0, scratch, n, system)
        return float(self._last_energy)

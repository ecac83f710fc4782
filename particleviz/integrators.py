"""ODE solvers behind Witkin's solver interface.

Generic explicit methods (Euler, midpoint, RK4, the adaptive embedded pairs) only ever ask the system for
the derivative of a phase-space state. The split methods (symplectic Euler, velocity Verlet) use the
positions and the accelerations separately, and implicit Euler also uses the springs' Jacobian products.

Each ``step(system, h)`` advances ``system`` by exactly ``h`` seconds (adaptive methods take as many
internal substeps as their error control needs) and advances ``system.time``.

| name               | order | stable on the undamped oscillator for |
|--------------------|-------|---------------------------------------|
| euler              | 1     | never (energy grows every step)       |
| symplectic_euler   | 1     | omega * h < 2 (energy bounded)        |
| midpoint           | 2     | never without damping (slow growth)   |
| verlet             | 2     | omega * h < 2 (energy bounded)        |
| rk4                | 4     | omega * h < 2 sqrt(2) ~ 2.83          |
| implicit_euler     | 1     | any h (damps)                         |
| rk23, rk45, dop853 | 3,5,8 | error-controlled                      |
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .validation import as_real


def _stamp_valid(cached, now) -> bool:
    """Whether a derivative cached at stamp ``(version, edits, t)`` still holds for ``now``.

    The simulation clock sets ``time = origin + steps * dt`` after each step, which can differ from the
    integrator's ``t + h`` in the last bit: times within 1e-12 (relative) count as the same instant.
    """
    return (cached is not None and cached[0] == now[0] and cached[1] == now[1]
            and abs(cached[2] - now[2]) <= 1e-12 * max(1.0, abs(now[2])))


class Integrator:
    """Base class. Subclasses implement :meth:`step`."""

    name: str = ""
    order: int = 0
    adaptive: bool = False
    #: True when the integrator can take point-plane collisions into its own fused update
    fuses_planes: bool = False

    def __init__(self) -> None:
        self._cap = -1
        self._dim = -1

    def _buffers(self, system, count: int) -> list[np.ndarray]:
        """Scratch state buffers ``(2, dim, capacity)``, reallocated only when the capacity changes."""
        if self._cap != system.capacity or self._dim != system.dim or len(self._bufs) != count:
            self._bufs = [system.new_buffer() for _ in range(count)]
            self._cap, self._dim = system.capacity, system.dim
            self._on_realloc(system)
        return self._bufs

    def _on_realloc(self, system) -> None:
        pass

    def reset(self) -> None:
        """Forget state carried between steps (cached derivatives, step-size guesses)."""

    def step(self, system, h: float, planes=None) -> int | None:  # pragma: no cover - interface
        """Advance ``system`` by ``h`` seconds. May return the number of particles whose new state is
        not finite when the update computed it anyway (the watchdog then skips its own pass)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Euler(Integrator):
    """Explicit (forward) Euler: y += h f(y). First order; gains energy on oscillators."""

    name, order = "euler", 1

    def step(self, system, h, planes=None) -> None:
        (dy,) = self._buffers(system, 1)
        Y, n = system._y, system.n
        system.eval_derivative(Y, system.time, dy)
        kernels.axpy_state(Y, dy, h, Y, n)
        system.time += h


class Midpoint(Integrator):
    """Explicit midpoint (RK2): k1 = f(y); y += h f(y + h/2 k1). Second order."""

    name, order = "midpoint", 2

    def step(self, system, h, planes=None) -> None:
        k1, ym = self._buffers(system, 2)
        Y, n, t = system._y, system.n, system.time
        system.eval_derivative(Y, t, k1)
        kernels.axpy_state(Y, k1, 0.5 * h, ym, n)
        system.eval_derivative(ym, t + 0.5 * h, k1)
        kernels.axpy_state(Y, k1, h, Y, n)
        system.time = t + h


class RK4(Integrator):
    """Classical fourth-order Runge–Kutta. Stable on the undamped oscillator for omega h < 2 sqrt(2)."""

    name, order = "rk4", 4

    def step(self, system, h, planes=None) -> None:
        k1, k2, k3, k4, tmp = self._buffers(system, 5)
        Y, n, t = system._y, system.n, system.time
        system.eval_derivative(Y, t, k1)
        kernels.axpy_state(Y, k1, 0.5 * h, tmp, n)
        system.eval_derivative(tmp, t + 0.5 * h, k2)
        kernels.axpy_state(Y, k2, 0.5 * h, tmp, n)
        system.eval_derivative(tmp, t + 0.5 * h, k3)
        kernels.axpy_state(Y, k3, h, tmp, n)
        system.eval_derivative(tmp, t + h, k4)
        kernels.rk4_combine(Y, k1, k2, k3, k4, h, n)
        system.time = t + h


class SymplecticEuler(Integrator):
    """Semi-implicit (symplectic) Euler: v += h a(x, v, t); x += h v. First order, energy bounded.

    Stable on the undamped oscillator for omega h < 2. Gravity and drag are folded into the update and
    point-plane collisions can be fused into the same pass over memory (one read and one write of x and v
    per particle per step).
    """

    name, order = "symplectic_euler", 1
    fuses_planes = True
    _no_planes = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), 0.0)
    _origin, _up = np.zeros(3), np.array([0.0, 0.0, 1.0])

    def step(self, system, h, planes=None) -> int | None:
        plan = system.plan()
        use_f = system.eval_forces(system._y, system.time)
        n = system.n
        if system.dim == 3 and (planes is None or len(planes[0]) <= 1):
            # the common case, specialised at compile time so the pass vectorises
            has_plane = planes is not None and len(planes[0]) == 1
            pp, pn, kr, mu, rest = planes if has_plane else self._no_planes
            kernel = kernels.symplectic_euler_fused3[(plan.uniform, use_f, has_plane)]
            bad = kernel(system._y, system._f, system._inv_mass, system._free, plan.g, plan.drag_k, h, n,
                         plan.inv_m0, pp[0] if has_plane else self._origin, pn[0] if has_plane else self._up,
                         float(kr[0]) if has_plane else 0.0, float(mu[0]) if has_plane else 0.0, rest)
            system.time += h
            return int(bad)
        pp, pn, kr, mu, rest = planes if planes is not None else self._no_planes
        kernels.symplectic_euler_fused(system._y, system._f, system._inv_mass, system._free, plan.g,
                                       plan.drag_k, h, n, use_f, plan.uniform, plan.inv_m0,
                                       pp, pn, kr, mu, rest)
        system.time += h
        return None


class Verlet(Integrator):
    """Velocity Verlet (kick–drift–kick): second order, time-reversible, energy bounded for omega h < 2.

    Velocity-dependent forces (drag, damped springs, fields) are second order too: the closing kick
    evaluates them at the Euler-predicted end velocity v0 + h a0 (a Heun corrector on v), which for
    velocity-independent forces is exactly the usual a(x1). Two force evaluations per step either way.
    """

    name, order = "verlet", 2

    def __init__(self) -> None:
        super().__init__()
        self._a_stamp = None

    def reset(self) -> None:
        self._a_stamp = None

    def _on_realloc(self, system) -> None:
        self._a = np.zeros((system.dim, system.capacity))
        self._a_stamp = None

    def _accel(self, system, t) -> None:
        plan = system.plan()
        use_f = system.eval_forces(system._y, t)
        kernels.accelerations(system._y, system._f, system._inv_mass, system._free, plan.g, plan.drag_k,
                              self._a, system.n, use_f)

    def step(self, system, h, planes=None) -> None:
        self._buffers(system, 0)
        n, t = system.n, system.time
        plan = system.plan()
        stamp = (system.version, system.edits, t)
        if not _stamp_valid(self._a_stamp, stamp) or plan.velocity_dependent:
            self._accel(system, t)
        Y = system._y
        kernels.velocity_verlet_kick_drift(Y, self._a, system._free, h, n)
        if plan.velocity_dependent:
            v_half = Y[1, :, :n].copy()
            kernels.velocity_verlet_kick(Y, self._a, h, n)  # predicted v1 = v0 + h a0
            self._accel(system, t + h)
            Y[1, :, :n] = v_half
        else:
            self._accel(system, t + h)
        kernels.velocity_verlet_kick(Y, self._a, h, n)
        system.time = t + h
        self._a_stamp = (system.version, system.edits, system.time)


class ImplicitEuler(Integrator):
    """Baraff & Witkin's linearised backward Euler, for stiff springs.

    Solves (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0) with preconditioned conjugate gradients on
    matrix-free Jacobian products of the springs (and drag), then v += dv, x += h v. Fixed particles are
    filtered out of the solve. Forces without Jacobians (fields, n-body, mouse spring) enter through f0
    only. Unconditionally stable on the damped and undamped oscillator (it damps).

    Args:
        tol: relative residual at which CG stops. max_iter: CG iteration cap.
    """

    name, order = "implicit_euler", 1

    def __init__(self, tol: float = 1e-8, max_iter: int = 500) -> None:
        super().__init__()
        self.tol = as_real(tol, "tol", positive=True)
        self.max_iter = int(max_iter)
        self.last_iterations = 0

    def step(self, system, h, planes=None) -> None:
        plan = system.plan()
        n, dim, t = system.n, system.dim, system.time
        Y = system._y
        (acc,) = self._buffers(system, 1)
        a = acc[0]
        use_f = system.eval_forces(Y, t)
        kernels.accelerations(Y, system._f, system._inv_mass, system._free, plan.g, plan.drag_k, a, n, use_f)
        free = system._free[:n]
        mass = system._mass[:n]
        f0 = np.where(free > 0.0, a[:, :n] * mass, 0.0)  # total force (fixed particles: 0)
        bad = ~np.all(np.isfinite(f0), axis=0)
        if bad.any():
            # a non-finite force poisons every CG dot product: take the explicit update instead, so the
            # non-finite values stay with the particles they came from and the watchdog names those
            Y[1, :, :n] += h * f0 / mass
            Y[0, :, :n] += np.where(free > 0.0, h * Y[1, :, :n], 0.0)
            system.time = t + h
            return
        si, sj, ptr, spr, sign, ks, kd, rest = self._merged_springs(system)
        m = si.size
        U = np.empty((dim, m))
        C = np.empty(m)
        kernels.spring_jacobian_cache(Y[0], si, sj, rest, U, C)
        v0 = np.ascontiguousarray(Y[1, :, :n])
        alpha, beta = h * h * ks, h * kd
        # rhs = h (f0 + h df/dx v0) = h (f0 - h Kx v0), filtered to free particles
        kxv = np.zeros((dim, n))
        if m:
            kernels.spring_jacobian_matvec(v0, kxv, ptr, spr, sign, si, sj, U, C, ks, np.zeros(m), n)
        rhs = np.where(free > 0.0, h * (f0 - h * kxv), 0.0)
        diag = mass + h * plan.drag_k
        inv_p = np.empty((dim, n))
        kernels.implicit_preconditioner(diag, free, si, sj, U, C, alpha, beta, n, inv_p)
        dv = np.empty((dim, n))
        self.last_iterations = kernels.implicit_pcg(rhs, inv_p, diag, np.ascontiguousarray(free), si, sj, U,
                                                    C, alpha, beta, self.tol, self.max_iter, dv)
        Y[1, :, :n] = np.where(free > 0.0, v0 + dv, v0)
        Y[0, :, :n] += np.where(free > 0.0, h * Y[1, :, :n], 0.0)
        system.time = t + h

    def _merged_springs(self, system):
        """All spring sets as one (indices and CSR cached until the topology changes; parameters fresh)."""
        from .forces import DampedSprings

        sets = [s for s in system.forces if isinstance(s, DampedSprings) and len(s)]
        key = (system.version, system.n, tuple((id(s), len(s)) for s in sets))
        if getattr(self, "_merge_key", None) != key:
            n = system.n
            si = np.concatenate([s.si for s in sets]) if sets else np.zeros(0, dtype=np.int64)
            sj = np.concatenate([s.sj for s in sets]) if sets else np.zeros(0, dtype=np.int64)
            m = si.size
            ends = np.concatenate([si, sj])
            order = np.argsort(ends, kind="stable")
            spr = np.ascontiguousarray(np.concatenate([np.arange(m), np.arange(m)])[order])
            sign = np.ascontiguousarray(np.concatenate([np.ones(m), -np.ones(m)])[order])
            ptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.bincount(ends, minlength=n), out=ptr[1:])
            self._merged = (np.ascontiguousarray(si), np.ascontiguousarray(sj), ptr, spr, sign)
            self._merge_key = key
        if len(sets) == 1:
            s = sets[0]
            params = (s.ks, s.kd, s.rest)
        elif sets:
            params = tuple(np.concatenate([getattr(s, a) for s in sets]) for a in ("ks", "kd", "rest"))
        else:
            params = (np.zeros(0), np.zeros(0), np.zeros(0))
        return (*self._merged, *params)


class EmbeddedRK(Integrator):
    """Adaptive explicit Runge–Kutta with an embedded error estimate (FSAL tableaux).

    Each :meth:`step` advances exactly the frame interval ``h`` with as many internal substeps as the
    error control needs: a substep is accepted when the RMS of error / (atol + rtol |y|) is <= 1, and the
    next substep size follows the standard controller h_new = h * clip(0.9 err^(-1/q), 0.2, 5).

    Args:
        rtol, atol: relative and absolute tolerances (atol in the state's units: m and m/s).
        max_substeps: per frame; exceeding it raises RuntimeError naming the time.
    """

    adaptive = True
    A: np.ndarray
    b: np.ndarray
    e: np.ndarray
    c: np.ndarray
    error_order: int

    def __init__(self, rtol: float = 1e-6, atol: float = 1e-9, max_substeps: int = 100_000) -> None:
        super().__init__()
        self.rtol = as_real(rtol, "rtol", positive=True)
        self.atol = as_real(atol, "atol", positive=True)
        self.max_substeps = int(max_substeps)
        self._h: float | None = None
        self._fsal_stamp = None
        self.accepted = 0
        self.rejected = 0

    def _on_realloc(self, system) -> None:
        self._K = np.zeros((len(self.c), 2, system.dim, system.capacity))
        self._fsal_stamp = None

    def reset(self) -> None:
        self._h = None
        self._fsal_stamp = None

    #: scratch state buffers the substep needs (tmp, y1, and what subclasses add)
    _n_buffers = 2

    def _attempt(self, system, Y, K, t: float, hs: float, n: int) -> float:
        """One trial substep of size ``hs`` from (Y, t): stages into K, the new state into the y1 buffer;
        returns the scaled error norm (<= 1 accepts)."""
        tmp, y1 = self._bufs[0], self._bufs[1]
        for s in range(1, len(self.c)):
            kernels.rk_stage(Y, K, self.A[s, :s], hs, tmp, n)
            system.eval_derivative(tmp, t + self.c[s] * hs, K[s])
        kernels.rk_stage(Y, K, self.b, hs, y1, n)
        return kernels.rk_error_norm(Y, y1, K, self.e, hs, self.atol, self.rtol, n)

    def _first_stage_after(self, system, y1, K, t_new: float, n: int) -> None:
        """K[0] = f(y1, t_new) for the next substep: first same as last (the last stage is f(y1))."""
        K[0, :, :, :n] = K[len(self.c) - 1, :, :, :n]

    def step(self, system, h, planes=None) -> None:
        self._buffers(system, self._n_buffers)
        y1 = self._bufs[1]
        K = self._K
        Y, n = system._y, system.n
        t = system.time
        t_end = t + h
        hs = self._h if self._h is not None else self._initial_step(system, h)
        hs = min(hs, h)
        if not _stamp_valid(self._fsal_stamp, (system.version, system.edits, t)):
            system.eval_derivative(Y, t, K[0])
        nonfinite = 0  # substeps rejected for a non-finite error estimate in this frame
        just_rejected = False
        for _ in range(self.max_substeps):
            last = t + hs >= t_end - 1e-12 * max(1.0, abs(t_end))
            proposal = hs
            if last:
                hs = t_end - t
            err = self._attempt(system, Y, K, t, hs, n)
            if not np.isfinite(err):
                err = np.inf
            if err <= 1.0:
                t_new = t_end if last else t + hs
                self._first_stage_after(system, y1, K, t_new, n)
                Y[:, :, :n] = y1[:, :, :n]
                t = t_new
                self.accepted += 1
                factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** (-1.0 / self.error_order)))
                if just_rejected:  # no growth right after a rejection (Hairer's rule)
                    factor = min(1.0, factor)
                just_rejected = False
                if last:
                    # a substep clipped to the frame end says little about the next one: keep the larger
                    self._h = max(proposal, hs * factor)
                    break
                hs *= factor
            else:
                self.rejected += 1
                just_rejected = True
                if not np.isfinite(err):
                    hs *= 0.2
                    nonfinite += 1
                else:
                    hs *= max(0.2, 0.9 * err ** (-1.0 / self.error_order))
                if hs < 1e-14 * max(1.0, abs(t)) or nonfinite > 40:
                    if not np.isfinite(err):
                        # the derivative is non-finite however small the step: hand a non-finite
                        # state on (NaN where any stage derivative was) so the simulation's watchdog
                        # names the step and the particles
                        Y[:, :, :n] = y1[:, :, :n]
                        bad = ~np.all(np.isfinite(K[:, :, :, :n]), axis=(0, 1, 2))
                        Y[:, :, :n][:, :, bad] = np.nan
                        system.time = t_end
                        self._fsal_stamp = None
                        return
                    raise RuntimeError(f"{self.name}: step size underflow at t = {t:.9g} s")
        else:
            raise RuntimeError(f"{self.name}: more than {self.max_substeps} substeps in one frame at t = {t}")
        system.time = t_end
        self._fsal_stamp = (system.version, system.edits, t_end)

    def _initial_step(self, system, h: float) -> float:
        """Hairer's starting step estimate from |y| and |f(y)|."""
        Y, n = system._y, system.n
        f0 = system.new_buffer()
        system.eval_derivative(Y, system.time, f0)
        y = Y[:, :, :n]
        sc = self.atol + self.rtol * np.abs(y)
        d0 = np.sqrt(np.mean((y / sc) ** 2)) if y.size else 0.0
        d1 = np.sqrt(np.mean((f0[:, :, :n] / sc) ** 2)) if y.size else 0.0
        h0 = h if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        return float(min(h, max(h0, 1e-10)))


class RK45(EmbeddedRK):
    """Dormand–Prince 5(4): fifth-order solution, fourth-order error estimate, FSAL (6 evaluations per
    substep)."""

    name, order, error_order = "rk45", 5, 5
    c = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
    A = np.array([
        [0, 0, 0, 0, 0, 0, 0],
        [1 / 5, 0, 0, 0, 0, 0, 0],
        [3 / 40, 9 / 40, 0, 0, 0, 0, 0],
        [44 / 45, -56 / 15, 32 / 9, 0, 0, 0, 0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0, 0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0, 0],
        [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
    ])
    b = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
    e = b - np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])


class RK23(EmbeddedRK):
    """Bogacki–Shampine 3(2), FSAL: cheap error control for loose tolerances."""

    name, order, error_order = "rk23", 3, 3
    c = np.array([0.0, 1 / 2, 3 / 4, 1.0])
    A = np.array([
        [0, 0, 0, 0],
        [1 / 2, 0, 0, 0],
        [0, 3 / 4, 0, 0],
        [2 / 9, 1 / 3, 4 / 9, 0],
    ])
    b = np.array([2 / 9, 1 / 3, 4 / 9, 0])
    e = b - np.array([7 / 24, 1 / 4, 1 / 3, 1 / 8])


# the 8(5,3) pair lives in its own module (long tableau); it subclasses EmbeddedRK defined above
from .integrators_high import DOP853  # noqa: E402

INTEGRATORS: dict[str, type[Integrator]] = {
    cls.name: cls
    for cls in (Euler, SymplecticEuler, Midpoint, RK4, Verlet, ImplicitEuler, RK23, RK45, DOP853)
}
ALIASES = {"dopri5": "rk45", "dormand_prince": "rk45", "velocity_verlet": "verlet",
           "semi_implicit_euler": "symplectic_euler", "backward_euler": "implicit_euler"}


def make_integrator(spec) -> Integrator:
    """An :class:`Integrator` from a name (see ``INTEGRATORS``) or an instance (returned as is)."""
    if isinstance(spec, Integrator):
        return spec
    if isinstance(spec, type) and issubclass(spec, Integrator):
        return spec()
    if not isinstance(spec, str):
        raise TypeError(f"integrator must be a name or an Integrator, got {type(spec).__name__}")
    key = ALIASES.get(spec.lower(), spec.lower())
    if key not in INTEGRATORS:
        raise ValueError(f"unknown integrator {spec!r}; choose one of {', '.join(sorted(INTEGRATORS))}")
    return INTEGRATORS[key]()

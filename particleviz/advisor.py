"""Step-size advisor: from the scene itself, estimate its fastest mode and the integrator's stability limit.

    advice = particleviz.advisor.advise(simulation)
    if not advice.ok:
        print(advice.message)          # says why, and suggests a dt or an integrator
    advice.omega_max, advice.dt_limit, advice.suggested_dt

How it works:

1. **Fastest mode.** The stiffness the integrator sees is the Jacobian K = -df/dx of the forces. For
   springs it is assembled exactly (ks [u u^T + max(0, 1 - r/l)(I - u u^T)] per spring at the current
   state); other accumulating forces (soft spheres, n-body, fields, the mouse spring) enter through
   central finite differences of their force pass. A power iteration on M^-1/2 K M^-1/2 over the free
   particles gives omega_max^2 (a Gershgorin bound, 2 max_i sum ks / m_i, is reported beside it: the
   "stiffest spring relative to the lightest mass it moves"). The damping rate c of that mode is the
   Rayleigh quotient of the spring damping (kd u u^T) along it, plus viscous drag k / m_min.
2. **Stability limit.** Each integrator's limit for the test mode x'' = -omega^2 x - c x' is measured,
   not tabulated: the integrator itself takes one step of a one-particle oscillator with that omega and
   c from two basis states, giving its 2x2 one-step matrix; the limit is the largest dt with spectral
   radius <= 1 (scan, then bisection). So it holds for damped modes too and for any new integrator.
   Adaptive integrators are error-controlled (any frame dt is stable); for them the advisor reports
   the substep size their stability allows (from the tableau's stability polynomial) and the substeps
   per frame that implies, and suggests ``implicit_euler`` when that number is large.
3. **Colliders.** Contact does not move the stability limit: impacts are located in time on the
   step's path and never add energy (measured: the 12x12 cloth onto a sphere or a box at exactly the
   limit peaks at 1.0x its start energy under symplectic Euler, Verlet, midpoint and RK4), and the
   report says what contact does limit (the order, where friction acts). Fast particles: the distance
   travelled in one step (current speed plus free fall over the scene's height) is compared with the
   smallest collider feature (sphere radius, box side), a warning about the accuracy of the path the
   impacts are located on (implicit Euler solves contact inside the step, linearised at its start).

4. **Constraints.** The drift feedback of each constraint object makes its violation obey
   ``Cddot = -ks C - kd Cdot`` (exact for an exact solve): that test mode (omega = sqrt(ks), damping kd)
   enters the limit like a spring mode. The constrained motion itself (a pendulum's swing, a rod's
   rotation) is not a linear mode and is not analysed; its rate is estimated as
   ``omega_c = max(sqrt(|a| / L), |v_rel| / L)`` over the rods and wires (applied acceleration ``a``,
   length or radius ``L``) and a step turning it more than :data:`MAX_TURN` radians is reported as too
   long (measured: the double pendulum under RK4 at dt = 0.1 s, 0.31 rad per step, leaves its rods at
   step 67; the built-in scenes turn <= 0.025 rad per step).

``particleviz check SCENE --dt DT --integrator NAME`` prints the same report (:func:`check_main`).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from .forces import DampedSprings
from .integrators import EmbeddedRK, Integrator, make_integrator
from .jacobian import SpringJacobian

#: safety factor between the stability limit and the suggested step
SAFETY = 0.8
#: spectral radius above which a fixed-step one-step map counts as unstable
_RHO_TOL = 1e-12
#: the same for an error-controlled Runge–Kutta substep (slow growth is caught by the error control)
_RK_TOL = 1e-9
#: omega*dt below which a "limit" is reported as 0: the method gains energy at every step, only too slowly
#: to see below it (explicit midpoint gains (omega dt)^4 / 4 per step)
_TINY = 0.05
#: the largest rotation per step (rad) of a constrained motion the advisor accepts (see the module docs)
MAX_TURN = 0.25


@dataclass
class Modes:
    """The scene's fastest mode: omega_max (rad/s), its damping rate c (1/s) and how it was found."""

    omega_max: float
    damping: float
    drag_rate: float
    gershgorin: float
    stiffest_spring: dict | None = None
    iterations: int = 0
    sources: list = field(default_factory=list)


@dataclass
class Advice:
    """The advisor's verdict for one simulation.

    Attributes:
        ok: False when dt exceeds the integrator's stability limit for the scene's fastest mode.
        omega_max: estimated fastest angular frequency in rad/s (0 when nothing oscillates).
        damping: damping rate of that mode in 1/s (spring damping along it plus drag / lightest mass).
        dt: the simulation's step (s). dt_limit: the largest stable step for this integrator (s; inf when
            unconditionally stable, 0 when no step is stable). suggested_dt: a step to use (s).
        integrator: the integrator's name. suggested_integrator: another integrator to consider, or None.
        message: human-readable report (one paragraph). warnings: extra notes (colliders, adaptive cost).
        substeps_per_frame: adaptive integrators: substeps their stability needs per frame (else None).
    """

    ok: bool
    omega_max: float
    damping: float
    dt: float
    dt_limit: float
    suggested_dt: float
    integrator: str
    message: str
    suggested_integrator: str | None = None
    warnings: list = field(default_factory=list)
    substeps_per_frame: float | None = None
    modes: Modes | None = None

    def __str__(self) -> str:
        return self.message


# ---------------------------------------------------------------------- fastest mode
def _other_forces(system):
    """Accumulating forces without spring terms (folded gravity and drag excluded): finite differences."""
    return [f for f in system.plan().accumulating if f.spring_terms() is None]


def _fd_apply(system, forces, u, velocity: bool = False) -> np.ndarray:
    """-(dF/dx) u (or -(dF/dv) u) of ``forces`` by central differences; u is (dim, n)."""
    n, dim = system.n, system.dim
    norm = float(np.sqrt(np.vdot(u, u)))
    if norm == 0.0 or not forces:
        return np.zeros_like(u)
    X0 = system.buffers().y[0]
    scale = float(np.max(np.abs(X0[:, :n]))) if n else 1.0
    eps = 1e-6 * max(scale, 1e-3) / norm
    res = []
    for sign in (1.0, -1.0):
        X = X0.copy()
        V = system.buffers().y[1].copy()
        (V if velocity else X)[:, :n] += sign * eps * u
        F = np.zeros((dim, system.capacity))
        for f in forces:
            f.accumulate(X, V, system.time, F, n, system)
        res.append(F[:, :n])
    return -(res[0] - res[1]) / (2 * eps)


def fastest_mode(system, iterations: int = 120, seed: int = 0) -> Modes:
    """Estimate omega_max and its damping rate for ``system`` at its current state (see module docs)."""
    n, dim = system.n, system.dim
    free = ~system.fixed
    mass = system.masses.copy()
    drag_k = system.plan().drag_k
    m_min = float(mass[free].min()) if np.any(free) else 1.0
    drag_rate = drag_k / m_min
    jac = SpringJacobian().update(system).at(system.buffers().positions)
    ops = len(jac) > 0
    others = _other_forces(system)
    sources = []
    # Gershgorin bound and the stiffest single spring (its own two-body frequency)
    inv_m = np.where(free, 1.0 / mass, 0.0)
    rowsum = np.zeros(n)
    stiffest = None
    if ops:
        si, sj, C, ks = jac.si, jac.sj, jac.C, jac.ks
        ks_eff = ks * np.maximum(1.0, C)
        rowsum += np.bincount(si, ks_eff, minlength=n) + np.bincount(sj, ks_eff, minlength=n)
        w2 = ks * (inv_m[si] + inv_m[sj])
        k = int(np.argmax(w2))
        if stiffest is None or w2[k] > stiffest["omega2"]:
            stiffest = {
                "pair": (int(si[k]), int(sj[k])),
                "ks": float(ks[k]),
                "omega2": float(w2[k]),
                "masses": (float(mass[si[k]]), float(mass[sj[k]])),
            }
    gersh = math.sqrt(float(np.max(2.0 * rowsum * inv_m))) if ops and n else 0.0
    if ops:
        sources.append("springs (exact Jacobian)")
    if others:
        sources.append("finite differences: " + ", ".join(type(f).__name__ for f in others))
    if not ops and not others or not np.any(free):
        return Modes(0.0, drag_rate, drag_rate, gersh, stiffest, 0, sources)
    sqrt_inv_m = np.sqrt(inv_m)

    def S(w):  # M^-1/2 K M^-1/2 w on free particles
        u = w * sqrt_inv_m
        ku = jac.apply(u, jac.ks, np.zeros(len(jac)), n)
        if others:
            ku = ku + _fd_apply(system, others, u)
        return ku * sqrt_inv_m

    if others:  # each iteration costs two force passes of those forces
        iterations = min(iterations, 30)
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(dim, n)) * np.where(free, 1.0, 0.0)
    w *= (-1.0) ** np.arange(n)  # start rich in the high-frequency end
    lam = 0.0
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007
        nrm = np.sqrt(np.vdot(w, w))
        if nrm == 0:
            break
        w /= nrm
        sw = S(w)
        lam_new = float(np.vdot(w, sw))
        w = sw
        if it > 10 and abs(lam_new - lam) <= 1e-7 * abs(lam_new):
            lam = lam_new
            break
        lam = lam_new
    omega = math.sqrt(abs(lam))  # a negative eigenvalue (e.g. tidal gravity) sets a time scale as well
    # damping of that mode: Rayleigh quotient of M^-1/2 D M^-1/2
    nrm = np.sqrt(np.vdot(w, w))
    c_mode = 0.0
    if nrm > 0:
        v = w / nrm
        u = v * sqrt_inv_m
        du = jac.apply(u, np.zeros(len(jac)), jac.kd, n)
        if others:
            du = du + _fd_apply(system, others, u, velocity=True)
        c_mode = max(0.0, float(np.vdot(v, du * sqrt_inv_m)))
    return Modes(omega, c_mode + drag_rate, drag_rate, gersh, stiffest, it, sources)


# ---------------------------------------------------------------------- stability limit of an integrator
def _test_integrator(integrator: Integrator) -> Integrator:
    return integrator.fresh()


def one_step_matrix(integrator: Integrator, omega: float, c: float, h: float) -> np.ndarray:
    """The 2x2 map (x, v) -> (x', v') of one step of ``integrator`` on x'' = -omega^2 x - c x'."""
    from .system import ParticleSystem

    s = ParticleSystem(dim=2, capacity=2)
    s.add_particles([[0.0, 0.0], [1.0, 0.0]], masses=1.0, fixed=[True, False])
    s.add_force(DampedSprings([[0, 1]], stiffness=omega * omega, damping=c, rest_lengths=0.0))
    integ = _test_integrator(integrator)
    cols = []
    for x0, v0 in ((1.0, 0.0), (1.0, 1.0)):
        integ.reset()
        s.positions = [[0.0, 0.0], [x0, 0.0]]
        s.velocities = [[0.0, 0.0], [v0, 0.0]]
        s.time = 0.0
        integ.step(s, h)
        cols.append((s.positions[1, 0], s.velocities[1, 0]))
    a = np.array(cols[0])
    b = np.array(cols[1]) - a
    return np.column_stack([a, b])


def spectral_radius(M: np.ndarray) -> float:
    if not np.all(np.isfinite(M)):
        return math.inf
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def stability_limit(integrator: Integrator, omega: float, c: float = 0.0, hmax_factor: float = 1e3) -> float:
    """Largest h with spectral radius <= 1 for the test mode (omega rad/s, damping c 1/s).

    Measured with the integrator's own step (see :func:`one_step_matrix`): a geometric scan from
    1e-4/scale up to ``hmax_factor``/scale, then bisection. Returns inf when no instability was found in
    the scan (unconditionally stable), 0 when even the smallest step is unstable.
    """
    if isinstance(integrator, EmbeddedRK):
        return rk_stability_limit(integrator.A, integrator.b, omega, c)
    scale = max(omega, c, 1e-300)
    if omega == 0.0 and c == 0.0:
        return math.inf

    def unstable(h):
        return spectral_radius(one_step_matrix(integrator, omega, c, h)) > 1.0 + _RHO_TOL

    lo = _largest_stable_step(unstable, np.geomspace(1e-4 / scale, hmax_factor / scale, 57))
    return 0.0 if lo * scale < _TINY else lo


def _largest_stable_step(unstable, grid: np.ndarray) -> float:
    """Scan the increasing ``grid`` for the first unstable h, then bisect between it and its
    predecessor; inf when the whole grid is stable, 0 when its first point is already unstable."""
    prev = None
    for h in grid:
        if unstable(h):
            if prev is None:
                return 0.0
            lo, hi = prev, h
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
            return lo
        prev = h
    return math.inf


def rk_amplification(A: np.ndarray, b: np.ndarray, z: complex) -> complex:
    """R(z) = 1 + z b^T (I - z A)^-1 1 of an explicit Runge–Kutta tableau."""
    s = len(b)
    return 1.0 + z * (b @ np.linalg.solve(np.eye(s) - z * A, np.ones(s, dtype=complex)))


def rk_stability_limit(A, b, omega: float, c: float = 0.0) -> float:
    """Largest h with |R(lambda h)| <= 1 for both roots lambda of s^2 + c s + omega^2 (explicit RK)."""
    disc = complex(c * c / 4.0 - omega * omega)
    lams = [-c / 2.0 + np.sqrt(disc), -c / 2.0 - np.sqrt(disc)]
    scale = max(abs(lams[0]), abs(lams[1]))
    if scale == 0.0:
        return math.inf

    def unstable(h):
        return any(abs(rk_amplification(A, b, lam * h)) > 1.0 + _RK_TOL for lam in lams if lam != 0)

    return _largest_stable_step(unstable, np.geomspace(1e-4 / scale, 1e3 / scale, 57))


def _nice_floor(x: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above x."""
    if not math.isfinite(x) or x <= 0:
        return x
    k = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10**k <= x * (1 + 1e-12):
            return m * 10**k
    return 10 ** (k - 1) * 5.0


# ---------------------------------------------------------------------- colliders
def _collider_note(system, dt: float) -> str | None:
    if not system.colliders or system.n == 0:
        return None
    free = ~system.fixed
    if not np.any(free):
        return None
    x = system.positions[free]
    v = system.velocities[free]
    speed = float(np.max(np.linalg.norm(v, axis=1)))
    g = system.plan().g
    gn = float(np.linalg.norm(g))
    height = 0.0
    if gn > 0:
        up = -g / gn
        h_parts = x @ up
        floor = h_parts.min()
        for c in system.colliders:
            plane = c.fused_plane()
            if plane is not None:
                floor = min(floor, float(plane[0] @ up))
        height = float(h_parts.max() - floor)
    v_est = speed + math.sqrt(2.0 * gn * max(height, 0.0))
    sizes = [size for size in (c.feature_size() for c in system.colliders) if size is not None]
    travel = v_est * dt
    if not sizes:
        return None
    name, size = min(sizes, key=lambda s: s[1])
    if travel > 0.5 * size:
        return (
            f"fast particles: up to ~{v_est:.3g} m/s (current speed plus free fall) travel "
            f"{travel:.3g} m per step, {travel / size:.1f}x the smallest collider ({name} {size:.3g} m); "
            f"impacts are still located in time on the step's path and add no energy, but that path is "
            f"only third-order accurate over a step long next to a curved surface: "
            f"dt <= {_nice_floor(0.5 * size / v_est):.3g} s keeps travel under half of it"
        )
    return None


def contact_note(system) -> str | None:
    """What contact limits, for a scene with colliders: not stability (impacts are located in time on
    the step's path and never add energy; sustained contact is a constraint force or a projection), but
    the order of accuracy where friction acts or a fused first-order integrator resolves it."""
    if not system.colliders:
        return None
    frictional = [type(c).__name__ for c in system.colliders if getattr(c, "friction", 0.0) > 0.0]
    text = ("contact does not limit the stable step: impacts are located in time on the step's path and "
            "never add energy; sliding on frictionless colliders keeps the integrator's order (a "
            "constraint force), ")
    if frictional:
        text += (f"while friction ({', '.join(sorted(set(frictional)))}) is applied as impulses after the "
                 "step, first order in dt")
    else:
        text += "under every integrator but symplectic and implicit Euler, which resolve it by impulses"
    return text


# ---------------------------------------------------------------------- constraints
def constraint_modes(system) -> tuple[list[tuple[str, float, float]], float, str]:
    """The constraints' feedback test modes ``[(name, omega = sqrt(ks), kd)]`` and the estimated rate
    ``omega_c`` (rad/s) of the constrained motion with a description (see the module docs)."""
    from .constraints import OnCircle, Rods

    modes: list[tuple[str, float, float]] = []
    omega_c, what = 0.0, ""
    if not system.constraints or system.n == 0:
        return modes, omega_c, what
    free = ~system.fixed
    mass = system.masses
    v = system.velocities
    f = np.zeros((system.dim, system.capacity))
    for force in system.plan().accumulating:
        force.accumulate(system.buffers().y[0], system.buffers().y[1], system.time, f, system.n, system)
    acc = system.plan().g[None, :] + np.where(free[:, None], f[:, : system.n].T / mass[:, None], 0.0)
    a_abs = np.linalg.norm(acc, axis=1)
    for k, c in enumerate(system.constraints):
        ks, kd = c.feedback
        name = f"{type(c).__name__} (system.constraints[{k}])"
        if ks > 0 or kd > 0:
            modes.append((name, math.sqrt(ks), kd))
        if isinstance(c, Rods) and c.rows:
            length = c.lengths
            a = np.maximum(a_abs[c.a] * free[c.a], a_abs[c.b] * free[c.b])
            rate = np.maximum(np.sqrt(a / length), np.linalg.norm(v[c.a] - v[c.b], axis=1) / length)
        elif isinstance(c, OnCircle) and c.p.size:
            rate = np.maximum(np.sqrt(a_abs[c.p] / c.radius), np.linalg.norm(v[c.p], axis=1) / c.radius)
        else:
            continue
        j = int(np.argmax(rate))
        if rate[j] > omega_c:
            omega_c, what = float(rate[j]), f"{name} row {j}"
    return modes, omega_c, what


# ---------------------------------------------------------------------- the advice
def advise(simulation, iterations: int = 120) -> Advice:
    """Check ``simulation.dt`` against ``simulation.integrator``'s stability limit for its scene."""
    system, integ, dt = simulation.system, simulation.integrator, float(simulation.dt)
    modes = fastest_mode(system, iterations=iterations)
    omega, c = modes.omega_max, modes.damping
    name = integ.name or type(integ).__name__
    limit = stability_limit(integ, omega, c)
    if modes.drag_rate > 0 and omega > 0:  # a pure drag mode (lightest particle) can be the tighter one
        limit = min(limit, stability_limit(integ, 0.0, modes.drag_rate))
    warnings = []
    feedback, omega_c, turning = constraint_modes(system)
    fb_note = ""
    for fb_name, fb_omega, fb_kd in feedback:
        fb_limit = stability_limit(integ, fb_omega, fb_kd)
        if fb_limit < limit:
            limit = fb_limit
            fb_note = (f"; the tightest limit is {fb_name}'s drift feedback (omega = sqrt(ks) = "
                       f"{fb_omega:.3g} rad/s, kd = {fb_kd:.3g} 1/s)")
    if system.constraints:
        turn = omega_c * dt
        text = (f"constraints: the drift feedback modes are in the limit{fb_note}; the constrained motion "
                f"is not a linear mode and is estimated only: omega_c ~ {omega_c:.3g} rad/s ({turning}), "
                f"{turn:.3g} rad per step")
        if turn > MAX_TURN and not integ.adaptive:
            text += (f", more than {MAX_TURN:g}: the step is too long for the constrained motion "
                     f"(use dt <= {_nice_floor(MAX_TURN / omega_c):.3g} s)")
            limit = min(limit, MAX_TURN / omega_c)
        warnings.append(text)
    note = _collider_note(system, dt)
    contact = contact_note(system)
    if note:
        warnings.append(note)
    if contact:
        warnings.append(contact)
    desc = (
        f"fastest mode omega_max ~ {omega:.4g} rad/s (period {2 * math.pi / omega:.3g} s), damping "
        f"{c:.3g} 1/s"
        if omega > 0
        else f"no oscillating mode (drag rate {c:.3g} 1/s)"
    )
    if modes.stiffest_spring:
        sp = modes.stiffest_spring
        desc += (
            f"; stiffest spring {sp['pair']} ks {sp['ks']:.3g} N/m on masses "
            f"{sp['masses'][0]:.3g}/{sp['masses'][1]:.3g} kg"
        )
    substeps = None
    suggested_integrator = None
    if integ.adaptive:
        ok = True
        suggested = dt
        if math.isfinite(limit) and limit > 0:
            substeps = dt / limit
            msg = (
                f"{name} is error-controlled, so dt = {dt:g} s is a frame interval and is stable; its "
                f"stability allows substeps up to ~{limit:.3g} s: at least {max(substeps, 1):.3g} substeps "
                f"({max(substeps, 1) * (len(integ.c) - 1):.3g} force passes) per frame. {desc}."
            )
            if substeps > 50:
                suggested_integrator = "implicit_euler"
                warnings.append(
                    f"stiff for an explicit method ({substeps:.0f} substeps per frame): "
                    f"consider integrator='implicit_euler' at dt = {dt:g} s"
                )
        else:
            msg = f"{name} is error-controlled; dt = {dt:g} s is a frame interval. {desc}."
        advice = Advice(
            ok, omega, c, dt, limit, suggested, name, msg, suggested_integrator, warnings, substeps, modes
        )
        return _finish(advice)
    ok = dt <= limit
    if ok:
        margin = (
            ("unconditionally stable" if not system.constraints else "no limit found on the analysed modes")
            if math.isinf(limit) else f"limit {limit:.3g} s ({dt / limit:.0%} of it)"
        )
        if math.isinf(limit) and system.colliders and name == "implicit_euler":
            # the oscillator test says nothing about contact: implicit Euler solves it in the step, but
            # linearised at the step's start
            margin += (" on the spring modes; contact is solved inside the step but linearised at its "
                       "start (each collider is its tangent plane for the step), so a step whose travel is "
                       "large next to a collider's radius or features resolves that contact coarsely")
        msg = f"dt = {dt:g} s is stable for {name}: {margin}. {desc}."
        suggested = dt
    elif limit == 0.0:
        alternatives = []
        for alt in ("symplectic_euler", "verlet", "rk4"):
            alim = stability_limit(make_integrator(alt), omega, c)
            alternatives.append((alt, alim))
        best_alt = max(alternatives, key=lambda a: a[1])
        suggested_integrator = best_alt[0] if best_alt[1] >= dt else "implicit_euler"
        suggested = (
            dt if suggested_integrator == "implicit_euler" else min(dt, _nice_floor(SAFETY * best_alt[1]))
        )
        msg = (
            f"{name} is unstable at every dt for this scene "
            f"({'no damping' if c == 0 else 'too little damping'}"
            f" of the fastest mode: energy grows every step). {desc}. Use "
            + ", ".join(f"{a} (dt < {lim:.3g} s)" for a, lim in alternatives)
            + f" or implicit_euler (any dt); suggested: {suggested_integrator} at dt = {suggested:.3g} s."
        )
    else:
        suggested = _nice_floor(SAFETY * limit)
        ratio = dt / limit
        if ratio > 4:
            suggested_integrator = "implicit_euler"
        msg = (
            f"dt = {dt:g} s exceeds {name}'s stability limit {limit:.3g} s ({ratio:.2g}x) for this scene: "
            f"it will blow up. {desc}. Use dt <= {suggested:.3g} s"
            + (
                ", or integrator='implicit_euler' (stable at any dt, damps the fast modes)"
                if suggested_integrator
                else ""
            )
            + "."
        )
    return _finish(
        Advice(ok, omega, c, dt, limit, suggested, name, msg, suggested_integrator, warnings, substeps, modes)
    )


def _finish(advice: Advice) -> Advice:
    if advice.warnings:
        advice.message = advice.message + " " + " ".join(f"Note: {w}." for w in advice.warnings)
    return advice


# ---------------------------------------------------------------------- command line
def check_main(argv: list[str] | None = None) -> int:
    """``particleviz check SCENE [--dt DT] [--integrator NAME] [--seed S]``: print the advice.

    Exit status 0 when dt is within the stability limit, 1 when it is not, 2 on a usage error.
    """
    from . import scenes

    p = argparse.ArgumentParser(
        prog="particleviz check",
        description="Check a scene's step size against the integrator's stability limit.",
    )
    p.add_argument("scene", help="a built-in scene name or a .py scene file")
    p.add_argument("--dt", type=float, default=None, help="step in seconds (default: the scene's)")
    p.add_argument("--integrator", default=None, help="integrator name (default: the scene's)")
    p.add_argument("--seed", type=int, default=0)
    try:
        a = p.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if isinstance(exc.code, int) else 2
    try:
        module = scenes.load_scene(a.scene)
        if a.dt is not None and not (a.dt > 0 and math.isfinite(a.dt)):
            raise ValueError(f"--dt must be a positive number, got {a.dt}")
        sim = module.build(seed=a.seed, dt=a.dt, integrator=a.integrator)
    except (ValueError, TypeError) as exc:
        print(f"particleviz check: error: {exc}", file=sys.stderr)
        return 2
    advice = advise(sim)
    status = "OK" if advice.ok else "WARNING"
    print(f"{scenes.scene_name(a.scene)}: {sim.system.n} particles, {advice.integrator}, dt {advice.dt:g} s")
    print(f"{status}: {advice.message}")
    if not advice.ok:
        print(
            f"suggested dt: {advice.suggested_dt:.3g} s"
            + (f"; or integrator {advice.suggested_integrator}" if advice.suggested_integrator else "")
        )
    return 0 if advice.ok else 1


if __name__ == "__main__":
    raise SystemExit(check_main())

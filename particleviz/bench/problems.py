"""Benchmark problems with independent truth, built from particleviz's own forces.

Every problem is a :class:`Problem`: ``build(seed)`` returns a fresh :class:`~particleviz.ParticleSystem`
at t = 0 (the seed varies initial conditions), ``truth(seed)`` the true end state (analytic where one
exists, otherwise a reference solution, stated in ``reference``), and ``numpy_rhs(system)`` an
equivalent vectorised numpy right-hand side for scipy (the runner times it against the one built from
``system.eval_derivative`` and gives scipy the faster).

Problems:

- ``projectile``: 16 particles under gravity and linear drag (analytic).
- ``oscillator``: 8 particles on zero-rest-length springs to pinned anchors, undamped (analytic).
- ``damped_oscillator``: the same with spring damping, motion along one line (analytic, underdamped).
- ``kepler``: a planet (e = 0.5) around a pinned sun under :class:`~particleviz.NBodyGravity` without
  softening; the truth after one period is the start (analytic period), with energy and angular momentum.
- ``chain``: 300 particles hanging from a pinned end on damped springs, pushed sideways (reference:
  scipy DOP853, rtol = atol = 1e-12).
- ``cloth``: a cloth pinned at two corners falling onto a sphere and the ground (reference: RK4 at a
  step 8x smaller than the smallest benchmarked one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

import particleviz as pv

G = 9.81


@dataclass
class Truth:
    """The true end state: positions ``(N, dim)`` (m), total energy (J), optional angular momentum."""

    positions: np.ndarray
    energy: float
    angular_momentum: np.ndarray | None = None
    source: str = "analytic"


@dataclass
class Problem:
    """A benchmark problem. ``steps``: fixed-step sweep (number of steps over ``T``); ``rtols``: adaptive."""

    name: str
    T: float
    build: Callable[[int], pv.ParticleSystem]
    truth: Callable[[int], Truth] | None
    steps: list[int]
    rtols: list[float]
    reference: str = "analytic"
    scipy: bool = True
    colliders: bool = False
    frame_dt: float | None = None  # problems with colliders step frames of this size (adaptive too)
    numpy_rhs: Callable | None = None
    description: str = ""
    notes: dict = field(default_factory=dict)


# ---------------------------------------------------------------------- projectile with drag
def _projectile_init(seed: int):
    rng = np.random.default_rng(1000 + seed)
    n = 16
    x0 = rng.uniform(-1, 1, (n, 3))
    v0 = rng.uniform(-20, 20, (n, 3))
    m = rng.uniform(0.5, 2.0, n)
    return x0, v0, m, 0.5


def build_projectile(seed: int = 0) -> pv.ParticleSystem:
    x0, v0, m, k = _projectile_init(seed)
    s = pv.ParticleSystem(dim=3, capacity=len(m))
    s.add_particles(x0, v0, masses=m)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_force(pv.ViscousDrag(k))
    return s


def projectile_exact(t: float, x0, v0, m, k):
    """v = v_inf + (v0 - v_inf) e^{-kt/m}; x = x0 + v_inf t + (v0 - v_inf)(m/k)(1 - e^{-kt/m})."""
    g = np.array([0.0, 0.0, -G])
    m = np.asarray(m)[:, None]
    v_inf = m * g / k
    e = np.exp(-k * t / m)
    x = x0 + v_inf * t + (v0 - v_inf) * (m / k) * (1 - e)
    v = v_inf + (v0 - v_inf) * e
    return x, v


def projectile_truth(seed: int, T: float = 2.0) -> Truth:
    x0, v0, m, k = _projectile_init(seed)
    x, v = projectile_exact(T, x0, v0, m, k)
    energy = float(0.5 * np.sum(m * np.sum(v * v, axis=1)) + np.sum(m * G * x[:, 2]))
    return Truth(x, energy)


def projectile_rhs(system: pv.ParticleSystem):
    n = system.n
    inv_m = 1.0 / system.masses.copy()
    k = 0.5
    g = np.zeros((3, 1))
    g[2] = -G

    def fun(t, y):
        Y = y.reshape(2, 3, n)
        out = np.empty_like(Y)
        out[0] = Y[1]
        out[1] = g - k * inv_m * Y[1]
        return out.reshape(-1)

    return fun


# ---------------------------------------------------------------------- spring oscillators
def _osc_init(seed: int, damped: bool):
    rng = np.random.default_rng(2000 + seed)
    n = 8
    omega = rng.uniform(3.0, 8.0, n)
    m = rng.uniform(0.5, 2.0, n)
    ks = m * omega**2
    zeta = 0.1 if damped else 0.0
    kd = 2.0 * zeta * m * omega
    if damped:  # 1-D motion along a random line per particle: spring damping acts along the spring
        u = rng.normal(size=(n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        x0 = u * rng.uniform(0.3, 1.0, (n, 1))
        v0 = u * rng.uniform(-2.0, 2.0, (n, 1))
    else:
        x0 = rng.uniform(-1, 1, (n, 3))
        v0 = rng.uniform(-2, 2, (n, 3))
    return x0, v0, m, ks, kd


def build_oscillator(seed: int = 0, damped: bool = False) -> pv.ParticleSystem:
    x0, v0, m, ks, kd = _osc_init(seed, damped)
    n = len(m)
    s = pv.ParticleSystem(dim=3, capacity=2 * n)
    s.add_particles(x0, v0, masses=m)
    anchors = s.add_particles(np.zeros((n, 3)), fixed=True)
    pairs = np.stack([np.arange(n), anchors], axis=1)
    s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd, rest_lengths=0.0))
    return s


def oscillator_exact(t: float, x0, v0, m, ks, kd):
    """Underdamped m x'' + kd x' + ks x = 0 per particle (x0, v0 (n, 3))."""
    m, ks, kd = (np.asarray(a)[:, None] for a in (m, ks, kd))
    gamma = kd / (2 * m)
    wd = np.sqrt(ks / m - gamma**2)
    a, b = x0, (v0 + gamma * x0) / wd
    e = np.exp(-gamma * t)
    x = e * (a * np.cos(wd * t) + b * np.sin(wd * t))
    v = -gamma * x + e * wd * (-a * np.sin(wd * t) + b * np.cos(wd * t))
    return x, v


def oscillator_truth(seed: int, damped: bool = False, T: float = 2.0) -> Truth:
    x0, v0, m, ks, kd = _osc_init(seed, damped)
    x, v = oscillator_exact(T, x0, v0, m, ks, kd)
    energy = float(0.5 * np.sum(m * np.sum(v * v, axis=1)) + 0.5 * np.sum(ks * np.sum(x * x, axis=1)))
    pos = np.concatenate([x, np.zeros_like(x)])
    return Truth(pos, energy)


def oscillator_rhs_factory(damped: bool):
    def make(system: pv.ParticleSystem):
        n = system.n // 2
        spring = system.forces[0]
        w2 = (spring.ks / system.masses[:n])[None, :]
        c = (spring.kd / system.masses[:n])[None, :]

        def fun(t, y):
            Y = y.reshape(2, 3, 2 * n)
            out = np.zeros_like(Y)
            out[0, :, :n] = Y[1, :, :n]
            out[1, :, :n] = -w2 * Y[0, :, :n] - c * Y[1, :, :n]
            return out.reshape(-1)

        return fun

    return make


# ---------------------------------------------------------------------- Kepler orbit
KEPLER_E = 0.5


def kepler_state(e: float = KEPLER_E):
    """Aphelion of an orbit with a = 1 about a unit mass (G = 1): position, velocity, period, E, L."""
    a, gm = 1.0, 1.0
    r = a * (1 + e)
    v = np.sqrt(gm * (1 - e) / (a * (1 + e)))
    period = 2 * np.pi * np.sqrt(a**3 / gm)
    return (
        np.array([r, 0.0, 0.0]),
        np.array([0.0, v, 0.0]),
        period,
        -gm / (2 * a),
        np.sqrt(gm * a * (1 - e * e)),
    )


def build_kepler(seed: int = 0) -> pv.ParticleSystem:
    x, v, *_ = kepler_state()
    rot = _rotation(seed)
    s = pv.ParticleSystem(dim=3, capacity=2)
    s.add_particles(
        [[0.0, 0.0, 0.0], rot @ x], [[0.0, 0.0, 0.0], rot @ v], masses=[1.0, 1e-3], fixed=[True, False]
    )
    s.add_force(pv.NBodyGravity(G=1.0, softening=0.0))
    return s


def _rotation(seed: int) -> np.ndarray:
    if seed == 0:
        return np.eye(3)
    q, _ = np.linalg.qr(np.random.default_rng(3000 + seed).normal(size=(3, 3)))
    return q


def kepler_truth(seed: int) -> Truth:
    x, v, period, e_spec, l_spec = kepler_state()
    rot = _rotation(seed)
    m = 1e-3
    L = rot @ np.array([0.0, 0.0, m * l_spec])
    return Truth(np.array([[0.0, 0.0, 0.0], rot @ x]), m * e_spec, L)


def kepler_rhs(system: pv.ParticleSystem):
    def fun(t, y):
        Y = y.reshape(2, 3, 2)
        out = np.zeros_like(Y)
        out[0, :, 1] = Y[1, :, 1]
        r = Y[0, :, 1] - Y[0, :, 0]
        out[1, :, 1] = -r / np.dot(r, r) ** 1.5
        return out.reshape(-1)

    return fun


def angular_momentum(system: pv.ParticleSystem) -> np.ndarray:
    """Total angular momentum about the origin, sum m x cross v (kg m^2/s)."""
    return np.sum(system.masses[:, None] * np.cross(system.positions, system.velocities), axis=0)


# ---------------------------------------------------------------------- hanging chain
CHAIN = dict(n=300, link=0.01, mass=0.01, ks=2.0e4, kd=0.1, drag=1e-3, T=0.5)


def build_chain(seed: int = 0, n: int | None = None, **params) -> pv.ParticleSystem:
    """``n`` particles hanging straight down from a pinned top at rest length, pushed sideways.

    ``params`` override the entries of :data:`CHAIN` (``link`` m, ``mass`` kg, ``ks`` N/m, ``kd`` kg/s,
    ``drag`` kg/s)."""
    unknown = set(params) - set(CHAIN)
    if unknown:
        raise ValueError(f"build_chain: unknown parameter(s) {sorted(unknown)}; choose from {sorted(CHAIN)}")
    p = {**CHAIN, **params}
    n = int(n or p["n"])
    s = pv.ParticleSystem(dim=3, capacity=n)
    z = -p["link"] * np.arange(n)
    pos = np.stack([np.zeros(n), np.zeros(n), z], axis=1)
    frac = np.arange(n) / (n - 1)
    rng = np.random.default_rng(4000 + seed)
    amp = 0.5 * (1 + 0.2 * rng.uniform(-1, 1))
    vel = np.stack([amp * frac, 0.3 * amp * np.sin(np.pi * frac), np.zeros(n)], axis=1)
    idx = s.add_particles(pos, vel, masses=p["mass"])
    s.set_fixed([idx[0]])
    s.add_force(pv.DampedSprings(np.stack([idx[:-1], idx[1:]], axis=1), stiffness=p["ks"], damping=p["kd"]))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_force(pv.ViscousDrag(p["drag"]))
    return s


def spring_rhs(system: pv.ParticleSystem):
    """A vectorised numpy right-hand side for any system of gravity, drag and damped springs."""
    from particleviz.forces import DampedSprings, Gravity, ViscousDrag

    n, dim = system.n, system.dim
    inv_m = (1.0 / system.masses) * (~system.fixed)
    free = (~system.fixed).astype(float)
    g = np.zeros((dim, 1))
    k = 0.0
    springs = []
    for f in system.forces:
        if isinstance(f, Gravity):
            g[:, 0] += f.g
        elif isinstance(f, ViscousDrag):
            k += f.k
        elif isinstance(f, DampedSprings):
            springs.append((f.si, f.sj, f.ks, f.kd, f.rest))
        else:
            raise TypeError(f"spring_rhs cannot express {type(f).__name__}")

    def fun(t, y):
        Y = y.reshape(2, dim, n)
        F = -k * Y[1]
        for si, sj, ks, kd, rest in springs:
            dx = Y[0][:, si] - Y[0][:, sj]
            dv = Y[1][:, si] - Y[1][:, sj]
            length = np.sqrt(np.einsum("dm,dm->m", dx, dx))
            c = -(ks * (length - rest) + kd * np.einsum("dm,dm->m", dv, dx) / length) / length
            fs = c * dx
            for d in range(dim):
                F[d] += np.bincount(si, fs[d], minlength=n) - np.bincount(sj, fs[d], minlength=n)
        out = np.empty_like(Y)
        out[0] = Y[1] * free
        out[1] = (g + F * inv_m) * free
        return out.reshape(-1)

    return fun


def jac_sparsity(system: pv.ParticleSystem):
    """Sparsity pattern of d(derivative)/d(state) for a spring system (for Radau/BDF's finite differences)."""
    from scipy.sparse import coo_matrix

    from particleviz.forces import DampedSprings

    n, dim = system.n, system.dim

    def col(s, d, i):
        return (s * dim + d) * n + i

    rows, cols = [], []
    idx = np.arange(n)
    for d in range(dim):  # dx/dt = v
        rows.append(col(0, d, idx))
        cols.append(col(1, d, idx))
    pairs = np.concatenate(
        [np.stack([idx, idx], 1)]
        + [np.stack([f.si, f.sj], 1) for f in system.forces if isinstance(f, DampedSprings)]
        + [np.stack([f.sj, f.si], 1) for f in system.forces if isinstance(f, DampedSprings)]
    )
    for d in range(dim):
        for e in range(dim):
            for s in range(2):
                rows.append(col(1, d, pairs[:, 0]))
                cols.append(col(s, e, pairs[:, 1]))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    size = 2 * dim * n
    return coo_matrix((np.ones(r.size), (r, c)), shape=(size, size)).tocsr()


# ---------------------------------------------------------------------- cloth on a sphere
CLOTH = dict(n=10, T=0.35, ks=800.0, kd=0.8)


def build_cloth(
    seed: int = 0,
    n: int | None = None,
    ks: float | None = None,
    kd: float | None = None,
    colliders: bool = True,
    pins: bool = True,
) -> pv.ParticleSystem:
    from particleviz.scenes.cloth import make_cloth

    n = int(n or CLOTH["n"])
    s = pv.ParticleSystem(dim=3, capacity=n * n)
    idx = make_cloth(
        s,
        n,
        size=1.6,
        height=1.2,
        stiffness=CLOTH["ks"] if ks is None else ks,
        damping=CLOTH["kd"] if kd is None else kd,
        mass=0.5,
    )
    if seed:
        rng = np.random.default_rng(5000 + seed)
        s.positions = s.positions + rng.normal(scale=1e-3, size=s.positions.shape)
    if pins:
        s.set_fixed([idx[0], idx[n - 1]])
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_force(pv.ViscousDrag(k=0.002))
    if colliders:
        s.add_collider(pv.Sphere(center=(0.0, 0.25, 0.55), radius=0.35, restitution=0.0, friction=0.4))
        s.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.0, friction=0.5))
    return s


# ---------------------------------------------------------------------- registry
def _steps(lo: int, hi: int) -> list[int]:
    out = []
    k = lo
    while k <= hi:
        out.append(k)
        k *= 2
    return out


def problems(full: bool = False) -> dict[str, Problem]:
    """The benchmark problems, with the quick (default) or full sweep ranges."""
    q = not full
    rt = [10.0**-k for k in (range(3, 12) if q else range(3, 14))]
    probs = [
        Problem(
            "projectile",
            2.0,
            build_projectile,
            lambda s: projectile_truth(s, 2.0),
            _steps(8, 4096 if q else 65536),
            rt,
            numpy_rhs=projectile_rhs,
            description="16 particles, gravity + linear drag (analytic)",
        ),
        Problem(
            "oscillator",
            2.0,
            build_oscillator,
            lambda s: oscillator_truth(s, False, 2.0),
            _steps(16, 8192 if q else 131072),
            rt,
            numpy_rhs=oscillator_rhs_factory(False),
            description="8 undamped zero-rest-length springs to pinned anchors, omega 3..8 rad/s (analytic)",
        ),
        Problem(
            "damped_oscillator",
            2.0,
            lambda s: build_oscillator(s, True),
            lambda s: oscillator_truth(s, True, 2.0),
            _steps(16, 8192 if q else 131072),
            rt,
            numpy_rhs=oscillator_rhs_factory(True),
            description="8 spring-damped oscillators, zeta = 0.1, 1-D motion (analytic)",
        ),
        Problem(
            "kepler",
            kepler_state()[2],
            build_kepler,
            kepler_truth,
            _steps(64, 32768 if q else 524288),
            rt,
            numpy_rhs=kepler_rhs,
            description="one period of an e = 0.5 orbit about a pinned sun, NBodyGravity without softening "
            "(analytic period; energy and angular momentum)",
        ),
        Problem(
            "chain",
            CHAIN["T"],
            build_chain,
            None,
            _steps(512, 8192 if q else 131072),
            [10.0**-k for k in (range(3, 11) if q else range(3, 12))],
            reference="scipy DOP853, rtol = atol = 1e-12, on the particleviz right-hand side",
            numpy_rhs=spring_rhs,
            description=f"{CHAIN['n']} particles hanging on damped springs (ks {CHAIN['ks']:g} N/m, "
            f"m {CHAIN['mass']:g} kg, kd {CHAIN['kd']:g}), top pinned, pushed sideways, "
            f"T = {CHAIN['T']:g} s",
        ),
        Problem(
            "cloth",
            CLOTH["T"],
            build_cloth,
            None,
            _steps(500, 4000 if q else 16000),
            [1e-4, 1e-6, 1e-8],
            scipy=False,
            colliders=True,
            frame_dt=1.0 / 2000,
            reference="rk4 at dt = (smallest benchmarked dt) / 8",
            description=f"{CLOTH['n']}x{CLOTH['n']} cloth (ks {CLOTH['ks']:g}), two corners pinned, falling "
            f"onto a sphere and the ground for {CLOTH['T']:g} s; no scipy peer (colliders act "
            "between steps, which solve_ivp cannot express)",
        ),
    ]
    return {p.name: p for p in probs}


def system_energy(system: pv.ParticleSystem) -> float:
    return system.kinetic_energy() + system.potential_energy()

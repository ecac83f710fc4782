"""Property-based tests (hypothesis) of invariants on random particle systems.

- internal forces only: total momentum is conserved and the centre of mass moves uniformly, to round-off,
  for every integrator (implicit Euler to its CG tolerance);
- implicit Euler never increases the energy of a damped linear system, at any step size;
- ``set_state(get_state())`` is a no-op, also for what integrators cache between steps;
- determinism: the same inputs give bit-identical trajectories.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import particleviz as pv
from particleviz.integrators import DOP853

EXPLICIT = ["euler", "symplectic_euler", "midpoint", "verlet", "rk4", "rk23", "rk45", "dop853"]
ALL = EXPLICIT + ["implicit_euler"]
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def integrator(name: str):
    if name == "dop853":
        return DOP853(rtol=1e-7, atol=1e-9)
    if name == "implicit_euler":
        return pv.ImplicitEuler(tol=1e-13, max_iter=2000)
    return pv.make_integrator(name)


def random_system(
    seed: int,
    n: int,
    dim: int,
    *,
    rest_zero: bool = False,
    drag: float = 0.0,
    gravity: bool = False,
    pinned: int = 0,
    plane: bool = False,
):
    """n particles with random springs (a spanning chain plus random extra pairs); returns (system, dt)."""
    rng = np.random.default_rng(seed)
    s = pv.ParticleSystem(dim=dim)
    x = rng.uniform(-1.0, 1.0, (n, dim))
    if plane:
        x[:, -1] = np.abs(x[:, -1]) + 0.05
    masses = rng.uniform(0.1, 2.0, n)
    fixed = np.zeros(n, dtype=bool)
    fixed[:pinned] = True
    s.add_particles(x, rng.normal(scale=0.5, size=(n, dim)), masses=masses, fixed=fixed)
    order = rng.permutation(n)
    pairs = [(int(order[i]), int(order[i + 1])) for i in range(n - 1)]
    for _ in range(rng.integers(0, 2 * n)):
        a, b = rng.choice(n, 2, replace=False)
        pairs.append((int(a), int(b)))
    pairs = np.array(pairs, dtype=np.int64)
    ks = rng.uniform(1.0, 100.0, len(pairs))
    kd = rng.uniform(0.0, 1.0, len(pairs))
    s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd, rest_lengths=0.0 if rest_zero else None))
    if drag:
        s.add_force(pv.ViscousDrag(drag))
    if gravity:
        s.add_force(pv.Gravity(np.r_[np.zeros(dim - 1), -9.81]))
    if plane:
        s.add_collider(pv.Plane(point=np.zeros(dim), normal=np.r_[np.zeros(dim - 1), 1.0], restitution=0.3))
    # a step well inside every explicit method's limit: omega_max^2 <= 2 max_i sum ks / m_i
    rows = np.bincount(pairs[:, 0], ks, minlength=n) + np.bincount(pairs[:, 1], ks, minlength=n)
    omega = np.sqrt(2 * np.max(rows / masses))
    return s, 0.1 / omega


systems = st.fixed_dictionaries(
    {"seed": st.integers(0, 2**31 - 1), "n": st.integers(2, 12), "dim": st.sampled_from([2, 3])}
)


@SETTINGS
@given(params=systems, name=st.sampled_from(ALL), steps=st.integers(1, 25))
def test_internal_forces_conserve_momentum_and_com_motion(params, name, steps):
    s, dt = random_system(**params)
    integ = integrator(name)
    p0 = s.momentum()
    c0 = s.center_of_mass()
    M = float(s.masses.sum())
    tol = 1e-9 if name == "implicit_euler" else 1e-12
    for k in range(1, steps + 1):
        integ.step(s, dt)
        scale = float(np.sum(s.masses * np.linalg.norm(s.velocities, axis=1))) + float(
            np.sum(s.masses * np.linalg.norm(np.asarray(p0)[None, :], axis=1))
        )
        assert np.linalg.norm(s.momentum() - p0) <= tol * scale
        drift = s.center_of_mass() - (c0 + p0 / M * (k * dt))
        assert np.linalg.norm(drift) <= tol * (scale / M * k * dt + np.abs(c0).max() + 1.0)


@SETTINGS
@given(
    params=systems,
    steps=st.integers(1, 10),
    log_dt=st.floats(-3.0, 0.5),
    drag=st.sampled_from([0.0, 0.05, 1.0]),
    gravity=st.booleans(),
    pinned=st.integers(0, 2),
)
def test_implicit_euler_never_increases_energy_under_damping(params, steps, log_dt, drag, gravity, pinned):
    """Linear springs (rest length 0), spring damping and drag: backward Euler is dissipative at any dt.

    (With nonzero rest lengths the single linearised step is not: measured rises of ~1% of E0 at dt = 0.1 s
    and more at 1 s on random systems, so the invariant is stated for the linear case only.)
    """
    pinned = min(pinned, params["n"] - 1)
    s, _ = random_system(**params, rest_zero=True, drag=drag, gravity=gravity, pinned=pinned)
    integ = integrator("implicit_euler")
    dt = 10.0**log_dt
    e = s.total_energy()
    for _ in range(steps):
        integ.step(s, dt)
        e_new = s.total_energy()
        scale = abs(e) + s.kinetic_energy() + 1.0
        assert e_new <= e + 1e-9 * scale, (e, e_new)
        e = e_new


@SETTINGS
@given(
    params=systems,
    name=st.sampled_from(ALL),
    before=st.integers(0, 5),
    after=st.integers(1, 5),
    plane=st.booleans(),
)
def test_set_state_of_get_state_is_a_no_op(params, name, before, after, plane):
    a, dt = random_system(**params, gravity=plane, plane=plane)
    b, _ = random_system(**params, gravity=plane, plane=plane)
    sa = pv.Simulation(a, integrator(name), dt=dt)
    sb = pv.Simulation(b, integrator(name), dt=dt)
    for sim in (sa, sb):
        for _ in range(before):
            sim.step()
    y = b.get_state()
    b.set_state(b.get_state())
    assert np.array_equal(b.get_state(), y)
    assert np.array_equal(a.get_state(), b.get_state())
    for _ in range(after):
        sa.step()
        sb.step()
    assert np.array_equal(a.get_state(), b.get_state())
    assert a.time == b.time


@SETTINGS
@given(params=systems, name=st.sampled_from(ALL), steps=st.integers(1, 20), plane=st.booleans())
def test_determinism_bit_identical_trajectories(params, name, steps, plane):
    runs = []
    for _ in range(2):
        s, dt = random_system(**params, drag=0.1, gravity=True, plane=plane)
        sim = pv.Simulation(s, integrator(name), dt=dt)
        traj = []
        for _ in range(steps):
            sim.step()
            traj.append(s.get_state())
        runs.append(np.array(traj))
    assert runs[0].tobytes() == runs[1].tobytes()

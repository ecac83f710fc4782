"""The direct constraint solve (particleviz.constraint_factor): J W J^T factored as L D L^T, checked
against numpy's dense solve of the same matrix built independently from the rows, for fill on acyclic
structures, and for singular systems."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz import constraint_factor
from particleviz.bench import constraints as bench
from particleviz.constraint_factor import RowFactor, Singular

G = 9.81


def _dense(J: np.ndarray, idx: np.ndarray, w: np.ndarray, m: int) -> np.ndarray:
    """J W J^T as a dense matrix, from the rows' Jacobian blocks (numpy, no shared code)."""
    n, dim = w.shape[0], J.shape[2]
    B = np.zeros((m, n * dim))
    for r in range(m):
        for k in range(2):
            p = idx[r, k]
            if p >= 0:
                B[r, p * dim:(p + 1) * dim] += J[r, k]
    Wd = np.repeat(w, dim)
    return (B * Wd) @ B.T


def _rows(system: pv.ParticleSystem):
    solver = system.constraint_solver
    m = solver._layout(system)
    b = system.buffers()
    solver._fill(system, b.y[0], b.y[1], solver._idx, solver._J, solver._C, solver._rhs)
    return solver._J, solver._idx, solver._weights(system).copy(), m


def _mixed_scene(size: int = 7) -> pv.ParticleSystem:
    """A wavy ``size`` x ``size`` cloth of rods with unequal masses, two fixed corners and a fixed inner
    particle, a pin, a bead on a wire (two rows on one particle) and a rod between two fixed particles."""
    problem = bench.cloth(size, spacing=0.2, wave=0.15)
    s = pv.ParticleSystem(dim=3)
    masses = 0.05 + 0.1 * np.random.default_rng(3).random(len(problem.x))
    fixed = problem.fixed.copy()
    inner, pin, bead = 2 * size + 2, 3 * size + 3, 5 * size + 5  # (2, 2), (3, 3), (5, 5) of the grid
    fixed[inner] = True  # an inner particle: the added rod 0-inner is on fixed particles only (a dead row)
    s.add_particles(problem.x, masses=masses, fixed=fixed)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_constraint(pv.Rods(np.concatenate([problem.pairs, [[0, inner]]])))
    s.add_constraint(pv.Pins([pin]))
    s.add_constraint(pv.OnCircle([bead], center=s.positions[bead] + [0.0, 0.0, 0.3], radius=0.3,
                                 normal=(1.0, 0.0, 0.0)))
    return s


@pytest.fixture(params=["supernodal", "columns"])
def form(request, monkeypatch) -> str:
    """Both storage forms of L, whatever the switch would pick for the scene."""
    switch = 0.0 if request.param == "supernodal" else np.inf
    monkeypatch.setattr(constraint_factor, "SUPERNODAL_SWITCH", switch)
    return request.param


@pytest.mark.parametrize("size", [7, 16])
def test_the_factored_solve_matches_a_dense_solve_of_the_same_matrix(form, size):
    """7 x 7 and 16 x 16 cloths (the larger one's separators are relaxed supernodes many columns wide,
    each updated by several below it)."""
    s = _mixed_scene(size)
    J, idx, w, m = _rows(s)
    A = _dense(J, idx, w, m)
    dead = np.diag(A) == 0.0
    assert dead.sum() == 1  # the rod between the two fixed particles
    factor = RowFactor().matrix(J, idx, w, m, (s.version, s.n))
    assert factor.supernodal == (form == "supernodal")
    if factor.supernodal and size == 16:
        assert np.diff(factor.first).max() >= 8
    rng = np.random.default_rng(0)
    for _ in range(3):
        b = rng.standard_normal(m)
        x = np.zeros(m)
        res, nb = factor.solve(b, x, 1e-14)
        live = ~dead
        expected = np.linalg.solve(A[np.ix_(live, live)], b[live])
        np.testing.assert_allclose(x[live], expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())
        assert np.all(x[dead] == 0.0)
        assert res <= 1e-12 * nb and nb == pytest.approx(np.linalg.norm(b[live]))


def test_a_new_state_refactors_and_the_same_state_does_not(form):
    s = _mixed_scene()
    J, idx, w, m = _rows(s)
    factor = RowFactor()
    factor.matrix(J, idx, w, m, (s.version, s.n))
    factor.matrix(J, idx, w, m, (s.version, s.n))
    assert (factor.factorisations, factor.analyses) == (1, 1)
    pv.Simulation(s, "symplectic_euler", 1e-3).run(steps=1)
    J, idx, w, m = _rows(s)
    factor.matrix(J, idx, w, m, (s.version, s.n))
    assert (factor.factorisations, factor.analyses) == (2, 1)  # same topology: only the numbers
    b = np.ones(m)
    x = np.zeros(m)
    factor.solve(b, x, 1e-14)
    A = _dense(J, idx, w, m)
    live = np.diag(A) > 0.0
    np.testing.assert_allclose(A[np.ix_(live, live)] @ x[live], b[live], rtol=0, atol=1e-10)


@pytest.mark.parametrize(("problem", "fill"),
                         [(bench.hanging_chain(500), 1.0), (bench.hanging_tree(7), 1.1),
                          (bench.hanging_tree(11), 1.1)], ids=["chain", "tree-254", "tree-4094"])
def test_acyclic_structures_factor_in_linear_time(problem, fill):
    """A chain's J W J^T is tridiagonal: L has exactly its lower triangle's nonzeros. A tree's is a
    chordal graph of cliques (the rods sharing a particle): the approximate-minimum-degree order leaves
    L within 10 % of the lower triangle at 254 and at 4,094 rods (measured 1.074 and 1.083), so the
    factorisation stays linear in the rods."""
    sim = bench._system_of(problem, "direct")
    J, idx, w, m = _rows(sim.system)
    factor = RowFactor().matrix(J, idx, w, m, (sim.system.version, sim.system.n))
    lower = int(factor.Ai.shape[0]) - m  # the stored upper triangle's off-diagonal entries
    assert lower <= factor.nnz_L <= fill * lower
    sim.run(steps=3)  # and it holds the structure: rods to 1e-12 of their length
    assert np.abs(sim.system.constraints[0].stretch(sim.system.positions)).max() < 1e-12


def test_a_moving_cloth_gives_the_same_motion_direct_and_with_cg():
    """A wavy cloth (every pair of rods at a particle coupled) under symplectic Euler: the direct solve and
    CG (tolerance 1e-12) end within 1e-9 m of each other after 100 steps."""
    ends = {}
    for method in ("direct", "cg"):
        sim = bench._system_of(bench.cloth(9, spacing=0.1, wave=0.1), method)
        sim.system.constraint_solver.tolerance = 1e-12
        sim.run(steps=100)
        ends[method] = sim.system.positions.copy()
    assert np.abs(ends["direct"] - ends["cg"]).max() < 1e-9


def test_collinear_rods_between_fixed_ends_are_singular(form):
    """Two rods in a straight line between two fixed particles: the middle particle's row space is one
    direction for two rows, J W J^T is singular; the direct solve stops the run naming it."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), fixed=np.array([True, False, True]))
    s.add_force(pv.Gravity((0.0, -G)))
    s.add_constraint(pv.Rods([[0, 1], [1, 2]]))
    J, idx, w, m = _rows(s)
    with pytest.raises(Singular):
        RowFactor().matrix(J, idx, w, m, (s.version, s.n))
    s.constraint_solver.method = "direct"
    with pytest.raises(pv.StabilityError, match="singular") as info:
        pv.Simulation(s, "symplectic_euler", 1e-3).run(steps=1)
    assert info.value.kind == "singular"


def test_fixing_particles_mid_run_analyses_the_new_topology(form):
    """Two particles of a moving cloth fixed after 5 steps: the factorisation analyses the new topology
    (their rows' terms drop out) and the next 5 steps match a fresh simulation started from that state
    with them fixed (to round-off: 1e-12 m)."""
    problem = bench.cloth(16, spacing=1.0 / 16, wave=0.1)
    a = bench._system_of(problem, "direct")
    a.run(steps=5)
    x, v = a.system.positions.copy(), a.system.velocities.copy()
    a.system.set_fixed([100, 200])
    a.run(steps=5)
    factor = a.system.constraint_solver._factor
    assert factor.analyses == 2 and factor.supernodal == (form == "supernodal")
    s = pv.ParticleSystem(dim=3)
    fixed = problem.fixed.copy()
    fixed[[100, 200]] = True
    s.add_particles(x, v, masses=problem.mass, fixed=fixed)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_constraint(pv.Rods(problem.pairs))
    s.constraint_solver.method = "direct"
    b = pv.Simulation(s, "symplectic_euler", 1e-3)
    b.run(steps=5)
    assert np.abs(a.system.positions - b.system.positions).max() < 1e-12
    assert np.all(a.system.positions[[100, 200]] == x[[100, 200]])

"""The fused step's inline resting path against the event pass it replaces, for each collider that has
one (an axis plane, a solid ball, a solid box as the scene's only collider), and the compiled run's
switch between the two against the per-step path."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz.bench import peer_scenes as sc
from particleviz.integrators import SymplecticEuler
from particleviz.kernels import contact
from particleviz.kernels import step_loops as ms
from particleviz.kernels import symplectic as sym

N = 4000
STEPS = 60


def _rain(surface: str, settled: float):
    """Scene A with ``settled`` of the drops resting or sliding on ``surface``, the rest falling onto it."""
    old = sc.SETTLED
    sc.SETTLED = settled
    try:
        return sc.rain_simulation(sc.rain_state(N, 3, True, surface), surface, True)
    finally:
        sc.SETTLED = old


def _step(sim, steps: int, share: int) -> int:
    """``steps`` per-step calls with the inline path taken when more than 1/share rested (0: never);
    returns how many steps took it."""
    sim.integrator.INLINE_REST = share
    inline = 0
    for _ in range(steps):
        inline += int(sim.integrator._rested[0]) * share > sim.system.n
        sim.step()
    return inline


@pytest.mark.parametrize("surface", ["plane", "sphere", "box"])
def test_inline_rest_gives_the_event_pass_numbers(surface):
    """The same steps with the inline resting path on every step and on none: the same state (== up to
    the sign of a zero), and particles really rested, impacts included (the falling drops)."""
    a, b = _rain(surface, 0.5), _rain(surface, 0.5)
    assert _step(a, STEPS, 0) == 0
    assert _step(b, STEPS, 10**9) >= STEPS - 1
    ya, yb = a.system.buffers().y[:, :, :N], b.system.buffers().y[:, :, :N]
    assert np.array_equal(ya, yb)
    assert int(b.integrator._rested[0]) > N // 4
    # and the physics: sustained contact leaves no drop inside the solid beyond round-off
    x = yb[0]
    if surface == "sphere":
        depth = np.linalg.norm(x - np.array(sc.SPHERE_CENTER)[:, None], axis=0) - sc.SPHERE_RADIUS
    elif surface == "box":
        lo, hi = np.array(sc.BOX_LOWER)[:, None], np.array(sc.BOX_UPPER)[:, None]
        depth = np.maximum(lo - x, x - hi).max(axis=0)
    else:
        depth = x[2]
    assert depth.min() > -1e-12, depth.min()
    code = contact.INLINE_REST_CODES[a.integrator._packed[2][0]]
    assert any(flags[3] == code for flags in sym.symplectic_euler_step._variants)


@pytest.mark.parametrize("surface", ["sphere", "box"])
def test_compiled_run_switches_to_the_inline_path_as_the_step_does(surface):
    """Half the drops resting on a ball or a box: the compiled run's first step has no rested count and
    runs without the inline path, the loop then hands over to the inline variant (SWITCH_STATUS), and
    the run ends on the per-step path's state bit for bit."""
    a, b = _rain(surface, 0.5), _rain(surface, 0.5)
    a.run(steps=STEPS)
    for _ in range(STEPS):
        b.step()
    assert np.array_equal(a.system.buffers().y[:, :, :N], b.system.buffers().y[:, :, :N])
    code = contact.INLINE_REST_CODES[b.integrator._packed[2][0]]
    assert any(flags[3] == code for flags in ms.run_symplectic._variants)
    assert int(a.integrator._rested[0]) * sym.INLINE_REST > N


def test_the_inline_rule_holds_its_choice_while_the_count_wavers():
    """On above 1/16 of the particles resting on an axis plane, off only below 1/32 (a ball or a box: 1/4
    and 1/8, where the compacted event pass stops being cheaper): a count wavering at the threshold keeps
    one variant (each change costs a compiled run a return to Python)."""
    rested = np.zeros(2, np.int64)
    for slots, inline, scale in (((contact.PLANE_Z, 0, 0, 0), contact.PLANE_Z_REST, 1),
                                 ((contact.SPHERE, 0, 0, 0), contact.SPHERE_REST, 4),
                                 ((contact.BOX, 0, 0, 0), contact.BOX_REST, 4)):
        rested[:] = 0
        chosen = []
        for count in (10, 70, 60, 40, 70, 30, 40, 60, 70):  # of n = 1000: 1/16 = 62.5, 1/32 = 31.25
            rested[0] = count * scale
            chosen.append(sym.inline_rest_slots(slots, rested, 1000, 16)[0] == inline)
        assert chosen == [False, True, True, True, True, False, False, False, True], slots
    rested[:] = (500, 0)  # two colliders, or a container: never inline
    two = (contact.SPHERE, contact.PLANE_Z, 0, 0)
    assert sym.inline_rest_slots(two, rested, 1000, 16) == two
    container = (contact.SPHERE_INSIDE, 0, 0, 0)
    assert sym.inline_rest_slots(container, rested, 1000, 16) == container


class PostStepEuler(SymplecticEuler):
    """Symplectic Euler with nothing fused: its collider resolves after the step (as tests/test_fused)."""

    name = "symplectic_euler"  # not registered; only used as an instance
    fuses_colliders = False


def _shell_scene(surface: str, n: int = 20_011, seed: int = 4):
    """``n`` drops over a lone ball or box, several blocks of the fused pass (and a tail that is not a
    whole word of flags): a tenth resting or sliding on it, a tenth passing just outside it (within a
    path's length: the cheap test lets them through, the exact one does not), a tenth landing within the
    steps, the rest high above. Returns the simulation and the indices of the passing drops."""
    rng = np.random.default_rng(seed)
    x = np.empty((3, n))
    v = rng.normal(0.0, 0.5, (3, n))
    x[0] = rng.uniform(0.0, 10.0, n)
    x[1] = rng.uniform(0.0, 10.0, n)
    ground = sc.surface_height(surface, x[0], x[1])
    kind = rng.integers(0, 10, n)
    rest, passing, landing = kind == 0, kind == 1, kind == 2
    x[2] = np.where(rest, ground, ground + rng.uniform(2.0, 3.0, n))
    x[2] = np.where(landing, ground + rng.uniform(0.0, 0.02, n), x[2])
    v[2] = np.where(landing, -rng.uniform(0.5, 2.0, n), np.where(rest, 0.0, -0.1))
    if surface == "sphere":  # resting ones slide along the ball, passing ones go round it outside
        c = np.array(sc.SPHERE_CENTER)[:, None]
        normal = (x - c) / np.linalg.norm(x - c, axis=0)
        v = np.where(rest, v - (v * normal).sum(0) * normal, v)
        x = np.where(passing, c + (sc.SPHERE_RADIUS + 2e-4) * normal, x)
        v = np.where(passing, 0.3 * np.cross(normal.T, [0.0, 0.0, 1.0]).T + 0.2 * normal, v)
    else:  # passing ones skim the top face from above, moving up
        x[2] = np.where(passing, 2e-4, x[2])
        v[2] = np.where(passing, 0.2, v[2])
    system = pv.ParticleSystem(dim=3, capacity=n)
    system.add_particles(x.T, v.T)
    system.add_force(pv.Gravity((0.0, 0.0, sc.GRAVITY)))
    system.add_force(pv.ViscousDrag(k=sc.DRAG))
    if surface == "sphere":
        system.add_collider(pv.Sphere(sc.SPHERE_CENTER, sc.SPHERE_RADIUS, restitution=0.5, friction=0.2))
    else:
        system.add_collider(pv.Box(sc.BOX_LOWER, sc.BOX_UPPER, restitution=0.5, friction=0.2))
    return pv.Simulation(system, "symplectic_euler", sc.RAIN_DT, name="shell"), np.flatnonzero(passing)


@pytest.mark.parametrize("surface", ["sphere", "box"])
def test_the_compacted_resting_step_against_the_post_step_pass(surface, monkeypatch):
    """Below a quarter resting, a lone ball's or box's resting drops go through the compacted step
    (gathered per block, stepped in one loop, written back): the same states bit for bit as the variant
    without it (a scene below COMPACT_MIN takes that one) and as the post-step contact pass every other
    integrator takes (to 1e-12, as tests/test_fused.py checks the fused pass), drops passing just outside
    keep the collision-free step bit for bit, resting ones stay on the surface."""
    a, passing = _shell_scene(surface)
    assert a.system.n >= sym.COMPACT_MIN
    b, _ = _shell_scene(surface)
    plain, _ = _shell_scene(surface)
    b = pv.Simulation(b.system, PostStepEuler(), sc.RAIN_DT, name="post")
    y0 = a.system.buffers().y[:, :, : a.system.n].copy()
    a.step()
    # the passing drops: one step of kick and drift as kick_drift writes it (unit masses)
    g = np.array([0.0, 0.0, sc.GRAVITY])[:, None]
    v1 = y0[1] + sc.RAIN_DT * (g + (-sc.DRAG * y0[1] + 0.0) * 1.0)
    x1 = y0[0] + sc.RAIN_DT * v1
    ya = a.system.buffers().y
    assert np.array_equal(ya[0][:, passing], x1[:, passing])
    assert np.array_equal(ya[1][:, passing], v1[:, passing])
    rested = int(a.integrator._rested[0])
    assert a.system.n // 20 < rested < a.system.n // 4  # the compacted path, not the inline one
    for _ in range(STEPS):
        a.step()
        assert int(a.integrator._rested[1]) == 0
    for _ in range(STEPS + 1):
        b.step()
    n = a.system.n
    np.testing.assert_allclose(a.system.buffers().y[:, :, :n], b.system.buffers().y[:, :, :n], rtol=0,
                               atol=1e-12)
    monkeypatch.setattr(sym, "COMPACT_MIN", 10**9)
    for _ in range(STEPS + 1):
        plain.step()
    assert np.array_equal(a.system.buffers().y[:, :, :n], plain.system.buffers().y[:, :, :n])
    code = a.integrator._packed[2][0]  # both variants of the pass ran: with the compacted step and without
    assert {0, 1} <= {flags[7] for flags in sym.symplectic_euler_step._variants if flags[3] == code}
    assert int(a.integrator._rested[1]) == 0  # the inline code was never chosen
    x = a.system.buffers().y[0][:, :n]
    if surface == "sphere":
        depth = np.linalg.norm(x - np.array(sc.SPHERE_CENTER)[:, None], axis=0) - sc.SPHERE_RADIUS
    else:
        lo, hi = np.array(sc.BOX_LOWER)[:, None], np.array(sc.BOX_UPPER)[:, None]
        depth = np.maximum(lo - x, x - hi).max(axis=0)
    assert depth.min() > -1e-12, depth.min()


def test_the_cheap_tests_pass_every_path_the_exact_ones_detect():
    """near_sphere and near_box (no division) let through every path quick_sphere and quick_box detect,
    on random short paths around the surface, grazing ones included, and few others."""
    from numba import njit

    rng = np.random.default_rng(7)
    m = 200_000
    ball = (0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 0.7, 0.5, 0.2, 0.0)
    box = (-0.5, -0.4, -0.3, 0.6, 0.5, 0.4, 0.0, 0.5, 0.2, 0.0)

    @njit
    def both(near, quick, c, P, X):
        out = np.empty((2, P.shape[1]), np.bool_)
        for i in range(P.shape[1]):
            out[0, i] = near(c, X[0, i], X[1, i], X[2, i], P[0, i], P[1, i], P[2, i])
            out[1, i] = quick(c, X[0, i], X[1, i], X[2, i], P[0, i], P[1, i], P[2, i])
        return out

    for c, near, quick in ((ball, contact.near_sphere, contact.quick_sphere),
                           (box, contact.near_box, contact.quick_box)):
        P = rng.uniform(-1.0, 1.0, (3, m))
        X = P + rng.normal(0.0, 0.05, (3, m)) * rng.choice([1.0, 1e-6, 0.0], (1, m))
        r = both(near, quick, c, P, X)
        assert r[1].sum() > m // 20
        assert np.all(r[0][r[1]])  # a superset
        assert r[0].sum() < 1.2 * r[1].sum()  # and a tight one

"""Fuzzing constraints (issue 24, "the fuzz test drives ... constraints too"): random small systems with
random :class:`~particleviz.Rods`, :class:`~particleviz.Pins` and :class:`~particleviz.OnCircle`, degenerate
ones among them (duplicate and zero-length rods, contradictory lengths, collinear chains between pins,
rods to fixed particles, huge feedback, NaN and inf), under random integrators and solver methods.

Every case ends one of three ways, and nothing else is accepted:

- refused when built: ``ValueError``/``TypeError`` naming the constraint class or argument, and the
  system is left as it was;
- a run that returns normally with a finite state on its constraints: every row's ``|C|`` within the
  projection's own target (``projection_tolerance`` of the row's length scale, or the round-off floor
  the solver documents), ``J v = 0`` for the velocities, fixed particles where they were, and every
  cluster of particles free of anchors (no pin, wire or fixed particle) with its centre of mass on the
  ballistic path (internal rod forces are equal and opposite: nobody is flung);
- a :class:`~particleviz.StabilityError` (a :class:`~particleviz.ConstraintError` for the constraints)
  naming the step it happened in, and for a ``ConstraintError`` the constraint object by its place in
  ``system.constraints``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import particleviz as pv
from particleviz.constraints import ROUND_OFF_ULPS
from particleviz.errors import ConstraintError, StepSizeError
from particleviz.integrators.embedded import EmbeddedRK

pytestmark = [pytest.mark.timeout(300),
              pytest.mark.filterwarnings("ignore::RuntimeWarning")]

#: few examples on the default line (each runs a short simulation); the slow variant goes deeper
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                derandomize=True)
DEEP = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])

#: values a length, radius or feedback gain is drawn from: ordinary ones mostly, the hostile ones often
odd = st.sampled_from([0.0, -1.0, math.nan, math.inf, -math.inf, 1e-300, 1e300])


def mostly(usual, hostile=odd):
    """``usual`` five times in six, ``hostile`` the sixth."""
    return st.integers(0, 5).flatmap(lambda k: hostile if k == 5 else usual)


usual_lengths = st.sampled_from([0.5, 1.0, 1.5, 2.0, 3.0])
lengths_ = mostly(usual_lengths)
usual_gains = st.sampled_from([0.0, 0.0, 1.0, 100.0, 1e4, 1e8, 1e12])
gains = mostly(usual_gains)
coords = mostly(st.one_of(st.integers(-2, 2).map(float),  # on a grid: collinear, coincident points
                          st.floats(-3.0, 3.0, allow_nan=False)),
                st.sampled_from([math.nan, math.inf, 1e300]))
names = ("Rods", "Pins", "OnCircle", "feedback", "add_constraint", "lengths", "pairs", "particles",
         "points", "center", "radius", "normal")


@dataclass
class Case:
    dim: int
    positions: np.ndarray
    velocities: np.ndarray
    masses: np.ndarray
    fixed: list[int]
    gravity: float
    specs: list[tuple]
    integrator: str
    dt: float
    steps: int
    method: str
    fix_after: list[int] = field(default_factory=list)  # set_fixed after the constraints were added


@st.composite
def point(draw, dim: int) -> list[float]:
    return [draw(coords) for _ in range(dim)]


@st.composite
def constraint_spec(draw, n: int, dim: int) -> tuple:
    kind = draw(st.sampled_from(["rods", "rods", "pins", "circle"]))
    index = st.integers(-1, n) if draw(st.integers(0, 9)) == 0 else st.integers(0, n - 1)
    feedback = draw(mostly(st.one_of(st.just((0.0, 0.0)), st.tuples(usual_gains, usual_gains)),
                           st.tuples(gains, gains)))
    if kind == "rods":
        if draw(st.booleans()):  # a chain 0-1-2-...: between two pins it is collinear on a grid
            k = draw(st.integers(2, n))
            pairs = [[i, i + 1] for i in range(k - 1)]
        else:
            pair = mostly(st.lists(index, min_size=2, max_size=2, unique=True),
                          st.lists(index, min_size=2, max_size=2))  # a rod from a particle to itself
            pairs = draw(st.lists(pair, min_size=1, max_size=4))
        m = len(pairs)
        lengths = draw(st.one_of(st.none(), lengths_, mostly(st.lists(usual_lengths, min_size=m, max_size=m),
                                                             st.lists(lengths_, min_size=m, max_size=m))))
        return ("rods", pairs, lengths, feedback)
    particles = draw(mostly(st.lists(index, min_size=1, max_size=3, unique=True),
                            st.lists(index, min_size=1, max_size=3)))  # a particle twice
    if kind == "pins":
        points = draw(st.one_of(st.none(), st.lists(point(dim), min_size=len(particles),
                                                     max_size=len(particles))))
        return ("pins", particles, points, feedback)
    center = draw(st.one_of(st.just([0.0] * dim), point(dim)))
    radius = draw(lengths_)
    normal = None if dim == 2 else draw(mostly(st.one_of(st.just([0.0, 0.0, 1.0]), point(3)), st.none()))
    return ("circle", particles, center, radius, normal, feedback)


@st.composite
def cases(draw) -> Case:
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(2, 5))
    x = np.array([draw(st.lists(st.integers(-2, 2).map(float), min_size=dim, max_size=dim))
                  if draw(st.booleans()) else
                  draw(st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=dim, max_size=dim))
                  for _ in range(n)])
    v = np.array([draw(st.lists(st.sampled_from([0.0, 0.0, 1.0, -2.0]), min_size=dim, max_size=dim))
                  for _ in range(n)])
    masses = np.array(draw(st.lists(st.sampled_from([0.5, 1.0, 3.0]), min_size=n, max_size=n)))
    fixed = draw(st.lists(st.integers(0, n - 1), max_size=2, unique=True))
    specs = draw(st.lists(constraint_spec(n, dim), min_size=1, max_size=3))
    return Case(dim=dim, positions=x, velocities=v, masses=masses, fixed=fixed,
                gravity=draw(st.sampled_from([0.0, 9.81, 9.81, 1e6])), specs=specs,
                integrator=draw(st.sampled_from(sorted(pv.INTEGRATORS))),
                dt=draw(st.sampled_from([1e-3, 1e-3, 5e-3, 0.02, 0.1])), steps=draw(st.integers(1, 25)),
                method=draw(st.sampled_from(["auto", "auto", "cg", "direct"])),
                fix_after=draw(st.lists(st.integers(0, n - 1), max_size=1)))


def make(spec: tuple) -> pv.Constraint:
    kind, *rest = spec
    if kind == "rods":
        pairs, lengths, feedback = rest
        return pv.Rods(pairs, lengths=lengths, feedback=feedback)
    if kind == "pins":
        particles, points, feedback = rest
        return pv.Pins(particles, points=points, feedback=feedback)
    particles, center, radius, normal, feedback = rest
    return pv.OnCircle(particles, center, radius, normal=normal, feedback=feedback)


def refused(exc: BaseException) -> None:
    assert isinstance(exc, ValueError | TypeError), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert any(re.search(rf"\b{n}\b", msg) for n in names), f"no constraint or argument named in {msg!r}"
    assert "\n" not in msg.strip(), msg


def build(case: Case) -> pv.ParticleSystem:
    s = pv.ParticleSystem(dim=case.dim)
    s.add_particles(case.positions, velocities=case.velocities, masses=case.masses)
    if case.fixed:
        s.set_fixed(case.fixed)
    if case.gravity:
        s.add_force(pv.Gravity([0.0] * (case.dim - 1) + [-case.gravity]))
    s.constraint_solver.method = case.method
    for spec in case.specs:
        before = (len(s.constraints), s.positions.copy(), s.velocities.copy())
        try:
            s.add_constraint(make(spec))
        except Exception as exc:  # noqa: BLE001 - checked
            refused(exc)
            assert len(s.constraints) == before[0]
            np.testing.assert_array_equal(s.positions, before[1])
            np.testing.assert_array_equal(s.velocities, before[2])
    if case.fix_after:
        s.set_fixed(case.fix_after)
    return s


def row_speeds(c: pv.Constraint, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J v`` of ``c``'s rows, from the constraint's geometry (not from its kernel)."""
    if isinstance(c, pv.Rods):
        d = x[c.a] - x[c.b]
        return ((d * (v[c.a] - v[c.b])).sum(axis=1) / np.sqrt((d * d).sum(axis=1)))
    if isinstance(c, pv.Pins):
        return v[c.p].ravel()
    r = x[c.p] - c.center
    sphere = (r * v[c.p]).sum(axis=1) / np.sqrt((r * r).sum(axis=1))
    if x.shape[1] == 2:
        return sphere
    return np.stack([sphere, v[c.p] @ c.normal], axis=1).ravel()


def row_particles(c: pv.Constraint) -> list[np.ndarray]:
    if isinstance(c, pv.Rods):
        return [np.array([a, b]) for a, b in zip(c.a, c.b, strict=True)]
    per = c.dim if isinstance(c, pv.Pins) else (2 if c.dim == 3 else 1)
    return [np.array([p]) for p in c.p for _ in range(per)]


def clusters(s: pv.ParticleSystem) -> list[np.ndarray]:
    """The particles joined by rods, each cluster free of anchors (no pin, wire or fixed particle)."""
    parent = list(range(s.n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    anchored = set(np.flatnonzero(s.fixed).tolist())
    for c in s.constraints:
        if isinstance(c, pv.Rods):
            for a, b in zip(c.a, c.b, strict=True):
                parent[root(int(a))] = root(int(b))
        else:
            anchored |= set(c.p.tolist())
    groups: dict[int, list[int]] = {}
    for i in range(s.n):
        groups.setdefault(root(i), []).append(i)
    return [np.array(g) for g in groups.values() if not anchored & set(g)]


def check_held(s: pv.ParticleSystem, case: Case, x0: np.ndarray, v0: np.ndarray, g: np.ndarray) -> None:
    x, v = s.positions, s.velocities
    assert np.isfinite(x).all() and np.isfinite(v).all(), "a run returned a non-finite state"
    solver = s.constraint_solver
    floor = ROUND_OFF_ULPS * np.finfo(np.float64).eps * float(np.abs(x).max(initial=0.0))
    vscale = float(np.abs(v).max(initial=0.0)) + 1.0
    free = ~s.fixed
    for k, c in enumerate(s.constraints):
        C = c.values(x)
        scale = c.length_scale()
        scale = np.ones(c.rows) if scale is None else scale
        limit = np.maximum(solver.projection_tolerance * scale, floor) * (1.0 + 1e-9)
        bad = np.flatnonzero(~(np.abs(C) <= limit))
        assert bad.size == 0, (f"constraints[{k}] {type(c).__name__} rows {bad.tolist()} do not hold after a "
                               f"run that returned normally: |C| = {np.abs(C[bad]).tolist()} > {limit[bad]}")
        cdot = row_speeds(c, x, v)
        moving = np.array([bool(free[p].any()) for p in row_particles(c)], dtype=bool)
        # the velocity projection is a linear solve to solver.tolerance of the speeds it removed
        assert np.all(np.abs(cdot[moving]) <= 1e-6 * vscale), (k, cdot)
    np.testing.assert_array_equal(x[~free], x0[~free])  # fixed particles stay put
    t = s.time
    for group in clusters(s):
        m = s.masses[group]
        com = (m @ x[group]) / m.sum()
        com0 = (m @ x0[group]) / m.sum()
        vcom0 = (m @ v0[group]) / m.sum()
        # exact for constant acceleration up to a first-order integrator's g t dt
        want = com0 + vcom0 * t + 0.5 * g * t * t
        tol = 1e-6 * (1.0 + np.abs(want).max() + np.abs(com0).max()) + np.linalg.norm(g) * t * case.dt
        assert np.abs(com - want).max() <= tol, (group.tolist(), com, want)


def check_case(case: Case) -> str:
    """Run ``case`` and check its outcome; returns it in words (for ``hypothesis.event``)."""
    s = build(case)
    x0, v0 = s.positions.copy(), s.velocities.copy()
    g = np.zeros(case.dim)
    if case.gravity:
        g[-1] = -case.gravity
    integrator = pv.INTEGRATORS[case.integrator]
    # the adaptive ones: a lower substep cap than the default 100 000 (a stiff feedback, kd = 1e12, takes
    # 35 s to reach that), the same documented stop
    sim = pv.Simulation(s, integrator(max_substeps=2000) if issubclass(integrator, EmbeddedRK) else
                        integrator(), case.dt)
    try:
        sim.run(steps=case.steps)
    except pv.StabilityError as exc:
        msg = str(exc)
        assert 1 <= exc.step <= case.steps and f"step {exc.step} " in msg, msg
        if isinstance(exc, StepSizeError):  # the adaptive integrators' documented stop
            assert isinstance(sim.integrator, EmbeddedRK) and exc.kind in ("substeps", "underflow"), msg
            return "adaptive integrator's substep cap"
        if isinstance(exc, ConstraintError):
            assert exc.kind in ("singular", "non-finite", "diverging", "unconverged"), exc.kind
            assert s.constraints[exc.index] is exc.constraint, msg
            assert f"{type(exc.constraint).__name__} (system.constraints[{exc.index}])" in msg, msg
            return f"ConstraintError {exc.kind}"
        return "StabilityError"
    check_held(s, case, x0, v0, g)
    return "held" if s.constraints else "held (every constraint refused)"


@FAST
@given(case=cases())
def test_random_constraints_hold_or_stop_naming_the_step(case):
    event(check_case(case))


@pytest.mark.slow
@DEEP
@given(case=cases())
def test_random_constraints_hold_or_stop_naming_the_step_deep(case):
    event(check_case(case))


# ------------------------------------------------------------------ what the fuzz found (each failed before)
@pytest.mark.parametrize("violated", ["rod", "pin", "fixed later"])
def test_a_violated_row_on_fixed_particles_only_stops_the_run(violated):
    """Such a row cannot hold (nothing can move it; the solve and the projection drop it) and the run went
    on silently off it: a 0.5 m rod between fixed particles 1 m apart stayed 1 m long."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, -1.0]]))
    s.set_fixed([0, 1] if violated != "fixed later" else [0])
    s.add_constraint(pv.Rods([[0, 1], [1, 2]], lengths=[0.5 if violated != "pin" else 1.0, 1.0]))
    s.add_constraint(pv.Pins([0], [[0.3, 0.3]] if violated == "pin" else None))
    if violated == "fixed later":
        s.set_fixed([1])
    where = (r"Pins \(system.constraints\[1\]\) pin\(s\) 0 " if violated == "pin" else
             r"Rods \(system.constraints\[0\]\) rod\(s\) 0 \(0-1, L = 0.5 m\)")
    size = r"0\.3" if violated == "pin" else r"0\.5"
    with pytest.raises(ConstraintError, match=r"at step 1 .*" + where + r".*on fixed particles only does "
                       r"not hold: \|C\| = " + size) as info:
        pv.Simulation(s, "rk4", 1e-3).run(steps=10)
    assert info.value.kind == "singular" and info.value.step == 1
    np.testing.assert_array_equal(s.positions[:2], [[0.0, 0.0], [1.0, 0.0]])


def test_rods_with_lengths_between_coincident_particles_are_refused():
    """The rod's direction is undefined: before, the first step stopped as "non-finite ... the state or
    the feedback gains overflowed"."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match=r"Rods: rod 0 joins particles 0 and 1 at the same point \(its "
                       r"direction is undefined\)"):
        s.add_constraint(pv.Rods([[0, 1], [1, 2]], lengths=[1.0, 1.0]))
    assert s.constraints == []


def test_the_projection_meets_its_tolerance_where_it_moved_the_particles():
    """The projection's round-off floor was taken where it started: a bead 1.6e5 m off its 3 m wire came
    back with |C| = 1.1e-11 m, beyond its target projection_tolerance x 3 m = 3e-12 m."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[1.23456789e5, 9.87654321e4], [0.5, 0.25]]))
    bead = s.add_constraint(pv.OnCircle([0], (0.0, 0.0), 3.0))
    pv.Simulation(s, "rk4", 1e-3).run(steps=1)
    assert abs(bead.values(s.positions)[0]) <= s.constraint_solver.projection_tolerance * 3.0
    assert np.linalg.norm(s.positions[0]) == pytest.approx(3.0, abs=1e-12)


def test_a_step_that_leaves_the_constraints_far_behind_stops_as_diverging():
    """g = 1e6 m/s^2 on a particle held by two rods, dt = 0.1 s (omega dt ~ 1000): the projection pulled
    it back from 3.5 km every step, and the velocities came out off the constraints (J v = 38 m/s,
    rounded to 0.25 m/s) from a run that returned normally."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[-0.159, 0.0, -0.354], [0.628, 0.0, 0.0], [2.0, 1.022, -0.332]]),
                    velocities=np.array([[0.0, 0.0, 0.0], [0.0, 1.0, -2.0], [0.0, 0.0, 0.0]]),
                    masses=[3.0, 1.0, 1.0], fixed=np.array([True, False, True]))
    s.add_force(pv.Gravity((0.0, 0.0, -1e6)))
    s.add_constraint(pv.Rods([[0, 1], [1, 2]]))
    with pytest.raises(ConstraintError, match=r"at step 1 .*Rods \(system.constraints\[0\]\) rod\(s\) .*the "
                       r"step left the constraints before the projection: \|C\| = .* m, more than 10x "
                       r"the bound") as info:
        pv.Simulation(s, "verlet", 0.1).run(steps=20)
    assert info.value.kind == "diverging" and info.value.step == 1
    assert np.isfinite(s.positions).all()

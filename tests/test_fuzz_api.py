"""Fuzzing the public API (issue 11): random shapes, dtypes, NaN/inf, masks and index arrays into
``add_particles``, ``set_fixed``, ``set_masses``, ``remove_particles``, the forces' constructors and
``Simulation``. Every call either does exactly what it should (checked against a model of the expected
result) or raises ``ValueError``/``TypeError`` naming the argument; nothing hangs, nothing is misread,
and a refused call leaves the system as it was."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import particleviz as pv

pytestmark = [pytest.mark.timeout(120),
              pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")]

SETTINGS = settings(max_examples=120, deadline=1000, suppress_health_check=[HealthCheck.too_slow])

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.int32, np.uint8, np.complex128, np.bool_])


def arrays(max_dims: int = 2, max_side: int = 6):
    # float elements as wide as the dtype: hypothesis refuses (InvalidArgument) a float64 value that a
    # float32 array cannot hold exactly, so the float32 arrays draw from float32 values (NaN, inf too)
    return dtypes.flatmap(lambda dt: hnp.arrays(
        dt, hnp.array_shapes(min_dims=0, max_dims=max_dims, min_side=0, max_side=max_side),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=8 * np.dtype(dt).itemsize)
        if np.dtype(dt).kind == "f" else None))


def values(max_dims: int = 2):
    """Arrays of any dtype and shape, plain Python scalars and lists, and some junk."""
    return st.one_of(arrays(max_dims), floats, st.integers(-10, 10), st.booleans(),
                     st.lists(st.integers(-8, 8), max_size=6), st.lists(floats, max_size=6),
                     st.sampled_from([None, "a", "2", object()]))


def refused(exc: BaseException, *names: str) -> None:
    """The call was refused the way the API promises: ValueError/TypeError naming the argument."""
    assert isinstance(exc, ValueError | TypeError), f"{type(exc).__name__}: {exc}"
    msg = str(exc)
    assert any(re.search(rf"\b{re.escape(n)}\b", msg) for n in names), f"{names} not named in {msg!r}"


def snapshot(s: pv.ParticleSystem) -> tuple:
    return s.n, s.positions.copy(), s.velocities.copy(), s.masses.copy(), s.fixed.copy()


def assert_unchanged(s: pv.ParticleSystem, snap: tuple) -> None:
    n, x, v, m, f = snap
    assert s.n == n
    np.testing.assert_array_equal(s.positions, x)
    np.testing.assert_array_equal(s.velocities, v)
    np.testing.assert_array_equal(s.masses, m)
    np.testing.assert_array_equal(s.fixed, f)


def system(dim: int, n: int) -> pv.ParticleSystem:
    s = pv.ParticleSystem(dim=dim)
    if n:
        s.add_particles(np.arange(n * dim, dtype=float).reshape(n, dim), masses=np.arange(1.0, n + 1))
    return s


def expected_selection(sel, n: int) -> np.ndarray | None:
    """The particles ``sel`` must select, by the numpy convention, or None when it must be refused."""
    if isinstance(sel, bool | np.bool_) or sel is None or isinstance(sel, str | float):
        return None
    if isinstance(sel, int | np.integer):
        return np.array([sel]) if 0 <= sel < n else None
    try:
        arr = np.asarray(sel)
    except Exception:  # noqa: BLE001
        return None
    if arr.dtype == np.bool_:
        return np.flatnonzero(arr) if arr.shape == (n,) else None
    if arr.size == 0:
        return np.zeros(0, np.int64) if arr.ndim <= 1 else None
    if arr.dtype.kind not in "iu" or arr.ndim > 1:
        return None
    arr = arr.astype(np.int64).ravel()
    return arr if arr.min() >= 0 and arr.max() < n else None


selections = st.one_of(values(2), st.integers(0, 6).flatmap(
    lambda n: hnp.arrays(np.bool_, n)))  # masks of every length, the right one among them


@SETTINGS
@given(dim=st.sampled_from([2, 3]), n=st.integers(0, 6), positions=values(3), masses=values(1),
       velocities=st.one_of(st.none(), values(3)))
def test_add_particles(dim, n, positions, masses, velocities):
    s = system(dim, n)
    before = snapshot(s)
    try:
        idx = s.add_particles(positions, velocities=velocities, masses=masses)
    except Exception as exc:  # noqa: BLE001 - checked
        refused(exc, "positions", "velocities", "masses")
        assert_unchanged(s, before)
        return
    x = np.asarray(positions, dtype=np.float64).reshape(-1, dim)
    assert np.isfinite(x).all() and not np.iscomplexobj(np.asarray(positions))
    k = x.shape[0]
    assert idx.tolist() == list(range(n, n + k)) and s.n == n + k
    np.testing.assert_array_equal(s.positions[n:], x)
    m = np.broadcast_to(np.asarray(masses, dtype=np.float64), (k,))
    np.testing.assert_array_equal(s.masses[n:], m)
    assert np.isfinite(1.0 / s.masses).all()
    if velocities is not None:
        v = np.asarray(velocities, dtype=np.float64).reshape(k, dim)
        np.testing.assert_array_equal(s.velocities[n:], v)


@SETTINGS
@given(n=st.integers(0, 6), sel=selections, fixed=st.booleans())
def test_set_fixed(n, sel, fixed):
    s = system(3, n)
    if not fixed:
        s.set_fixed(np.ones(n, bool))
    before = snapshot(s)
    want = expected_selection(sel, n)
    try:
        s.set_fixed(sel, fixed)
    except Exception as exc:  # noqa: BLE001 - checked
        assert want is None, f"{sel!r} refused: {exc}"
        refused(exc, "indices")
        assert_unchanged(s, before)
        return
    assert want is not None, f"{sel!r} accepted"
    expect = before[4].copy()
    expect[want] = fixed
    np.testing.assert_array_equal(s.fixed, expect)


@SETTINGS
@given(n=st.integers(0, 6), sel=selections)
def test_remove_particles(n, sel):
    s = system(3, n)
    before = snapshot(s)
    want = expected_selection(sel, n)
    try:
        s.remove_particles(sel)
    except Exception as exc:  # noqa: BLE001 - checked
        assert want is None, f"{sel!r} refused: {exc}"
        refused(exc, "indices")
        assert_unchanged(s, before)
        return
    assert want is not None, f"{sel!r} accepted"
    keep = np.ones(n, bool)
    keep[want] = False
    np.testing.assert_array_equal(s.positions, before[1][keep])
    np.testing.assert_array_equal(s.masses, before[3][keep])


@SETTINGS
@given(n=st.integers(0, 6), sel=st.one_of(st.none(), selections), masses=values(1))
def test_set_masses(n, sel, masses):
    s = system(3, n)
    before = snapshot(s)
    want = np.arange(n) if sel is None else expected_selection(sel, n)
    try:
        s.set_masses(masses, indices=sel)
    except Exception as exc:  # noqa: BLE001 - checked
        refused(exc, "indices", "masses")
        assert_unchanged(s, before)
        return
    assert want is not None, f"{sel!r} accepted"
    m = np.asarray(masses, dtype=np.float64)
    assert np.isfinite(m).all() and (m > 0).all()
    expect = before[3].copy()
    expect[want] = m
    if m.ndim:
        assert len(np.unique(want)) == len(want)  # one mass per particle: no repeated index
    np.testing.assert_array_equal(s.masses, expect)


# no deadline: an example's first derivative() loads (or, with an empty numba cache, compiles) the force
# pass of its dim and force mix, seconds once; the module's timeout still catches a hang
@settings(SETTINGS, deadline=None)
@given(dim=st.sampled_from([2, 3]), g=values(1), k=values(0), pairs=values(2), ks=values(1), kd=values(1))
# found by a fresh clone's run: a finite g whose m g overflowed for the 4 kg particle
@example(dim=3, g=np.array([4.49423284e307, 0.0, 0.0]), k=0.004, pairs=0, ks=-1, kd=None)
def test_force_constructors(dim, g, k, pairs, ks, kd):
    s = system(dim, 4)
    for make, names in ((lambda: pv.Gravity(g), ("g",)), (lambda: pv.ViscousDrag(k), ("k",)),
                        (lambda: pv.DampedSprings(pairs, stiffness=ks, damping=kd),
                         ("pairs", "stiffness", "damping"))):
        count = len(s.forces)
        try:
            s.add_force(make())
        except Exception as exc:  # noqa: BLE001 - checked
            refused(exc, *names)
            assert len(s.forces) == count
            continue
        force = s.forces[-1]
        if isinstance(force, pv.Gravity):
            np.testing.assert_array_equal(force.g, np.asarray(g, dtype=np.float64))
        y = s.derivative()  # a force accepted is a force that evaluates to finite values
        assert np.isfinite(y).all()


@SETTINGS
@given(integrator=st.one_of(st.sampled_from([*pv.INTEGRATORS, "bogus", ""]), st.integers(), st.none()),
       dt=st.one_of(floats, st.integers(-2, 2), st.sampled_from(["0.1", None])),
       emitters=st.one_of(st.lists(st.sampled_from(["e", 1, None]), max_size=2), st.none(), st.just("e")))
def test_simulation_arguments(integrator, dt, emitters):
    s = system(3, 3)
    try:
        sim = pv.Simulation(s, integrator=integrator, dt=dt, emitters=() if emitters is None else emitters)
    except Exception as exc:  # noqa: BLE001 - checked
        refused(exc, "integrator", "dt", "emitters", "Integrator")
        return
    assert sim.dt == float(dt) and sim.dt > 0 and np.isfinite(sim.dt)
    assert not emitters

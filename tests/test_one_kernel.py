"""Each integrator's arithmetic exists once: the per-step path (``Integrator.step``) and the compiled loops
of ``kernels.step_loops`` call the very same compiled kernels, the adaptive step-size controller included.

The per-step side is observed (every kernel the package exposes is wrapped in a recorder while one
``Simulation.step`` runs); the compiled side is read from the loops' code (the globals each loop names,
followed through the loop's own helpers down to the kernel dispatcher objects). The controller is also
checked against an independent statement of its rules. The bit-for-bit equality of the two paths is
tests/test_compiled_run.py's.
"""

from __future__ import annotations

import math
import sys
import types

import numpy as np
import pytest

import particleviz as pv
from particleviz import kernels
from particleviz.integrators import embedded
from particleviz.kernels import adaptive, step_loops

#: the compiled loop of each integrator, and the kernels its per-step path must be seen to call
LOOPS = {
    "euler": ("run_fixed", ["gather_derivative", "axpy_state"]),
    "midpoint": ("run_fixed", ["gather_derivative", "axpy_state"]),
    "rk4": ("run_fixed", ["gather_derivative", "axpy_state", "rk4_combine"]),
    "verlet": ("run_verlet", ["accelerations", "velocity_verlet_kick_drift", "velocity_verlet_kick"]),
    "rk23": ("run_embedded", ["gather_derivative", "rk_stage", "rk_error_norm", "substep_trial",
                              "substep_control"]),
    "rk45": ("run_embedded", ["gather_derivative", "rk_stage", "rk_error_norm", "substep_trial",
                              "substep_control"]),
    "dop853": ("run_embedded", ["gather_derivative", "rk_stage", "dual_error_norm", "substep_trial",
                                "substep_control"]),
}


def scene() -> pv.ParticleSystem:
    """Falling particles (one pinned) with gravity, drag, a floor they reach and a frictionless wall: the
    forces and the contact passes the compiled loops run, without the spring forces (the loops write
    those out over all spring sets at once)."""
    s = pv.ParticleSystem(dim=3)
    rng = np.random.default_rng(5)
    x = rng.uniform(0.0, 1.0, (12, 3))
    x[:, 2] = rng.uniform(0.0, 0.02, 12)
    s.add_particles(x, velocities=rng.normal(0.0, 0.5, (12, 3)), masses=rng.uniform(0.5, 1.5, 12))
    s.set_fixed([0])
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_force(pv.ViscousDrag(0.05))
    s.add_collider(pv.Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), restitution=0.5, friction=0.2))
    # frictionless: the sustained-contact passes run too
    s.add_collider(pv.Plane(point=(0.0, 0.0, 0.0), normal=(1.0, 0.0, 0.0), restitution=0.5, friction=0.0))
    return s


class Recorder:
    """Calls through to ``kernel`` and records that it was called (and, for a kernel with compile-time
    switches, the variants taken)."""

    def __init__(self, kernel, seen: dict) -> None:
        self.kernel, self.seen = kernel, seen

    def __call__(self, *args):
        self.seen.setdefault(id(self.kernel), (self.kernel, set()))
        return self.kernel(*args)

    def __getitem__(self, flags):
        flags = tuple(int(f) for f in flags)
        self.seen.setdefault(id(self.kernel), (self.kernel, set()))[1].add(flags)
        return self.kernel[flags]


class Proxy:
    """Stands for a kernel module in the namespace of a module that calls it (``kernels.x``,
    ``contact.x``, ``adaptive.x``): its kernels come back wrapped in a :class:`Recorder`, everything else
    as it is. The kernel modules themselves are left alone (numba resolves their globals when it
    compiles)."""

    def __init__(self, module, seen: dict, names: dict) -> None:
        self._module, self._seen, self._names = module, seen, names

    def __getattr__(self, name):
        obj = getattr(self._module, name)
        if not _is_kernel(obj):
            return obj
        self._names[id(obj)] = name
        return Recorder(obj, self._seen)


def _is_kernel(obj) -> bool:
    return hasattr(obj, "py_func")  # numba dispatchers and the dual / specialised kernels


def per_step_kernels(monkeypatch, integrator: str, steps: int = 3) -> dict:
    """{name: (kernel, variants)} of every kernel the per-step path called in ``steps`` steps (through a
    kernel module it holds: every module of the package outside ``particleviz.kernels``)."""
    sim = pv.Simulation(scene(), integrator, 2e-3)
    assert sim.compiled_reason() is None  # the compiled path takes this scene too
    seen: dict = {}
    names: dict = {}
    for module_name, module in list(sys.modules.items()):
        if module_name.split(".")[0] != "particleviz" or module_name.startswith("particleviz.kernels"):
            continue
        for attr, value in list(vars(module).items()):
            if isinstance(value, types.ModuleType) and value.__name__.startswith("particleviz.kernels"):
                monkeypatch.setattr(module, attr, Proxy(value, seen, names))
    for _ in range(steps):
        sim.step()
    monkeypatch.undo()
    return {names[key]: value for key, value in seen.items()}


def compiled_target(kernel):
    """What a compiled loop calls for ``kernel``: the serial variant of a dual kernel, else itself."""
    return getattr(kernel, "serial", kernel)


def reached(dispatcher, seen=None) -> list:
    """Every object the compiled function ``dispatcher`` names among its globals, followed through the
    helpers of ``step_loops`` it calls."""
    seen = [] if seen is None else seen
    fn = dispatcher.py_func
    for name in fn.__code__.co_names:
        obj = fn.__globals__.get(name)
        if obj is None or any(obj is s for s in seen):
            continue
        seen.append(obj)
        if _is_kernel(obj) and getattr(obj.py_func, "__module__", None) == step_loops.__name__:
            reached(obj, seen)
    return seen


def reaches(loop, target) -> bool:
    return any(obj is target for obj in reached(loop))


@pytest.mark.parametrize("integrator", list(LOOPS))
def test_per_step_and_compiled_paths_call_the_same_kernels(monkeypatch, integrator):
    loop_name, expected = LOOPS[integrator]
    loop = getattr(step_loops, loop_name)
    called = per_step_kernels(monkeypatch, integrator)
    assert set(expected) <= set(called), f"{integrator}'s step did not call {set(expected) - set(called)}"
    for name, (kernel, _) in called.items():
        assert reaches(loop, compiled_target(kernel)), f"{loop_name} does not call {name} ({integrator})"


def test_symplectic_euler_loop_runs_the_step_variant_the_per_step_path_takes(monkeypatch):
    called = per_step_kernels(monkeypatch, "symplectic_euler")
    kernel, variants = called["symplectic_euler_step"]
    assert kernel is kernels.symplectic_euler_step and variants
    for flags in variants:
        variant = step_loops.run_symplectic[flags].serial
        assert "STEP" in variant.py_func.__code__.co_names
        assert variant.py_func.__globals__["STEP"] is kernels.symplectic_euler_step[flags].serial
    for name, (k, _) in called.items():
        if name != "symplectic_euler_step":
            assert reaches(step_loops.run_symplectic[next(iter(variants))].serial, compiled_target(k)), name


def test_the_loops_hold_the_very_dispatchers_of_the_per_step_kernels():
    """No copies left in step_loops: its names are the per-step kernels' own compiled objects."""
    assert step_loops._axpy_state is kernels.axpy_state.serial
    assert step_loops._gather_derivative is kernels.gather_derivative.serial
    assert step_loops._rk_stage is kernels.rk_stage.serial
    assert step_loops._rk4_combine is kernels.rk4_combine.serial
    assert step_loops._accelerations is kernels.accelerations.serial
    assert step_loops._substep_trial is adaptive.substep_trial is embedded.adaptive.substep_trial
    assert step_loops._substep_control is adaptive.substep_control is embedded.adaptive.substep_control
    assert step_loops._poison_nonfinite is adaptive.poison_nonfinite
    assert not hasattr(step_loops, "_axpy_live")
    assert adaptive in step_loops._DEPENDS  # its edits recompile the loops (numba's cache is per file)
    for name in ("_substep_trial", "_substep_control", "_poison_nonfinite", "_dop853_error", "_derivative"):
        assert name in step_loops.run_embedded.py_func.__code__.co_names
    assert "_gather_derivative" in step_loops._derivative.py_func.__code__.co_names
    assert "_axpy_state" in step_loops.run_fixed.py_func.__code__.co_names


def test_the_per_step_embedded_path_decides_each_substep_with_the_controller(monkeypatch):
    sim = pv.Simulation(scene(), "rk45", 2e-3)
    calls = []
    real = adaptive.substep_control

    def control(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(adaptive, "substep_control", control)
    for _ in range(20):
        sim.step()
    integ = sim.integrator
    assert len(calls) == integ.accepted + integ.rejected >= 20


# ------------------------------------------------------------------------------- the controller's rules
def reference(err, q, t, t_end, hs, proposal, last, just_rejected, nonfinite):
    """The controller as the issue states it: accept at err <= 1; the next size hs clip(0.9 err^(-1/q),
    0.2, 5) (5 at err = 0), at most hs right after a rejection; a non-finite error shrinks by 0.2 and counts;
    the frame gives up past 40 of those or below 1e-14 |t|; the last substep carries max(proposal, next)."""
    finite = math.isfinite(err)
    if finite and err <= 1.0:
        grow = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** (-1.0 / q)))
        if just_rejected:
            grow = min(grow, 1.0)
        nxt = hs * grow
        if last:
            return True, adaptive.FRAME_DONE, t_end, nxt, max(proposal, nxt), False, nonfinite
        return True, adaptive.GO_ON, t + hs, nxt, -1.0, False, nonfinite
    if finite:
        nxt = hs * max(0.2, 0.9 * err ** (-1.0 / q))
    else:
        nxt, nonfinite = hs * 0.2, nonfinite + 1
    outcome = adaptive.GO_ON
    if nxt < 1e-14 * max(1.0, abs(t)) or nonfinite > 40:
        outcome = adaptive.UNDERFLOW if finite else adaptive.NONFINITE
    return False, outcome, t, nxt, -1.0, True, nonfinite


CASES = [
    # err, q, t, hs, last, just_rejected, nonfinite
    (0.5, 5.0, 0.0, 1e-3, False, False, 0),  # accept, factor from the error
    (1.0, 5.0, 0.3, 1e-3, False, False, 0),  # the boundary accepts
    (0.0, 5.0, 0.3, 1e-3, False, False, 0),  # err 0: factor 5
    (1e-12, 8.0, 0.3, 1e-3, False, False, 0),  # tiny error: growth limited to 5
    (1e-12, 3.0, 0.3, 1e-3, False, True, 0),  # right after a rejection: no growth
    (0.99, 5.0, 0.3, 1e-3, False, True, 0),  # right after a rejection, a shrink is kept
    (0.5, 5.0, 0.3, 2e-4, True, False, 0),  # the last substep: the frame is done
    (1.0000001, 5.0, 0.3, 1e-3, False, False, 0),  # just above 1 rejects
    (1e9, 5.0, 0.3, 1e-3, False, False, 0),  # huge error: shrink limited to 0.2
    (7.0, 3.0, 0.3, 1e-3, True, True, 2),  # a rejected last substep
    (math.inf, 5.0, 0.3, 1e-3, False, False, 3),  # non-finite: 0.2 and counted
    (math.nan, 8.0, 0.3, 1e-3, False, False, 0),
    (math.nan, 8.0, 0.3, 1e-3, False, False, 40),  # the 41st non-finite rejection gives up
    (2.0, 5.0, 1.0, 1.2e-14, False, False, 0),  # underflow
    (math.inf, 5.0, 1.0, 2e-14, False, False, 0),  # non-finite however small: hand it on
]


@pytest.mark.parametrize("err,q,t,hs,last,just_rejected,nonfinite", CASES)
def test_controller_follows_its_rules(err, q, t, hs, last, just_rejected, nonfinite):
    t_end, proposal, carry = t + 0.01, 4e-4, -1.0
    got = adaptive.substep_control(err, q, t, t_end, hs, proposal, last, just_rejected, nonfinite, carry)
    want = reference(err, q, t, t_end, hs, proposal, last, just_rejected, nonfinite)
    assert got[0] == want[0] and got[1] == want[1] and got[5:] == want[5:]
    assert got[2] == want[2] and got[4] == want[4]
    assert got[3] == pytest.approx(want[3], rel=1e-15)
    factor = got[3] / hs
    assert 0.2 * (1 - 1e-15) <= factor <= 5.0 * (1 + 1e-15)
    if just_rejected and got[0]:
        assert factor <= 1.0


def test_controller_limits_exactly():
    """The factor limits are exact products: 5 hs at err = 0 or tiny, 0.2 hs at a huge or non-finite
    error, hs after a rejection at a tiny error."""
    ctl = adaptive.substep_control
    assert ctl(0.0, 5.0, 0.0, 1.0, 1e-3, 1e-3, False, False, 0, 0.0)[3] == 1e-3 * 5.0
    assert ctl(1e-30, 5.0, 0.0, 1.0, 1e-3, 1e-3, False, False, 0, 0.0)[3] == 1e-3 * 5.0
    assert ctl(1e-30, 5.0, 0.0, 1.0, 1e-3, 1e-3, False, True, 0, 0.0)[3] == 1e-3
    assert ctl(1e30, 5.0, 0.0, 1.0, 1e-3, 1e-3, False, False, 0, 0.0)[3] == 1e-3 * 0.2
    out = ctl(math.nan, 5.0, 0.0, 1.0, 1e-3, 1e-3, False, False, 0, 0.25)
    assert out[:2] == (False, adaptive.GO_ON) and out[3] == 1e-3 * 0.2 and out[4:] == (0.25, True, 1)
    # the carried size survives every substep until the frame is done
    assert ctl(0.5, 5.0, 0.0, 1.0, 1e-3, 1e-3, False, False, 0, 0.25)[4] == 0.25
    # a substep clipped to the frame end carries the larger of the proposal and the next size
    assert ctl(0.5, 5.0, 0.0, 1.0, 1e-6, 1e-3, True, False, 0, 0.25)[4] == 1e-3
    assert ctl(1e-9, 5.0, 0.0, 1.0, 1e-3, 1e-4, True, False, 0, 0.25)[4] == 5e-3


def test_substep_trial_clips_the_last_substep_to_the_frame_end():
    assert adaptive.substep_trial(0.0, 0.01, 0.004) == (0.004, False)
    assert adaptive.substep_trial(0.006, 0.01, 0.004) == (0.01 - 0.006, True)
    assert adaptive.substep_trial(0.006, 0.01, 0.5) == (0.01 - 0.006, True)
    # within 1e-12 of the end counts as reaching it (no sliver substep)
    assert adaptive.substep_trial(0.0, 1.0, 1.0 - 1e-13) == (1.0, True)
    assert adaptive.substep_trial(0.0, 1.0, 1.0 - 1e-11) == (1.0 - 1e-11, False)


def test_poison_marks_the_particles_whose_stage_derivatives_are_not_finite():
    K = np.zeros((4, 2, 3, 5))
    K[2, 1, 0, 3] = np.nan
    K[3, 0, 2, 1] = np.inf
    y1 = np.arange(30.0).reshape(2, 3, 5)
    Y = np.zeros((2, 3, 5))
    adaptive.poison_nonfinite(Y, y1, K, 4)
    bad = ~np.all(np.isfinite(K[:, :, :, :4]), axis=(0, 1, 2))
    want = y1.copy()
    want[:, :, 4] = 0.0  # past n: untouched
    want[:, :, :4][:, :, bad] = np.nan
    np.testing.assert_array_equal(Y, want)
    assert bad.tolist() == [False, True, False, True]


def test_dop853_error_combines_the_two_estimates():
    r5, r3 = 0.3, 2.0
    assert adaptive.dop853_error(r5, r3) == pytest.approx(r5 * r5 / math.sqrt(r5 * r5 + 0.01 * r3 * r3),
                                                          rel=1e-15)
    assert adaptive.dop853_error(0.0, 0.0) == 0.0

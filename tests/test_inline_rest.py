"""The fused step's inline resting path against the event pass it replaces, for each collider that has
one (an axis plane, a solid ball, a solid box as the scene's only collider), and the compiled run's
switch between the two against the per-step path."""

from __future__ import annotations

import numpy as np
import pytest

from particleviz.bench import peer_scenes as sc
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
    """On above 1/16 of the particles resting, off only below 1/32: a count wavering at the threshold
    keeps one variant (each change costs a compiled run a return to Python)."""
    slots = (contact.SPHERE, 0, 0, 0)
    rested = np.zeros(2, np.int64)
    chosen = []
    for count in (10, 70, 60, 40, 70, 30, 40, 60, 70):  # of n = 1000: 1/16 = 62.5, 1/32 = 31.25
        rested[0] = count
        chosen.append(sym.inline_rest_slots(slots, rested, 1000, 16)[0] == contact.SPHERE_REST)
    assert chosen == [False, True, True, True, True, False, False, False, True]
    rested[:] = (500, 0)  # two colliders, or a container: never inline
    two = (contact.SPHERE, contact.PLANE_Z, 0, 0)
    assert sym.inline_rest_slots(two, rested, 1000, 16) == two
    container = (contact.SPHERE_INSIDE, 0, 0, 0)
    assert sym.inline_rest_slots(container, rested, 1000, 16) == container

"""``particleviz bench small``'s hand-written RK4 rope (particleviz.bench.peer_rope) is the scene's physics:
before the rope can reach the ground it ends where particleviz's RK4 ends, to rounding; the bench's
comparison function reports both timings and that difference."""

from __future__ import annotations

import numpy as np

from particleviz.bench import peer_rope, small
from particleviz.scenes import rope


def test_the_hand_written_rope_is_the_scenes_physics_before_contact():
    arrays = peer_rope.rope_arrays(20)
    peer_rope.run(arrays, 1 / 500, 150)
    sim = rope.build(integrator="rk4", links=20)
    sim.run(steps=150)
    assert np.abs(arrays["x"].T - sim.system.positions).max() < 1e-12
    assert np.abs(arrays["v"].T - sim.system.velocities).max() < 1e-10
    assert np.abs(arrays["x"].T - rope.build(links=20).system.positions).max() > 0.1  # it moved


def test_the_hand_written_rope_lands_on_the_ground_and_stays_above_it():
    """Dropped from 0.3 m (every particle free), the loop's ground keeps the rope at z >= 0 and lets it
    come to rest there: the speeds fall below 1 cm/s within 3 s."""
    arrays = peer_rope.rope_arrays(20)
    arrays["x"][2] = 0.3
    arrays["inv_m"][0] = 1 / 0.05
    peer_rope.run(arrays, 1 / 500, 1500)
    assert arrays["x"][2].min() >= 0.0
    assert np.abs(arrays["x"][2]).max() < 1e-3
    assert np.abs(arrays["v"]).max() < 1e-2


def test_the_bench_compares_the_two_in_one_run():
    row = small.hand_written_rk4(repeats=1, steps=200)
    assert row["particleviz_us"] > 0 and row["hand_us"] > 0
    assert row["difference_m"] < 1e-12

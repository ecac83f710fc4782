"""The speed benchmark compares like with like, and its report is produced end to end."""

from __future__ import annotations

import numpy as np

import particleviz as pv
from particleviz.bench import speed


def test_numpy_rain_peer_simulates_the_same_scene():
    for settled in (False, True):
        sim = pv.Simulation(speed.rain_state(5000, settled), "symplectic_euler", speed.H)
        peer = speed.NumpyRain(speed.rain_state(5000, settled), rest_speed=2 * speed.H * abs(speed.G))
        for _ in range(300):
            sim.step()
            peer.step()
        np.testing.assert_allclose(sim.system.positions.T, peer.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sim.system.velocities.T, peer.v, rtol=1e-12, atol=1e-12)


def test_numpy_cloth_peer_simulates_the_same_scene():
    system, springs = speed.make_cloth(12)
    peer = speed.NumpyCloth(*speed.make_cloth(12))
    sim = pv.Simulation(system, "symplectic_euler", speed.H)
    for _ in range(200):
        sim.step()
        peer.step()
    np.testing.assert_allclose(system.positions.T, peer.x, rtol=1e-12, atol=1e-13)


def test_speed_report_end_to_end():
    result = speed.run(quick=True, threads=[1], repeats=1, sinks=False, jit=False, rain_sizes=[3000],
                       cloth_sizes=[8])
    assert [r["state"] for r in result["rain"]] == ["airborne", "settled"]
    assert all(r["numpy_per_s"] > 0 and r["particleviz_per_s"] > 0 for r in result["rain"] + result["cloth"])
    assert result["cloth"][0]["springs"] == 2 * 8 * 7 + 2 * 7 * 7 + 2 * 8 * 6  # structural, shear, bend
    text = speed.markdown(result)
    assert "rain settled (particle-steps) | 3,000 | 1 |" in text and "cloth 8²" in text
    assert result["bandwidth"][1] > 1e8  # bytes/s, a real measurement

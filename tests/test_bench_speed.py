"""The speed benchmark compares like with like, and its report is produced end to end."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz.bench import speed


@pytest.mark.slow  # ~10-13 s: the numpy peer on 10^5 drops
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


# slow: the report end to end and the scene-A rows compile a compiled-run loop per collider and mass
# layout (~70 s with an empty numba cache); the peers' equality tests above stay in the default run
@pytest.mark.slow
def test_speed_report_end_to_end():
    result = speed.run(quick=True, threads=[1], repeats=1, sinks=False, jit=False, rain_sizes=[3000],
                       cloth_sizes=[8], scene_a_sizes=[3000])
    assert [r["state"] for r in result["rain"]] == ["airborne", "settled"]
    assert all(r["numpy_per_s"] > 0 and r["particleviz_per_s"] > 0 for r in result["rain"] + result["cloth"])
    assert result["cloth"][0]["springs"] == 2 * 8 * 7 + 2 * 7 * 7 + 2 * 8 * 6  # structural, shear, bend
    text = speed.markdown(result)
    assert "rain settled (particle-steps) | 3,000 | 1 |" in text and "cloth 8²" in text
    assert result["bandwidth"][1] > 1e8  # bytes/s, a real measurement
    for r in result["rain"]:  # the bound is the same-bytes streaming pass, measured in this run
        assert r["stream_per_s"] > 0
        assert r["bound_fraction"] == r["particleviz_per_s"] / r["stream_per_s"]
    assert "of streaming bound" in text and "| per-particle | sphere | 3,000 | 1 |" in text


def test_streaming_pass_reads_and_writes_the_bytes_of_a_step():
    """The bound's pass touches every x and v component (and the inverse masses) as the step does:
    its result is the formula applied to each of them, checked against numpy."""
    rng = np.random.default_rng(5)
    n = 1000
    Y = rng.normal(size=(2, 3, n))
    inv_mass = 1.0 / rng.uniform(0.5, 1.5, n)
    s, c, h = 1.0 - 1e-6, 1e-6, speed.H
    for masses in (False, True):
        y = Y.copy()
        speed.streaming_pass(y, inv_mass if masses else None)
        v = Y[1] * s + (c * inv_mass if masses else c)
        np.testing.assert_allclose(y[1], v, rtol=1e-15)
        np.testing.assert_allclose(y[0], Y[0] + h * v, rtol=1e-15)
        parallel = Y.copy()
        speed.streaming_pass(parallel, inv_mass if masses else None, parallel=True)
        np.testing.assert_array_equal(parallel, y)
    assert speed.STREAM_BYTES == {False: 96, True: 104}  # 6 doubles read + written; + inv_mass


@pytest.mark.slow
def test_scene_a_rows_are_ratios_of_figures_measured_in_the_same_run():
    rows = speed.bench_scene_a([3000], [1], repeats=1)
    assert [(r["masses"], r["collider"]) for r in rows] == [
        (m, c) for m in ("unit", "per-particle") for c in speed.SCENE_A_COLLIDERS]
    for masses in ("unit", "per-particle"):
        group = [r for r in rows if r["masses"] == masses]
        base = next(r for r in group if r["collider"] == "none")
        assert base["ratio_to_no_collision"] == 1.0 and base["target_ratio"] is None
        for r in group:
            assert r["particleviz_per_s"] > 0 and r["stream_per_s"] > 0
            assert r["ratio_to_no_collision"] == r["particleviz_per_s"] / base["particleviz_per_s"]
            assert r["bound_fraction"] == r["particleviz_per_s"] / r["stream_per_s"]
            assert r["stream_per_s"] == base["stream_per_s"]  # one streaming figure per group
            assert r["stream_bytes"] == (104 if masses == "per-particle" else 96)
        assert {r["collider"]: r["target_ratio"] for r in group if r["target_ratio"]} == speed.SCENE_A_TARGETS
    text = speed.scene_a_markdown(rows)
    assert "| unit | plane | 3,000 | 1 |" in text and "(≥ 0.90)" in text and "(≥ 0.60)" in text


@pytest.mark.slow
def test_scene_a_colliders_hold_the_rain_on_their_surfaces():
    """The sphere and box variants are real contact scenes: after 0.2 s no drop is inside the collider
    and the settled ones still rest on its surface."""
    from particleviz.bench import peer_scenes

    for surface in ("plane", "sphere", "box"):
        state = peer_scenes.rain_state(2000, seed=4, surface=surface)
        sim = peer_scenes.rain_simulation(state, surface)
        settled = state.x[2] == peer_scenes.surface_height(surface, state.x[0], state.x[1])
        sim.run(steps=200)
        x = sim.system.positions
        d = sim.system.colliders[0].signed_distance(x)
        assert d.min() > -1e-9, surface
        assert np.abs(d[settled]).max() < 1e-6, surface


def test_touching_state_touches_exactly_its_share_and_keeps_it():
    """touching_state: the share of drops on the surface is exact, their velocity is tangent to it, and
    through the bench's run (1 + 10 * rounds steps) none of the others lands: the share holds."""
    from particleviz.bench import peer_scenes

    n = 4000
    for surface in ("plane", "sphere", "box"):
        state = peer_scenes.touching_state(n, 0.1, surface, seed=2)
        ground = peer_scenes.surface_height(surface, state.x[0], state.x[1])
        on = np.abs(state.x[2] - ground) < 1e-12
        assert on.sum() == 400
        if surface == "sphere":
            normal = state.x - np.array(peer_scenes.SPHERE_CENTER)[:, None]
            assert np.abs((state.v * normal).sum(axis=0)[on]).max() < 1e-12
        sim = peer_scenes.rain_simulation(state, surface)
        sim.run(steps=1 + 10 * speed.ROUND_ROBIN)
        x = sim.system.positions
        height = x[:, 2] - peer_scenes.surface_height(surface, x[:, 0], x[:, 1])
        assert (height > 0.5).sum() == n - 400  # the falling ones are all still high above
        assert np.abs(height[on]).max() < 1e-9  # the touching ones still on it
    with pytest.raises(ValueError, match="share"):
        peer_scenes.touching_state(10, 1.5, "plane")


@pytest.mark.slow
def test_touching_rows_are_ratios_of_figures_measured_in_the_same_run():
    rows = speed.bench_touching(3000, (0.0, 0.1), [1], repeats=1, steps=3)
    assert [(r["share"], r["collider"]) for r in rows] == [
        (s, c) for s in (0.0, 0.1) for c in speed.SCENE_A_COLLIDERS]
    for share in (0.0, 0.1):
        group = {r["collider"]: r for r in rows if r["share"] == share}
        assert group["none"]["ratio_to_no_collision"] == 1.0
        for r in group.values():
            ratio = r["particleviz_per_s"] / group["none"]["particleviz_per_s"]
            assert r["ratio_to_no_collision"] == pytest.approx(ratio, rel=1e-12)
    text = speed.touching_markdown(rows)
    assert "| 3,000 | 1 | 10 % |" in text and "≥ 0.60" in text

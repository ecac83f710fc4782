"""``particleviz bench peers``: every peer computes particleviz's physics, rows for missing tools say how
to get them, and the quick run end to end writes a table and JSON whose state check is small."""

from __future__ import annotations

import json

import numpy as np
import pytest

import particleviz as pv
from particleviz.bench import peer_numba, peer_scenes, peers
from particleviz.bench.numpy_contact import plane_contact


def _numpy_rain_step(x, v, m, h):
    """Scene A's step as the peers (hand-written numba, Taichi, Warp) compute it, written independently in
    numpy (3, n): symplectic Euler, then the previous contact model's plane z = 0 (the end of the step
    put back on the plane, the velocity reflected there)."""
    g = np.array([0.0, 0.0, peer_scenes.GRAVITY])[:, None]
    v += h * (g + (-peer_scenes.DRAG * v) / m)
    x += h * v
    below = x[2] < 0.0
    into = below & (v[2] < 0.0)
    vn = v[2].copy()
    new_vn = np.where(into, np.where(-vn > peer_scenes.REST_SPEED, -peer_scenes.RESTITUTION * vn, 0.0), vn)
    vt = np.hypot(v[0], v[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        shrink = 1.0 - peer_scenes.FRICTION * (new_vn - vn) / vt
        scale = np.where(into & (vt > 0), np.maximum(0.0, shrink), 1.0)
    x[:2] += h * (scale - 1.0) * v[:2]
    x[2] = np.where(below, 0.0, x[2])
    v[:2] *= scale
    v[2] = new_vn


def test_scene_a_state_is_mid_fall_and_reproducible():
    a, b = peer_scenes.rain_state(5000, seed=3), peer_scenes.rain_state(5000, seed=3)
    np.testing.assert_array_equal(a.x, b.x)
    settled = a.x[2] == 0.0
    assert 0.25 < settled.mean() < 0.35  # SETTLED = 0.3 of the drops rest on the ground
    assert np.all(a.v[2][settled] == 0.0) and np.all(a.v[2][~settled] <= 0.0)
    assert 0.5 <= a.m.min() and a.m.max() <= 1.5
    assert np.all(peer_scenes.rain_state(10, masses=False).m == 1.0)


def _numpy_rain_step_located(x, v, m, h):
    """Scene A's step as particleviz computes it: symplectic Euler, then the plane's contact from the
    independent numpy reference (impacts located in time, sustained contact)."""
    x0, v0 = x.copy(), v.copy()
    g = np.array([0.0, 0.0, peer_scenes.GRAVITY])[:, None]
    v += h * (g + (-peer_scenes.DRAG * v) / m)
    x += h * v
    hit = np.flatnonzero(x[2] < 0.0)
    x[:, hit], v[:, hit] = plane_contact(x0[:, hit], v0[:, hit], x[:, hit], v[:, hit], h, np.zeros(3),
                                         np.array([0.0, 0.0, 1.0]), peer_scenes.RESTITUTION,
                                         peer_scenes.FRICTION, peer_scenes.REST_SPEED)


@pytest.mark.slow  # ~7-10 s: 10^5 drops through three implementations
def test_particleviz_rain_and_numba_reference_match_an_independent_numpy_step():
    """The numba peer computes the previous contact model to round-off; particleviz its own (the peers'
    end-of-step reflection differs from a located impact by up to the step's travel), each against its
    own numpy step; particles that never touch the ground agree between all three."""
    state = peer_scenes.rain_state(4000, seed=2)
    sim = peer_scenes.rain_simulation(state)
    ref = peer_numba.NumbaRain(1)
    ref.load(state)
    x, v = state.x.copy(), state.v.copy()
    xl, vl = state.x.copy(), state.v.copy()
    airborne = np.ones(state.n, bool)
    for _ in range(300):  # 0.3 s: falling drops land and bounce, settled ones slide and stop
        _numpy_rain_step(x, v, state.m, peer_scenes.RAIN_DT)
        _numpy_rain_step_located(xl, vl, state.m, peer_scenes.RAIN_DT)
        airborne &= x[2] > 0.0
    sim.run(steps=300)
    ref.run(300)
    rx, rv = ref.result()
    assert np.count_nonzero(x[2] == 0.0) > 0.3 * state.n  # contact really happened
    np.testing.assert_allclose(rx, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rv, v, rtol=0, atol=1e-11)
    # the reference's kick rounds apart from the kernel's; sliding contact carries it (tests/test_kernels)
    np.testing.assert_allclose(sim.system.positions.T, xl, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim.system.velocities.T, vl, rtol=0, atol=1e-9)
    assert airborne.sum() > 0.2 * state.n  # 1109 of the 4000
    np.testing.assert_allclose(sim.system.positions[airborne], rx.T[airborne], rtol=0, atol=1e-12)


def test_numba_cloth_reference_matches_particleviz_and_a_numpy_step():
    state = peer_scenes.cloth_state(10, seed=1)
    sim = peer_scenes.cloth_simulation(state)
    ref = peer_numba.NumbaCloth(1)
    ref.load(state)
    x, v = state.x.copy(), state.v.copy()
    i, j = state.pairs.T
    free = state.free
    h = peer_scenes.CLOTH_DT
    for _ in range(100):  # Witkin's damped spring in numpy, scattered with bincount
        dx, dv = x[:, i] - x[:, j], v[:, i] - v[:, j]
        length = np.sqrt((dx * dx).sum(axis=0))
        c = -(peer_scenes.CLOTH_KS * (length - state.rest) + peer_scenes.CLOTH_KD * (dv * dx).sum(axis=0)
              / length) / length
        f = np.stack([np.bincount(i, dx[d] * c, minlength=state.n)
                      - np.bincount(j, dx[d] * c, minlength=state.n) for d in range(3)])
        f[2] += peer_scenes.CLOTH_MASS * peer_scenes.GRAVITY
        v += h * free * f / peer_scenes.CLOTH_MASS
        x += h * free * v
    sim.run(steps=100)
    ref.run(100)
    assert np.abs(x - state.x).max() > 1e-4  # the springs moved the cloth
    np.testing.assert_array_equal(x[:, state.pinned], state.x[:, state.pinned])
    np.testing.assert_allclose(sim.system.positions.T, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.result()[0], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.result()[1], v, rtol=0, atol=1e-9)


def test_csr_lists_every_spring_at_both_ends_in_order():
    pairs = np.array([[0, 1], [1, 2], [0, 2], [3, 1]])
    ptr, nbr, spr = peer_scenes.csr(4, pairs)
    assert ptr.tolist() == [0, 2, 5, 7, 8]
    assert list(zip(nbr.tolist(), spr.tolist(), strict=True)) == [
        (1, 0), (2, 2), (0, 0), (2, 1), (3, 3), (1, 1), (0, 2), (1, 3)]


def test_missing_and_single_threaded_tools_get_rows_that_say_why(monkeypatch):
    monkeypatch.setattr(peers, "installed", lambda tool: tool != "taichi")
    result = peers.run(quick=True, threads=[2], tools=["taichi", "warp"])  # nothing to spawn
    rows = {r["tool"]: r for r in result["rows"]}
    assert rows["taichi"]["status"] == "missing"
    assert "pip install 'particleviz[peers]'" in rows["taichi"]["message"]
    assert rows["warp"]["status"] == "unsupported" and "1 thread" in rows["warp"]["message"]
    text = peers.markdown(result)
    assert "taichi not installed: pip install 'particleviz[peers]'" in text
    assert "| Warp (CPU, f64) | — | — |" in text


@pytest.mark.slow  # the whole quick bench (~7 s); the equality of the peers' scenes is tested above
def test_peers_quick_end_to_end(tmp_path):
    """Every installed tool runs in its own process; the JSON read back says each computed the same
    physics as particleviz (same initial state, same steps) to round-off."""
    assert peers.main(["--quick", "--threads", "1", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "peers.json").read_text())
    assert (tmp_path / "peers.md").read_text().startswith("| tool |")
    rows = result["rows"]
    assert {(r["scene"], r["tool"]) for r in rows} == {(s, t) for s in peers.SCENES for t in peers.TOOLS}
    for r in rows:
        if r["tool"] in ("particleviz", "numba"):
            assert r["status"] == "ok", r
        if r["status"] == "ok":
            assert r["rate"] > 0 and r["seconds_per_step"] > 0 and r["rate_per_cpu_s"] > 0
            assert 0.0 < r["cores_used"] < 1.5  # one thread asked for: about one core, never two
            units = r["size"] if r["scene"] == "rain" else peer_scenes.cloth_state(r["size"]).springs
            assert r["units"] == units
            if r["scene"] == "rain" and r["tool"] != "particleviz":
                # the peers reflect a drop at the end of the step it lands in (the previous contact model);
                # particleviz locates the impact in the step: they differ by part of a step's travel
                # (measured 2.5e-3 m) on the drops that land during the check, round-off elsewhere
                assert r["max_dx"] < 2e-2, r
            else:
                assert r["max_dx"] < 1e-9 and r["max_dv"] < 1e-8, r  # same physics, round-off only
        else:
            assert r["status"] == "missing" and "pip install" in r["message"], r
    particleviz_rain = next(r for r in rows if r["tool"] == "particleviz" and r["scene"] == "rain")
    assert particleviz_rain["max_dx"] == 0.0  # the reference against itself
    assert result["versions"]["particleviz"] == pv.__version__


def test_peers_cli_rejects_bad_arguments(capsys):
    for argv in (["--tools", "numba,torch"], ["--threads", "one"], ["--rounds", "0"]):
        with pytest.raises(SystemExit) as exc:
            peers.main(argv)
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown tool(s) torch" in err and "--threads must be" in err and "--rounds must be >= 1" in err


def test_bench_dispatch_lists_and_runs_peers(capsys):
    from particleviz import bench

    assert bench.main(["--help"]) == 0
    assert "peers" in capsys.readouterr().out
    assert bench.main(["peers", "--help"]) == 0
    assert "--quick" in capsys.readouterr().out

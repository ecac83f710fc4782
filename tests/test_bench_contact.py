"""``particleviz bench contact``: its quick form runs and prints every section, and its analytic
references agree with independent numerical integrations (scipy) of the same mechanics.

The issue's physics targets are not asserted here: the contact model is being rewritten, and the bench
only measures it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from particleviz.bench import contact

G = contact.G


@pytest.mark.slow  # every integrator and collider once: its compiles make it ~60 s cold
def test_quick_form_runs_through_main_and_prints_every_section(tmp_path, capsys):
    from particleviz.bench import BENCHMARKS, main

    assert BENCHMARKS["contact"] == "contact"
    assert main(["contact", "--quick", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    for title in ("== bounce: ball from h0", "== bounce sweep: plane", "== near:", "== gas:", "== bowl:",
                  "== bowl sweep: rk4", "rk4 fitted order", "== leave:", "== cloth:",
                  "== peer: ball on a plane", "== peer: bowl", "fastest to apex err", "total wall time"):
        assert title in text, title
    for name in contact.integrators():
        assert f"\n{name} " in text, name
    assert "PASS" in text or "FAIL" in text
    assert (tmp_path / "contact.json").stat().st_size > 0
    assert (tmp_path / "contact_bounce.png").stat().st_size > 0
    assert (tmp_path / "contact_bowl.png").stat().st_size > 0


def test_unknown_section_is_an_error():
    with pytest.raises(SystemExit):
        contact.main(["--sections", "nope"])


@pytest.mark.parametrize("theta0_deg", [10.0, 80.0, 150.0])
def test_bowl_period_matches_the_integrated_pendulum(theta0_deg):
    # theta'' = -(g/R) sin theta from rest at theta0: a quarter period is the first time theta = 0
    R, th0 = 0.7, math.radians(theta0_deg)

    def bottom(t, y):
        return y[0]

    bottom.terminal, bottom.direction = True, -1
    sol = solve_ivp(lambda t, y: [y[1], -G / R * math.sin(y[0])], (0.0, 100.0), [th0, 0.0],
                    method="DOP853", rtol=1e-12, atol=1e-12, events=bottom)
    assert 4.0 * sol.t_events[0][0] == pytest.approx(contact.bowl_period(th0, R), rel=1e-9)
    # and the small-amplitude limit
    assert contact.bowl_period(1e-4, R) == pytest.approx(2 * math.pi * math.sqrt(R / G), rel=1e-8)


@pytest.mark.parametrize("theta0_deg, R", [(10.0, 1.0), (30.0, 0.5), (1.0, 2.0)])
def test_leave_sphere_crossing_matches_integrated_slide_and_flight(theta0_deg, R):
    # slide: theta'' = (g/R) sin theta while the normal force m (g cos theta - R theta'^2) is > 0
    th0, level = math.radians(theta0_deg), -0.5 * R

    def leaves(t, y):
        return G * math.cos(y[0]) - R * y[1] ** 2

    leaves.terminal, leaves.direction = True, -1
    slide = solve_ivp(lambda t, y: [y[1], G / R * math.sin(y[0])], (0.0, 100.0), [th0, 0.0],
                      method="DOP853", rtol=1e-12, atol=1e-12, events=leaves)
    th, om = slide.y_events[0][0]
    assert math.cos(th) == pytest.approx(2.0 / 3.0 * math.cos(th0), rel=1e-9)
    x, v = contact.leave_sphere_departure(th0, R)
    np.testing.assert_allclose(x, [R * math.sin(th), 0.0, R * math.cos(th)], atol=1e-9 * R)
    np.testing.assert_allclose(v, [R * om * math.cos(th), 0.0, -R * om * math.sin(th)], atol=1e-9)

    # flight: free fall from the departure state (integrated, not the closed form) to z = level
    def below(t, y):
        return y[1] - level

    below.terminal, below.direction = True, -1
    y0 = [R * math.sin(th), R * math.cos(th), R * om * math.cos(th), -R * om * math.sin(th)]
    flight = solve_ivp(lambda t, y: [y[2], y[3], 0.0, -G], (0.0, 100.0), y0, method="DOP853", rtol=1e-12,
                       atol=1e-12, events=below)
    want = flight.y_events[0][0][0]
    assert contact.leave_sphere_crossing(th0, level, R) == pytest.approx(want, abs=1e-9 * R)


@pytest.mark.parametrize("e", [1.0, 0.8, 0.5])
def test_apex_heights_and_times_match_an_event_integration(e):
    def hit(t, y):
        return y[0]

    hit.terminal, hit.direction = True, -1
    t, y, heights, times = 0.0, [1.0, 0.0], [], []
    for _ in range(6):
        sol = solve_ivp(lambda t, y: [y[1], -G], (t, t + 10.0), y, rtol=1e-12, atol=1e-12, events=hit)
        t = float(sol.t_events[0][0])
        y = [0.0, -e * float(sol.y_events[0][0][1])]
        heights.append(y[1] ** 2 / (2 * G))
        times.append(t + y[1] / G)
    np.testing.assert_allclose(contact.apex_heights(e, 6), heights, rtol=1e-9)
    np.testing.assert_allclose(contact.apex_times(e, 6), times, rtol=1e-9)


def test_parabola_crossing_and_hermite_root():
    t = contact.parabola_crossing(2.0, 1.5, -0.5)
    assert 2.0 + 1.5 * t - 0.5 * G * t * t == pytest.approx(-0.5, abs=1e-12)
    assert t > 0
    assert contact.parabola_crossing(0.0, 0.0, 1.0) is None

    # a cubic through the data is its own Hermite interpolant: the root is the cubic's
    def p(s):
        return (s - 0.3) * (s + 1.0) * (s + 2.0)

    def dp(s):
        return (s + 1.0) * (s + 2.0) + (s - 0.3) * (2 * s + 3.0)

    assert contact.hermite_root(p(0.0), dp(0.0), p(1.0), dp(1.0), 1.0) == pytest.approx(0.3, abs=1e-14)
    h = 1e-3  # and scaled to a step
    q = lambda s: p(s / h)  # noqa: E731
    root = contact.hermite_root(q(0.0), dp(0.0) / h, q(h), dp(1.0) / h, h)
    assert root == pytest.approx(0.3 * h, rel=1e-12)


def test_fitted_order_of_a_power_law():
    dts = [4e-3, 2e-3, 1e-3]
    assert contact.fitted_order(dts, [3.0 * d**4 for d in dts]) == pytest.approx(4.0)
    assert math.isnan(contact.fitted_order(dts, [0.0, 0.0, 1e-9]))


def test_scipy_peers_on_their_own_equations():
    ball = contact.scipy_bounce(0.8, 1e-6, bounces=5)
    assert ball["max_rel_err"] < 1e-9  # the flight is a polynomial, the event located to round-off
    bowl = contact.scipy_bowl(1e-10, periods=1.0)
    assert bowl["energy_err"] < 1e-7
    assert contact.scipy_bowl(1e-3, periods=1.0)["energy_err"] > bowl["energy_err"]


def test_measurements_return_plain_numbers():
    r = contact.bounce_apexes("rk4", "plane", 1.0, 2e-3, bounces=1, timing=True)
    assert {"max_rel_err", "energy_gain", "found", "wall_s", "warmup_s", "same_as_run"} <= set(r)
    r = contact.near_surface_rebound("verlet", "sphere", 1e-12)
    assert {"vz", "rel_err", "z_err", "inside"} <= set(r)
    r = contact.elastic_gas("symplectic_euler", "box", 100.0, duration=0.01, n=5)
    assert r["steps"] == 10 and math.isfinite(r["ke_dev"])
    r = contact.leave_sphere("rk4", 2e-3)
    assert r["x_true"] == pytest.approx(contact.leave_sphere_crossing(math.radians(10.0), -0.5))
    r = contact.cloth_drop("implicit_euler", "box", 1 / 30, duration=0.1)
    assert r["e0"] > 0 and r["steps"] == 3

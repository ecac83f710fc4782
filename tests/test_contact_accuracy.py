"""Contact against analytic answers: the targets of issue 19, through the measurements of
``particleviz bench contact`` (each an independent closed form: apexes of a ballistic flight, a
rebound at e v, kinetic energy of an elastic gas, the pendulum period with its elliptic integral, the
departure from a sphere at (2/3) R cos theta0 and the parabola after it).

The default run takes short forms (fewer bounces, periods, particles); the full forms are marked slow.
"""

from __future__ import annotations

import pytest

from particleviz.bench import contact as bench

SHAPES = ("plane", "sphere", "box")


SLOW = pytest.mark.slow


@pytest.mark.parametrize("kind", SHAPES)
@pytest.mark.parametrize("integrator,apex_tol", [("rk4", 1e-6), ("symplectic_euler", None),
                                                 pytest.param("verlet", 1e-3, marks=SLOW),
                                                 pytest.param("midpoint", 1e-6, marks=SLOW),
                                                 pytest.param("rk45", 1e-6, marks=SLOW),
                                                 pytest.param("implicit_euler", None, marks=SLOW)])
def test_elastic_ball_keeps_its_apexes_and_never_gains(kind, integrator, apex_tol):
    r = bench.bounce_apexes(integrator, kind, 1.0, 1e-3, bounces=4)
    assert r["found"] == 4  # no bounce lost (the old model stuck on the second impact on curved tops)
    if apex_tol is not None:
        assert r["max_rel_err"] <= apex_tol  # measured 5e-15 (plane, box) to 1e-12 (sphere)
    assert r["energy_gain"] <= 1e-6  # never more than 1e-6 m g h0 above the start


@pytest.mark.parametrize("kind", SHAPES)
@pytest.mark.parametrize("gap", [0.0, 1e-12, 0.5e-9])
@pytest.mark.parametrize("integrator", ["rk4", "symplectic_euler", pytest.param("verlet", marks=SLOW)])
def test_an_impact_starting_at_the_surface_rebounds_at_e_v(kind, gap, integrator):
    r = bench.near_surface_rebound(integrator, kind, gap)
    assert r["rel_err"] <= 1e-6  # measured 0 to 1.2e-15


@pytest.mark.parametrize("kind", ["sphere", "box"])
@pytest.mark.parametrize("speed", [10.0, 1000.0])
@pytest.mark.parametrize("integrator", ["rk4", "symplectic_euler", pytest.param("verlet", marks=SLOW),
                                        pytest.param("rk45", marks=SLOW)])
def test_an_elastic_gas_keeps_its_kinetic_energy_and_stays_inside(kind, speed, integrator):
    r = bench.elastic_gas(integrator, kind, speed, duration=0.2, n=40)
    assert r["ke_dev"] <= 1e-9  # measured <= 4e-13 (the old model lost 99.95 % at 1000 m/s)
    assert r["outside"] == 0


def test_frictionless_bowl_keeps_energy_and_period_at_high_order():
    """80 deg in a bowl of R = 1 m: energy within 1e-6 m g R and the period within 1e-6 of
    4 sqrt(R/g) K(sin^2(theta0/2)) under rk4 at 1 ms; the error falls at order >= 3 with dt."""
    r = bench.bowl_swing("rk4", 1e-3, periods=2.0)
    assert r["energy_err"] <= 1e-6 and r["period_err"] <= 1e-6  # measured 3e-12 / 5e-12 over 10 periods
    coarse = bench.bowl_swing("rk4", 8e-3, periods=2.0)
    fine = bench.bowl_swing("rk4", 4e-3, periods=2.0)
    assert coarse["energy_err"] / fine["energy_err"] >= 2.0 ** 3


@pytest.mark.parametrize("integrator,dt,tol", [("rk4", 1e-3, 1e-6),
                                               pytest.param("verlet", 1e-3, 5e-6, marks=SLOW)])
def test_the_flight_after_leaving_a_sphere_follows_the_analytic_departure(integrator, dt, tol):
    """Departure at (2/3) R cos theta0 with v^2 = 2 g R (cos theta0 - cos theta_d), then a parabola:
    where it crosses z = -R/2 (the issue asks 1e-6 R under rk4 and 5e-6 R under verlet at 1e-4 s;
    at 1 ms they measure 1.0e-7 R and 1.8e-6 R)."""
    assert bench.leave_sphere(integrator, dt)["err_R"] <= tol


@pytest.mark.parametrize("kind", ["sphere", "box"])
@pytest.mark.parametrize("dt", [1 / 30, pytest.param(1 / 60, marks=SLOW)])
def test_a_cloth_onto_a_collider_under_implicit_euler_gains_no_energy(kind, dt):
    r = bench.cloth_drop("implicit_euler", kind, dt, duration=1.0)
    assert r["stable"] and r["peak_ratio"] <= 1.01  # measured 1.0 (before: up to 26x at 1/30 s)


@pytest.mark.slow
@pytest.mark.parametrize("kind", SHAPES)
@pytest.mark.parametrize("integrator,apex_tol", [("rk4", 1e-6), ("verlet", 1e-3), ("dop853", 1e-6)])
def test_twenty_elastic_bounces(kind, integrator, apex_tol):
    r = bench.bounce_apexes(integrator, kind, 1.0, 1e-3, bounces=20)
    assert r["found"] == 20 and r["max_rel_err"] <= apex_tol and r["energy_gain"] <= 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sphere", "box"])
@pytest.mark.parametrize("speed", [10.0, 100.0, 1000.0])
@pytest.mark.parametrize("integrator", ["euler", "midpoint", "rk23", "dop853", "implicit_euler"])
def test_the_elastic_gas_for_two_seconds(kind, speed, integrator):
    r = bench.elastic_gas(integrator, kind, speed, duration=2.0, n=200)
    assert r["ke_dev"] <= 1e-9 and r["outside"] == 0


@pytest.mark.slow
def test_ten_periods_in_the_bowl():
    r = bench.bowl_swing("rk4", 1e-3, periods=10.0)
    assert r["energy_err"] <= 1e-6 and r["period_err"] <= 1e-6

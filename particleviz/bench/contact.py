"""Contact: work against error with colliders, for every integrator, against analytic answers (issue 19).

    particleviz bench contact [--quick] [--out DIR] [--sections a,b] [--integrators a,b]

Only the public API is used (``ParticleSystem``, ``Simulation``, ``Plane``/``Sphere``/``Box``), so the
bench measures whichever contact model is in the tree. The reference answers are computed here, from
the mechanics, never from the code under test:

- ``bounce``: a ball dropped from h0 = 1 m onto a plane (z = 0), the pole of a solid sphere (R = 1) and
  the top of a solid box, e = 1 and e = 0.8, 20 bounces. Gravity is constant, so apex k is exactly
  e^(2k) h0 above the contact height, and the flight between two steps is an exact parabola: the apex is
  z + v_z^2 / (2 g) at the step before v_z turns negative. Reported: the largest apex error relative to
  its own analytic apex (and relative to h0), the largest rise of E = m|v|^2/2 + m g z above its start
  relative to m g h0, force evaluations and the wall time of ``Simulation.run`` after a warm-up (the
  compile of the warm-up is reported separately). A dt sweep (4e-3 .. 5e-4 s) on the plane gives work
  against error.
- ``near``: a ball 0, 1e-12 m and 0.5e-9 m above a plane / sphere top / box top moving in at 3 m/s,
  e = 0.5, no gravity: after one step the rebound speed must be e v and the height e v (h - d / v).
- ``gas``: 200 particles, no gravity, e = 1, in a spherical (R = 1) and a box ([-1, 1]^3) container at
  10, 100 and 1000 m/s: the largest relative kinetic energy deviation over every step and the particles
  ever found outside (by more than 1e-9 m).
- ``bowl``: a frictionless bead in a spherical bowl (R = 1) released from rest at 80 degrees: energy
  error over 10 periods relative to m g R, the period from the zero crossings of x (located on each
  step's cubic Hermite interpolant) against T = 4 sqrt(R/g) K(sin^2(theta0/2)), and rk4's order from
  a dt sweep.
- ``leave``: a frictionless particle released from rest at 10 degrees from the top of a solid sphere
  (R = 1) leaves at cos theta_d = (2/3) cos theta0 with v_d^2 = g R cos theta_d, then flies a parabola:
  the x where it crosses z = -R/2 (exact from the last state above it, the flight being a parabola)
  against the analytic one, relative to R.
- ``cloth``: a 12 x 12 cloth (0.9 m, structural + shear springs, 1500 N/m, two pinned corners) falling
  onto a sphere and onto a box over the ground: the peak total energy over its start, implicit Euler at
  1/30, 1/60, 1/120 s and every integrator at 2.5e-4 s (below each explicit method's stability limit
  on this cloth; at 1 ms symplectic Euler and Verlet blow up on it before any contact).
- ``peer``: scipy ``solve_ivp`` (RK45, DOP853) on the same equations at several rtol: the ball with a
  terminal event (direction -1) and restarts, the bowl as the particle with its constraint force
  lambda n (CONTACT.md section 3). Time against apex error / energy error beside particleviz's, and who
  reaches apex error 1e-8 first.

Every measurement is a plain function returning a dict (``bounce_apexes``, ``near_surface_rebound``,
``elastic_gas``, ``bowl_swing``, ``leave_sphere``, ``cloth_drop``, ``scipy_bounce``, ``scipy_bowl``).
``main`` prints one table per section with the issue's target beside each figure and PASS/FAIL against
it ("-" where the issue sets none); a measurement that raises is printed as ERROR and the run goes on.
With ``--out DIR`` it writes ``contact.json`` and the plots ``contact_bounce.png`` and
``contact_bowl.png``. The exit status is 0 whatever the targets say (a measuring tool, not a test).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import particleviz as pv

G = 9.81
H0 = 1.0
KINDS = ("plane", "sphere", "box")
#: every registered integrator, in the order the tables print them
ORDER = ["euler", "symplectic_euler", "midpoint", "verlet", "rk4", "implicit_euler", "rk23", "rk45",
         "dop853"]
SWEEP_DT = (2e-2, 1e-2, 4e-3, 2e-3, 1e-3, 5e-4)
#: normal speed (m/s) below which the ball may count as resting: below the 20th impact at e = 0.8
#: (sqrt(2 g h0) e^19 = 0.064 m/s) at every dt of the sweep (the default 2 g dt is 0.078 m/s at 4 ms)
BALL_REST_SPEED = 1e-3
CONTACT_HEIGHT = {"plane": 0.0, "sphere": 1.0, "box": 0.0}
INSIDE_TOL = 1e-9

# the targets
T_APEX_RK4 = 1e-6
T_APEX_VERLET = 1e-3
T_GAIN = 1e-6
T_NEAR = 1e-6
T_GAS = 1e-9
T_BOWL_ENERGY = 1e-6
T_BOWL_PERIOD = 1e-6
T_BOWL_ORDER = 3.0
T_LEAVE_RK4 = 1e-6
T_LEAVE_VERLET = 5e-6
T_CLOTH = 1.01
PEER_TARGET = 1e-8
#: the cloth's step for every integrator but implicit Euler's frame-sized ones: below each explicit
#: method's stability limit on it (the advisor: 3.3e-4 s for euler, 8.1e-4 s for symplectic Euler)
CLOTH_EXPLICIT_DT = 2.5e-4


def integrators() -> list[str]:
    """Every registered integrator name, the known ones in ``ORDER`` first."""
    names = list(pv.integrators.INTEGRATORS)
    return [n for n in ORDER if n in names] + sorted(n for n in names if n not in ORDER)


# ---------------------------------------------------------------------- analytic references
def apex_heights(e: float, bounces: int, h0: float = H0) -> np.ndarray:
    """Apex k = 1..bounces above the contact height under constant gravity: e^(2k) h0 (m)."""
    return h0 * e ** (2.0 * np.arange(1, bounces + 1))


def apex_times(e: float, bounces: int, h0: float = H0, g: float = G) -> np.ndarray:
    """Times (s) of apex k = 1..bounces for a drop from rest at h0: t_fall (1 + 2 sum_{j<k} e^j + e^k)."""
    tf = math.sqrt(2.0 * h0 / g)
    k = np.arange(1, bounces + 1)
    # impact j at tf (1 + 2 (e + ... + e^(j-1))); apex k at impact k plus e^k tf
    flights = np.array([2.0 * sum(e**j for j in range(1, kk)) for kk in k])
    return tf * (1.0 + flights + e**k)


def bowl_period(theta0: float, R: float = 1.0, g: float = G) -> float:
    """Period (s) of a bead in a frictionless spherical bowl of radius R (a pendulum of length R)
    released from rest at theta0 (rad) from the bottom: 4 sqrt(R/g) K(m), m = sin^2(theta0/2)."""
    from scipy.special import ellipk

    return 4.0 * math.sqrt(R / g) * float(ellipk(math.sin(theta0 / 2.0) ** 2))


def leave_sphere_departure(theta0: float, R: float = 1.0, g: float = G) -> tuple[np.ndarray, np.ndarray]:
    """Where and how fast a frictionless particle released from rest at theta0 from the top of a solid
    sphere (centre 0, in the x-z plane) leaves it: cos theta_d = (2/3) cos theta0,
    v_d^2 = 2 g R (cos theta0 - cos theta_d) = g R cos theta_d. Returns (position, velocity)."""
    c = 2.0 / 3.0 * math.cos(theta0)
    s = math.sqrt(1.0 - c * c)
    vd = math.sqrt(2.0 * g * R * (math.cos(theta0) - c))
    return np.array([R * s, 0.0, R * c]), np.array([vd * c, 0.0, -vd * s])


def leave_sphere_crossing(theta0: float, level: float, R: float = 1.0, g: float = G) -> float:
    """x (m) at which the particle of :func:`leave_sphere_departure` crosses the height ``level`` on its
    parabola after leaving the sphere."""
    x, v = leave_sphere_departure(theta0, R, g)
    # z(t) = z_d + v_z t - g t^2 / 2 = level, the positive root
    a, b, c = -0.5 * g, v[2], x[2] - level
    t = (-b - math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return float(x[0] + v[0] * t)


def parabola_crossing(z: float, vz: float, level: float, g: float = G) -> float | None:
    """Time t >= 0 at which z + vz t - g t^2 / 2 first reaches ``level`` from above (None if never)."""
    c = z - level
    disc = vz * vz + 2.0 * g * c
    if disc < 0:
        return None
    return (vz + math.sqrt(disc)) / g


def hermite_root(x0: float, v0: float, x1: float, v1: float, h: float) -> float:
    """Root in [0, h] of the cubic Hermite interpolant of (x0, v0) -> (x1, v1), where x0, x1 have
    opposite signs (bisection then Newton; the interpolant is the step's own 3rd-order path)."""

    def p(s: float) -> tuple[float, float]:
        u = s / h
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
        d00, d10, d01, d11 = 6 * u**2 - 6 * u, 3 * u**2 - 4 * u + 1, -6 * u**2 + 6 * u, 3 * u**2 - 2 * u
        val = h00 * x0 + h10 * h * v0 + h01 * x1 + h11 * h * v1
        der = (d00 * x0 + d01 * x1) / h + d10 * v0 + d11 * v1
        return val, der

    lo, hi = 0.0, h
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if (p(mid)[0] > 0) == (x0 > 0):
            lo = mid
        else:
            hi = mid
    s = 0.5 * (lo + hi)
    for _ in range(4):
        val, der = p(s)
        if der == 0:
            break
        s = min(max(s - val / der, 0.0), h)
    return s


# ---------------------------------------------------------------------- scenes
def collider(kind: str, e: float, mu: float = 0.0):
    """The solid collider whose top is at ``CONTACT_HEIGHT[kind]`` above the origin (x = y = 0)."""
    if kind == "plane":
        return pv.Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), restitution=e, friction=mu)
    if kind == "sphere":
        return pv.Sphere(center=(0.0, 0.0, 0.0), radius=1.0, restitution=e, friction=mu)
    if kind == "box":
        return pv.Box(lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 0.0), restitution=e, friction=mu)
    raise ValueError(f"collider kind must be one of {', '.join(KINDS)}, got {kind!r}")


def ball_sim(integrator: str, kind: str, e: float, dt: float, h0: float = H0,
             rest_speed: float | None = BALL_REST_SPEED) -> pv.Simulation:
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, CONTACT_HEIGHT[kind] + h0]]), masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_collider(collider(kind, e))
    return pv.Simulation(s, integrator, dt=dt, rest_speed=rest_speed, name=f"ball on {kind}")


def timed(build: Callable[[], pv.Simulation], steps: int, warm_steps: int = 50) -> dict:
    """Wall time (s) of ``build().run(steps=steps)``, after a warm-up run of a fresh copy of the scene
    (so numba's compile is not in it; the warm-up's own time is reported as ``warmup_s``)."""
    t0 = time.perf_counter()
    build().run(steps=min(warm_steps, steps))
    warm = time.perf_counter() - t0
    sim = build()
    f0 = sim.system.force_evaluations
    t0 = time.perf_counter()
    sim.run(steps=steps)
    return {"wall_s": time.perf_counter() - t0, "warmup_s": warm,
            "force_evals": sim.system.force_evaluations - f0, "final": sim.system.positions.copy()}


# ---------------------------------------------------------------------- 1. bouncing ball
def bounce_apexes(integrator: str, kind: str, e: float, dt: float, bounces: int = 20, h0: float = H0,
                  timing: bool = False, rest_speed: float | None = BALL_REST_SPEED) -> dict:
    """Drop a ball from h0 above ``kind``'s top and measure its first ``bounces`` apexes (see module doc).

    Returns ``apexes`` (m above the contact height, as found), ``expected``, ``found`` (how many),
    ``max_rel_err`` (largest |apex - e^(2k) h0| / (e^(2k) h0); inf when apexes are missing),
    ``found_err`` (the same over the apexes found), ``max_err_h0`` (over h0), ``energy_gain``
    (max_t E(t) - E(0), over m g h0), ``steps``, ``force_evals``; with ``timing`` also ``wall_s`` /
    ``warmup_s`` of the same number of steps by ``Simulation.run`` and ``same_as_run`` (its final
    position equals the step loop's).
    """
    sim = ball_sim(integrator, kind, e, dt, h0, rest_speed)
    s = sim.system
    zc = CONTACT_HEIGHT[kind]
    expected = apex_heights(e, bounces, h0)
    t_end = apex_times(e, bounces, h0)[-1] + 0.5 * math.sqrt(2.0 * h0 * e ** (2 * bounces) / G) + 5 * dt
    max_steps = int(math.ceil(t_end / dt))
    m = float(s.masses[0])
    x = s.positions[0]
    v = s.velocities[0]
    e0 = m * (0.5 * float(v @ v) + G * x[2])
    gain = 0.0
    apexes: list[float] = []
    zp, vp = float(x[2]), float(v[2])
    steps = 0
    with np.errstate(all="ignore"):
        while steps < max_steps and len(apexes) < bounces:
            sim.step()
            steps += 1
            x = s.positions[0]
            v = s.velocities[0]
            z, vz = float(x[2]), float(v[2])
            gain = max(gain, m * (0.5 * float(v @ v) + G * z) - e0)
            if vp > 0.0 and vz <= 0.0:
                apexes.append(zp + vp * vp / (2.0 * G) - zc)
            zp, vp = z, vz
    a = np.array(apexes)
    k = len(a)
    err = np.abs(a - expected[:k])
    out = {
        "integrator": integrator, "kind": kind, "e": e, "dt": dt, "bounces": bounces,
        "apexes": a.tolist(), "expected": expected.tolist(), "found": k,
        "found_err": float(np.max(err / expected[:k])) if k else math.inf,
        "max_rel_err": float(np.max(err / expected[:k])) if k == bounces else math.inf,
        "max_err_h0": float(np.max(err) / h0) if k == bounces else math.inf,
        "energy_gain": gain / (m * G * h0),
        "steps": steps,
        "force_evals": s.force_evaluations,
    }
    if timing:
        t = timed(lambda: ball_sim(integrator, kind, e, dt, h0, rest_speed), steps)
        out.update(wall_s=t["wall_s"], warmup_s=t["warmup_s"],
                   same_as_run=bool(np.array_equal(t["final"], s.positions)))
    return out


# ---------------------------------------------------------------------- 2. impacts near the surface
def near_surface_rebound(integrator: str, kind: str, gap: float, speed: float = 3.0, e: float = 0.5,
                         dt: float = 1e-3) -> dict:
    """A ball ``gap`` m above ``kind``'s top moving straight in at ``speed``, no gravity: one step.

    Exact answer: it reaches the surface at tau = gap / speed and leaves at e * speed, so after the step
    v_z = e * speed and z = top + e * speed * (dt - tau). Returns ``vz``, ``rel_err`` (|vz - e v| / (e v)),
    ``z_err`` (|z - exact| in m) and ``inside`` (below the top by more than 1e-9 m).
    """
    top = CONTACT_HEIGHT[kind]
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, top + gap]]), velocities=np.array([[0.0, 0.0, -speed]]))
    s.add_collider(collider(kind, e))
    sim = pv.Simulation(s, integrator, dt=dt)
    sim.step()
    vz, z = float(s.velocities[0, 2]), float(s.positions[0, 2])
    want_z = top + e * speed * (dt - gap / speed)
    return {"integrator": integrator, "kind": kind, "gap": gap, "vz": vz, "want_vz": e * speed,
            "rel_err": abs(vz - e * speed) / (e * speed), "z_err": abs(z - want_z),
            "inside": bool(z < top - INSIDE_TOL)}


# ---------------------------------------------------------------------- 3. elastic gas
def elastic_gas(integrator: str, kind: str, speed: float, dt: float = 1e-3, duration: float = 2.0,
                n: int = 200, seed: int = 0) -> dict:
    """``n`` particles at ``speed`` (random directions) in a frictionless e = 1 container, no gravity:
    ``sphere`` (R = 1, centre 0) or ``box`` ([-1, 1]^3). Every step: the kinetic energy (exactly
    conserved) and every particle's distance outside the container (checked independently).

    Returns ``ke_dev`` (max_t |K(t) - K(0)| / K(0)), ``outside`` (largest number of particles outside by
    more than 1e-9 m at one step), ``max_outside`` (largest distance outside, m), ``steps``.
    """
    rng = np.random.default_rng(seed)
    col: pv.Collider
    if kind == "sphere":
        d = rng.normal(size=(n, 3))
        x = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.9 * rng.random((n, 1)) ** (1 / 3)
        col = pv.Sphere(center=(0.0, 0.0, 0.0), radius=1.0, inside=True, restitution=1.0, friction=0.0)
    elif kind == "box":
        x = rng.uniform(-0.9, 0.9, size=(n, 3))
        col = pv.Box(lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0), inside=True, restitution=1.0,
                     friction=0.0)
    else:
        raise ValueError(f"gas container must be sphere or box, got {kind!r}")
    d = rng.normal(size=(n, 3))
    v = d / np.linalg.norm(d, axis=1, keepdims=True) * speed
    s = pv.ParticleSystem(dim=3)
    s.add_particles(x, velocities=v, masses=1.0)
    s.add_collider(col)
    sim = pv.Simulation(s, integrator, dt=dt)
    k0 = 0.5 * float(np.sum(v * v))
    steps = int(round(duration / dt))
    dev, outside, worst = 0.0, 0, 0.0
    with np.errstate(all="ignore"):
        for _ in range(steps):
            sim.step()
            vv = s.velocities
            dev = max(dev, abs(0.5 * float(np.sum(vv * vv)) - k0) / k0)
            xx = s.positions
            out = (np.linalg.norm(xx, axis=1) - 1.0 if kind == "sphere" else np.max(np.abs(xx), axis=1) - 1.0)
            outside = max(outside, int(np.count_nonzero(out > INSIDE_TOL)))
            worst = max(worst, float(np.max(out)))
    return {"integrator": integrator, "kind": kind, "speed": speed, "dt": dt, "duration": duration,
            "ke_dev": dev, "outside": outside, "max_outside": max(worst, 0.0), "steps": steps}


# ---------------------------------------------------------------------- 4. frictionless bowl
def bowl_sim(integrator: str, dt: float, theta0: float, R: float = 1.0) -> pv.Simulation:
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[R * math.sin(theta0), 0.0, -R * math.cos(theta0)]]), masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_collider(pv.Sphere(center=(0.0, 0.0, 0.0), radius=R, inside=True, restitution=0.0, friction=0.0))
    return pv.Simulation(s, integrator, dt=dt, name="bowl")


def bowl_swing(integrator: str, dt: float, periods: float = 10.0, theta0_deg: float = 80.0,
               R: float = 1.0, timing: bool = False) -> dict:
    """A bead released from rest at ``theta0_deg`` from the bottom of a frictionless bowl (radius R).

    Returns ``energy_err`` (max_t |E(t) - E(0)| / (m g R)), ``period`` (measured: 2 (t_last - t_first) /
    (crossings - 1) over the zero crossings of x, each located on the step's cubic Hermite interpolant),
    ``period_true``, ``period_err`` (relative), ``radial_err`` (max_t ||x| - R| / R), ``steps``; with
    ``timing`` the wall time of the same steps by ``Simulation.run`` after a warm-up.
    """
    theta0 = math.radians(theta0_deg)
    T = bowl_period(theta0, R)
    sim = bowl_sim(integrator, dt, theta0, R)
    s = sim.system
    steps = int(math.ceil(periods * T / dt))
    x = s.positions[0].copy()
    v = s.velocities[0].copy()
    e0 = 0.5 * float(v @ v) + G * x[2]
    err = rad = 0.0
    crossings: list[float] = []
    with np.errstate(all="ignore"):
        for k in range(steps):
            sim.step()
            x1 = s.positions[0]
            v1 = s.velocities[0]
            err = max(err, abs(0.5 * float(v1 @ v1) + G * x1[2] - e0))
            rad = max(rad, abs(float(np.linalg.norm(x1)) - R))
            if (x[0] > 0.0) != (x1[0] > 0.0) and x1[0] != 0.0:
                crossings.append(k * dt + hermite_root(float(x[0]), float(v[0]), float(x1[0]),
                                                       float(v1[0]), dt))
            x, v = x1.copy(), v1.copy()
    period = 2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1) if len(crossings) > 1 else math.nan
    out = {"integrator": integrator, "dt": dt, "periods": periods, "energy_err": err / (G * R),
           "period": period, "period_true": T, "period_err": abs(period - T) / T if period == period
           else math.inf, "radial_err": rad / R, "crossings": len(crossings), "steps": steps,
           "force_evals": s.force_evaluations}
    if timing:
        t = timed(lambda: bowl_sim(integrator, dt, theta0, R), steps)
        out.update(wall_s=t["wall_s"], warmup_s=t["warmup_s"])
    return out


def fitted_order(dts, errors) -> float:
    """Least-squares slope of log(error) against log(dt) over the finite, non-zero points."""
    pts = [(math.log(d), math.log(e)) for d, e in zip(dts, errors, strict=True) if e > 0 and math.isfinite(e)]
    if len(pts) < 2:
        return math.nan
    a = np.array(pts)
    return float(np.polyfit(a[:, 0], a[:, 1], 1)[0])


# ---------------------------------------------------------------------- 5. leaving a sphere
def leave_sphere(integrator: str, dt: float, theta0_deg: float = 10.0, R: float = 1.0,
                 max_time: float = 5.0) -> dict:
    """Release a particle from rest at ``theta0_deg`` from the top of a frictionless solid sphere; find
    where its flight crosses z = -R/2 (exactly, from the last state above it) against
    :func:`leave_sphere_crossing`. Returns ``x``, ``x_true``, ``err_R`` (|x - x_true| / R), ``steps``."""
    theta0 = math.radians(theta0_deg)
    level = -0.5 * R
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[R * math.sin(theta0), 0.0, R * math.cos(theta0)]]), masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_collider(pv.Sphere(center=(0.0, 0.0, 0.0), radius=R, restitution=0.0, friction=0.0))
    sim = pv.Simulation(s, integrator, dt=dt)
    want = leave_sphere_crossing(theta0, level, R)
    x = s.positions[0].copy()
    v = s.velocities[0].copy()
    got = math.nan
    steps = 0
    with np.errstate(all="ignore"):
        while steps * dt < max_time:
            sim.step()
            steps += 1
            x1 = s.positions[0]
            if x1[2] <= level:
                t = parabola_crossing(float(x[2]), float(v[2]), level)
                got = float(x[0] + v[0] * t) if t is not None else math.nan
                break
            x, v = x1.copy(), s.velocities[0].copy()
    return {"integrator": integrator, "dt": dt, "x": got, "x_true": want,
            "err_R": abs(got - want) / R if got == got else math.inf, "steps": steps}


# ---------------------------------------------------------------------- 6. cloth onto a sphere / box
def cloth_sim(integrator: str, kind: str, dt: float, n: int = 12) -> pv.Simulation:
    """A ``n`` x ``n`` cloth, 0.9 m, 0.5 kg, structural + shear springs (1500 N/m, 0.5 kg/s), pinned at
    two corners of its first row, 0.85 m up, above a sphere (r = 0.25 m) or a solid box (0.5 x 0.5 x
    0.5 m) standing on the ground; restitution 0, friction 0.4."""
    from particleviz.scenes.cloth import grid_springs

    s = pv.ParticleSystem(dim=3)
    u = np.linspace(-0.45, 0.45, n)
    gx, gy = np.meshgrid(u, u)
    pos = np.stack([gx.ravel(), gy.ravel(), np.full(n * n, 0.85)], axis=1)
    idx = s.add_particles(pos, masses=0.5 / (n * n))
    sp = grid_springs(n, n)
    s.add_force(pv.DampedSprings(np.concatenate([sp["structural"], sp["shear"]]), stiffness=1500.0,
                                 damping=0.5))
    s.set_fixed([idx[0], idx[n - 1]])
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    if kind == "sphere":
        s.add_collider(pv.Sphere(center=(0.0, 0.15, 0.4), radius=0.25, restitution=0.0, friction=0.4))
    elif kind == "box":
        s.add_collider(pv.Box(lower=(-0.25, -0.1, 0.0), upper=(0.25, 0.4, 0.5), restitution=0.0,
                              friction=0.4))
    else:
        raise ValueError(f"cloth collider must be sphere or box, got {kind!r}")
    s.add_collider(pv.Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), restitution=0.0, friction=0.4))
    return pv.Simulation(s, integrator, dt=dt, name=f"cloth on {kind}")


def cloth_drop(integrator: str, kind: str, dt: float, duration: float = 2.0) -> dict:
    """Total energy (kinetic + gravity + springs) every step: ``peak_ratio`` = max_t E / E(0),
    ``end_ratio``, ``stable`` (False when the run blew up: StabilityError or non-finite energy)."""
    sim = cloth_sim(integrator, kind, dt)
    s = sim.system
    e0 = s.kinetic_energy() + s.potential_energy()
    peak, e, stable = e0, e0, True
    steps = int(round(duration / dt))
    with np.errstate(all="ignore"):
        for _ in range(steps):
            try:
                sim.step()
            except pv.StabilityError:
                stable = False
                break
            e = s.kinetic_energy() + s.potential_energy()
            if not math.isfinite(e):
                stable = False
                break
            peak = max(peak, e)
    return {"integrator": integrator, "kind": kind, "dt": dt, "e0": e0, "peak_ratio": peak / e0,
            "end_ratio": e / e0 if stable else math.nan, "stable": stable, "steps": steps}


# ---------------------------------------------------------------------- 7. scipy reference
def scipy_bounce(e: float, rtol: float, bounces: int = 20, h0: float = H0, method: str = "RK45") -> dict:
    """The ball on z = 0 with ``solve_ivp``: a terminal event z = 0 (direction -1), v -> -e v, restart.
    Each flight's apex is z + v^2 / (2 g) of its restart state (its flight is an exact parabola, which
    the method integrates exactly). Returns ``max_rel_err``, ``wall_s``, ``nfev``."""
    from scipy.integrate import solve_ivp

    def rhs(t, y):
        return [y[1], -G]

    def hit(t, y):
        return y[0]

    # solve_ivp reads an event's options from attributes of the function
    hit.terminal, hit.direction = True, -1  # type: ignore[attr-defined]
    expected = apex_heights(e, bounces, h0)
    t0 = time.perf_counter()
    apexes: list[float] = []
    y, t, nfev = [h0, 0.0], 0.0, 0
    while len(apexes) < bounces:
        sol = solve_ivp(rhs, (t, t + 10.0), y, method=method, rtol=rtol, atol=rtol, events=hit)
        nfev += sol.nfev
        if not sol.t_events[0].size:
            break
        t = float(sol.t_events[0][0])
        z, vz = sol.y_events[0][0]
        y = [float(z), -e * float(vz)]
        apexes.append(y[0] + y[1] ** 2 / (2.0 * G))
    wall = time.perf_counter() - t0
    a = np.array(apexes)
    err = float(np.max(np.abs(a - expected) / expected)) if len(a) == bounces else math.inf
    return {"method": method, "e": e, "rtol": rtol, "max_rel_err": err, "wall_s": wall, "nfev": nfev}


def scipy_bowl(rtol: float, periods: float = 10.0, theta0_deg: float = 80.0, R: float = 1.0,
               method: str = "DOP853") -> dict:
    """The bowl with ``solve_ivp``: the particle under gravity plus the contact force lambda n that keeps
    phi = R - |x| at 0 (CONTACT.md section 3: lambda = -(n.f + m v^T H v), n = -x/|x|,
    v^T H v = -|v_T|^2 / |x|). Returns ``energy_err`` (max over the solver's steps, over m g R),
    ``wall_s``, ``nfev``."""
    from scipy.integrate import solve_ivp

    theta0 = math.radians(theta0_deg)
    gv = np.array([0.0, 0.0, -G])

    def rhs(t, y):
        x, v = y[:3], y[3:]
        r = math.sqrt(x @ x)
        nrm = -x / r
        vn = v @ nrm
        vt2 = v @ v - vn * vn
        lam = -(nrm @ gv - vt2 / r)  # per unit mass
        return np.concatenate([v, gv + lam * nrm])

    y0 = np.array([R * math.sin(theta0), 0.0, -R * math.cos(theta0), 0.0, 0.0, 0.0])
    t_end = periods * bowl_period(theta0, R)
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, rtol=rtol, atol=rtol)
    wall = time.perf_counter() - t0
    e = 0.5 * np.sum(sol.y[3:] ** 2, axis=0) + G * sol.y[2]
    return {"method": method, "rtol": rtol, "energy_err": float(np.max(np.abs(e - e[0]))) / (G * R),
            "wall_s": wall, "nfev": sol.nfev}


# ---------------------------------------------------------------------- tables
def _f(x, spec: str = ".2e") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf"
        return format(x, spec)
    return str(x)


def verdict(value: float, target: float | None, *, at_least: bool = False) -> str:
    if target is None:
        return "-"
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "FAIL"
    return "PASS" if (value >= target if at_least else value <= target) else "FAIL"


def table(title: str, header: list[str], rows: list[list]) -> str:
    cells = [[_f(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(header)]
    lines = [f"\n== {title}", "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(lines)


def _guard(errors: list[str], label: str, fn: Callable[..., dict], *args, **kwargs) -> dict | None:
    try:
        return fn(*args, **kwargs)
    except Exception as exc:  # the contact model is changing under this bench: report and go on
        errors.append(f"{label}: {type(exc).__name__}: {exc}")
        return None


# ---------------------------------------------------------------------- sections
def section_bounce(cfg: dict, names: list[str], errors: list[str]) -> tuple[list[dict], str]:
    rows, out = [], []
    for e in () if cfg.get("sweep_only") else (1.0, 0.8):
        body = []
        for kind in KINDS:
            for name in names:
                r = _guard(errors, f"bounce {name} {kind} e={e}", bounce_apexes, name, kind, e, 1e-3,
                           cfg["bounces"], timing=True)
                if r is None:
                    body.append([name, kind, 1e-3, "ERROR", "", "", "", "", "", "", "", ""])
                    continue
                r["section"] = "bounce"
                rows.append(r)
                tgt = {"rk4": T_APEX_RK4, "verlet": T_APEX_VERLET}.get(name) if e == 1.0 else None
                gt = T_GAIN if e == 1.0 else None
                body.append([name, kind, 1e-3, f"{r['found']}/{r['bounces']}", r["found_err"],
                             r["max_err_h0"], _f(tgt), verdict(r["max_rel_err"], tgt), r["energy_gain"],
                             _f(gt), verdict(r["energy_gain"], gt), r["wall_s"]])
        out.append(table(f"bounce: ball from h0 = 1 m, e = {e}, {cfg['bounces']} bounces, dt = 1 ms "
                         "(apex err relative to e^(2k) h0; gain = max E rise / m g h0)",
                         ["integrator", "collider", "dt", "apexes", "apex err", "err/h0", "target",
                          "apex", "gain", "target", "gain", "run [s]"], body))
    # dt sweep on the plane: work against error
    for e in (1.0, 0.8):
        body = []
        for name in names:
            for dt in cfg["sweep_dt"]:
                r = _guard(errors, f"bounce sweep {name} dt={dt} e={e}", bounce_apexes, name, "plane", e, dt,
                           cfg["bounces"], timing=True)
                if r is None:
                    body.append([name, dt, "ERROR", "", "", "", "", ""])
                    continue
                r["section"] = "bounce_sweep"
                rows.append(r)
                body.append([name, dt, f"{r['found']}/{r['bounces']}", r["found_err"], r["energy_gain"],
                             r["force_evals"], r["wall_s"], r["warmup_s"], r["same_as_run"]])
        out.append(table(f"bounce sweep: plane, e = {e}: work against error",
                         ["integrator", "dt", "apexes", "apex err", "gain", "force evals", "run [s]",
                          "warm-up [s]", "run = steps"], body))
    return rows, "\n".join(out)


def section_near(cfg: dict, names: list[str], errors: list[str]) -> tuple[list[dict], str]:
    rows, body = [], []
    for name in [n for n in ("rk4", "verlet", "symplectic_euler") if n in names]:
        for kind in KINDS:
            for gap in (0.0, 1e-12, 0.5e-9):
                r = _guard(errors, f"near {name} {kind} {gap}", near_surface_rebound, name, kind, gap)
                if r is None:
                    body.append([name, kind, gap, "ERROR", "", "", "", "", ""])
                    continue
                r["section"] = "near"
                rows.append(r)
                body.append([name, kind, gap, r["vz"], r["rel_err"], r["z_err"], r["inside"], _f(T_NEAR),
                             verdict(r["rel_err"], T_NEAR)])
    return rows, table("near: ball gap above the top, in at 3 m/s, e = 0.5, no gravity, one 1 ms step "
                       "(want v_z = 1.5 m/s)",
                       ["integrator", "collider", "gap [m]", "v_z after", "rel err", "z err [m]", "inside",
                        "target", "result"], body)


def section_gas(cfg: dict, names: list[str], errors: list[str]) -> tuple[list[dict], str]:
    rows, body = [], []
    for kind in ("sphere", "box"):
        for speed in (10.0, 100.0, 1000.0):
            for name in names:
                r = _guard(errors, f"gas {name} {kind} {speed}", elastic_gas, name, kind, speed,
                           duration=cfg["gas_duration"], n=cfg["gas_n"])
                if r is None:
                    body.append([name, kind, speed, "ERROR", "", "", "", ""])
                    continue
                r["section"] = "gas"
                rows.append(r)
                ok = "PASS" if r["ke_dev"] <= T_GAS and r["outside"] == 0 else "FAIL"
                body.append([name, kind, speed, r["ke_dev"], r["outside"], r["max_outside"],
                             f"{T_GAS:.0e}, 0 out", ok])
    return rows, table(f"gas: {cfg['gas_n']} particles, e = 1, dt = 1 ms, {cfg['gas_duration']} s "
                       "(KE dev = max over steps |K - K0| / K0; out = most particles outside at a step)",
                       ["integrator", "container", "speed", "KE dev", "out", "max out [m]", "target",
                        "result"], body)


def section_bowl(cfg: dict, names: list[str], errors: list[str]) -> tuple[list[dict], str]:
    rows, out, body = [], [], []
    for name in names:
        r = _guard(errors, f"bowl {name}", bowl_swing, name, 1e-3, cfg["periods"], timing=True)
        if r is None:
            body.append([name, 1e-3, "ERROR", "", "", "", "", "", ""])
            continue
        r["section"] = "bowl"
        rows.append(r)
        te, tp = (T_BOWL_ENERGY, T_BOWL_PERIOD) if name == "rk4" else (None, None)
        body.append([name, 1e-3, r["energy_err"], _f(te), verdict(r["energy_err"], te), r["period_err"],
                     _f(tp), verdict(r["period_err"], tp), r["radial_err"], r["wall_s"]])
    T = bowl_period(math.radians(80.0))
    out.append(table(f"bowl: bead at 80 deg in a frictionless bowl R = 1, {cfg['periods']} periods "
                     f"(T = {T:.9f} s), dt = 1 ms (energy err / m g R; period err relative)",
                     ["integrator", "dt", "energy err", "target", "energy", "period err", "target", "period",
                      "|r|-R", "run [s]"], body))
    body = []
    sweep = []
    if "rk4" in names:
        for dt in cfg["sweep_dt"]:
            r = _guard(errors, f"bowl sweep rk4 {dt}", bowl_swing, "rk4", dt, cfg["periods"], timing=True)
            if r is None:
                continue
            r["section"] = "bowl_sweep"
            rows.append(r)
            sweep.append(r)
            body.append(["rk4", dt, r["energy_err"], r["period_err"], r["radial_err"], r["force_evals"],
                         r["wall_s"]])
        dts = [r["dt"] for r in sweep]
        oe = fitted_order(dts, [r["energy_err"] for r in sweep])
        op = fitted_order(dts, [r["period_err"] for r in sweep])
        rows.append({"section": "bowl_order", "energy_order": oe, "period_order": op})
        out.append(table("bowl sweep: rk4, error against dt", ["integrator", "dt", "energy err", "period err",
                                                                "|r|-R", "force evals", "run [s]"], body))
        out.append(f"rk4 fitted order: energy {oe:.2f}, period {op:.2f} (target >= {T_BOWL_ORDER:g}: "
                   f"{verdict(oe, T_BOWL_ORDER, at_least=True)} / "
                   f"{verdict(op, T_BOWL_ORDER, at_least=True)})")
    return rows, "\n".join(out)


def section_leave(cfg: dict, names: list[str], errors: list[str]) -> tuple[list[dict], str]:
    rows, body = [], []
    runs = [(n, cfg["leave_dt"]) for n in names]
    runs += [(n, 1e-3) for n in ("rk4", "verlet") if n in names and cfg["leave_dt"] != 1e-3]
    for name, dt in runs:
        r = _guard(errors, f"leave {name} {dt}", leave_sphere, name, dt)
        if r is None:
            body.append([name, dt, "ERROR", "", "", "", ""])
            continue
        r["section"] = "leave"
        rows.append(r)
        tgt = {"rk4": T_LEAVE_RK4, "verlet": T_LEAVE_VERLET}.get(name) if dt == 1e-4 else None
        body.append([name, dt, _f(r["x"], ".9f"), _f(r["x_true"], ".9f"), r["err_R"], _f(tgt),
                     verdict(r["err_R"], tgt)])
    return rows, table("leave: released from rest 10 deg from the top of a frictionless sphere R = 1; x where"
                       " the flight crosses z = -R/2",
                       ["integrator", "dt", "x", "x analytic", "err / R", "target", "result"], body)


def section_cloth(cfg: dict, names: list[str], errors: list[str]) -> tuple[list[dict], str]:
    rows, body = [], []
    runs = []
    if "implicit_euler" in names:
        runs += [("implicit_euler", dt) for dt in (1 / 30, 1 / 60, 1 / 120)]
    runs += [(n, CLOTH_EXPLICIT_DT) for n in names]
    for kind in ("sphere", "box"):
        for name, dt in runs:
            r = _guard(errors, f"cloth {name} {kind} {dt}", cloth_drop, name, kind, dt, cfg["cloth_duration"])
            if r is None:
                body.append([name, kind, dt, "ERROR", "", "", "", ""])
                continue
            r["section"] = "cloth"
            rows.append(r)
            tgt = T_CLOTH if name == "implicit_euler" else None
            body.append([name, kind, _f(dt, ".4g"), _f(r["peak_ratio"], ".5g"), _f(r["end_ratio"], ".5g"),
                         r["stable"], _f(tgt), verdict(r["peak_ratio"], tgt) if r["stable"] else "FAIL"
                         if tgt else "-"])
    return rows, table(f"cloth: 12 x 12, 1500 N/m, two pinned corners, {cfg['cloth_duration']} s "
                       "(peak = max E / E(0))",
                       ["integrator", "collider", "dt", "peak", "end", "stable", "target", "result"], body)


def section_peer(cfg: dict, names: list[str], errors: list[str], bounce_rows: list[dict],
                 bowl_rows: list[dict]) -> tuple[list[dict], str]:
    rows, out = [], []
    for e in (1.0, 0.8):
        body = []
        for method in ("RK45", "DOP853"):
            for rtol in cfg["rtols"]:
                r = _guard(errors, f"scipy bounce {method} {rtol}", scipy_bounce, e, rtol, cfg["bounces"],
                           method=method)
                if r is None:
                    continue
                r["section"] = "peer_bounce"
                rows.append(r)
                body.append([f"scipy {method}", f"rtol {rtol:.0e}", r["max_rel_err"], r["nfev"], r["wall_s"]])
        pv_rows = [r for r in bounce_rows if r.get("section") == "bounce_sweep" and r["e"] == e]
        for r in pv_rows:
            body.append([r["integrator"], f"dt {r['dt']:g}", r["max_rel_err"], r["force_evals"], r["wall_s"]])
        sp = [r for r in rows
              if r["section"] == "peer_bounce" and r["e"] == e and r["max_rel_err"] <= PEER_TARGET]
        pp = [r for r in pv_rows if r["max_rel_err"] <= PEER_TARGET]
        best_s = min(sp, key=lambda r: r["wall_s"]) if sp else None
        best_p = min(pp, key=lambda r: r["wall_s"]) if pp else None
        out.append(table(f"peer: ball on a plane, e = {e}, {cfg['bounces']} bounces: time against apex error "
                         "(particleviz: Simulation.run after a warm-up; scipy: solve_ivp, event + restarts)",
                         ["method", "setting", "apex err", "f evals", "wall [s]"], body))
        line = f"fastest to apex err <= {PEER_TARGET:.0e}: "
        line += (f"scipy {best_s['method']} rtol {best_s['rtol']:.0e} {best_s['wall_s']:.4f} s" if best_s
                 else "scipy: none")
        line += "; " + (f"particleviz {best_p['integrator']} dt {best_p['dt']:g} {best_p['wall_s']:.4f} s"
                        if best_p
                        else "particleviz: none")
        if best_s and best_p:
            line += f" -> {'particleviz' if best_p['wall_s'] < best_s['wall_s'] else 'scipy'} faster"
        out.append(line)
    body = []
    for rtol in cfg["rtols"]:
        for method in ("RK45", "DOP853"):
            r = _guard(errors, f"scipy bowl {method} {rtol}", scipy_bowl, rtol, cfg["periods"], method=method)
            if r is None:
                continue
            r["section"] = "peer_bowl"
            rows.append(r)
            body.append([f"scipy {method}", f"rtol {rtol:.0e}", r["energy_err"], r["nfev"], r["wall_s"]])
    for r in bowl_rows:
        if r.get("section") in ("bowl", "bowl_sweep") and "wall_s" in r:
            body.append([r["integrator"], f"dt {r['dt']:g}", r["energy_err"], r["force_evals"], r["wall_s"]])
    out.append(table(f"peer: bowl at 80 deg, {cfg['periods']} periods: time against energy error / m g R",
                     ["method", "setting", "energy err", "f evals", "wall [s]"], body))
    return rows, "\n".join(out)


# ---------------------------------------------------------------------- plots
def plot_outputs(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    sweep = [r for r in rows if r.get("section") == "bounce_sweep"]
    peer = [r for r in rows if r.get("section") == "peer_bounce"]
    if sweep:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        for ax, e in zip(axes, (1.0, 0.8), strict=True):
            for name in dict.fromkeys(r["integrator"] for r in sweep):
                pts = [(r["wall_s"], r["max_rel_err"]) for r in sweep
                       if r["integrator"] == name and r["e"] == e and math.isfinite(r["max_rel_err"])]
                if pts:
                    w, err = zip(*pts, strict=True)
                    ax.loglog(w, np.maximum(err, 1e-17), "o-", ms=3, label=name)
            for method in ("RK45", "DOP853"):
                pts = [(r["wall_s"], r["max_rel_err"]) for r in peer
                       if r["method"] == method and r["e"] == e and math.isfinite(r["max_rel_err"])]
                if pts:
                    w, err = zip(*pts, strict=True)
                    ax.loglog(w, np.maximum(err, 1e-17), "k--" if method == "RK45" else "k:",
                              label=f"scipy {method}")
            ax.axhline(PEER_TARGET, color="grey", lw=0.8)
            ax.set_title(f"ball on a plane, e = {e}: apex error against wall time")
            ax.set_xlabel("wall time [s]")
            ax.set_ylabel("max |apex - e^(2k) h0| / (e^(2k) h0)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=6)
        fig.tight_layout()
        paths.append(out / "contact_bounce.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    bowl = [r for r in rows if r.get("section") in ("bowl", "bowl_sweep")]
    pbowl = [r for r in rows if r.get("section") == "peer_bowl"]
    if bowl:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        sw = sorted((r for r in bowl if r["section"] == "bowl_sweep"), key=lambda r: r["dt"])
        if sw:
            dts = [r["dt"] for r in sw]
            axes[0].loglog(dts, [max(r["energy_err"], 1e-17) for r in sw], "o-", label="rk4 energy / mgR")
            axes[0].loglog(dts, [max(r["period_err"], 1e-17) for r in sw], "s-", label="rk4 period (rel)")
            ref = sw[0]["energy_err"] or 1e-12  # the slope-4 guide through the smallest dt's point
            axes[0].loglog(dts, [ref * (d / dts[0]) ** 4 for d in dts], "k:", lw=0.8, label="slope 4")
        for r in (r for r in bowl if r["section"] == "bowl"):
            axes[0].loglog([r["dt"]], [max(r["energy_err"], 1e-17)], "x")
            axes[0].annotate(r["integrator"], (r["dt"], max(r["energy_err"], 1e-17)), fontsize=6)
        axes[0].set_xlabel("dt [s]")
        axes[0].set_ylabel("error")
        axes[0].set_title(f"bowl at 80 deg, {bowl[0]['periods']:g} periods: error against dt")
        axes[0].grid(True, alpha=0.3)
        axes[0].legend(fontsize=7)
        for r in bowl:
            if "wall_s" in r:
                axes[1].loglog([r["wall_s"]], [max(r["energy_err"], 1e-17)], "o", ms=4)
                axes[1].annotate(f"{r['integrator']} {r['dt']:g}", (r["wall_s"], max(r["energy_err"], 1e-17)),
                                 fontsize=6)
        for method in ("RK45", "DOP853"):
            pts = sorted((r["wall_s"], r["energy_err"]) for r in pbowl if r["method"] == method)
            if pts:
                w, err = zip(*pts, strict=True)
                axes[1].loglog(w, np.maximum(err, 1e-17), "k--" if method == "RK45" else "k:",
                               label=f"scipy {method}")
        axes[1].set_xlabel("wall time [s]")
        axes[1].set_ylabel("energy error / m g R")
        axes[1].set_title("bowl: time against energy error")
        axes[1].grid(True, alpha=0.3)
        axes[1].legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / "contact_bowl.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


# ---------------------------------------------------------------------- main
SECTIONS = ("bounce", "near", "gas", "bowl", "leave", "cloth", "peer")


def config(quick: bool) -> dict:
    if quick:
        return {"bounces": 2, "sweep_dt": (2e-3,), "gas_duration": 0.05, "gas_n": 20, "periods": 1.0,
                "leave_dt": 1e-3, "cloth_duration": 0.2, "rtols": (1e-4, 1e-8)}
    return {"bounces": 20, "sweep_dt": SWEEP_DT, "gas_duration": 2.0, "gas_n": 200, "periods": 10.0,
            "leave_dt": 1e-4, "cloth_duration": 2.0, "rtols": (1e-3, 1e-6, 1e-9, 1e-12)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="particleviz bench contact", description=(__doc__ or "").splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a seconds-long form: short runs, fewer points")
    p.add_argument("--out", default=None, help="write contact.json and the plots into this directory")
    p.add_argument("--sections", default=",".join(SECTIONS),
                   help=f"comma-separated subset of {','.join(SECTIONS)}")
    p.add_argument("--integrators", default=None,
                   help="comma-separated subset (default: every registered one)")
    a = p.parse_args(argv)
    want = [s for s in a.sections.split(",") if s]
    bad = [s for s in want if s not in SECTIONS]
    if bad:
        p.error(f"unknown section(s) {', '.join(bad)}; choose from {', '.join(SECTIONS)}")
    names = integrators() if a.integrators is None else [n for n in a.integrators.split(",") if n]
    cfg = config(a.quick)
    t_all = time.perf_counter()
    print(f"particleviz bench contact ({'quick' if a.quick else 'full'}): integrators {', '.join(names)}")
    rows: list[dict] = []
    errors: list[str] = []
    runners = {"bounce": section_bounce, "near": section_near, "gas": section_gas, "bowl": section_bowl,
               "leave": section_leave, "cloth": section_cloth}
    for sec in SECTIONS:
        if sec not in want:
            continue
        t0 = time.perf_counter()
        if sec == "peer":
            if "bounce" not in want:  # the peer compares against the plane sweep
                r, _ = section_bounce({**cfg, "sweep_only": True},
                                      [n for n in ("rk4", "dop853") if n in names],
                                      errors)
                rows += r
            if "bowl" not in want and "rk4" in names:
                r, _ = section_bowl(cfg, ["rk4"], errors)
                rows += r
            new, text = section_peer(cfg, names, errors, rows, rows)
        else:
            new, text = runners[sec](cfg, names, errors)
        rows += new
        print(text)
        print(f"[{sec}: {time.perf_counter() - t0:.1f} s]", flush=True)
    if errors:
        print("\n== errors (measurements that raised)")
        for line in errors:
            print("ERROR", line)
    elapsed = time.perf_counter() - t_all
    print(f"\ntotal wall time {elapsed:.1f} s")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "contact.json", "w") as fh:
            json.dump({"config": {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()},
                       "elapsed_s": elapsed, "errors": errors, "rows": rows}, fh, indent=1,
                      default=lambda o: o.item() if hasattr(o, "item") else str(o))
        paths = plot_outputs(rows, out)
        print("wrote " + ", ".join(str(q) for q in [out / "contact.json", *paths]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

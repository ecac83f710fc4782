"""`particleviz bench constraints --quick`: the tables, the plots, and what they must show."""

from __future__ import annotations

import numpy as np
import pytest

from particleviz.bench import constraints as bench

pytestmark = pytest.mark.timeout(180)


@pytest.mark.slow  # the whole quick benchmark (~11 s cold); test_constraints tests the rods themselves
def test_quick_benchmark_prints_tables_writes_plots_and_rods_beat_springs(tmp_path, capsys):
    assert bench.main(["--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith(("rope ", "cloth "))]
    runs = {(r[0], r[1], r[2], r[3], float(r[4])): (float(r[6]), float(r[7])) for r in rows}
    for problem in ("rope", "cloth"):
        # rods under RK4: stretch and error fall with dt at RK4's order (4e-3 -> 1e-3: 4^4 = 256)
        coarse, fine = runs[(problem, "rods", "rk4", "-", 4e-3)], runs[(problem, "rods", "rk4", "-", 1e-3)]
        assert fine[0] < 1e-6 and fine[1] < coarse[1] / 30
        # springs stretch by about m g / ks however small the step: rods are far more inextensible
        soft = runs[(problem, "springs", "implicit_euler", "1e+03", 1e-3)]
        stiff = runs[(problem, "springs", "implicit_euler", "1e+05", 1e-3)]
        assert soft[0] > 1e4 * fine[0] and stiff[0] < soft[0] / 10
    assert ("rope", "springs", "rk4", "1e+05", 4e-3) not in runs  # unstable there: left out
    scale = [line.split() for line in out.splitlines()
             if line.strip()[:1].isdigit() and len(line.split()) == 7]
    assert [int(r[0]) for r in scale] == [112, 1012]
    assert all(int(r[6]) > 0 for r in scale) and int(scale[1][6]) > int(scale[0][6])  # harder to solve
    import matplotlib.image as mpimg

    for name in ("constraints_work_accuracy.png", "constraints_scaling.png"):
        image = mpimg.imread(tmp_path / name)
        assert image.shape[0] > 200 and np.ptp(image) > 0.5


def test_cloth_of_rods_is_not_pinned_along_a_taut_edge():
    p = bench.cloth(4)
    fixed = np.flatnonzero(p.fixed)
    distance = np.linalg.norm(p.x[fixed[0]] - p.x[fixed[1]])
    assert len(fixed) == 2 and distance == pytest.approx(0.3 * np.sqrt(2))  # rods along edges: 0.6 m


def test_solver_sweep_and_drift_tables():
    """The solver-cost rows (every method succeeds on small cloths and chains, beside SuperLU's own time)
    and the drift rows: with the projection the rods hold, without it they stretch."""
    costs = bench.solver_costs([bench.cloth(4, spacing=0.25), bench.hanging_chain(50)], steps=1)
    assert [(c.problem, c.method) for c in costs] == [(p, m) for p in ("cloth", "chain")
                                                      for m in ("cg", "direct", "auto")]
    assert all(c.seconds is not None and c.seconds > 0 and c.superlu_seconds > 0 for c in costs)
    # a falling cloth leaves its rods by more than the projection's 1e-12 after a step: it iterates
    assert all(c.projection_iterations >= 1 for c in costs if c.problem == "cloth")
    # the moving cloth is timed after its fall has begun, where its rods turn further each step
    early, late = bench.solver_costs([bench.cloth(8, spacing=1 / 8, wave=0.1), bench.moving_cloth(8, 60)],
                                     methods=("direct",), steps=1)
    assert late.problem == "moving" and late.projection_iterations > early.projection_iterations
    rows = {(d.integrator, d.projection): d for d in bench.drift(["symplectic_euler"], 0.2)}
    assert rows["symplectic_euler", True].rod_error < 1e-9 < rows["symplectic_euler", False].rod_error
    assert rows["symplectic_euler", True].energy_error < 1e-3

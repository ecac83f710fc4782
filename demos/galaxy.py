"""Launcher: the 'galaxy' scene.

Two disc galaxies colliding under softened n-body gravity (NBodyGravity, velocity Verlet).

Run from the repository root:  python demos/galaxy.py
Writes recordings/galaxy.rrd (open it with `rerun recordings/galaxy.rrd` or `particleviz view
recordings/galaxy.rrd`).
The scene itself is built in particleviz/scenes/galaxy.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import galaxy

sim = galaxy.build(seed=0)
summary = sim.run(
    steps=galaxy.DEFAULT_STEPS,
    every=galaxy.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/galaxy.rrd")],
    progress=True,
)
print(f"galaxy: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

"""Launcher: the 'fountain' scene.

Particle fountain from an emitter (rate, lifetime) bouncing on a ground plane and a sphere.

Run from the repository root:  python demos/fountain.py
Writes recordings/fountain.rrd (open it with `rerun recordings/fountain.rrd` or `particleviz view
recordings/fountain.rrd`).
The scene itself is built in particleviz/scenes/fountain.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import fountain

sim = fountain.build(seed=0)
summary = sim.run(
    steps=fountain.DEFAULT_STEPS,
    every=fountain.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/fountain.rrd")],
    progress=True,
)
print(f"fountain: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

"""Launcher: the 'cloth' scene.

Hanging cloth (structural/shear/bend springs, two pinned corners) falling onto a sphere.

Run from the repository root:  python demos/cloth.py
Writes recordings/cloth.rrd (open it with `rerun recordings/cloth.rrd` or `particleviz view
recordings/cloth.rrd`).
The scene itself is built in particleviz/scenes/cloth.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import cloth

sim = cloth.build(seed=0)
summary = sim.run(
    steps=cloth.DEFAULT_STEPS,
    every=cloth.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/cloth.rrd")],
    progress=True,
)
print(f"cloth: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

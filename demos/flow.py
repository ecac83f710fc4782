"""Launcher: the 'flow' scene.

2-D particles advected by a time-varying vortex field (ForceField, drag to the flow).

Run from the repository root:  python demos/flow.py
Writes recordings/flow.rrd (open it with `rerun recordings/flow.rrd` or `particleviz view
recordings/flow.rrd`).
The scene itself is built in particleviz/scenes/flow.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import flow

sim = flow.build(seed=0)
summary = sim.run(
    steps=flow.DEFAULT_STEPS,
    every=flow.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/flow.rrd")],
    progress=True,
)
print(f"flow: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

"""Launcher: the 'rope' scene.

Spring chain (rope) pinned at one end, swinging down and draping on the ground.

Run from the repository root:  python demos/rope.py
Writes recordings/rope.rrd (open it with `rerun recordings/rope.rrd` or `particleviz view
recordings/rope.rrd`).
The scene itself is built in particleviz/scenes/rope.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import rope

sim = rope.build(seed=0)
summary = sim.run(
    steps=rope.DEFAULT_STEPS,
    every=rope.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/rope.rrd")],
    progress=True,
)
print(f"rope: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

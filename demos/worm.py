"""Launcher: the 'worm' scene.

Miller's crawling worm: rest lengths follow a travelling wave, directional ground friction.

Run from the repository root:  python demos/worm.py
Writes recordings/worm.rrd (open it with `rerun recordings/worm.rrd` or `particleviz view
recordings/worm.rrd`).
The scene itself is built in particleviz/scenes/worm.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import worm

sim = worm.build(seed=0)
summary = sim.run(
    steps=worm.DEFAULT_STEPS,
    every=worm.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/worm.rrd")],
    progress=True,
)
print(f"worm: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

"""Launcher: the 'rain' scene.

Rain of 100,000 particles under gravity and drag onto a ground plane (symplectic Euler).

Run from the repository root:  python demos/rain.py
Writes recordings/rain.rrd (open it with `rerun recordings/rain.rrd` or `particleviz view
recordings/rain.rrd`).
The scene itself is built in particleviz/scenes/rain.py.
"""

from particleviz.record import RerunSink
from particleviz.scenes import rain

sim = rain.build(seed=0)
summary = sim.run(
    steps=rain.DEFAULT_STEPS,
    every=rain.DEFAULT_EVERY,
    sinks=[RerunSink("recordings/rain.rrd")],
    progress=True,
)
print(f"rain: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

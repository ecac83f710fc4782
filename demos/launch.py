"""Launcher for any scene: the built-in ones (``particleviz list``) or a scene file of your own.

Run from the repository root:  python demos/launch.py SCENE [--steps N]
e.g. ``python demos/launch.py rope`` writes recordings/rope.rrd (open it with ``rerun recordings/rope.rrd``
or ``particleviz view recordings/rope.rrd``). Each scene is built in ``particleviz/scenes/SCENE.py``;
``demos/cloth.py`` is the same thing written out for one scene.
"""

import argparse

from particleviz import scenes
from particleviz.record import RerunSink

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("scene", help=f"a built-in scene ({', '.join(scenes.SCENES)}) or a .py scene file")
parser.add_argument("--steps", type=int, help="steps to run (default: the scene's)")
args = parser.parse_args()

module = scenes.load_scene(args.scene)
name = scenes.scene_name(args.scene)
sim = module.build(seed=0)
summary = sim.run(
    steps=args.steps or getattr(module, "DEFAULT_STEPS", 1000),
    every=getattr(module, "DEFAULT_EVERY", 1),
    sinks=[RerunSink(f"recordings/{name}.rrd")],
    progress=True,
)
print(f"{name}: {summary.steps} steps, {summary.sim_time:.3g} s simulated in {summary.wall_time:.2f} s; "
      f"wrote {', '.join(summary.outputs)}")

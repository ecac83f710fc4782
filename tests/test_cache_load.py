"""A kernel loaded from numba's cache skips numba's registry refresh (particleviz.kernels._cache_load)
and computes what the freshly compiled kernel computed."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = """
import sys, numpy as np
import particleviz as pv
from particleviz.scenes.cloth import grid_springs
g = grid_springs(8, 8)
s = pv.ParticleSystem()
rng = np.random.default_rng(0)
s.add_particles(rng.normal(size=(64, 3)), rng.normal(size=(64, 3)))
sp = s.add_force(pv.DampedSprings(np.concatenate([g["structural"], g["shear"]]), stiffness=10.0,
                                  damping=0.2, rest_lengths=0.3))
F = np.zeros((3, 64))
sp.assign(s._y[0], s._y[1], 0.0, F, 64, s)  # the run pass: allocates its scratch through numba's runtime
print("numba.np.arraymath" in sys.modules, F.tobytes().hex())
"""


def test_a_cached_kernel_loads_without_the_registry_refresh_and_gives_the_same_bits(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def probe() -> tuple[bool, str]:
        r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                           timeout=300)
        assert r.returncode == 0, r.stderr
        refreshed, forces = r.stdout.split()
        return refreshed == "True", forces

    compiled = probe()  # empty cache: numba compiles, which loads every registry
    loaded = probe()  # from the cache
    assert compiled[0] and not loaded[0]
    assert loaded[1] == compiled[1]

"""NVIDIA Warp (device ``cpu``, float64) versions of the two scenes of :mod:`.peer_scenes`, written as a
Warp user writes them: ``wp.vec3d`` arrays, one ``wp.launch`` per kernel per step; the cloth per spring
with ``wp.atomic_add`` into a force array (as ``warp.sim``'s ``eval_springs``), then an update kernel.

Needs ``pip install warp-lang`` (``particleviz[peers]``). Warp runs CPU kernels on one thread, so it has
no 2-thread figure (``max_threads = 1``).
"""

from __future__ import annotations

import numpy as np

from . import peer_scenes as sc

_wp = None
_K: dict = {}


def init():
    """Import and initialise Warp quietly and compile the kernels; returns the module."""
    global _wp
    if _wp is not None:
        return _wp
    import warp as wp

    wp.config.quiet = True
    wp.init()
    from . import peer_warp_kernels as k

    _K.update(rain_step=k.rain_step, spring_forces=k.spring_forces, cloth_update=k.cloth_update)
    _wp = wp
    return wp


def version() -> str:
    import warp as wp

    return wp.config.version


class WarpRain:
    name = "Warp"
    max_threads = 1

    def __init__(self, threads: int) -> None:
        self.wp = init()

    def load(self, state: sc.RainState) -> None:
        wp = self.wp
        self.n = state.n
        self.x = wp.array(np.ascontiguousarray(state.x.T), dtype=wp.vec3d, device="cpu")
        self.v = wp.array(np.ascontiguousarray(state.v.T), dtype=wp.vec3d, device="cpu")
        self.inv_m = wp.array(1.0 / state.m, dtype=wp.float64, device="cpu")
        self.g = wp.vec3d(0.0, 0.0, sc.GRAVITY)

    def warm(self) -> None:
        """Nothing: the setup is all in :meth:`load`."""

    def run(self, steps: int) -> None:
        wp = self.wp
        args = [self.x, self.v, self.inv_m, sc.RAIN_DT, self.g, sc.DRAG, sc.RESTITUTION, sc.FRICTION,
                sc.REST_SPEED]
        for _ in range(steps):
            wp.launch(_K["rain_step"], dim=self.n, inputs=args, device="cpu")
        wp.synchronize_device("cpu")

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.numpy().T.copy(), self.v.numpy().T.copy()


class WarpCloth:
    name = "Warp"
    max_threads = 1

    def __init__(self, threads: int) -> None:
        self.wp = init()

    def load(self, state: sc.ClothState) -> None:
        wp = self.wp
        self.n, self.m = state.n, state.springs
        self.x = wp.array(np.ascontiguousarray(state.x.T), dtype=wp.vec3d, device="cpu")
        self.v = wp.array(np.ascontiguousarray(state.v.T), dtype=wp.vec3d, device="cpu")
        self.f = wp.zeros(state.n, dtype=wp.vec3d, device="cpu")
        self.free = wp.array(state.free.astype(np.int32), dtype=wp.int32, device="cpu")
        self.si = wp.array(state.pairs[:, 0].astype(np.int32), dtype=wp.int32, device="cpu")
        self.sj = wp.array(state.pairs[:, 1].astype(np.int32), dtype=wp.int32, device="cpu")
        self.rest = wp.array(state.rest, dtype=wp.float64, device="cpu")
        self.g = wp.vec3d(0.0, 0.0, sc.GRAVITY)

    def warm(self) -> None:
        """Nothing: the setup is all in :meth:`load`."""

    def run(self, steps: int) -> None:
        wp = self.wp
        forces = [self.x, self.v, self.si, self.sj, self.rest, sc.CLOTH_KS, sc.CLOTH_KD, self.f]
        update = [self.x, self.v, self.f, self.free, self.g, 1.0 / sc.CLOTH_MASS, sc.CLOTH_DT]
        for _ in range(steps):
            self.f.zero_()
            wp.launch(_K["spring_forces"], dim=self.m, inputs=forces, device="cpu")
            wp.launch(_K["cloth_update"], dim=self.n, inputs=update, device="cpu")
        wp.synchronize_device("cpu")

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.numpy().T.copy(), self.v.numpy().T.copy()

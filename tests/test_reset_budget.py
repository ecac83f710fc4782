"""Simulation.run after a reset (a viewer's Reset): the step budget restarts; SceneInfo names the pins."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz.record.base import Frame, SceneInfo, Sink


class ResetAt(Sink):
    """A sink that keeps each frame's step and asks for a reset (``Controls.request_reset``) once, at
    its ``at``-th write."""

    keeps_frames = False

    def __init__(self, at: int | None) -> None:
        self.at, self.steps, self.times = at, [], []
        self.scene: SceneInfo | None = None

    def bind(self, controls) -> None:
        self.controls = controls

    def open(self, scene: SceneInfo) -> None:
        self.scene = scene

    def write(self, frame: Frame) -> None:
        self.steps.append(frame.step)
        self.times.append(frame.time)
        if len(self.steps) == self.at:
            self.controls.request_reset()

    def close(self) -> None:
        pass


def falling(fixed: bool = False) -> pv.ParticleSystem:
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]), masses=1.0,
                    fixed=np.array([fixed, False]))
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    return s


@pytest.mark.parametrize("compiled", [True, False])
def test_a_reset_restarts_the_run_budget(compiled):
    sim = pv.Simulation(falling(), "rk4", dt=0.01)
    if not compiled:  # a controller makes the run step in Python, one step() at a time
        sim.add_controller(lambda _sim: None)
    assert (sim.compiled_reason() is None) == compiled
    sink = ResetAt(at=8)  # frame 8 is step 35: the reset comes before step 36
    summary = sim.run(steps=100, every=5, sinks=[sink])
    assert sim.step_count == 100 and abs(sim.system.time - 1.0) < 1e-9, "the full run after the reset"
    assert sink.steps == [0, 5, 10, 15, 20, 25, 30, 35] + list(range(5, 101, 5))
    assert summary.frames == len(sink.steps)
    # the run after the reset is the run from the start, bit for bit
    ref = pv.Simulation(falling(), "rk4", dt=0.01)
    ref.run(steps=100)
    assert np.array_equal(sim.system.get_state(), ref.system.get_state())


def test_without_a_reset_the_budget_is_unchanged():
    sim = pv.Simulation(falling(), "rk4", dt=0.01)
    sink = ResetAt(at=None)
    sim.run(steps=23, every=5, sinks=[sink])
    sim.run(steps=7, every=5, sinks=[sink])  # a second run continues from step 23
    assert sim.step_count == 30
    assert sink.steps == [0, 5, 10, 15, 20, 23, 28]  # each run: its frame 0, then every 5th of its steps


def test_scene_info_names_the_pinned_particles():
    sim = pv.Simulation(falling(fixed=True), "rk4", dt=0.01)
    info = sim.scene_info()
    assert info.fixed is not None and info.fixed.tolist() == [True, False]
    assert sim.scene_info().fixed is not sim.system.fixed  # a copy: later pins do not change it
    assert pv.Simulation(falling(), "rk4", dt=0.01).scene_info().fixed is None  # nothing pinned

"""Simulation: the step loop, clock, emitters, collision pass, stability watchdog and sinks."""

from __future__ import annotations

import math
import sys
import threading
import time as _time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import compiled_run, kernels
from .clock import Clock, stability_error
from .errors import ConstraintError, StabilityError, StepSizeError
from .frame_source import FrameSource
from .integrators import Integrator, make_integrator
from .kernels.compile_clock import compile_seconds
from .paths import check_distinct
from .progress import Progress
from .sink import Controls, SceneInfo, Sink, auto_bounds, pad_bounds
from .state import ParticleState
from .step_plan import StepPlan, plan_key, plan_step
from .system import ParticleSystem, StateBuffers
from .validation import as_real

if TYPE_CHECKING:  # pragma: no cover
    from .mouse import MouseGrab


@dataclass
class RunSummary:
    """What :meth:`Simulation.run` did: steps taken, simulated and wall-clock seconds, frames, files."""

    steps: int
    sim_time: float
    wall_time: float
    frames: int
    outputs: list[str] = field(default_factory=list)
    #: seconds of ``wall_time`` spent compiling kernels (a scene's first run on this machine; 0 once
    #: numba's cache holds them)
    compile_time: float = 0.0


class Simulation:
    """Steps a :class:`ParticleSystem` with an integrator and streams frames to sinks.

    Args:
        system: the particle system (forces and colliders already added, or added later).
        integrator: a name (``euler``, ``symplectic_euler``, ``midpoint``, ``rk4``, ``verlet``,
            ``implicit_euler``, ``rk23``, ``rk45``, ``dop853``) or an
            :class:`~particleviz.integrators.Integrator`.
        dt: step in seconds (for adaptive integrators the frame interval: each step advances exactly dt).
        emitters: :class:`~particleviz.emitters.Emitter` objects run at the start of each step.
        rest_speed: normal speed (m/s) below which a collision is resting contact rather than a bounce;
            default ``2 * dt * |g|`` from the scene's gravity, which makes resting particles settle exactly.
        name: scene name used by sinks.
        description: one line saying what the scene shows, for the viewers' "about" panel (with the
            integrator and dt); ``Simulation.legend`` (``[(label, (r, g, b))]``) says what its colours mean.

    Each step: controllers and emitters run, the integrator advances the state by ``dt``, colliders
    respond, expired particles are removed, and the watchdog raises :class:`StabilityError` the moment
    the state becomes non-finite (naming the step, the time and the particles).
    """

    def __init__(self, system: ParticleSystem, integrator: str | Integrator = "rk4", dt: float = 1e-3, *,
                 emitters: Iterable = (), rest_speed: float | None = None, name: str = "scene",
                 description: str = "") -> None:
        if not isinstance(system, ParticleSystem):
            raise TypeError(f"system must be a ParticleSystem, got {type(system).__name__}")
        self.system = system
        self.integrator = make_integrator(integrator)
        self.dt = as_real(dt, "dt", positive=True)
        self.emitters = self._checked_emitters(emitters)
        self._rest_speed = None if rest_speed is None else as_real(rest_speed, "rest_speed", nonnegative=True)
        if not isinstance(name, str):
            raise TypeError(f"Simulation name must be a string, got {type(name).__name__}")
        self.name = name
        self.step_count = 0
        self.controllers: list[Callable[[Simulation], None]] = []
        # drawing hints for sinks
        self.radius = 0.02
        self.color: tuple[int, int, int] = (70, 130, 230)
        self.colors: np.ndarray | None = None
        #: (2, dim) lower/upper corners (m) of the box viewers frame; None: the colliders and first state
        self.view_bounds: np.ndarray | None = None
        #: one line saying what the scene shows, and what its colours mean (``[(label, (r, g, b))]``):
        #: both viewers show them with the integrator and dt (see :class:`~particleviz.sink.SceneInfo`)
        self.description = _checked_description(description)
        self.legend: list[tuple[str, tuple[int, int, int]]] = []
        self.extra: dict = {}
        self.last_step_seconds = 0.0
        self._plan: StepPlan | None = None  # what each step does (see step_plan), until the scene changes
        self._y0: np.ndarray | None = None  # the state at the start of the step (for the contact pass)
        self._x0: np.ndarray | None = None  # the positions at the start of the step (for the projection)
        self._frames = FrameSource(system)
        self._clock = Clock(system.time, 0, self.dt)
        self._snapshot: _Snapshot | None = None
        self._reset_requested = threading.Event()
        self._program: compiled_run.Program | None = None
        self._program_key: tuple | None = None
        # steps per compiled chunk, adapted to last at most MAX_CHUNK_SECONDS; the first is one step, as
        # its time is unknown (a first run's kernels may run as Python: see kernels.interpreted)
        self._chunk_cap = 1

    def _checked_emitters(self, emitters: Iterable) -> list:
        from .emitters import Emitter

        if isinstance(emitters, (str, bytes)) or not isinstance(emitters, Iterable):
            raise TypeError("Simulation emitters must be a list of Emitter objects, got "
                            f"{type(emitters).__name__}")
        out = list(emitters)
        for i, em in enumerate(out):
            if not isinstance(em, Emitter):
                raise TypeError(f"Simulation emitters[{i}] must be a particleviz Emitter, got "
                                f"{type(em).__name__} {em!r}")
            if any(e is em for e in out[:i]):
                raise ValueError(f"Simulation emitters[{i}] is the same Emitter object as an earlier one")
            em.check(self.system.dim, self.dt)
        return out

    @property
    def dt(self) -> float:
        """Step in seconds (> 0); may be changed between steps."""
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._dt = as_real(value, "dt", positive=True)

    # ------------------------------------------------------------------ planning
    def add_controller(self, fn: Callable[[Simulation], None]) -> None:
        """Call ``fn(simulation)`` before every step (e.g. to animate spring rest lengths)."""
        self.controllers.append(fn)

    @property
    def rest_speed(self) -> float:
        """Normal speed (m/s) below which a collision is resting contact (the given one, or the default
        ``2 dt |g|`` of the scene as it is now)."""
        return self.step_plan().rest_speed

    def step_plan(self) -> StepPlan:
        """What each step does for the scene as it is now (:func:`~particleviz.step_plan.plan_step`:
        the colliders the integrator fuses, the contact pass after the step, the user colliders), made
        again only when the scene, the integrator or dt changed."""
        if self._plan is None or self._plan.key != plan_key(self.system, self.integrator, self.dt):
            self._plan = plan_step(self.system, self.integrator, self.dt, self._rest_speed)
            self.system.contact = self._plan.contact
            self._forget_program()
        return self._plan

    # ------------------------------------------------------------------ compiled runs
    def _forget_program(self) -> None:
        """The scene changed: the compiled program (see :mod:`particleviz.compiled_run`) is rebuilt on use."""
        self._program = None
        self._program_key = None

    def compiled_reason(self) -> str | None:
        """Why :meth:`run` would take the next steps one Python step at a time (None: it advances them in
        compiled chunks, see :mod:`particleviz.compiled_run`)."""
        return compiled_run.why_not(self.system, self.integrator, self.step_plan(),
                                    controllers=bool(self.controllers), emitters=bool(self.emitters))

    def _program_now(self) -> compiled_run.Program | None:
        """The compiled program for the scene as it is now, or None when it must step in Python."""
        plan = self.step_plan()
        known = self._program_key
        if self._program is None and known is not None and known[0] == plan.key:
            return None  # what keeps a scene in Python changes only with the scene (a new plan key)
        key = (plan.key, self.system.edits, self.system.n, self.system.capacity)
        if key != self._program_key:
            self._program = (None if self.compiled_reason()
                             else compiled_run.Program(self.system, self.integrator, plan))
            self._program_key = key
        return self._program

    def _advance(self, steps: int) -> int:
        """Advance by up to ``steps`` (>= 1) steps; returns how many: a compiled chunk when the scene
        allows it, else one :meth:`step`."""
        if self.controllers or self.emitters:
            self.step()
            return 1
        self._begin()
        program = self._program_now()
        if program is None:
            self.step()
            return 1
        edits = self.system.edits
        chunk = compiled_run.advance(program, self.system, self.integrator, self._clock, self.step_count,
                                     min(steps, self._chunk_cap))
        self.step_count += chunk.steps
        if chunk.steps:
            self.last_step_seconds = chunk.seconds / chunk.steps
        if chunk.error is not None:
            raise chunk.error
        if self.system.edits == edits + program.bumped:
            # only the chunk's own contacts bumped system.edits: no parameter of the program changed
            # (a grab or a move from a viewer thread during the chunk does change it: then it is rebuilt)
            key = self._program_key
            if key is not None:
                self._program_key = (key[0], self.system.edits, *key[2:])
        self._chunk_cap = max(1, min(1 << 22, int(compiled_run.MAX_CHUNK_SECONDS
                                                  / max(self.last_step_seconds, 1e-9))))
        return chunk.steps

    # ------------------------------------------------------------------ stepping
    def _begin(self) -> None:
        """What every step or compiled chunk starts with: the reset snapshot (once), the clock's origin
        after a change of dt, and a reset the viewer asked for."""
        if self._snapshot is None:
            self._snapshot = _Snapshot.take(self)
        if self._clock.dt != self.dt:
            self._clock = Clock(self.system.time, self.step_count, self.dt)
        if self._reset_requested.is_set():
            self.reset()

    def step(self) -> None:
        """Advance the simulation by one step of ``dt`` seconds."""
        self._begin()
        self._before_step()
        if self._clock.dt != self.dt:  # a controller changed dt: the new clock starts at this step
            self._clock = Clock(self.system.time, self.step_count, self.dt)
        system = self.system
        plan = self.step_plan()
        b = system.buffers()
        n = b.n
        t0 = system.time
        start = _time.perf_counter()
        y0 = self._start_state(b) if plan.needs_prev else None
        cp = plan.contact
        inside = cp is not None and self.integrator.locates_contacts  # per substep, by the integrator
        if cp is not None and not inside:
            cp.begin(b.y, b.free, n, self.dt)
        # an integrator that projects inside its step ("own": Verlet's RATTLE) needs nothing here
        solver = None if self.integrator.projection == "own" else system.projecting_solver()
        shake = solver is not None and self.integrator.projection == "shake"
        x0 = self._constraint_start(b) if shake else None
        predicting = solver if shake else None  # its multipliers only start the SHAKE projection
        if predicting is not None:
            predicting.rhs_weight = self.integrator.shake_rhs_weight
        try:
            bad = self.integrator.step(system, self.dt, plan.fused)
        except (ConstraintError, StepSizeError) as exc:  # the solver does not know the step: name it here
            exc.locate(self.step_count + 1, t0)
            raise
        finally:
            if predicting is not None:
                predicting.rhs_weight = 1.0
        contacts = self.integrator.last_contacts if inside else 0
        if cp is not None and not inside:
            assert y0 is not None  # plan.needs_prev holds whenever the contact pass runs after the step
            contacts += cp.finish(y0, b.y, b.free, n, self.dt)
        for collider in plan.user_colliders:
            prev = y0[0] if y0 is not None and collider.needs_previous_positions else None
            contacts += collider.resolve(b.y[0], b.y[1], prev, b.free, n, plan.rest_speed)
        if contacts:
            system.edits += 1
        counted = False
        if solver is not None:
            if bad is None or plan.post_colliders:  # a non-finite state is the watchdog's to name
                bad, counted = kernels.count_nonfinite(b.y, n), True
            if not bad:
                try:  # back onto the constraints (see ConstraintSolver.project)
                    solver.project(system, x0, self.dt if x0 is not None else None)
                except ConstraintError as exc:
                    exc.locate(self.step_count + 1, t0)
                    raise
        self.last_step_seconds = _time.perf_counter() - start
        self.step_count += 1
        system.time = self._clock.time(self.step_count)
        if not counted and (bad is None or plan.post_colliders):
            bad = kernels.count_nonfinite(b.y, n)
        if bad:
            raise stability_error(self.step_count, t0, b.y[:, :, :n], self.dt)
        if self.emitters:
            system.remove_expired()

    def _before_step(self) -> None:
        """The controllers, then the emitters."""
        for fn in self.controllers:
            fn(self)
        if self.controllers:
            # controllers may write into the state views in place: cached derivatives are stale
            self.system.edits += 1
        for em in self.emitters:
            em.update(self.system, self.dt)

    def _constraint_start(self, b: StateBuffers) -> np.ndarray:
        """The positions at the start of the step (``(dim, capacity)``, a buffer kept between steps), where
        a SHAKE/RATTLE projection takes the constraints' Jacobian."""
        if self._x0 is None or self._x0.shape != b.y[0].shape:
            self._x0 = np.empty_like(b.y[0])
        np.copyto(self._x0[:, :b.n], b.y[0, :, :b.n])
        return self._x0

    def _start_state(self, b: StateBuffers) -> np.ndarray:
        """A copy of the state at the start of the step (the contact pass after it reads where each
        particle started), in a buffer kept between steps."""
        if self._y0 is None or self._y0.shape != b.y.shape:
            self._y0 = np.empty_like(b.y)
        np.copyto(self._y0[:, :, :b.n], b.y[:, :, :b.n])
        return self._y0

    def run(self, steps: int | None = None, duration: float | None = None, sinks: Sequence[Sink] = (),
            every: int = 1, progress: bool = False, *,
            check: Callable[[Simulation], None] | None = None) -> RunSummary:
        """Run ``steps`` steps (or ``duration`` seconds), writing every ``every``-th step to ``sinks``.

        Frame 0 (the initial state) is written too. Sinks are always closed, also when the run raises,
        so recordings hold every frame written before a failure. A :meth:`reset` during the run (a
        viewer's Reset, :meth:`request_reset`) restarts the count: the run then goes its full length
        from the initial state again.

        When the scene has only built-in forces, colliders and integrators (and no controllers,
        emitters or constraints), the steps between two frames run in one compiled call (in chunks of at
        most ~0.2 s, so Ctrl-C and reset requests are seen), with the same results bit for bit as
        :meth:`step` in a loop; :meth:`compiled_reason` says why a scene steps in Python instead.

        ``check(simulation)``, if given, is called before every step or compiled chunk; it may raise to
        end the run (the sinks are closed as for any failure), e.g. ``KeyboardInterrupt`` once a stop was
        requested. Unlike a controller it must not change the scene, and the run keeps its compiled
        chunks.
        """
        total = _total_steps(steps, duration, self.dt)
        every = _checked_every(every)
        _check_sinks(sinks)
        wall0 = _time.perf_counter()
        compiling0 = compile_seconds()
        frames = 0
        opened: list[Sink] = []
        bar = Progress(total) if progress else None
        try:
            if sinks:
                self._open(sinks, every, opened)
                self._write(sinks)
                frames += 1
            k = 0
            while k < total:
                # all the steps up to the next frame in one compiled chunk where the scene allows it
                stop = min(total, (k // every + 1) * every) if sinks else total
                before = self.step_count
                if check is not None:
                    check(self)
                n = self._advance_noting_step(stop - k)
                # a reset (a viewer's Reset) happens before the advance's steps and sets step_count back:
                # the run's budget restarts, counting the n steps taken since the reset
                k = n if self.step_count - n < before else k + n
                if sinks and k % every == 0:
                    self._write(sinks)
                    frames += 1
                if bar is not None:
                    bar.update(k)
        finally:
            if bar is not None:
                bar.close()
            _close(opened)
        outputs = [p for s in sinks for p in s.outputs()]
        return RunSummary(total, total * self.dt, _time.perf_counter() - wall0, frames, outputs,
                          compile_seconds() - compiling0)

    def _advance_noting_step(self, steps: int) -> int:
        """:meth:`_advance`; an error from the user's code (a force field, a controller) says when."""
        try:
            return self._advance(steps)
        except (StabilityError, KeyboardInterrupt):
            raise
        except Exception as exc:  # keep the type, add the step and time
            _note_step(exc, self.step_count + 1, self.system.time)
            raise

    def _open(self, sinks: Sequence[Sink], every: int, opened: list[Sink]) -> None:
        """Bind and open ``sinks`` (appended to ``opened`` as each opens, so a failure closes those)."""
        controls = Controls(self.mouse_grab, self.request_reset, lambda: self.system.fixed)
        for sink in sinks:
            sink.bind(controls)
        info = self.scene_info(every)
        for sink in sinks:
            sink.open(info)
            opened.append(sink)
        self._frames.opened(len(info.springs))

    def _write(self, sinks: Sequence[Sink]) -> None:
        frame = self._frames.frame(sinks, self.step_count, self.last_step_seconds)
        for sink in sinks:
            sink.write(frame)

    # ------------------------------------------------------------------ scene description
    def spring_pairs(self) -> np.ndarray:
        """``(M, 2)`` all springs and rods of the system, for drawing."""
        return self._frames.spring_pairs()

    def scene_info(self, every: int = 1) -> SceneInfo:
        """The static description sinks receive when they open."""
        extra = {"integrator": self.integrator.name, **self.extra}
        colliders = [c.info() for c in self.system.colliders]
        colliders += [g for c in self.system.constraints for g in c.guides()]  # wires, pins
        bounds = (pad_bounds(self.view_bounds) if self.view_bounds is not None
                  else auto_bounds(self.system.positions, colliders))
        has_potential = any(f.has_potential for f in self.system.forces)
        fixed = np.array(self.system.fixed, dtype=bool)  # the pins, drawn apart by viewers
        return SceneInfo(
            name=self.name, dim=self.system.dim, springs=self.spring_pairs(), colliders=colliders,
            radius=self.radius, color=self.color, colors=self.colors, dt=self.dt, every=every, extra=extra,
            bounds=bounds, has_potential=has_potential, fixed=fixed if fixed.any() else None,
            description=_checked_description(self.description), legend=_checked_legend(self.legend),
        )

    # ------------------------------------------------------------------ interaction
    def mouse_grab(self, stiffness: float = 50.0, damping: float = 2.0) -> MouseGrab:
        """The simulation's mouse interaction (created on first use, with its spring in the system):
        grab a particle with Witkin's mouse spring, move the anchor, release. Viewers call it; the
        constants are updated on later calls."""
        from .mouse import MouseGrab

        grab = getattr(self, "_mouse_grab", None)
        if grab is None:
            grab = self._mouse_grab = MouseGrab(self, stiffness, damping)
        else:
            grab.stiffness, grab.damping = float(stiffness), float(damping)
        return grab

    # ------------------------------------------------------------------ reset
    def request_reset(self) -> None:
        """Ask for a reset to the initial state before the next step (safe from another thread)."""
        self._reset_requested.set()

    def reset(self) -> None:
        """Restore the state the simulation had before its first step."""
        self._reset_requested.clear()
        snap = self._snapshot
        if snap is None:
            return
        self.system.restore(snap.particles)
        self.step_count = snap.step
        self._clock = Clock(self.system.time, self.step_count, self.dt)
        for f, state in snap.forces:
            f.restore(state, snap.particles.n)
        for c, state in snap.constraints:
            c.restore(state, snap.particles.n)
        for e, state in snap.emitters:
            e.restore(state)
        for force in self.system.forces:
            force.release()
        self.integrator.reset()


@dataclass(frozen=True)
class _Snapshot:
    """What :meth:`Simulation.reset` restores: the particles, the step count, and each force's,
    constraint's and emitter's own snapshot."""

    particles: ParticleState
    step: int
    forces: list
    constraints: list
    emitters: list

    @classmethod
    def take(cls, sim: Simulation) -> _Snapshot:
        system = sim.system
        return cls(system.snapshot(), sim.step_count, [(f, f.snapshot()) for f in system.forces],
                   [(c, c.snapshot()) for c in system.constraints], [(e, e.snapshot()) for e in sim.emitters])


def _checked_description(description: object) -> str:
    if not isinstance(description, str):
        raise TypeError(f"Simulation.description must be a string, got {type(description).__name__}")
    return description


def _checked_legend(legend: object) -> list[tuple[str, tuple[int, int, int]]]:
    """``Simulation.legend`` as a list of ``(label, (r, g, b))``, or a ValueError naming the bad entry."""
    out = []
    entries: list[Any] = list(legend) if isinstance(legend, (list, tuple)) else [legend]
    for i, entry in enumerate(entries):
        try:
            label, rgb = entry
            r, g, b = (int(c) for c in rgb)
            if not isinstance(label, str) or not all(0 <= c <= 255 for c in (r, g, b)):
                raise ValueError
        except (TypeError, ValueError):
            raise ValueError(f"Simulation.legend[{i}] must be (label, (r, g, b)) with a string label and "
                             f"0-255 components, got {entry!r}") from None
        out.append((label, (r, g, b)))
    return out


def _note_step(exc: BaseException, step: int, t: float) -> None:
    """Record on ``exc`` (type unchanged) the step and simulated time at which it was raised."""
    if getattr(exc, "particleviz_step", None) is None:
        exc.particleviz_step = (int(step), float(t))  # type: ignore[attr-defined]
        exc.add_note(f"particleviz: raised during step {step} (t = {t:.6g} s at its start)")


def _total_steps(steps: int | None, duration: float | None, dt: float) -> int:
    """The number of steps of a run of ``steps`` steps or ``duration`` seconds (exactly one given)."""
    if (steps is None) == (duration is None):
        raise ValueError("give exactly one of steps or duration")
    if steps is not None:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
        return int(steps)
    d = as_real(duration, "duration", nonnegative=True)
    return int(math.ceil(d / dt - 1e-9))


def _checked_every(every: int) -> int:
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be a positive integer, got {every!r}")
    return int(every)


def _check_sinks(sinks: Sequence[Sink]) -> None:
    for i, sink in enumerate(sinks):
        if not isinstance(sink, Sink):
            raise TypeError(f"sinks must be particleviz.record.Sink objects, got {type(sink).__name__}")
        if any(s is sink for s in sinks[:i]):
            raise ValueError(f"sinks[{i}]: the same {type(sink).__name__} object is given twice")
    check_distinct([(f"sinks[{i}] ({type(s).__name__})", p)
                    for i, s in enumerate(sinks) for p in s.outputs()])


def _close(opened: list[Sink]) -> None:
    """Close every opened sink, also when one fails; the first failure is raised unless an exception is
    already on its way."""
    errors: list[BaseException] = []
    for sink in opened:
        try:
            sink.close()
        except BaseException as exc:  # keep closing the others, a Ctrl-C during one's close included
            errors.append(exc)
    interrupt = next((e for e in errors if isinstance(e, KeyboardInterrupt)), None)
    if interrupt is not None:
        raise interrupt
    if errors and sys.exc_info()[0] is None:
        raise errors[0]

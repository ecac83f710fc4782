"""Simulation: the step loop, clock, emitters, collision pass, stability watchdog and sinks."""

from __future__ import annotations

import math
import sys
import threading
import time as _time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import compiled_run, kernels
from .colliders import Collider
from .contact import ContactPass
from .errors import StabilityError
from .frames import Frame, SceneInfo
from .integrators import Integrator, make_integrator
from .paths import check_distinct
from .record.base import Sink
from .records import FusedColliders
from .system import ParticleSystem
from .validation import as_real

if TYPE_CHECKING:  # pragma: no cover
    from .interaction import MouseGrab


@dataclass
class RunSummary:
    """What :meth:`Simulation.run` did: steps taken, simulated and wall-clock seconds, frames, files."""

    steps: int
    sim_time: float
    wall_time: float
    frames: int
    outputs: list[str] = field(default_factory=list)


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

    Each step: controllers and emitters run, the integrator advances the state by ``dt``, colliders
    respond, expired particles are removed, and the watchdog raises :class:`StabilityError` the moment
    the state becomes non-finite (naming the step, the time and the particles).
    """

    def __init__(self, system: ParticleSystem, integrator: str | Integrator = "rk4", dt: float = 1e-3, *,
                 emitters: Iterable = (), rest_speed: float | None = None, name: str = "scene") -> None:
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
        self.extra: dict = {}
        self.last_step_seconds = 0.0
        self._prepared_key: tuple | None = None
        self._fused = None  # what the integrator fuses (set by _prepare)
        self._y0: np.ndarray | None = None  # the state at the start of the step (for the contact pass)
        self._contact: ContactPass | None = None  # the built-in colliders resolved after the step
        self._user_colliders: list[Collider] = []
        self._points32 = np.zeros((0, 3), np.float32)  # float32 positions of the frame, reused
        self._clock = (system.time, 0, self.dt)  # (time origin, step at origin, dt)
        self._snapshot = None
        self._reset_requested = threading.Event()
        self._program: compiled_run.Program | None = None
        self._program_key: tuple | None = None
        self._chunk_cap = 64  # steps per compiled chunk, adapted to last at most MAX_CHUNK_SECONDS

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

    def _plan_key(self) -> tuple:
        """What the per-step plan depends on: the scene, the integrator (fused planes) and dt (rest speed)."""
        return (self.system.version, id(self.integrator), self.dt)

    def _prepare(self) -> None:
        """Decide once per scene change what each step must do (pay only for what the scene uses).

        A fusing integrator (``fuses_colliders``) gets every collider whose ``fused()`` describes it, up
        to ``FusedColliders.capacity``, in the scene's order, as one :class:`FusedColliders`; one that
        Every other collider is resolved after the step, and only those decide whether the step needs a
        copy of the start positions.
        """
        system = self.system
        plan = system.plan()
        g = float(np.linalg.norm(plan.g))
        self.rest_speed = self._rest_speed if self._rest_speed is not None else 2.0 * self.dt * g
        fused: list = []  # (collider, FusedCollider)
        if self.integrator.fuses_colliders:
            for c in system.colliders:
                record = c.fused()
                if record is not None and len(fused) < FusedColliders.capacity:
                    fused.append((c, record))
        taken = [c for c, _ in fused]
        self._post_colliders = [c for c in system.colliders if not any(c is t for t in taken)]
        # the built-in ones go to the one contact implementation together (the earliest impact first),
        # with the step's start state; a user collider's own resolve runs after them
        records = [(c, c.contact_record()) for c in self._post_colliders]
        builtin = [r for _, r in records if r is not None]
        self._contact = (ContactPass(builtin, system.dim, self.rest_speed, self.integrator.contact_forces)
                         if builtin else None)
        system.contact = self._contact
        self._user_colliders = [c for c, r in records if r is None]
        # the start state is copied only for a contact pass after the whole step (an integrator that
        # locates contacts runs it per substep from its own buffers) or a user collider that reads it
        self._needs_prev = ((self._contact is not None and not self.integrator.locates_contacts)
                            or any(c.needs_previous_positions for c in self._user_colliders))
        self._fused = FusedColliders(tuple(r for _, r in fused), self.rest_speed) if fused else None
        self._prepared_key = self._plan_key()
        self._forget_program()

    # ------------------------------------------------------------------ compiled runs
    def _forget_program(self) -> None:
        """The scene changed: the compiled program (see :mod:`particleviz.compiled_run`) is rebuilt on use."""
        self._program = None
        self._program_key = None

    def compiled_reason(self) -> str | None:
        """Why :meth:`run` would take the next steps one Python step at a time (None: it advances them in
        compiled chunks, see :mod:`particleviz.compiled_run`)."""
        if self._plan_key() != self._prepared_key:
            self._prepare()
        return compiled_run.why_not(self)

    def _program_now(self) -> compiled_run.Program | None:
        """The compiled program for the scene as it is now, or None when it must step in Python."""
        refused = self._program is None and self._program_key is not None
        if refused and self._program_key[0] == self._prepared_key:
            return None  # what keeps a scene in Python changes only with the scene (a new plan key)
        key = (self._prepared_key, self.system.edits, self.system.n, self.system.capacity)
        if key != self._program_key:
            self._program = None if compiled_run.why_not(self) else compiled_run.Program(self)
            self._program_key = key
        return self._program

    def _advance(self, steps: int) -> int:
        """Advance by up to ``steps`` (>= 1) steps; returns how many: a compiled chunk when the scene
        allows it, else one :meth:`step`."""
        if self.controllers or self.emitters:
            self.step()
            return 1
        self._begin()
        if self._plan_key() != self._prepared_key:
            self._prepare()
        program = self._program_now()
        if program is None:
            self.step()
            return 1
        edits = self.system.edits
        done = compiled_run.advance(self, program, min(steps, self._chunk_cap))
        if self.system.edits == edits + program.bumped:
            # only the chunk's own contacts bumped system.edits: no parameter of the program changed
            # (a grab or a move from a viewer thread during the chunk does change it: then it is rebuilt)
            self._program_key = (*self._program_key[:1], self.system.edits, *self._program_key[2:])
        self._chunk_cap = max(1, min(1 << 22, int(compiled_run.MAX_CHUNK_SECONDS
                                                  / max(self.last_step_seconds, 1e-9))))
        return done

    # ------------------------------------------------------------------ stepping
    def _begin(self) -> None:
        """What every step or compiled chunk starts with: the reset snapshot (once), the clock's origin
        after a change of dt, and a reset the viewer asked for."""
        if self._snapshot is None:
            self._snapshot = self._take_snapshot()
        if self._clock[2] != self.dt:
            self._clock = (self.system.time, self.step_count, self.dt)
        if self._reset_requested.is_set():
            self.reset()

    def step(self) -> None:
        """Advance the simulation by one step of ``dt`` seconds."""
        self._begin()
        system = self.system
        for fn in self.controllers:
            fn(self)
        if self.controllers:
            # controllers may write into the state views in place: cached derivatives are stale
            system.edits += 1
        for em in self.emitters:
            em.update(system, self.dt)
        if self._plan_key() != self._prepared_key:
            self._prepare()
        n = system.n
        t0 = system.time
        start = _time.perf_counter()
        y0 = None
        if self._needs_prev:  # the contact pass after the step needs where each particle started it
            if self._y0 is None or self._y0.shape != system._y.shape:
                self._y0 = np.empty_like(system._y)
            y0 = self._y0
            np.copyto(y0[:, :, :n], system._y[:, :, :n])
        cp = self._contact
        inside = cp is not None and self.integrator.locates_contacts  # per substep, by the integrator
        if cp is not None and not inside:
            cp.begin(system._y, system._free, n, self.dt)
        bad = self.integrator.step(system, self.dt, self._fused)
        contacts = 0
        if inside:
            contacts += self.integrator.last_contacts
        elif cp is not None:
            contacts += cp.finish(y0, system._y, system._free, n, self.dt)
        for collider in self._user_colliders:
            prev = y0[0] if collider.needs_previous_positions else None
            contacts += collider.resolve(system._y[0], system._y[1], prev, system._free, n, self.rest_speed)
        if contacts:
            system.edits += 1
        self.last_step_seconds = _time.perf_counter() - start
        self.step_count += 1
        # the clock is origin + steps * dt, not a running sum, so t has no accumulated round-off
        system.time = self._clock[0] + (self.step_count - self._clock[1]) * self.dt
        if bad is None or self._post_colliders:
            bad = kernels.count_nonfinite(system._y, n)
        if bad:
            y = system._y[:, :, :n]
            idx = np.flatnonzero(~np.all(np.isfinite(y), axis=(0, 1)))
            raise StabilityError(self.step_count, t0, idx,
                                 hint=f"try a smaller dt than {self.dt:g} s or integrator='implicit_euler'")
        if self.emitters:
            if system.remove_expired():
                self._prepare()

    def run(self, steps: int | None = None, duration: float | None = None, sinks: Sequence[Sink] = (),
            every: int = 1, progress: bool = False) -> RunSummary:
        """Run ``steps`` steps (or ``duration`` seconds), writing every ``every``-th step to ``sinks``.

        Frame 0 (the initial state) is written too. Sinks are always closed, also when the run raises,
        so recordings hold every frame written before a failure.

        When the scene has only built-in forces, colliders and integrators (and no controllers,
        emitters or constraints), the steps between two frames run in one compiled call (in chunks of at
        most ~0.2 s, so Ctrl-C and reset requests are seen), with the same results bit for bit as
        :meth:`step` in a loop; :meth:`compiled_reason` says why a scene steps in Python instead.
        """
        if (steps is None) == (duration is None):
            raise ValueError("give exactly one of steps or duration")
        if steps is not None:
            if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
                raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
            total = int(steps)
        else:
            d = as_real(duration, "duration", nonnegative=True)
            total = int(math.ceil(d / self.dt - 1e-9))
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        every = int(every)
        for i, sink in enumerate(sinks):
            if not isinstance(sink, Sink):
                raise TypeError(f"sinks must be particleviz.record.Sink objects, got {type(sink).__name__}")
            if any(s is sink for s in sinks[:i]):
                raise ValueError(f"sinks[{i}]: the same {type(sink).__name__} object is given twice")
        check_distinct([(f"sinks[{i}] ({type(s).__name__})", p)
                        for i, s in enumerate(sinks) for p in s.outputs()])
        wall0 = _time.perf_counter()
        frames = 0
        opened: list[Sink] = []
        bar = _Progress(total) if progress else None
        try:
            if sinks:
                for sink in sinks:
                    sink.bind(self)
                info = self.scene_info(every)
                for sink in sinks:
                    sink.open(info)
                    opened.append(sink)
                self._spring_count = len(info.springs)
                self._write(sinks)
                frames += 1
            k = 0
            while k < total:
                # all the steps up to the next frame in one compiled chunk where the scene allows it
                stop = min(total, (k // every + 1) * every) if sinks else total
                try:
                    k += self._advance(stop - k)
                except (StabilityError, KeyboardInterrupt):
                    raise
                except Exception as exc:  # the user's force field or controller: say when, keep the type
                    _note_step(exc, self.step_count + 1, self.system.time)
                    raise
                if sinks and k % every == 0:
                    self._write(sinks)
                    frames += 1
                if bar is not None:
                    bar.update(k)
        finally:
            if bar is not None:
                bar.close()
            errors = []
            for sink in opened:
                try:
                    sink.close()
                except Exception as exc:  # keep closing the others
                    errors.append(exc)
            if errors and sys.exc_info()[0] is None:
                raise errors[0]
        outputs = [p for s in sinks for p in s.outputs()]
        return RunSummary(total, total * self.dt, _time.perf_counter() - wall0, frames, outputs)

    def _write(self, sinks: Sequence[Sink]) -> None:
        system = self.system
        want_v = any(s.wants_velocities for s in sinks)
        copy = any(s.keeps_frames for s in sinks)
        springs = None
        count = sum(len(seg) for seg in self._segment_sets())
        if count != self._spring_count:  # the topology changed (particles removed with their springs)
            springs = self.spring_pairs()
            self._spring_count = count
        n = system.n
        points32 = None
        for sink in sinks:  # a sink may offer its own buffer: then nothing is copied for it
            points32 = sink.points_buffer(n)
            if points32 is not None:
                if (points32.shape != (n, 3) or points32.dtype != np.float32
                        or not points32.flags.c_contiguous):
                    raise ValueError(f"{type(sink).__name__}.points_buffer({n}) must return an ({n}, 3) "
                                     f"C-contiguous float32 array, got {points32.dtype} {points32.shape}")
                break
        if points32 is None:
            if len(self._points32) < n:
                self._points32 = np.empty((max(n, system.capacity), 3), np.float32)
            points32 = self._points32[:n]
        kinetic, potential = system.frame_state(points32)
        positions, velocities = system.positions, system.velocities
        if copy:
            positions, velocities = positions.copy(), velocities.copy() if want_v else None
            points32 = points32.copy()
        else:
            positions, velocities = _read_only(positions), _read_only(velocities) if want_v else None
            points32 = _read_only(points32)
        frame = Frame(
            step=self.step_count,
            time=system.time,
            positions=positions,
            velocities=velocities,
            kinetic_energy=kinetic,
            potential_energy=potential,
            step_seconds=self.last_step_seconds,
            springs=springs,
            points32=points32,
        )
        for sink in sinks:
            sink.write(frame)

    # ------------------------------------------------------------------ scene description
    def _segment_sets(self) -> list[np.ndarray]:
        """What forces and constraints (rods) draw as lines, one ``(M, 2)`` array each."""
        owners = [*self.system.forces, *self.system.constraints]
        return [seg for seg in (o.segments() for o in owners) if seg is not None]

    def spring_pairs(self) -> np.ndarray:
        """``(M, 2)`` all springs and rods of the system, for drawing."""
        sets = self._segment_sets()
        return np.concatenate(sets) if sets else np.zeros((0, 2), dtype=np.int64)

    def scene_info(self, every: int = 1) -> SceneInfo:
        """The static description sinks receive when they open."""
        from .record.framing import auto_bounds, pad_bounds

        extra = {"integrator": self.integrator.name, **self.extra}
        colliders = [c.info() for c in self.system.colliders]
        colliders += [g for c in self.system.constraints for g in c.guides()]  # wires, pins
        if self.view_bounds is not None:
            bounds = pad_bounds(self.view_bounds)
        else:
            bounds = auto_bounds(self.system.positions, colliders)
        has_potential = any(f.has_potential for f in self.system.forces)
        return SceneInfo(
            name=self.name, dim=self.system.dim, springs=self.spring_pairs(), colliders=colliders,
            radius=self.radius, color=self.color, colors=self.colors, dt=self.dt, every=every, extra=extra,
            bounds=bounds, has_potential=has_potential,
        )

    # ------------------------------------------------------------------ interaction
    def mouse_grab(self, stiffness: float = 50.0, damping: float = 2.0) -> MouseGrab:
        """The simulation's mouse interaction (created on first use, with its spring in the system):
        grab a particle with Witkin's mouse spring, move the anchor, release. Viewers call it; the
        constants are updated on later calls."""
        from .interaction import MouseGrab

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

    def _take_snapshot(self) -> dict:
        s = self.system
        n = s.n
        return {
            "n": n, "time": s.time, "step": self.step_count,
            "y": s._y[:, :, :n].copy(), "mass": s._mass[:n].copy(), "free": s._free[:n].copy(),
            "death": s._death[:n].copy(),
            "forces": [(f, f.snapshot()) for f in s.forces],
            "emitters": [(e, e.rng.bit_generator.state, e._carry, e.emitted, e._deaths.copy())
                         for e in self.emitters],
        }

    def reset(self) -> None:
        """Restore the state the simulation had before its first step."""
        self._reset_requested.clear()
        snap = self._snapshot
        if snap is None:
            return
        s = self.system
        n = snap["n"]
        s._ensure_capacity(n)
        s._n = n
        s._y[:, :, :n] = snap["y"]
        s._mass[:n] = snap["mass"]
        s._inv_mass[:n] = 1.0 / snap["mass"]
        s._free[:n] = snap["free"]
        s._death[:n] = snap["death"]
        s.time = snap["time"]
        self.step_count = snap["step"]
        self._clock = (s.time, self.step_count, self.dt)
        for f, state in snap["forces"]:
            f.restore(state, n)
        for e, state, carry, emitted, deaths in snap["emitters"]:
            e.rng.bit_generator.state = state
            e._carry, e.emitted, e._deaths = carry, emitted, deaths.copy()
        for force in s.forces:
            force.release()
        self.integrator.reset()
        s.version += 1
        s.edits += 1


def _note_step(exc: BaseException, step: int, t: float) -> None:
    """Record on ``exc`` (type unchanged) the step and simulated time at which it was raised."""
    if getattr(exc, "particleviz_step", None) is None:
        exc.particleviz_step = (int(step), float(t))  # type: ignore[attr-defined]
        exc.add_note(f"particleviz: raised during step {step} (t = {t:.6g} s at its start)")


def _read_only(view: np.ndarray) -> np.ndarray:
    out = view.view()
    out.flags.writeable = False
    return out


class _Progress:
    """A minimal progress bar on stderr (only when stderr is a terminal or asked for)."""

    def __init__(self, total: int) -> None:
        self.total = max(total, 1)
        self.t0 = _time.perf_counter()
        self.last = 0.0

    def update(self, k: int) -> None:
        now = _time.perf_counter()
        if now - self.last < 0.2 and k < self.total:
            return
        self.last = now
        frac = k / self.total
        width = 30
        filled = int(width * frac)
        rate = k / max(now - self.t0, 1e-9)
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {k}/{self.total} steps "
                         f"{rate:,.0f} steps/s")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")
        sys.stderr.flush()

"""Exceptions raised by particleviz."""

from __future__ import annotations

import numpy as np


class StabilityError(RuntimeError):
    """The simulation state became non-finite (NaN or inf).

    Attributes:
        step: the step number whose result was non-finite (1 = the first step taken).
        time: simulated time in seconds at the start of that step.
        particles: indices of the offending particles (at most the first 20 are named in the message).
    """

    def __init__(self, step: int, time: float, particles: np.ndarray, hint: str = "") -> None:
        self.step = int(step)
        self.time = float(time)
        self.particles = np.asarray(particles, dtype=np.int64)
        shown = ", ".join(str(int(i)) for i in self.particles[:20])
        more = f" (+{len(self.particles) - 20} more)" if len(self.particles) > 20 else ""
        msg = (
            f"state became non-finite at step {self.step} (t = {self.time:.6g} s) "
            f"in {len(self.particles)} particle(s): {shown}{more}"
        )
        if hint:
            msg += f"; {hint}"
        super().__init__(msg)


class ConstraintError(StabilityError):
    """Constraints that cannot be satisfied: the Lagrange-multiplier solve is singular or ill-conditioned
    (constraint forces absurd next to the load they carry), it went non-finite, or the state left the
    constraints beyond a bound (a diverging drift feedback, a step too long for the constrained motion).

    A :class:`StabilityError`, so whatever handles a blown-up run handles this one too.

    Attributes:
        kind: ``"singular"``, ``"non-finite"``, ``"diverging"`` or ``"unconverged"`` (a linear solve or
            the projection onto the constraints missed its tolerance within its iteration cap).
        constraint: the constraint object; index: its position in ``system.constraints``.
        rows: the object's own rows involved (e.g. rod indices for :class:`~particleviz.Rods`).
        particles: the particles of those rows.
        step: the step being taken (1 = the first), -1 when the solve ran outside a simulation step.
        time: simulated time in seconds at the start of that step (the system's time when unknown).
    """

    def __init__(self, detail: str, kind: str, constraint: object, index: int, rows, particles,
                 step: int = -1, time: float = float("nan")) -> None:
        self.detail = detail
        self.kind = kind
        self.constraint = constraint
        self.index = int(index)
        self.rows = np.asarray(rows, dtype=np.int64)
        self.particles = np.asarray(particles, dtype=np.int64)
        self.locate(step, time)

    def locate(self, step: int, time: float) -> None:
        """Name the step (1 = the first; -1: outside a simulation step) and its start time (s) in the
        message: the solver does not know them, the simulation stepping the system does."""
        self.step = int(step)
        self.time = float(time)
        at = f"step {self.step} (t = {self.time:.6g} s)" if self.step > 0 else f"t = {self.time:.6g} s"
        RuntimeError.__init__(self, f"constraints cannot be satisfied at {at}: {self.detail}")


class StepSizeError(StabilityError):
    """An adaptive integrator (``rk45``, ``dop853``, ...) could not keep its tolerance: the step size it
    needs underflowed, or one step took more than its ``max_substeps``. The state is still finite (the
    step was not taken); the problem is too stiff or too sharp for an explicit adaptive integrator at
    this ``rtol``/``atol``.

    A :class:`StabilityError`, so whatever handles a blown-up run handles this one too.

    Attributes:
        kind: ``"underflow"`` or ``"substeps"``.
        integrator: the integrator's name; reached: the simulated time it got to within the step [s].
        step: the step being taken (1 = the first), -1 when unknown; time: that step's start time [s].
        particles: empty (every particle's error counts in the estimate).
    """

    def __init__(self, kind: str, integrator: str, reached: float, max_substeps: int = 0,
                 step: int = -1, time: float = float("nan")) -> None:
        self.kind = kind
        self.integrator = integrator
        self.reached = float(reached)
        self.max_substeps = int(max_substeps)
        self.particles = np.zeros(0, dtype=np.int64)
        self.locate(step, time)

    def locate(self, step: int, time: float) -> None:
        """Name the step (1 = the first) and its start time [s]: the integrator does not know them."""
        self.step = int(step)
        self.time = float(time)
        at = f"step {self.step} (t = {self.time:.6g} s)" if self.step > 0 else f"t = {self.time:.6g} s"
        why = ("its step size underflowed" if self.kind == "underflow"
               else f"it took more than max_substeps={self.max_substeps} substeps")
        RuntimeError.__init__(
            self, f"{self.integrator} could not keep its tolerance in {at}: {why} at "
            f"t = {self.reached:.9g} s; the problem is too stiff or too sharp for it at this rtol/atol: "
            "loosen them, or use a fixed step (integrator='implicit_euler' for stiff springs)")


class RecordingError(OSError):
    """Writing a recording failed (the disk is full, the file-size limit was reached, an I/O error).

    The run stops at the first failed write; the file keeps every frame written before it (read it with
    :func:`particleviz.record.load_recording`). ``errno`` is the failed write's (``ENOSPC``, ``EFBIG``,
    ...), ``filename`` the recording's path.
    """

    def __init__(self, path: str, exc: OSError, what: str = "recording") -> None:
        self.what = what
        reason = describe_write_error(exc)
        super().__init__(exc.errno, f"{what}: cannot write {str(path)!r}: {reason}")
        self.filename = str(path)

    def __str__(self) -> str:
        return str(self.args[1]) if len(self.args) > 1 else super().__str__()


def describe_write_error(exc: OSError) -> str:
    """A short reason for a failed write; a full disk, a quota and a file-size limit all read
    "no space left on device" (with which one in brackets)."""
    import errno

    if exc.errno == errno.ENOSPC:
        return "no space left on device"
    if exc.errno == errno.EFBIG:
        return "no space left on device (file size limit reached)"
    if exc.errno == getattr(errno, "EDQUOT", -1):
        return "no space left on device (disk quota exceeded)"
    return exc.strerror or str(exc)

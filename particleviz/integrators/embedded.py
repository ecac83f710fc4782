"""Adaptive explicit Runge–Kutta pairs with embedded error estimates: rk23, rk45 and dop853.

Each :meth:`EmbeddedRK.step` advances exactly the frame interval with as many internal substeps as the
error control needs. The tableaux are in :mod:`.tableaux`.

DOP853 is the explicit 12-stage eighth-order method of Prince & Dormand with the error control of
Hairer's DOP853 code: a fifth-order and a third-order embedded estimate combined as

    err = err5^2 / sqrt(err5^2 + 0.01 err3^2)        (RMS norms, Hairer's scaling atol + rtol |y|)

which behaves like an order-8 estimate for small steps (so the controller uses the exponent 1/8) and like
the robust fifth-order one for large steps. A thirteenth evaluation at the new state is reused as the
first stage of the next substep (first same as last), so an accepted substep costs 12 force passes.

When to choose it: smooth, non-stiff problems where you want errors of 1e-6 or below — it needs far fewer
force passes per unit of accuracy than ``rk45``. For stiff springs (ω·dt far beyond ~4 per substep) the
step is limited by stability rather than accuracy: use ``implicit_euler`` there.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import kernels
from ..errors import StepSizeError
from ..kernels import adaptive
from ..records import FusedColliders
from ..validation import as_real
from . import tableaux
from .base import Integrator, register, stamp_valid


class EmbeddedCarry(NamedTuple):
    """What an embedded pair carries between frames, for a compiled run: the substep size ``h`` (s),
    whether the first stage ``K[0]`` holds the derivative of the current state (``fsal_valid``), the
    stage buffers ``K`` (stages, 2, dim, capacity), the scratch states ``tmp``, ``y1``, ``E5``, ``E3``
    (2, dim, capacity), the error weights ``e5``, ``e3`` (DOP853's fifth- and third-order ones; the
    pair's own ``e`` twice otherwise), and the substeps ``accepted``/``rejected`` by the run."""

    h: float
    fsal_valid: bool
    K: np.ndarray
    tmp: np.ndarray
    y1: np.ndarray
    E5: np.ndarray
    E3: np.ndarray
    e5: np.ndarray
    e3: np.ndarray
    accepted: int = 0
    rejected: int = 0


class EmbeddedRK(Integrator):
    """Adaptive explicit Runge–Kutta with an embedded error estimate (FSAL tableaux).

    Each :meth:`step` advances exactly the frame interval ``h`` with as many internal substeps as the
    error control needs: a substep is accepted when the RMS of error / (atol + rtol |y|) is <= 1, and the
    next substep size follows the standard controller h_new = h * clip(0.9 err^(-1/q), 0.2, 5).

    Args:
        rtol, atol: relative and absolute tolerances (atol in the state's units: m and m/s).
        max_substeps: per frame; exceeding it raises :class:`~particleviz.errors.StepSizeError`.
    """

    adaptive = True
    A: np.ndarray
    b: np.ndarray
    e: np.ndarray
    c: np.ndarray
    error_order: int

    locates_contacts = True

    def __init__(self, rtol: float = 1e-6, atol: float = 1e-9, max_substeps: int = 100_000) -> None:
        super().__init__()
        self.rtol = as_real(rtol, "rtol", positive=True)
        self.atol = as_real(atol, "atol", positive=True)
        self.max_substeps = int(max_substeps)
        self._h: float | None = None
        self._fsal_stamp: tuple | None = None
        self.accepted = 0
        self.rejected = 0

    def _on_realloc(self, system) -> None:
        self._K = np.zeros((len(self.c), 2, system.dim, system.capacity))
        self._fsal_stamp = None

    def reset(self) -> None:
        self._h = None
        self._fsal_stamp = None

    def compiled(self):
        return self._compiled_as(EmbeddedRK, "embedded", "_attempt", "_first_stage_after")

    #: scratch state buffers the substep needs (tmp, y1, and what subclasses add)
    _n_buffers = 2

    def _error_weights(self) -> tuple[np.ndarray, np.ndarray]:
        return self.e, self.e

    def carry(self, system, h: float) -> EmbeddedCarry:
        if self._h is None:  # Hairer's starting step, as the first per-step call takes it
            self._h = self._initial_step(system, h)
        bufs = self._buffers(system, self._n_buffers)
        tmp, y1 = bufs[0], bufs[1]
        E5, E3 = (bufs[2], bufs[3]) if len(bufs) > 3 else (tmp, y1)
        valid = stamp_valid(self._fsal_stamp, (system.version, system.edits, system.time))
        return EmbeddedCarry(float(self._h), valid, self._K, tmp, y1, E5, E3, *self._error_weights())

    def restore(self, system, carried: EmbeddedCarry) -> None:
        self._h = float(carried.h)
        self.accepted += int(carried.accepted)
        self.rejected += int(carried.rejected)
        self._fsal_stamp = (system.version, system.edits, system.time) if carried.fsal_valid else None

    def _attempt(self, system, Y, K, t: float, hs: float, n: int) -> float:
        """One trial substep of size ``hs`` from (Y, t): stages into K, the new state into the y1 buffer;
        returns the scaled error norm (<= 1 accepts)."""
        tmp, y1 = self._bufs[0], self._bufs[1]
        for s in range(1, len(self.c)):
            kernels.rk_stage(Y, K, self.A[s, :s], hs, tmp, n)
            system.eval_derivative(tmp, t + self.c[s] * hs, K[s])
        kernels.rk_stage(Y, K, self.b, hs, y1, n)
        return kernels.rk_error_norm(Y, y1, K, self.e, hs, self.atol, self.rtol, n)

    def _first_stage_after(self, system, y1, K, t_new: float, n: int) -> None:
        """K[0] = f(y1, t_new) for the next substep: first same as last (the last stage is f(y1))."""
        K[0, :, :, :n] = K[len(self.c) - 1, :, :, :n]

    def step(self, system, h, planes: FusedColliders | None = None) -> None:
        b = system.buffers()
        self._buffers(system, self._n_buffers)
        y1 = self._bufs[1]
        K = self._K
        Y, n = b.y, system.n
        t = t_start = system.time
        t_end = t + h
        hs = self._h if self._h is not None else self._initial_step(system, h)
        hs = min(hs, h)
        contact = system.contact
        self.last_contacts = 0
        if contact is not None:
            contact.begin(Y, b.free, n, hs)
        if contact is not None and contact.count or not stamp_valid(self._fsal_stamp,
                                                                    (system.version, system.edits, t)):
            system.eval_derivative(Y, t, K[0])
        nonfinite = 0  # substeps rejected for a non-finite error estimate in this frame
        just_rejected = False
        q = float(self.error_order)
        h_carry = hs
        for _ in range(self.max_substeps):
            proposal = hs
            hs, last = adaptive.substep_trial(t, t_end, hs)
            err = self._attempt(system, Y, K, t, hs, n)
            # the controller (one compiled function, as the compiled loop calls it)
            accepted, outcome, t_new, hs_next, h_carry, just_rejected, nonfinite = adaptive.substep_control(
                err, q, t, t_end, hs, proposal, last, just_rejected, nonfinite, h_carry)
            if accepted:
                changed = contact.finish(Y, y1, b.free, n, hs) if contact is not None else 0
                self._first_stage_after(system, y1, K, t_new, n)
                Y[:, :, :n] = y1[:, :, :n]
                t = t_new
                if contact is not None:
                    self.last_contacts += changed
                    # the next substep's first stage: FSAL no longer holds where contact changed the
                    # state or the sustained-contact set
                    if contact.begin(Y, b.free, n, hs) or changed:
                        system.eval_derivative(Y, t, K[0])
                self.accepted += 1
                hs = hs_next
                if outcome == adaptive.FRAME_DONE:
                    self._h = h_carry
                    break
            else:
                self.rejected += 1
                hs = hs_next
                if outcome == adaptive.NONFINITE:
                    # the derivative is non-finite however small the step: hand a non-finite state on
                    # (NaN where any stage derivative was) so the simulation's watchdog names the step
                    # and the particles
                    adaptive.poison_nonfinite(Y, y1, K, n)
                    system.time = t_end
                    self._fsal_stamp = None
                    return
                if outcome == adaptive.UNDERFLOW:
                    raise StepSizeError("underflow", self.name, t, time=t_start)
        else:
            raise StepSizeError("substeps", self.name, t, self.max_substeps, time=t_start)
        system.time = t_end
        self._fsal_stamp = (system.version, system.edits, t_end)

    def _initial_step(self, system, h: float) -> float:
        """Hairer's starting step estimate from |y| and |f(y)|."""
        b = system.buffers()
        Y, n = b.y, system.n
        f0 = system.new_buffer()
        system.eval_derivative(Y, system.time, f0)
        y = Y[:, :, :n]
        sc = self.atol + self.rtol * np.abs(y)
        d0 = np.sqrt(np.mean((y / sc) ** 2)) if y.size else 0.0
        d1 = np.sqrt(np.mean((f0[:, :, :n] / sc) ** 2)) if y.size else 0.0
        h0 = h if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        return float(min(h, max(h0, 1e-10)))


@register
class RK45(EmbeddedRK):
    """Dormand–Prince 5(4): fifth-order solution, fourth-order error estimate, FSAL (6 evaluations per
    substep)."""

    name, order, error_order = "rk45", 5, 5
    c, A, b, e = tableaux.RK45_C, tableaux.RK45_A, tableaux.RK45_B, tableaux.RK45_E


@register
class RK23(EmbeddedRK):
    """Bogacki–Shampine 3(2), FSAL: cheap error control for loose tolerances."""

    name, order, error_order = "rk23", 3, 3
    c, A, b, e = tableaux.RK23_C, tableaux.RK23_A, tableaux.RK23_B, tableaux.RK23_E


@register
class DOP853(EmbeddedRK):
    """Dormand–Prince 8(5,3), Hairer's DOP853: eighth order, 12 force passes per accepted substep (FSAL).

    Args:
        rtol, atol: relative and absolute tolerances (atol in m and m/s), as for ``rk45``.
        max_substeps: per frame.

    Each :meth:`step` advances exactly the frame interval with as many internal substeps as the error
    control needs (controller h_new = h clip(0.9 err^(-1/8), 0.2, 5), as in the other
    embedded pairs, and no growth right after a rejected substep).
    """

    name, order, error_order = "dop853", 8, 8
    c, A, b, e, e3 = tableaux.DOP853
    _rows = [np.ascontiguousarray(tableaux.DOP853[1][s, :s]) for s in range(13)]
    _e5 = np.ascontiguousarray(tableaux.DOP853[3][:12])
    _e3 = np.ascontiguousarray(tableaux.DOP853[4][:12])

    _n_buffers = 4  # tmp, y1, and the two error vectors

    def _error_weights(self) -> tuple[np.ndarray, np.ndarray]:
        return self._e5, self._e3

    def compiled(self):
        return self._compiled_as(DOP853, "dop853", "_attempt", "_first_stage_after")

    def _attempt(self, system, Y, K, t: float, hs: float, n: int) -> float:
        """Twelve stages, the eighth-order state, and Hairer's combined 5th/3rd-order error norm."""
        tmp, y1, E5, E3 = self._bufs
        last_stage = len(self.c) - 1
        for s in range(1, last_stage):
            kernels.rk_stage(Y, K, self._rows[s], hs, tmp, n)
            system.eval_derivative(tmp, t + self.c[s] * hs, K[s])
        kernels.rk_stage(Y, K, self._rows[last_stage], hs, y1, n)  # the new state
        r5, r3 = kernels.dual_error_norm(Y, y1, K, self._e5, self._e3, hs, self.atol, self.rtol, E5, E3, n)
        return adaptive.dop853_error(r5, r3)

    def _first_stage_after(self, system, y1, K, t_new: float, n: int) -> None:
        system.eval_derivative(y1, t_new, K[0])  # the 13th evaluation: f(y1) starts the next substep

"""The step-size controller of the embedded Runge–Kutta pairs (rk23, rk45, dop853), written once.

``integrators.embedded.EmbeddedRK.step`` (Python, one call per substep) and the compiled loop
``step_loops.run_embedded`` call these same functions, so both paths take the same decisions with the
same floating-point operations in the same order. A frame of ``h`` seconds, from ``t`` to ``t_end``, is
covered by substeps:

1. :func:`substep_trial` clips the proposed substep to the frame end (the last substep);
2. the caller takes the trial substep (its stages) and its scaled error norm ``err`` (RMS of
   error / (atol + rtol |y|): dimensionless, <= 1 accepts);
3. :func:`substep_control` decides: accept or reject, the next substep size, the size carried to the next
   frame, and whether the frame is done or has failed.

Outcomes of :func:`substep_control` (module constants, compile-time in the loops):
:data:`GO_ON` (take another substep), :data:`FRAME_DONE` (the accepted substep reached the frame end),
:data:`UNDERFLOW` (a rejection shrank the substep below 1e-14 |t|: the caller raises),
:data:`NONFINITE` (the error estimate stays non-finite, however small the substep, or was non-finite more
than :data:`MAX_NONFINITE` times in the frame: the caller hands a non-finite state on with
:func:`poison_nonfinite`, for the simulation's watchdog).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._compile import _JIT

GO_ON, FRAME_DONE, UNDERFLOW, NONFINITE = 0, 1, 2, 3
#: substeps rejected for a non-finite error estimate within one frame before the frame gives up
MAX_NONFINITE = 40
#: the controller's factor limits: h_new = h clip(SAFETY err^(-1/q), SHRINK_MIN, GROW_MAX)
SAFETY, SHRINK_MIN, GROW_MAX = 0.9, 0.2, 5.0


@njit(**_JIT)
def substep_trial(t, t_end, hs):
    """The trial substep from ``t`` (s) towards the frame end ``t_end`` (s) for the proposed size ``hs``
    (s): ``(size, last)``, ``last`` True when the substep reaches the frame end (within 1e-12 relative),
    its size then ``t_end - t``; otherwise ``hs``."""
    last = t + hs >= t_end - 1e-12 * max(1.0, abs(t_end))
    return (t_end - t if last else hs), last


@njit(**_JIT)
def substep_control(err, q, t, t_end, hs, proposal, last, just_rejected, nonfinite, h_carry):
    """The controller's decision on a trial substep.

    Inputs: ``err`` the trial's scaled error norm (dimensionless; inf or nan when not finite); ``q`` the
    error estimate's order (float, the exponent is -1/q); ``t`` the time at the substep's start and
    ``t_end`` the frame end (s); ``hs`` the trial's size and ``proposal`` the size proposed before
    :func:`substep_trial` clipped it (s); ``last`` whether the trial reaches the frame end;
    ``just_rejected`` whether the previous trial was rejected; ``nonfinite`` the trials rejected for a
    non-finite error in this frame so far; ``h_carry`` the size carried to the next frame so far (s).

    Returns ``(accepted, outcome, t_next, hs_next, h_carry, just_rejected, nonfinite)``: ``accepted``
    err <= 1; ``outcome`` one of GO_ON, FRAME_DONE, UNDERFLOW, NONFINITE; ``t_next`` the time after the
    substep (``t_end`` for an accepted last one, ``t`` after a rejection); ``hs_next`` the next trial's
    size, ``hs`` times clip(0.9 err^(-1/q), 0.2, 5) (5 at err = 0; at most 1 right after a rejection,
    Hairer's rule; 0.2 for a non-finite error); ``h_carry``, once the frame is done, the larger of
    ``proposal`` and ``hs_next`` (a substep clipped to the frame end says little about the next one),
    else unchanged; the updated ``just_rejected`` and ``nonfinite``.
    """
    if not np.isfinite(err):
        err = np.inf
    if err <= 1.0:
        factor = GROW_MAX if err == 0.0 else min(GROW_MAX, max(SHRINK_MIN, SAFETY * err ** (-1.0 / q)))
        if just_rejected:  # no growth right after a rejection (Hairer's rule)
            factor = min(1.0, factor)
        if last:
            return True, FRAME_DONE, t_end, hs * factor, max(proposal, hs * factor), False, nonfinite
        return True, GO_ON, t + hs, hs * factor, h_carry, False, nonfinite
    if not np.isfinite(err):
        hs *= SHRINK_MIN
        nonfinite += 1
    else:
        hs *= max(SHRINK_MIN, SAFETY * err ** (-1.0 / q))
    outcome = GO_ON
    if hs < 1e-14 * max(1.0, abs(t)) or nonfinite > MAX_NONFINITE:
        outcome = UNDERFLOW if np.isfinite(err) else NONFINITE
    return False, outcome, t, hs, h_carry, True, nonfinite


@njit(**_JIT)
def poison_nonfinite(Y, y1, K, n):
    """Y = y1 over the live part, with NaN in every component of a particle where any stage derivative
    ``K`` ((stages, 2, dim, cap)) is not finite: the state an adaptive step hands to the watchdog when
    its error estimate stays non-finite (so the watchdog names the step and those particles)."""
    dim = Y.shape[1]
    stages = K.shape[0]
    for i in range(n):
        ok = True
        for s in range(stages):
            for s2 in range(2):
                for d in range(dim):
                    if not np.isfinite(K[s, s2, d, i]):
                        ok = False
        for s2 in range(2):
            for d in range(dim):
                Y[s2, d, i] = y1[s2, d, i] if ok else np.nan


@njit(**_JIT)
def dop853_error(r5, r3):
    """Hairer's DOP853 error norm from the RMS norms of its fifth- and third-order estimates
    (dimensionless): err5^2 / sqrt(err5^2 + 0.01 err3^2), 0 when both are 0 (both paths call this)."""
    den = r5 * r5 + 0.01 * r3 * r3
    return r5 * r5 / np.sqrt(den) if den > 0.0 else 0.0

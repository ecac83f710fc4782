"""Fixed-step explicit Runge–Kutta methods that only use Witkin's derivative: Euler, midpoint, RK4."""

from __future__ import annotations

from .. import kernels
from ..records import FusedColliders
from .base import Integrator, register


@register
class Euler(Integrator):
    """Explicit (forward) Euler: y += h f(y). First order; gains energy on oscillators."""

    name, order = "euler", 1

    def compiled(self):
        return self._compiled_as(Euler, "euler")

    def step(self, system, h, planes: FusedColliders | None = None) -> None:
        b = system.buffers()
        (dy,) = self._buffers(system, 1)
        Y, n = b.y, system.n
        system.eval_derivative(Y, system.time, dy)
        kernels.axpy_state(Y, dy, h, Y, n)
        system.time += h


@register
class Midpoint(Integrator):
    """Explicit midpoint (RK2): k1 = f(y); y += h f(y + h/2 k1). Second order."""

    name, order = "midpoint", 2

    def compiled(self):
        return self._compiled_as(Midpoint, "midpoint")

    def step(self, system, h, planes: FusedColliders | None = None) -> None:
        b = system.buffers()
        k1, ym = self._buffers(system, 2)
        Y, n, t = b.y, system.n, system.time
        system.eval_derivative(Y, t, k1)
        kernels.axpy_state(Y, k1, 0.5 * h, ym, n)
        system.eval_derivative(ym, t + 0.5 * h, k1)
        kernels.axpy_state(Y, k1, h, Y, n)
        system.time = t + h


@register
class RK4(Integrator):
    """Classical fourth-order Runge–Kutta. Stable on the undamped oscillator for omega h < 2 sqrt(2)."""

    name, order = "rk4", 4

    def compiled(self):
        return self._compiled_as(RK4, "rk4")

    def step(self, system, h, planes: FusedColliders | None = None) -> None:
        b = system.buffers()
        k1, k2, k3, k4, tmp = self._buffers(system, 5)
        Y, n, t = b.y, system.n, system.time
        system.eval_derivative(Y, t, k1)
        kernels.axpy_state(Y, k1, 0.5 * h, tmp, n)
        system.eval_derivative(tmp, t + 0.5 * h, k2)
        kernels.axpy_state(Y, k2, 0.5 * h, tmp, n)
        system.eval_derivative(tmp, t + 0.5 * h, k3)
        kernels.axpy_state(Y, k3, h, tmp, n)
        system.eval_derivative(tmp, t + h, k4)
        kernels.rk4_combine(Y, k1, k2, k3, k4, h, n)
        system.time = t + h



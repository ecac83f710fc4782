"""Compiled array kernels (numba), one module per caller, re-exported here (``kernels.name``).

Pure functions over arrays: no particleviz imports outside this package, so the layers above stay
readable. A numba helper lives in the same module as every kernel that calls it: numba's on-disk cache
does not see edits to a helper in another file.

- ``_compile``: ``dual``, ``specialised`` (serial/parallel pairs, compile-time switches), ``set_threads``;
- ``state``: derivative gather, RK stages, Verlet kicks, watchdog count, energies, the frame pass
  (called by the system, the integrators and the simulation);
- ``springs``: damped-spring forces and energy (``DampedSprings``);
- ``jacobian``: spring Jacobian products and the implicit-Euler PCG (``SpringJacobian``, ``ImplicitEuler``);
- ``symplectic``: the fused symplectic-Euler pass with every built-in collider (``SymplecticEuler``);
- ``contact``: per-particle plane, sphere and box contact and the post-step passes (``Sphere``, ``Box``);
- ``interactions``: soft spheres (``SoftSpheres``) and the first, scalar n-body gather (kept as the
  benchmark's baseline);
- ``nbody``: n-body gravity, the blocked direct sum and the Barnes-Hut tree (``NBodyGravity``);
- ``constraints``: constraint rows and the Lagrange-multiplier CG (``Rods``, ``OnCircle``, ``Pins``,
  ``ConstraintSolver``);
- ``ldlt``: the sparse L D L^T of J W J^T, the constraint solve's direct method
  (``particleviz.constraint_factor``);
- ``adaptive``: the embedded pairs' step-size controller (``EmbeddedRK`` and the compiled loop both call it);
- ``step_loops``: whole runs of steps in one call (``particleviz.compiled_run``; imported only there).

Conventions (all float64):
- ``Y`` is a phase-space buffer of shape ``(2, dim, cap)``: ``Y[0]`` positions, ``Y[1]`` velocities, each
  coordinate a contiguous run (structure of arrays). Only the first ``n`` columns are live.
- ``F`` / ``A`` are ``(dim, cap)`` force / acceleration buffers.
- ``free`` is ``(cap,)``: 1.0 for a moving particle, 0.0 for a fixed (pinned) one.
- Springs are index arrays ``si, sj`` (int64, ``(M,)``) with per-spring ``ks, kd, rest`` (``(M,)``).

Sums over particles or springs are gathered per particle in a fixed order, so results are bit-identical
whatever the thread count. Loops marked ``prange`` run in parallel when numba's thread count is > 1 and
the loop is longer than ``PARALLEL_MIN``.
"""

from __future__ import annotations

from . import compile_clock  # noqa: F401  (its listener counts every compile from the first)
from ._compile import PARALLEL_MIN, dual, get_threads, runs_parallel, set_threads, specialised, thread_limit
from .constraints import (
    anderson_step,
    apply_constraint_forces,
    apply_correction,
    circle_rows,
    constraint_pcg,
    pin_rows,
    projection_worst,
    reduced_rhs,
    rod_rows,
    rod_values,
    row_velocities,
)
from .contact import hold_on_surface, mark_sustained, resolve_contacts, sustained_contact_forces
from .interactions import build_cell_list, nbody_energy, nbody_gravity, soft_sphere_forces
from .jacobian import implicit_pcg, implicit_preconditioner, spring_jacobian_cache, spring_jacobian_matvec
from .ldlt import (
    ldlt_assemble,
    ldlt_etree,
    ldlt_factor,
    ldlt_factor_columns,
    ldlt_pattern,
    ldlt_postorder,
    ldlt_schedule,
    ldlt_solve_columns,
    ldlt_solve_panels,
)
from .nbody import nbody_direct, nbody_direct_energy, nbody_tree, nbody_tree_energy
from .springs import (
    RUN_MIN_SPRINGS,
    RUN_SHARE,
    SHORT_RUN,
    gather_spring_forces,
    gather_spring_scalars,
    run_spring_forces,
    scatter_spring_forces,
    spring_energy,
    spring_forces_per_spring,
    spring_runs,
    spring_scalars,
)
from .state import (
    accelerations,
    accumulate_drag,
    accumulate_gravity,
    axpy_state,
    count_nonfinite,
    dual_error_norm,
    frame_pass,
    gather_derivative,
    gravity_energy,
    kinetic_energy,
    pack_points_f32,
    rk4_combine,
    rk_error_norm,
    rk_stage,
    velocity_verlet_kick,
    velocity_verlet_kick_drift,
)
from .symplectic import symplectic_euler_step

__all__ = [
    "PARALLEL_MIN", "RUN_MIN_SPRINGS", "RUN_SHARE", "SHORT_RUN", "accelerations", "accumulate_drag",
    "accumulate_gravity",
    "apply_constraint_forces",
    "axpy_state", "build_cell_list", "circle_rows", "constraint_pcg", "count_nonfinite", "dual",
    "dual_error_norm", "frame_pass", "gather_derivative", "gather_spring_forces", "gather_spring_scalars",
    "get_threads", "gravity_energy", "implicit_pcg", "ldlt_assemble", "ldlt_etree", "ldlt_factor",
    "ldlt_factor_columns", "ldlt_pattern", "ldlt_postorder", "ldlt_schedule", "ldlt_solve_columns",
    "ldlt_solve_panels", "implicit_preconditioner", "kinetic_energy",
    "nbody_direct", "nbody_direct_energy", "nbody_energy", "nbody_gravity", "nbody_tree", "nbody_tree_energy",
    "pack_points_f32", "pin_rows", "projection_worst", "rk4_combine", "rk_error_norm", "rk_stage", "rod_rows",
    "rod_values", "run_spring_forces", "runs_parallel",
    "hold_on_surface", "mark_sustained", "resolve_contacts", "scatter_spring_forces",
    "sustained_contact_forces", "set_threads", "soft_sphere_forces", "specialised",
    "spring_energy", "spring_forces_per_spring", "spring_jacobian_cache", "spring_runs",
    "spring_jacobian_matvec", "spring_scalars",
    "symplectic_euler_step", "thread_limit", "velocity_verlet_kick", "velocity_verlet_kick_drift",
    "anderson_step", "apply_correction", "reduced_rhs", "row_velocities",
]

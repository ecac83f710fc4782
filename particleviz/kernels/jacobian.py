"""The springs' Jacobian products and the implicit-Euler solve (PCG on the matrix-free system). Called by
:mod:`particleviz.jacobian` and :class:`particleviz.integrators.ImplicitEuler`."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, dual


@njit(**_JIT)
def spring_jacobian_cache(X, si, sj, rest, U, C):
    """Per-spring unit direction U (dim, M) and geometric factor C = max(0, 1 - r/l) (M,).

    The position Jacobian of spring (a, b) on a is  -ks [u u^T + (1 - r/l)(I - u u^T)]; the factor is
    clamped at 0 for compressed springs so the implicit system stays symmetric positive definite
    (Baraff & Witkin's usual definiteness fix). The damping term's position derivative is dropped.
    """
    dim = X.shape[0]
    for s in range(si.shape[0]):
        l2 = 0.0
        for d in range(dim):
            dx = X[d, si[s]] - X[d, sj[s]]
            U[d, s] = dx
            l2 += dx * dx
        l = np.sqrt(l2)
        if l > 0.0:
            for d in range(dim):
                U[d, s] /= l
            C[s] = max(0.0, 1.0 - rest[s] / l)
        else:
            for d in range(dim):
                U[d, s] = 0.0
            C[s] = 0.0


@dual(size="n")
def spring_jacobian_matvec(W, OUT, csr_ptr, csr_spring, csr_sign, si, sj, U, C, alpha, beta, n):
    """OUT[:, i] += sum over springs of (alpha K_x + beta K_v) (w_a - w_b) with the sign for i.

    With K_x = ks [u u^T + c (I - u u^T)] and K_v = kd u u^T (the negated Jacobians, both PSD),
    ``alpha = h^2, beta = h`` gives the spring part of (M - h df/dv - h^2 df/dx) w. ``ks`` and ``kd`` are
    folded in by the caller through ``alpha`` / ``beta`` arrays of shape (M,).
    """
    dim = W.shape[0]
    for i in prange(n):
        acc = np.zeros(dim)
        for p in range(csr_ptr[i], csr_ptr[i + 1]):
            s = csr_spring[p]
            a = si[s]
            b = sj[s]
            udw = 0.0
            for d in range(dim):
                udw += U[d, s] * (W[d, a] - W[d, b])
            ka = alpha[s]
            kb = beta[s]
            c = C[s]
            sign = csr_sign[p]
            for d in range(dim):
                dw = W[d, a] - W[d, b]
                along = udw * U[d, s]
                acc[d] += sign * ((ka + kb) * along + ka * c * (dw - along))
        for d in range(dim):
            OUT[d, i] += acc[d]


@njit(**_JIT)
def _implicit_matvec3(W, OUT, diag, free, si, sj, U, C, alpha, beta, n):
    """:func:`_implicit_matvec` for dim 3, its loops over the components written out (bit for bit)."""
    for i in range(n):
        g = diag[i]
        OUT[0, i] = g * W[0, i]
        OUT[1, i] = g * W[1, i]
        OUT[2, i] = g * W[2, i]
    for s in range(si.shape[0]):
        a = si[s]
        b = sj[s]
        w0 = W[0, a] - W[0, b]
        w1 = W[1, a] - W[1, b]
        w2 = W[2, a] - W[2, b]
        u0 = U[0, s]
        u1 = U[1, s]
        u2 = U[2, s]
        udw = u0 * w0 + u1 * w1 + u2 * w2
        ka = alpha[s]
        kab = ka + beta[s]
        kc = ka * C[s]
        along = udw * u0
        f = kab * along + kc * (w0 - along)
        OUT[0, a] += f
        OUT[0, b] -= f
        along = udw * u1
        f = kab * along + kc * (w1 - along)
        OUT[1, a] += f
        OUT[1, b] -= f
        along = udw * u2
        f = kab * along + kc * (w2 - along)
        OUT[2, a] += f
        OUT[2, b] -= f
    for i in range(n):
        if free[i] == 0.0:
            OUT[0, i] = 0.0
            OUT[1, i] = 0.0
            OUT[2, i] = 0.0


@njit(**_JIT)
def _implicit_matvec(W, OUT, diag, free, si, sj, U, C, alpha, beta, n):
    """OUT = filtered (M + h k_drag + h Kv + h^2 Kx) W (the Baraff–Witkin system), (dim, n) arrays.

    Each spring's product is computed once and scattered to both ends in spring order (serial, so the
    sums have a fixed order).
    """
    dim = W.shape[0]
    if dim == 3:  # the same sums in the same order, per component (3218 springs: 45 -> 36 us a product)
        _implicit_matvec3(W, OUT, diag, free, si, sj, U, C, alpha, beta, n)
        return
    for d in range(dim):
        for i in range(n):
            OUT[d, i] = diag[i] * W[d, i]
    for s in range(si.shape[0]):
        a = si[s]
        b = sj[s]
        udw = 0.0
        for d in range(dim):
            udw += U[d, s] * (W[d, a] - W[d, b])
        ka = alpha[s]
        kab = ka + beta[s]
        kc = ka * C[s]
        for d in range(dim):
            along = udw * U[d, s]
            f = kab * along + kc * ((W[d, a] - W[d, b]) - along)
            OUT[d, a] += f
            OUT[d, b] -= f
    for i in range(n):
        if free[i] == 0.0:
            for d in range(dim):
                OUT[d, i] = 0.0


@njit(**_JIT)
def _dot2(A, B, n):
    dim = A.shape[0]
    s = 0.0
    for d in range(dim):
        for i in range(n):
            s += A[d, i] * B[d, i]
    return s


@njit(**_JIT)
def implicit_pcg(b, inv_p, diag, free, si, sj, U, C, alpha, beta, tol, max_iter, x):
    """Jacobi-preconditioned CG for the Baraff–Witkin system; solution into x (dim, n). Returns iterations.

    Serial with fixed-order dot products: the solve is deterministic. Stops when |r| <= tol |b|.
    """
    dim, n = b.shape
    r = b.copy()
    for d in range(dim):
        for i in range(n):
            x[d, i] = 0.0
    bnorm = np.sqrt(_dot2(b, b, n))
    if bnorm == 0.0:
        return 0
    z = r * inv_p
    p = z.copy()
    ap = np.empty_like(b)
    rz = _dot2(r, z, n)
    it = 0
    while it < max_iter:
        it += 1
        _implicit_matvec(p, ap, diag, free, si, sj, U, C, alpha, beta, n)
        pap = _dot2(p, ap, n)
        if pap <= 0.0:
            break
        a = rz / pap
        rr = 0.0
        for d in range(dim):
            for i in range(n):
                x[d, i] += a * p[d, i]
                r[d, i] -= a * ap[d, i]
                rr += r[d, i] * r[d, i]
        if np.sqrt(rr) <= tol * bnorm:
            break
        rz_new = 0.0
        for d in range(dim):
            for i in range(n):
                z[d, i] = r[d, i] * inv_p[d, i]
                rz_new += r[d, i] * z[d, i]
        beta_cg = rz_new / rz
        for d in range(dim):
            for i in range(n):
                p[d, i] = z[d, i] + beta_cg * p[d, i]
        rz = rz_new
    return it


@njit(**_JIT)
def implicit_preconditioner(diag, free, si, sj, U, C, alpha, beta, n, out):
    """Jacobi preconditioner 1 / diag(A) (0 for fixed particles) of the Baraff–Witkin matrix."""
    dim = U.shape[0]
    for d in range(dim):
        for i in range(n):
            out[d, i] = diag[i]
    for s in range(si.shape[0]):
        for d in range(dim):
            uu = U[d, s] * U[d, s]
            w = (alpha[s] + beta[s]) * uu + alpha[s] * C[s] * (1.0 - uu)
            out[d, si[s]] += w
            out[d, sj[s]] += w
    for d in range(dim):
        for i in range(n):
            out[d, i] = 1.0 / out[d, i] if free[i] > 0.0 else 0.0


@njit(**_JIT)
def implicit_apply(W, diag, free, si, sj, U, C, alpha, beta, n, out):
    """out = (M + h k_drag + h Kv + h^2 Kx) W for the free particles (0 for fixed ones), (dim, n) arrays:
    the product the solves use, for the contact forces A dv - b the caller reads off a solution."""
    _implicit_matvec(W, out, diag, free, si, sj, U, C, alpha, beta, n)


@njit(**_JIT)
def _filter(A, con, S, n):
    """A[:, i] = S[:, :, i] A[:, i] for the particles with con[i] (in place); others keep A bit for bit."""
    dim = A.shape[0]
    tmp = np.empty(dim)
    for i in range(n):
        if con[i]:
            for d in range(dim):
                acc = 0.0
                for e in range(dim):
                    acc += S[d, e, i] * A[e, i]
                tmp[d] = acc
            for d in range(dim):
                A[d, i] = tmp[d]


@njit(**_JIT)
def _contact_matvec(W, OUT, diag, free, con, D, si, sj, U, C, alpha, beta, n):
    """OUT = (A + D) W: the Baraff–Witkin product plus each contact's (dim, dim) friction block D_i."""
    _implicit_matvec(W, OUT, diag, free, si, sj, U, C, alpha, beta, n)
    dim = W.shape[0]
    for i in range(n):
        if con[i]:
            for d in range(dim):
                acc = 0.0
                for e in range(dim):
                    acc += D[d, e, i] * W[e, i]
                OUT[d, i] += acc


@njit(**_JIT)
def implicit_filtered_pcg(b, inv_p, diag, free, con, S, D, si, sj, U, C, alpha, beta, tol, max_iter, x):
    """Baraff & Witkin's filtered PCG (*Large Steps in Cloth Simulation* §5.3) for contact: returns the
    iterations; the solution is in x (dim, n).

    ``con`` (n,) marks the particles whose velocity change is constrained and ``S`` (dim, dim, n) their
    filter (the projector onto the directions left free: I - sum n n^T over orthonormalised contact
    normals, 0 for a particle held in every direction). ``D`` (dim, dim, n): a symmetric positive
    semi-definite block added to A at each such particle (implicit friction, 0 for none). On entry ``x``
    holds the start: its constrained
    components must already be the prescribed ones (z); the filter keeps them through the iterations,
    so the solve only moves the free directions. Residual and search directions are filtered:

        r = filter(b - (A + D) x);  c = filter(P^-1 r);  d = r . c
        repeat: q = filter((A + D) c);  a = d / (c . q);  x += a c;  r -= a q
                until |r| <= tol max(|filter(b)|, |b - (A + D) x0|)
                s = P^-1 r;  d' = r . s;  c = filter(s + (d' / d) c);  d = d'

    Serial with fixed-order dot products (deterministic), like :func:`implicit_pcg`.
    """
    dim, n = b.shape
    r = np.empty_like(b)
    _contact_matvec(x, r, diag, free, con, D, si, sj, U, C, alpha, beta, n)
    for d in range(dim):
        for i in range(n):
            r[d, i] = b[d, i] - r[d, i] if free[i] > 0.0 else 0.0
    # the scale the tolerance is relative to: the filtered right-hand side, or the unfiltered start
    # residual (the contact impulses) when that is larger; never the filtered residual alone, or a
    # start that is exact up to rounding would be iterated on its rounding noise
    unfiltered = np.sqrt(_dot2(r, r, n))
    _filter(r, con, S, n)
    fb = b.copy()
    _filter(fb, con, S, n)
    bnorm = max(np.sqrt(_dot2(fb, fb, n)), unfiltered)
    rnorm = np.sqrt(_dot2(r, r, n))
    if rnorm == 0.0 or rnorm <= tol * bnorm:
        return 0
    c = r * inv_p
    _filter(c, con, S, n)
    q = np.empty_like(b)
    s = np.empty_like(b)
    delta = _dot2(r, c, n)
    it = 0
    while it < max_iter:
        it += 1
        _contact_matvec(c, q, diag, free, con, D, si, sj, U, C, alpha, beta, n)
        _filter(q, con, S, n)
        cq = _dot2(c, q, n)
        if cq <= 0.0:
            break
        a = delta / cq
        rr = 0.0
        for d in range(dim):
            for i in range(n):
                x[d, i] += a * c[d, i]
                r[d, i] -= a * q[d, i]
                rr += r[d, i] * r[d, i]
        if np.sqrt(rr) <= tol * bnorm:
            break
        delta_new = 0.0
        for d in range(dim):
            for i in range(n):
                s[d, i] = r[d, i] * inv_p[d, i]
                delta_new += r[d, i] * s[d, i]
        beta_cg = delta_new / delta
        for d in range(dim):
            for i in range(n):
                c[d, i] = s[d, i] + beta_cg * c[d, i]
        _filter(c, con, S, n)
        delta = delta_new
    return it

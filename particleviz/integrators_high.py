"""High-order adaptive Runge–Kutta: Dormand–Prince 8(5,3) ("DOP853").

:class:`DOP853` is the explicit 12-stage eighth-order method of Prince & Dormand with the error control of
Hairer's DOP853 code: a fifth-order and a third-order embedded estimate combined as

    err = err5^2 / sqrt(err5^2 + 0.01 err3^2)        (RMS norms, Hairer's scaling atol + rtol |y|)

which behaves like an order-8 estimate for small steps (so the controller uses the exponent 1/8) and like
the robust fifth-order one for large steps. A thirteenth evaluation at the new state is reused as the
first stage of the next substep (first same as last), so an accepted substep costs 12 force passes.

Coefficients: E. Hairer, S. P. Nørsett, G. Wanner, *Solving Ordinary Differential Equations I: Nonstiff
Problems*, 2nd ed., Springer 1993, Sec. II.10 (method of P. J. Prince & J. R. Dormand, "High order
embedded Runge–Kutta formulae", J. Comput. Appl. Math. 7 (1981) 67–75), as published in Hairer's Fortran
code ``dop853.f`` (the same decimal constants scipy's ``dop853_coefficients.py`` reproduces). They are
checked here against the Butcher order conditions: :func:`order_condition_residuals` evaluates all 200
rooted trees up to order 8 (``tests/test_bench_accuracy.py`` asserts residuals < 1e-13 and a measured
convergence slope of 8).

When to choose it: smooth, non-stiff problems where you want errors of 1e-6 or below — it needs far fewer
force passes per unit of accuracy than ``rk45``. For stiff springs (ω·dt far beyond ~4 per substep) the
step is limited by stability rather than accuracy: use ``implicit_euler`` there.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import kernels
from .integrators import EmbeddedRK


@njit(cache=True, nogil=True)
def dual_error_norm(Y0, Y1, K, e5, e3, h, atol, rtol, E5, E3, n):
    """(RMS of the e5 estimate, RMS of the e3 estimate), each scaled by atol + rtol max(|y0|, |y1|).

    ``E5``, ``E3`` are (2, dim, cap) scratch buffers for the two error vectors (K: (stages, 2, dim, cap)).
    """
    dim = Y0.shape[1]
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                E5[s, d, i] = 0.0
                E3[s, d, i] = 0.0
    for j in range(e5.shape[0]):
        c5 = e5[j]
        c3 = e3[j]
        for s in range(2):
            for d in range(dim):
                for i in range(n):
                    k = K[j, s, d, i]
                    E5[s, d, i] += c5 * k
                    E3[s, d, i] += c3 * k
    s5 = 0.0
    s3 = 0.0
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                sc = atol + rtol * max(abs(Y0[s, d, i]), abs(Y1[s, d, i]))
                s5 += (E5[s, d, i] / sc) ** 2
                s3 += (E3[s, d, i] / sc) ** 2
    m = 2 * dim * n
    if m == 0:
        return 0.0, 0.0
    return h * np.sqrt(s5 / m), h * np.sqrt(s3 / m)


def _dop853_tableau():
    """(c, A, b, e5, e3) of DOP853 with the FSAL stage appended (row 12 of A equals b)."""
    c = np.array(
        [
            0.0,
            0.526001519587677318785587544488e-01,
            0.789002279381515978178381316732e-01,
            0.118350341907227396726757197510,
            0.281649658092772603273242802490,
            0.333333333333333333333333333333,
            0.25,
            0.307692307692307692307692307692,
            0.651282051282051282051282051282,
            0.6,
            0.857142857142857142857142857142,
            1.0,
            1.0,
        ]
    )
    A = np.zeros((13, 13))
    A[1, 0] = 5.26001519587677318785587544488e-2
    A[2, :2] = [1.97250569845378994544595329183e-2, 5.91751709536136983633785987549e-2]
    A[3, [0, 2]] = [2.95875854768068491816892993775e-2, 8.87627564304205475450678981324e-2]
    A[4, [0, 2, 3]] = [
        2.41365134159266685502369798665e-1,
        -8.84549479328286085344864962717e-1,
        9.24834003261792003115737966543e-1,
    ]
    A[5, [0, 3, 4]] = [
        3.7037037037037037037037037037e-2,
        1.70828608729473871279604482173e-1,
        1.25467687566822425016691814123e-1,
    ]
    A[6, [0, 3, 4, 5]] = [
        3.7109375e-2,
        1.70252211019544039314978060272e-1,
        6.02165389804559606850219397283e-2,
        -1.7578125e-2,
    ]
    A[7, [0, 3, 4, 5, 6]] = [
        3.70920001185047927108779319836e-2,
        1.70383925712239993810214054705e-1,
        1.07262030446373284651809199168e-1,
        -1.53194377486244017527936158236e-2,
        8.27378916381402288758473766002e-3,
    ]
    A[8, [0, 3, 4, 5, 6, 7]] = [
        6.24110958716075717114429577812e-1,
        -3.36089262944694129406857109825,
        -8.68219346841726006818189891453e-1,
        2.75920996994467083049415600797e1,
        2.01540675504778934086186788979e1,
        -4.34898841810699588477366255144e1,
    ]
    A[9, [0, 3, 4, 5, 6, 7, 8]] = [
        4.77662536438264365890433908527e-1,
        -2.48811461997166764192642586468,
        -5.90290826836842996371446475743e-1,
        2.12300514481811942347288949897e1,
        1.52792336328824235832596922938e1,
        -3.32882109689848629194453265587e1,
        -2.03312017085086261358222928593e-2,
    ]
    A[10, [0, 3, 4, 5, 6, 7, 8, 9]] = [
        -9.3714243008598732571704021658e-1,
        5.18637242884406370830023853209,
        1.09143734899672957818500254654,
        -8.14978701074692612513997267357,
        -1.85200656599969598641566180701e1,
        2.27394870993505042818970056734e1,
        2.49360555267965238987089396762,
        -3.0467644718982195003823669022,
    ]
    A[11, [0, 3, 4, 5, 6, 7, 8, 9, 10]] = [
        2.27331014751653820792359768449,
        -1.05344954667372501984066689879e1,
        -2.00087205822486249909675718444,
        -1.79589318631187989172765950534e1,
        2.79488845294199600508499808837e1,
        -2.85899827713502369474065508674,
        -8.87285693353062954433549289258,
        1.23605671757943030647266201528e1,
        6.43392746015763530355970484046e-1,
    ]
    A[12, [0, 5, 6, 7, 8, 9, 10, 11]] = [
        5.42937341165687622380535766363e-2,
        4.45031289275240888144113950566,
        1.89151789931450038304281599044,
        -5.8012039600105847814672114227,
        3.1116436695781989440891606237e-1,
        -1.52160949662516078556178806805e-1,
        2.01365400804030348374776537501e-1,
        4.47106157277725905176885569043e-2,
    ]
    b = A[12].copy()
    e3 = b.copy()
    e3[0] -= 0.244094488188976377952755905512
    e3[8] -= 0.733846688281611857341361741547
    e3[11] -= 0.220588235294117647058823529412e-1
    e5 = np.zeros(13)
    e5[[0, 5, 6, 7, 8, 9, 10, 11]] = [
        0.1312004499419488073250102996e-1,
        -0.1225156446376204440720569753e1,
        -0.4957589496572501915214079952,
        0.1664377182454986536961530415e1,
        -0.3503288487499736816886487290,
        0.3341791187130174790297318841,
        0.8192320648511571246570742613e-1,
        -0.2235530786388629525884427845e-1,
    ]
    return c, A, b, e5, e3


_TABLEAU = _dop853_tableau()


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
    c, A, b, e, e3 = _TABLEAU
    _rows = [np.ascontiguousarray(_TABLEAU[1][s, :s]) for s in range(13)]
    _e5 = np.ascontiguousarray(_TABLEAU[3][:12])
    _e3 = np.ascontiguousarray(_TABLEAU[4][:12])

    _n_buffers = 4  # tmp, y1, and the two error vectors

    def _attempt(self, system, Y, K, t: float, hs: float, n: int) -> float:
        """Twelve stages, the eighth-order state, and Hairer's combined 5th/3rd-order error norm."""
        tmp, y1, E5, E3 = self._bufs
        last_stage = len(self.c) - 1
        for s in range(1, last_stage):
            kernels.rk_stage(Y, K, self._rows[s], hs, tmp, n)
            system.eval_derivative(tmp, t + self.c[s] * hs, K[s])
        kernels.rk_stage(Y, K, self._rows[last_stage], hs, y1, n)  # the new state
        r5, r3 = dual_error_norm(Y, y1, K, self._e5, self._e3, hs, self.atol, self.rtol, E5, E3, n)
        den = r5 * r5 + 0.01 * r3 * r3
        return r5 * r5 / np.sqrt(den) if den > 0.0 else 0.0

    def _first_stage_after(self, system, y1, K, t_new: float, n: int) -> None:
        system.eval_derivative(y1, t_new, K[0])  # the 13th evaluation: f(y1) starts the next substep


# ---------------------------------------------------------------------- order conditions (verification)
def rooted_trees(max_order: int) -> list[tuple]:
    """All rooted trees with at most ``max_order`` vertices; a tree is the sorted tuple of its subtrees."""
    by_order: dict[int, list[tuple]] = {1: [()]}

    def forests(total: int, max_tree: tuple | None) -> list[list[tuple]]:
        """Multisets of trees with ``total`` vertices, non-increasing in a fixed total order."""
        if total == 0:
            return [[]]
        out = []
        for k in range(total, 0, -1):
            for tree in by_order.get(k, []):
                if max_tree is not None and (k, tree) > max_tree:
                    continue
                for rest in forests(total - k, (k, tree)):
                    out.append([tree, *rest])
        return out

    for order in range(2, max_order + 1):
        by_order[order] = [tuple(f) for f in forests(order - 1, None)]
    return [t for k in range(1, max_order + 1) for t in by_order[k]]


def _tree_order(tree: tuple) -> int:
    return 1 + sum(_tree_order(t) for t in tree)


def _gamma(tree: tuple) -> float:
    g = float(_tree_order(tree))
    for t in tree:
        g *= _gamma(t)
    return g


def order_condition_residuals(A: np.ndarray, b: np.ndarray, max_order: int) -> np.ndarray:
    """|b^T Phi(t) - 1/gamma(t)| for every rooted tree t up to ``max_order`` (Butcher's conditions)."""
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ones = np.ones(A.shape[0])
    cache: dict[tuple, np.ndarray] = {}

    def phi(tree: tuple) -> np.ndarray:  # stage weights: product over subtrees of A phi(subtree)
        if tree not in cache:
            v = ones.copy()
            for t in tree:
                v = v * (A @ phi(t))
            cache[tree] = v
        return cache[tree]

    return np.array([abs(b @ phi(t) - 1.0 / _gamma(t)) for t in rooted_trees(max_order)])

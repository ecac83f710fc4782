"""Butcher's order conditions, for checking Runge–Kutta tableaux in the tests (not product code)."""

from __future__ import annotations

import numpy as np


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

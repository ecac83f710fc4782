"""Which cases of a parametrized test the README's test line runs: :func:`slow_except` marks the others
``slow``, so ``.ci/run`` runs them after it (the test line stays within minutes on two cores)."""

from __future__ import annotations

from collections.abc import Iterable

import pytest


def slow_except(keep: Iterable, values: Iterable) -> list:
    """``values`` as parameters, those not in ``keep`` marked slow (a tuple value is one case of several
    arguments)."""
    keep = list(keep)
    cases = []
    for v in values:
        if v in keep:
            cases.append(v)
        else:
            cases.append(pytest.param(*v, marks=pytest.mark.slow) if isinstance(v, tuple)
                         else pytest.param(v, marks=pytest.mark.slow))
    return cases

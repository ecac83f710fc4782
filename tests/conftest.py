"""The order test files are handed to the two workers (``--dist loadfile --no-loadscope-reorder``).

Most of a run on an empty numba cache is compiling, and a kernel two workers meet at the same time is
compiled twice; one compiled first is read back from the on-disk cache by the other. So the first files
of the two workers compile disjoint kernels: ``test_colliders`` (the contact stack and every
integrator's loop, ~35 s cold) on one, ``test_nbody`` (the n-body sums and tree, ~40 s, no contact) on
the other, each followed by a file that reuses what its worker just compiled; the rest follow largest
first, as xdist orders them by default.
"""

from __future__ import annotations

import os

import pytest

# the suite's runs compile in their own process, as numba does: a first run's background compile
# (particleviz.cli.background) has its own tests, which ask for it
os.environ["PARTICLEVIZ_COMPILE"] = "wait"

#: the first files, in the order the workers take them (xdist hands each worker two files to start)
FIRST = ("test_colliders.py", "test_nbody.py", "test_integrators.py", "test_forces.py")


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    sizes: dict[str, int] = {}
    for item in items:
        sizes[item.path.name] = sizes.get(item.path.name, 0) + 1

    def rank(item) -> tuple[int, int]:
        name = item.path.name
        return (FIRST.index(name), 0) if name in FIRST else (len(FIRST), -sizes[name])

    items.sort(key=rank)  # stable: a file's own tests keep their order

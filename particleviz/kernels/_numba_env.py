"""Check ``NUMBA_NUM_THREADS`` before numba is imported: numba refuses a count below 1 at import time
with a long traceback (even ``particleviz list`` died of it); this says it in one line instead.

Imported by :mod:`._compile` before ``numba``. For the ``particleviz`` command the line is printed and
the process exits with status 2 (a user error; the command cannot catch an error raised while its own
modules are imported); in a script it is a ``ValueError`` naming the variable.
"""

from __future__ import annotations

import os
import sys


def _is_cli() -> bool:
    argv = list(getattr(sys, "orig_argv", sys.argv))
    if os.path.basename(sys.argv[0] if sys.argv else "") == "particleviz":
        return True
    return any(a == "-m" and argv[i + 1 : i + 2] in (["particleviz"], ["particleviz.cli"])
               for i, a in enumerate(argv))


def check_numba_threads() -> None:
    """Raise (or, for the command, exit with one line) when ``NUMBA_NUM_THREADS`` is set below 1."""
    raw = os.environ.get("NUMBA_NUM_THREADS", "").strip()
    try:
        bad = bool(raw) and int(raw) < 1
    except ValueError:  # numba warns about a non-number and uses every core
        bad = False
    if not bad:
        return
    message = (f"NUMBA_NUM_THREADS={raw}: the number of threads for the compiled kernels must be at "
               "least 1 (unset it to use every core)")
    if _is_cli():
        print(f"particleviz: error: {message}", file=sys.stderr, flush=True)
        raise SystemExit(2)
    raise ValueError(message)


check_numba_threads()

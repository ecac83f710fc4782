"""Connecting to an existing Dask cluster for ``--scheduler``: :func:`connect`.

``--scheduler`` is a scheduler address (``tcp://HOST:PORT``; a bare ``HOST:PORT`` is TCP too), the JSON
file a scheduler writes with ``--scheduler-file`` (its ``"address"``), or a ``dask.distributed.Client``.
Before a client is made, the address is checked within :data:`CONNECT_TIMEOUT` seconds, each failure with
one line that says what is at that address: nothing (connection refused), no answer (a firewall, a wrong
host), or a listener that accepts connections but never answers as a Dask scheduler (Dask's own connect
waits for that answer without a time limit: a sweep pointed at such a port would hang for good).
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
from pathlib import Path
from typing import Any

from .plan import SweepError

#: seconds to reach the scheduler and get its handshake, then again for the client to connect
CONNECT_TIMEOUT = 15.0

_EXPECTED = "expected tcp://HOST:PORT or the JSON file a scheduler writes with --scheduler-file"


def connect(scheduler: Any) -> tuple[Any, bool]:
    """``(client, owned)`` for ``--scheduler`` (see the module docstring); ``owned``: this call made
    the client, so the caller closes it.

    Raises:
        SweepError: one line naming ``--scheduler`` and what is wrong: a file that is not a scheduler
            file, a malformed address, a refused, unanswered or silent address, dask missing.
    """
    try:
        from dask.distributed import Client
    except ImportError:
        raise SweepError("--scheduler needs dask.distributed: pip install 'particleviz[dask]'") from None
    if isinstance(scheduler, Client):
        return scheduler, False
    flag = f"--scheduler {scheduler}"
    address = scheduler_address(str(scheduler))
    timeout = float(CONNECT_TIMEOUT)
    probe(address, timeout, flag)
    try:
        return Client(address, timeout=f"{timeout}s"), True
    except Exception as exc:  # OSError, TimeoutError: the scheduler went away after the probe
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise SweepError(f"{flag}: cannot connect to {address} ({text})") from None


def scheduler_address(text: str) -> str:
    """The scheduler address ``text`` names: its own, or the ``"address"`` of the scheduler file it is.

    Raises:
        SweepError: a file that is not a scheduler's JSON file; text that is neither a file nor an
            address with a port.
    """
    from distributed.comm import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    flag = f"--scheduler {text}"
    path = Path(text)
    if path.is_file():
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            why = exc.strerror if isinstance(exc, OSError) else "not JSON"
            raise SweepError(f"{flag}: not a Dask scheduler file ({why}); {_EXPECTED}") from None
        address = data.get("address") if isinstance(data, dict) else None
        if not isinstance(address, str) or not address.strip():
            raise SweepError(f"{flag}: not a Dask scheduler file (no \"address\" text in it); {_EXPECTED}")
        flag, text = f"{flag} (address {address})", address.strip()
    elif path.is_dir():
        raise SweepError(f"{flag}: a directory; {_EXPECTED}")
    try:
        scheme, location = parse_address(text.strip())
        get_backend(scheme)  # ValueError for an unknown scheme
        if scheme in ("tcp", "tls"):
            host, port = parse_host_port(location)
            if not host or not 0 < int(port) < 65536:
                raise ValueError(f"no host or port in {location!r}")
    except (ValueError, TypeError) as exc:
        missing = "no such file, and " if "://" not in text else ""
        raise SweepError(f"{flag}: {missing}not a scheduler address ({' '.join(str(exc).split())}); "
                         f"{_EXPECTED}") from None
    return text.strip() if "://" in text else f"tcp://{text.strip()}"


def probe(address: str, timeout: float, flag: str) -> None:
    """Check that a Dask scheduler answers at a ``tcp://`` or ``tls://`` ``address`` within ``timeout``
    seconds (for ``tls://`` only that something accepts connections); other schemes pass unchecked.

    Raises:
        SweepError: connection refused, no answer, or (``tcp://``) no Dask handshake in time.
    """
    from distributed.comm import parse_address, parse_host_port

    scheme, location = parse_address(address)
    if scheme not in ("tcp", "tls"):
        return
    host, port = parse_host_port(location)
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except ConnectionRefusedError:
        raise SweepError(f"{flag}: connection refused at {host}:{port}: no Dask scheduler listens there "
                         "(is it running? is the port right?)") from None
    except TimeoutError:
        raise SweepError(f"{flag}: no answer from {host}:{port} within {timeout:g} s (a wrong host, or a "
                         "firewall dropping the connection)") from None
    except OSError as exc:  # unknown host, unreachable network
        raise SweepError(f"{flag}: cannot reach {host}:{port} ({exc.strerror or exc})") from None
    if scheme == "tcp":
        why = _handshake(address, timeout)
        if why is not None:
            raise SweepError(f"{flag}: {host}:{port} accepts connections but {why}: is it a Dask "
                             "scheduler's address?")


def _handshake(address: str, timeout: float) -> str | None:
    """None when a Dask scheduler at ``address`` completes Dask's handshake within ``timeout`` seconds,
    else what went wrong (the attempt runs on a thread of its own: the caller may have an event loop)."""
    from distributed.comm import connect as dask_connect

    async def attempt() -> None:
        comm = await asyncio.wait_for(dask_connect(address, timeout=timeout), timeout)
        await comm.close()

    outcome: list[BaseException | None] = []

    def target() -> None:
        try:
            asyncio.run(attempt())
        except BaseException as exc:  # noqa: BLE001 - reported to the caller's thread
            outcome.append(exc)
        else:
            outcome.append(None)

    thread = threading.Thread(target=target, name="particleviz-scheduler-probe", daemon=True)
    thread.start()
    thread.join(timeout + 5.0)  # asyncio.wait_for has ended it by then
    if not outcome:
        return f"gave no Dask handshake within {timeout:g} s"
    exc = outcome[0]
    if exc is None:
        return None
    if isinstance(exc, (TimeoutError, asyncio.TimeoutError)):
        return f"gave no Dask handshake within {timeout:g} s"
    text = " ".join(str(exc).split())
    return f"the Dask handshake failed ({type(exc).__name__}{': ' + text if text else ''})"

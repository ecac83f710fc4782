"""Checks for the live view's ``--host``: fail fast on a host that cannot be served, warn when the page is
reachable from other machines.

viser's server start blocks forever on an address that is not on this machine (``8.8.8.8``) and prints a
thread traceback for a bad name; :func:`check_host` resolves the name (with a time limit) and binds a
socket on each address first, so such a host fails in a few seconds with one line. :func:`exposure_warning`
names the URLs a page bound to all interfaces (``0.0.0.0``, ``::``) or to a network address really answers
at. Nothing here sends a packet anywhere: resolving a numeric address is local, and a bind is local.
"""

from __future__ import annotations

import ipaddress
import socket
import threading

#: seconds allowed for resolving a host name
RESOLVE_TIMEOUT = 3.0


class HostError(ValueError):
    """The live view cannot be served on this host (a one-line reason naming it)."""


def _looks_numeric(host: str) -> bool:
    return all(part.isdigit() for part in host.split(".")) and host.count(".") == 3


def resolve(host: str, port: int = 0, timeout: float = RESOLVE_TIMEOUT) -> list[tuple]:
    """``getaddrinfo`` results (TCP) for ``host``, within ``timeout`` seconds; raises :class:`HostError`."""
    if not isinstance(host, str) or not host.strip():
        raise HostError(f"host {host!r}: empty")
    if _looks_numeric(host):  # 999.1.1.1 is no address; do not hand it to the resolver as a name
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise HostError(f"host {host!r}: not a valid IPv4 address (each part must be 0..255)") from None
    out: list = []
    err: list[BaseException] = []

    def work() -> None:
        try:
            out.extend(socket.getaddrinfo(host, port, type=socket.SOCK_STREAM))
        except BaseException as exc:  # noqa: BLE001 - reported below
            err.append(exc)

    t = threading.Thread(target=work, name="particleviz-resolve", daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        raise HostError(f"host {host!r}: name not resolved within {timeout:g} s")
    if err:
        exc = err[0]
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise HostError(f"host {host!r}: cannot resolve it ({reason})")
    if not out:
        raise HostError(f"host {host!r}: resolves to no address")
    return out


def check_host(host: str, timeout: float = RESOLVE_TIMEOUT) -> list[str]:
    """Resolve ``host`` and bind a TCP socket on each of its addresses (port 0, closed at once).

    Returns the addresses that can be served. Raises :class:`HostError` (one line naming the host and the
    reason) when none can, e.g. ``8.8.8.8``: "not an address of this machine".
    """
    infos = resolve(host, 0, timeout)
    good: list[str] = []
    reasons: list[str] = []
    for family, _type, proto, _name, sockaddr in infos:
        try:
            with socket.socket(family, socket.SOCK_STREAM, proto) as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind(sockaddr[:2] if family == socket.AF_INET else sockaddr)
            if sockaddr[0] not in good:
                good.append(sockaddr[0])
        except OSError as exc:
            import errno

            if exc.errno == errno.EADDRNOTAVAIL:
                reasons.append(f"{sockaddr[0]} is not an address of this machine")
            else:
                reasons.append(f"cannot bind {sockaddr[0]}: {exc.strerror or exc}")
    if not good:
        raise HostError(f"host {host!r}: {'; '.join(dict.fromkeys(reasons))}")
    return good


def is_exposed(addresses: list[str]) -> bool:
    """True when any address is not a loopback one (the page is reachable from other machines)."""
    for a in addresses:
        try:
            if not ipaddress.ip_address(a.split("%")[0]).is_loopback:
                return True
        except ValueError:
            return True
    return False


def machine_addresses() -> list[str]:
    """This machine's non-loopback IP addresses (IPv4 first), without sending any packet."""
    found: list[str] = []
    try:
        import psutil  # optional: the most complete list

        for addrs in psutil.net_if_addrs().values():
            for a in addrs:
                if a.family in (socket.AF_INET, socket.AF_INET6):
                    found.append(a.address)
    except Exception:  # noqa: BLE001 - psutil missing or failing: use what the OS offers
        try:
            found.extend(str(i[4][0]) for i in socket.getaddrinfo(socket.gethostname(), None))
        except OSError:
            pass
        try:
            with open("/proc/net/if_inet6") as f:
                for line in f:
                    h = line.split()[0]
                    found.append(str(ipaddress.IPv6Address(int(h, 16))))
        except OSError:
            pass
    out: list[str] = []
    for a in found:
        try:
            ip = ipaddress.ip_address(a.split("%")[0])
        except ValueError:
            continue
        if ip.is_loopback or ip.is_link_local or str(ip) in out:
            continue
        out.append(str(ip))
    return sorted(out, key=lambda s: (":" in s, s))


def _url(addr: str, port: int) -> str:
    return f"http://[{addr}]:{port}" if ":" in addr else f"http://{addr}:{port}"


def reachable_urls(host: str, port: int, addresses: list[str] | None = None) -> list[str]:
    """The URLs a server bound to ``host:port`` answers at (all interfaces: every machine address)."""
    addrs = addresses if addresses is not None else check_host(host)
    wildcard = any(a in ("0.0.0.0", "::") for a in addrs)
    if wildcard:
        v6 = "::" in addrs
        ips = [a for a in machine_addresses() if v6 or ":" not in a]
        return [_url("127.0.0.1", port), *(_url(a, port) for a in ips)]
    return [_url(a, port) for a in addrs]


def exposure_warning(host: str, port: int, addresses: list[str] | None = None) -> str | None:
    """A warning line when ``host`` makes the page reachable from other machines, else None."""
    addrs = addresses if addresses is not None else check_host(host)
    if not is_exposed(addrs):
        return None
    urls = reachable_urls(host, port, addrs)
    return (f"particleviz: warning: --host {host} makes the live page reachable from other machines; anyone "
            f"who reaches it can pause, reset and drag particles. It answers at: {', '.join(urls)}")

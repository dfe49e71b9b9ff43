"""Which ``Host`` and ``Origin`` headers name this service.

A browser on the cell PC sends whatever ``Host`` the page's URL had: with DNS
rebinding an attacker's name resolves to 127.0.0.1 and the page may read the
API, so the service answers only to the names it is bound to. Cross-origin
requests that change state are refused unless their ``Origin`` is the
service's own or listed in ``api.allowed_origins``.
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
from urllib.parse import urlsplit

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
WILDCARD_HOSTS = frozenset({"", "0.0.0.0", "::"})
DEFAULT_PORTS = {"http": 80, "https": 443}


def is_loopback(host: str) -> bool:
    """``host`` (a name or an address, IPv6 with or without brackets) is the loopback."""
    if host.lower().rstrip(".") == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def normalise_host_name(name: str) -> str:
    """A host name or address as compared: lower case, no brackets, no trailing dot.

    Raises
    ------
    ValueError : empty, or carrying a scheme, port, path or wildcard.
    """
    text = name.strip().lower().rstrip(".")
    if text.startswith("[") and text.endswith("]"):
        text = text[1:-1]
    if not text or any(c in text for c in "/*@ ") or ("://" in name):
        raise ValueError(f"{name!r}: expected a host name or an address, without scheme or port")
    if ":" in text:
        try:
            ipaddress.IPv6Address(text)
        except ValueError:
            raise ValueError(f"{name!r}: expected a host name or an address, without a port") \
                from None
    return text


def normalise_origin(origin: str) -> str:
    """``scheme://host[:port]`` as browsers send it (lower case, default port dropped).

    Raises
    ------
    ValueError : not an http(s) origin, or a path, user or wildcard in it.
    """
    text = origin.strip().rstrip("/").lower()
    parts = urlsplit(text)
    if parts.scheme not in DEFAULT_PORTS or not parts.hostname or parts.path or parts.query \
            or parts.fragment or parts.username or "*" in text:
        raise ValueError(f"{origin!r}: expected an origin like http://hmi.local:8080")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{origin!r}: the port is not a number") from None
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    if port is None or port == DEFAULT_PORTS[parts.scheme]:
        return f"{parts.scheme}://{host}"
    return f"{parts.scheme}://{host}:{port}"


def split_host_header(value: str) -> tuple[str, int | None] | None:
    """``(name, port)`` of a ``Host`` header (``name`` normalised), ``None`` if malformed."""
    text = value.strip()
    port_text = ""
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            return None
        name, rest = text[1:end], text[end + 1:]
        if rest:
            if not rest.startswith(":"):
                return None
            port_text = rest[1:]
    elif text.count(":") == 1:
        name, port_text = text.split(":")
    elif ":" in text:
        return None
    else:
        name = text
    if port_text and not (port_text.isdigit() and len(port_text) <= 5):
        return None
    try:
        return normalise_host_name(name), int(port_text) if port_text else None
    except ValueError:
        return None


def bound_host_names(bind_host: str, extra: list[str] | tuple[str, ...] = ()) -> frozenset[str]:
    """The ``Host`` names a service listening on ``bind_host`` answers to.

    The bind address itself; ``localhost``, ``127.0.0.1`` and ``::1`` when it is
    the loopback or every interface (``0.0.0.0``, ``::``), plus then the
    machine's host name; and ``extra`` (``api.allowed_hosts``).
    """
    names = set(LOOPBACK_NAMES) if is_loopback(bind_host) or bind_host in WILDCARD_HOSTS else set()
    if bind_host not in WILDCARD_HOSTS:
        names.add(normalise_host_name(bind_host))
    else:
        hostname = socket.gethostname().lower()
        names.update({hostname, f"{hostname}.local"} if hostname else set())
    names.update(normalise_host_name(h) for h in extra)
    return frozenset(names)


def own_origins(host_header: str) -> frozenset[str]:
    """The origins of pages served by this service under ``host_header``."""
    out = set()
    for scheme in DEFAULT_PORTS:
        with contextlib.suppress(ValueError):
            out.add(normalise_origin(f"{scheme}://{host_header.strip()}"))
    return frozenset(out)

"""ASGI middleware that turns hostile requests away before any route sees them.

:class:`HostGuard` (outermost) answers only to the ``Host`` names the service is
bound to (400 otherwise: DNS rebinding). :class:`RequestGuard` then, for every
request that may change state (any method but GET, HEAD, OPTIONS):

- ``Origin`` must be the service's own or in ``api.allowed_origins`` (403): no
  web page elsewhere can start the robot;
- a body must be ``application/json`` (or ``multipart/form-data`` on upload
  routes): 415 otherwise, so no form or ``text/plain`` request a browser sends
  without a preflight reaches a route;
- a JSON body is parsed once here and refused when nested deeper than
  :data:`MAX_JSON_DEPTH` (422, before any validator recurses into it);

and for every request the body is read up to its limit (``api.max_body_bytes``,
``api.max_upload_bytes`` for uploads): a larger ``Content-Length`` is refused
with 413 before a byte of the body is read, a longer stream as soon as it
passes the limit. ``OPTIONS`` answers 204 with the path's methods in ``Allow``
and every 405 carries the same ``Allow`` (Starlette's lists only the first
route's methods).

Starlette's ``TrustedHostMiddleware`` is not used: it cuts the port at the
first ``:`` and so refuses every IPv6 literal (``[::1]:8000``).
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from starlette.datastructures import Headers
from starlette.responses import JSONResponse, Response
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.origins import normalise_origin, own_origins, split_host_header

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
JSON_MEDIA = "application/json"
MULTIPART_MEDIA = "multipart/form-data"
MAX_JSON_DEPTH = 32
_SHOWN_CHARS = 80


def _shown(text: str) -> str:
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS] + "..."


@dataclass(frozen=True)
class GuardPolicy:
    """What :class:`HostGuard` and :class:`RequestGuard` let through.

    Attributes
    ----------
    allowed_hosts : normalised ``Host`` names (see ``origins.bound_host_names``).
    allowed_origins : normalised origins besides the service's own.
    upload_paths : paths whose state-changing requests may be multipart uploads.
    max_body_bytes, max_upload_bytes : body limits [bytes] (JSON, uploads).
    max_json_depth : deepest JSON nesting accepted.
    """

    allowed_hosts: frozenset[str]
    allowed_origins: frozenset[str] = frozenset()
    upload_paths: frozenset[str] = frozenset()
    max_body_bytes: int = 1 << 20
    max_upload_bytes: int = 256 << 20
    max_json_depth: int = MAX_JSON_DEPTH


def json_depth_exceeds(doc: Any, limit: int) -> bool:
    """``doc`` (parsed JSON) nests lists/objects more than ``limit`` deep; no recursion."""
    stack = [(doc, 1)] if isinstance(doc, dict | list) else []
    while stack:
        value, depth = stack.pop()
        if depth > limit:
            return True
        children = value.values() if isinstance(value, dict) else value
        stack.extend((c, depth + 1) for c in children if isinstance(c, dict | list))
    return False


def _media(headers: Headers) -> str | None:
    value = headers.get("content-type")
    return None if value is None else value.split(";", 1)[0].strip().lower()


def _content_length(headers: Headers) -> int | None:
    value = headers.get("content-length")
    if value is None:
        return None
    value = value.strip()
    return int(value) if value.isdigit() else -1


class HostGuard:
    """400 for a missing or foreign ``Host`` header; see the module docstring."""

    def __init__(self, app: ASGIApp, policy: GuardPolicy):
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        host = Headers(scope=scope).get("host")
        parsed = split_host_header(host) if host else None
        if parsed is None or parsed[0] not in self.policy.allowed_hosts:
            shown = _shown(host or "")
            detail = (f"Host {shown!r} is not a name of this service (api.allowed_hosts "
                      "adds names)") if host else "a Host header is required"
            if scope["type"] == "websocket":
                return await send({"type": "websocket.close", "code": 1008})
            return await JSONResponse({"detail": detail}, status_code=400)(scope, receive, send)
        return await self.app(scope, receive, send)


CANDIDATE_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def allowed_methods(scope: Scope) -> list[str]:
    """Every method some route of ``scope["app"]`` serves at ``scope["path"]`` (+ OPTIONS).

    Each candidate method is matched against the routes as the router would (included
    routers too), so no framework internals are read.
    """
    app = scope.get("app")
    routes = getattr(getattr(app, "router", None), "routes", [])
    methods = {
        m for m in CANDIDATE_METHODS
        if any(route.matches({**scope, "type": "http", "method": m})[0] == Match.FULL
               for route in routes)
    }
    return sorted(methods | {"OPTIONS"}) if methods else []


class RequestGuard:
    """Origin, media type, body size and JSON depth; ``OPTIONS`` and ``Allow``."""

    def __init__(self, app: ASGIApp, policy: GuardPolicy):
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        method = scope["method"].upper()
        headers = Headers(scope=scope)
        if method == "OPTIONS":
            allow = allowed_methods(scope)
            if allow:
                return await Response(status_code=204, headers={"Allow": ", ".join(allow)})(
                    scope, receive, send)
            return await self.app(scope, receive, send)
        refusal = self._refusal(scope, method, headers)
        if refusal is not None:
            return await refusal(scope, receive, send)
        media = _media(headers)
        limit = self.policy.max_upload_bytes if (
            media == MULTIPART_MEDIA and scope["path"] in self.policy.upload_paths
        ) else self.policy.max_body_bytes
        length = _content_length(headers)
        if length is not None and length > limit:
            return await self._too_large(limit)(scope, receive, send)
        body, complete = await _read_body(receive, limit)
        if not complete:
            if body is None:
                return await self._too_large(limit)(scope, receive, send)
            return  # the client went away
        if body and media == JSON_MEDIA and method not in SAFE_METHODS:
            refusal = self._depth_refusal(body)
            if refusal is not None:
                return await refusal(scope, receive, send)
        await self.app(scope, _replay(body, receive), _fix_allow(scope, send))

    def _refusal(self, scope: Scope, method: str, headers: Headers) -> Response | None:
        if method in SAFE_METHODS:
            return None
        origin = headers.get("origin")
        if origin is not None and not self._origin_allowed(origin, headers.get("host", "")):
            return JSONResponse({"detail": (
                f"requests from origin {_shown(origin)!r} may not change anything here (add it "
                "to api.allowed_origins to allow a page there to)")}, status_code=403)
        media = _media(headers)
        has_body = (_content_length(headers) or 0) != 0 or "transfer-encoding" in headers
        accepted = [JSON_MEDIA] + ([MULTIPART_MEDIA] if scope["path"] in self.policy.upload_paths
                                   else [])
        if (media is None and has_body) or (media is not None and media not in accepted):
            shown = "no Content-Type" if media is None else f"Content-Type {_shown(media)!r}"
            return JSONResponse({"detail": (
                f"{shown}: this request accepts only {' or '.join(accepted)}")}, status_code=415)
        return None

    def _origin_allowed(self, origin: str, host_header: str) -> bool:
        try:
            origin = normalise_origin(origin)
        except ValueError:
            return False  # "null" (sandboxed pages, file://) and anything malformed
        return origin in self.policy.allowed_origins or origin in own_origins(host_header)

    def _depth_refusal(self, body: bytes) -> Response | None:
        try:
            doc = json.loads(body)
        except RecursionError:
            doc = None
            too_deep = True
        except ValueError:
            return None  # not JSON: the route reports it (422 naming the position)
        else:
            too_deep = json_depth_exceeds(doc, self.policy.max_json_depth)
        if not too_deep:
            return None
        return JSONResponse({"detail": [{
            "type": "json_too_deep", "loc": ["body"],
            "msg": f"JSON nested deeper than {self.policy.max_json_depth} levels",
        }]}, status_code=422)

    @staticmethod
    def _too_large(limit: int) -> Response:
        return JSONResponse(
            {"detail": f"request body larger than {limit} bytes"}, status_code=413,
            headers={"Connection": "close"},
        )


async def _read_body(receive: Receive, limit: int) -> tuple[bytes | None, bool]:
    """The whole body, at most ``limit`` bytes: ``(body, True)``; ``(None, False)`` past the
    limit; ``(b"", False)`` when the client disconnected."""
    chunks: list[bytes] = []
    size = 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return b"", False
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            return None, False
        if chunk:
            chunks.append(chunk)
        if not message.get("more_body", False):
            return b"".join(chunks), True


def _replay(body: bytes, receive: Receive) -> Callable[[], Awaitable[Message]]:
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


def _fix_allow(scope: Scope, send: Send) -> Send:
    async def fixed(message: Message) -> None:
        if message["type"] == "http.response.start" and message["status"] == 405:
            allow = ", ".join(allowed_methods(scope)).encode("latin-1")
            headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"allow"]
            message = {**message, "headers": [*headers, (b"allow", allow)]}
        await send(message)

    return fixed

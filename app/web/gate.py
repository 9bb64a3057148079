"""The gate: an ASGI middleware in front of every route of the public port, which answers before any route
code runs and before any request body is read.

In this order, for every HTTP request and websocket upgrade:
1. Host: the `Host` header must name this machine: an IP address, `localhost`, this machine's name or one
   of `app.allowed_hosts` (a page served from another name that resolves here, DNS rebinding, is
   refused). 403 with the reason.
2. Origin: a state-changing request (any method but GET, HEAD, OPTIONS) and the websocket upgrade must
   come from the dashboard's own origin when they carry an `Origin` header (browsers always send one on
   these; a page on another port of the same host cannot forge a POST with the operator's cookie).
   Scripts send none. 403 with the reason.
3. Authentication: every `/api/` route but `POST /api/login`, and `/openapi.json`, need the session cookie
   or `Authorization: Bearer <token>`: 401 otherwise, before the body is read. The caller goes to the route
   in `scope["state"]["principal"]` (`principal_of`).
4. Body size: at most `body_limit(method, path)` bytes (4 kB for commands, 256 kB for the vocabulary): a
   larger declared `Content-Length` gets 413 without reading the body, a chunked body is read only up to
   the limit. Refusals that leave a body unread close the connection.

Thread: uvicorn's event loop.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from starlette.datastructures import Headers

from app.auth import Auth, Principal

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]

COOKIE = "seg2grasp_session"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
COMMAND_BODY_BYTES = 4 * 1024
BODY_LIMITS = {("PUT", "/api/vocabulary"): 256 * 1024}
"""Routes whose body may be larger than COMMAND_BODY_BYTES (the vocabulary: up to 200 categories)."""
PUBLIC = frozenset({("POST", "/api/login")})
"""`/api/` routes that need no caller."""


def body_limit(method: str, path: str) -> int:
    """The largest request body a route accepts, bytes."""
    return BODY_LIMITS.get((method, path), COMMAND_BODY_BYTES)


def principal_of(scope: Scope) -> Principal | None:
    """The caller the gate authenticated for this request (None for public routes)."""
    return scope.get("state", {}).get("principal")


def host_name(host_header: str) -> str:
    """The name part of a Host header: `127.0.0.1:8080` -> `127.0.0.1`, `[::1]:8080` -> `::1`."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1 : h.find("]")] if "]" in h else h
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


class Gate:
    """The ASGI middleware (see the module docstring). `allowed_hosts` are extra names (the cell file's);
    `tls` says which scheme the dashboard's own origin has."""

    def __init__(self, app: Any, auth: Auth, allowed_hosts: list[str], tls: bool) -> None:
        self.app = app
        self.auth = auth
        self.tls = tls
        names = {"localhost", socket.gethostname(), *allowed_hosts}  # (no DNS lookup: it may hang offline)
        self.names = {n.lower() for n in names if n}

    def host_problem(self, host_header: str | None) -> str:
        if not host_header:
            return "no Host header"
        name = host_name(host_header)
        try:
            ipaddress.ip_address(name)
            return ""  # an address cannot be rebound to another machine
        except ValueError:
            pass
        if name in self.names:
            return ""
        return f"host {name!r} is not this dashboard's: add it to app.allowed_hosts"

    def origin_problem(self, origin: str | None, host_header: str) -> str:
        if origin is None:
            return ""
        own = f"{'https' if self.tls else 'http'}://{host_header.strip().lower()}"
        if origin.strip().lower() == own:
            return ""
        return f"cross-origin request from {origin!r} refused (the dashboard is {own})"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        host = headers.get("host")
        problem = self.host_problem(host)
        if not problem and (scope["type"] == "websocket" or scope["method"] not in SAFE_METHODS):
            problem = self.origin_problem(headers.get("origin"), host or "")
        if problem:
            await _refuse(scope, send, 403, problem)
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)  # the pass-through checks the cookie before accepting
            return
        method, path = scope["method"], scope["path"]
        if (path.startswith("/api/") and (method, path) not in PUBLIC) or path == "/openapi.json":
            who = self.auth.resolve(_cookie(headers), headers.get("authorization"))
            if who is None:
                await _refuse(
                    scope, send, 401, "not signed in: POST /api/login or send Authorization: Bearer"
                )
                return
            scope.setdefault("state", {})["principal"] = who
        limit = body_limit(method, path)
        declared = headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            await _refuse(scope, send, 413, f"request body larger than {limit} bytes")
            return
        body = bytearray()
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body += message.get("body", b"")
            if len(body) > limit:
                await _refuse(scope, send, 413, f"request body larger than {limit} bytes")
                return
            if not message.get("more_body", False):
                break
        await self.app(scope, _replay(bytes(body), receive), send)


def _cookie(headers: Headers) -> str | None:
    for part in headers.get("cookie", "").split(";"):
        name, _, value = part.strip().partition("=")
        if name == COOKIE:
            return value
    return None


def _replay(body: bytes, receive: Receive) -> Receive:
    """A `receive` that gives the already read body once, then waits on the real one (disconnects)."""
    pending = [{"type": "http.request", "body": body, "more_body": False}]

    async def replay() -> MutableMapping[str, Any]:
        return pending.pop() if pending else await receive()

    return replay


async def _refuse(scope: Scope, send: Send, status: int, detail: str) -> None:
    """Answer `{"detail": ...}` with `status` (a websocket: before the handshake) and close the
    connection, since a body may be left unread."""
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if scope["type"] == "websocket":
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": status, "headers": headers})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
        return
    if status == 401:
        headers.append((b"www-authenticate", b"Bearer"))
    headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})

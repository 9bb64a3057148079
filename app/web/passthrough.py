"""The websocket pass-through: browsers reach viser only here, signed in, and send it only what the
dashboard's GUI needs.

`WS /` (any path: viser's client opens the page's own URL): the gate (`app.web.gate`) has already checked
Host and Origin; the session cookie (or a Bearer token) is checked here before the handshake completes (no
caller: HTTP 403). The caller is registered with the dashboard under a one-time nonce, and the upstream
connection goes to viser's private Unix socket with the secret header (`app.gui.guard`). Server-to-client
frames pass untouched. Client-to-server frames pass only through `app.gui.guard.screen` (an allow-list of
message types) and, for GUI updates, `gui_update_problem` (only `{"value": v}` of an enabled input of this
client's controls); the rest is dropped and logged (the first `LOGGED_DROPS` per connection, then a count
when it closes).

A connection ends when either side closes, when its session is signed out (`LiveSockets.close_session`,
from `POST /logout` or `POST /api/logout`), or when its session or token has expired (checked every
`RECHECK_S`).

Thread: uvicorn's event loop (every coroutine here).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import defaultdict
from collections.abc import Callable

import websockets
import websockets.asyncio.client
from fastapi import FastAPI, WebSocket, WebSocketDisconnect

from app.auth import Auth, Principal
from app.gui import Dashboard
from app.gui.guard import SECRET_HEADER, gui_update_problem, screen
from app.web.gate import COOKIE

log = logging.getLogger(__name__)
LOGGED_DROPS = 10
RECHECK_S = 30.0


class LiveSockets:
    """The open pass-through connections by session id, so that signing out closes them (event loop)."""

    def __init__(self) -> None:
        self._ends: defaultdict[str, set[asyncio.Event]] = defaultdict(set)

    def add(self, sid: str, end: asyncio.Event) -> None:
        self._ends[sid].add(end)

    def remove(self, sid: str, end: asyncio.Event) -> None:
        self._ends[sid].discard(end)
        if not self._ends[sid]:
            del self._ends[sid]

    def close_session(self, sid: str) -> int:
        """End every connection of a session; how many there were."""
        ends = self._ends.pop(sid, set())
        for e in ends:
            e.set()
        return len(ends)


def add_passthrough(app: FastAPI, dashboard: Dashboard, auth: Auth, live: LiveSockets) -> None:
    """Mount `WS /` on `app`."""

    @app.websocket("/")
    async def viser_socket(websocket: WebSocket) -> None:
        sid = websocket.cookies.get(COOKIE)
        authorization = websocket.headers.get("authorization")
        who = auth.resolve(sid, authorization)
        if who is None:
            await websocket.close(code=1008)  # before accept: HTTP 403
            return
        nonce = dashboard.register(who)
        try:
            upstream = await websockets.asyncio.client.unix_connect(
                dashboard.upstream.path,
                uri=f"ws://localhost/c/{nonce}",
                additional_headers={SECRET_HEADER: dashboard.upstream.secret},
                subprotocols=list(websocket.scope.get("subprotocols") or []) or None,  # type: ignore[arg-type]
                max_size=None,
                compression=None,
                open_timeout=10,
            )
        except (OSError, TimeoutError, websockets.exceptions.WebSocketException):
            dashboard.forget(nonce)
            await websocket.close(code=1011)
            return
        await websocket.accept(subprotocol=upstream.subprotocol)
        end = asyncio.Event()
        session = sid if auth.session(sid) is not None and not authorization else None
        if session is not None:
            live.add(session, end)
        dropped = 0

        async def down() -> None:
            async for msg in upstream:
                if isinstance(msg, bytes):
                    await websocket.send_bytes(msg)
                else:
                    await websocket.send_text(msg)

        async def up() -> None:
            nonlocal dropped
            while True:
                m = await websocket.receive()
                if m["type"] == "websocket.disconnect":
                    return
                frame = m.get("bytes") if m.get("bytes") is not None else m.get("text")
                message, why = screen(frame)
                if message is not None and type(message).__name__ == "GuiUpdateMessage":
                    why = gui_update_problem(dashboard.server, dashboard.client_of(nonce), message)
                if why:
                    dropped += 1
                    if dropped <= LOGGED_DROPS:
                        log.warning("pass-through: dropped %s from %s (%s)", why, who.name, who.role)
                    continue
                await upstream.send(frame)  # type: ignore[arg-type]

        async def still_valid() -> None:
            valid = _validity(auth, sid, authorization, who)
            while not end.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(end.wait(), RECHECK_S)
                if not valid():
                    return

        tasks = [asyncio.create_task(c) for c in (down(), up(), still_valid())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            if session is not None:
                live.remove(session, end)
            dashboard.forget(nonce)
            await upstream.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close()
            if dropped > LOGGED_DROPS:
                log.warning("pass-through: %s's connection had %d frames dropped in all", who.name, dropped)


def _validity(auth: Auth, sid: str | None, authorization: str | None, who: Principal) -> Callable[[], bool]:
    """Whether the credential a connection was opened with is still good (session or token)."""
    return lambda: auth.resolve(sid, authorization) == who

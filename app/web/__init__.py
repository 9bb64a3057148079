"""The public port: the only way into the cell. FastAPI serves the sign-in page, viser's client, the
websocket pass-through to viser and the REST API, behind one gate.

- `app.web.gate`: an ASGI middleware that answers before any route: Host and Origin checks (403), the
  caller of every `/api/` route authenticated before the body is read (401), body sizes capped per route
  (413).
- `app.web.pages`: `/` (viser's client, signed in, under a strict CSP; `/?token=` the single-use start-up
  link), `/login`, `POST /logout`, `/docs` and `/openapi.json` (signed in).
- `app.web.api`: `/api/*`, the same typed commands with the same role rules and owner (`Controller.submit`)
  as the GUI; `POST /api/login` throttled; errors `{"detail": "<one line>"}` as the schema says.
- `app.web.passthrough`: `WS /`, signed in, to viser's private socket, client messages allow-listed.
- `app.web.bodies`: the request bodies; `app.web.app`: `make_app` assembles it all.

Threads: handlers and the pass-through run on uvicorn's event loop; blocking calls go to Starlette's
worker threads (`Controller.submit`) or to the auth's hasher pool (password checks).
"""

from app.web.app import make_app

__all__ = ["make_app"]

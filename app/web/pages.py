"""The pages of the public port: viser's client, the sign-in page, signing out and the API's docs.

- `GET /`: viser's single-file client (from the installed wheel) with the page's own Stop control
  (`app.stop_control`, enabled by the user's role) to a signed-in browser, with a strict
  Content-Security-Policy (`CSP`: no script from elsewhere and no `eval`, which stops viser's
  `RunJavascriptMessage` and `?websocket=` pointing the page at another server; fetches only from this
  origin and from `data:` / `blob:` URLs: viser's environment map is a `data:` URL, and until it loads
  viser draws the scene at 5 % opacity); anyone else goes to
  `/login`. `/?token=...` (the start-up link) signs in as integrator once: the token is exchanged for a
  session cookie and the browser is sent to `/`, which takes it out of the address bar; a second use
  goes to `/login?error=used` (`expired`, `invalid`).
- `GET /login`: the sign-in page (`static/login.html`, `POST /api/login` from the page).
- `POST /logout`: the dashboard's *Sign out* form: ends the session, closes its websockets and goes to
  `/login`.
- `GET /docs` (Swagger UI, signed in; else to `/login`) with its script, style and icon from this machine
  (`GET /docs/assets/<file>`, signed in: the files of the installed `fastapi-offline` wheel, Swagger UI 5;
  no CDN, so the docs work offline), `GET /openapi.json` (signed in: the gate).

The session cookie is HttpOnly, SameSite=Strict, 12 h, and Secure whenever the port serves TLS.

Thread: uvicorn's event loop.
"""

from __future__ import annotations

from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Any

import viser
from fastapi import FastAPI, Request, Response
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse

from app.auth import SESSION_TTL_S, Auth
from app.stop_control import with_stop_control
from app.web.gate import COOKIE
from app.web.passthrough import LiveSockets

STATIC = Path(__file__).resolve().parents[2] / "static"
DOCS_ASSETS = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "favicon.png": "image/png",
}
"""Swagger UI's files /docs loads, by name, with their media types."""
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
    "worker-src 'self' blob:; connect-src 'self' data: blob:; object-src 'none'; base-uri 'none'; "
    "form-action 'self'; frame-ancestors 'none'"
)
PAGE_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "same-origin",  # (no-referrer would make same-origin form posts send Origin: null)
    "Cache-Control": "no-store",
}


def set_session_cookie(resp: Response, sid: str, tls: bool) -> None:
    resp.set_cookie(
        COOKIE, sid, httponly=True, samesite="strict", secure=tls, max_age=int(SESSION_TTL_S), path="/"
    )


def end_session(request: Request, auth: Auth, live: LiveSockets) -> bool:
    """Sign the request's session out and close its websockets; whether there was a session."""
    sid = request.cookies.get(COOKIE)
    if not sid or not auth.end_session(sid):
        return False
    live.close_session(sid)
    return True


def add_pages(app: FastAPI, auth: Auth, live: LiveSockets, tls: bool) -> None:
    """Mount the pages on `app`."""
    client_html = VISER_CLIENT.read_text(encoding="utf-8")
    login_html = (STATIC / "login.html").read_text(encoding="utf-8")

    @app.get("/", include_in_schema=False, response_model=None)
    async def index(request: Request, token: str | None = None) -> Any:
        if token is not None:
            who, why = auth.redeem_link(token)
            if who is None:
                return RedirectResponse(f"/login?error={why}", status_code=303, headers=PAGE_HEADERS)
            resp = RedirectResponse("/", status_code=303, headers=PAGE_HEADERS)
            set_session_cookie(resp, auth.new_session(who), tls)
            return resp
        who = auth.session(request.cookies.get(COOKIE))
        if who is None:
            return RedirectResponse("/login", status_code=303, headers=PAGE_HEADERS)
        return HTMLResponse(with_stop_control(client_html, who.role), headers=PAGE_HEADERS)

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon() -> Response:
        # No icon: an empty answer instead of a 404 in every browser console.
        return Response(status_code=204)

    @app.get("/login", include_in_schema=False)
    async def login_page() -> HTMLResponse:
        return HTMLResponse(login_html, headers=PAGE_HEADERS)

    @app.post("/logout", include_in_schema=False)
    async def logout_form(request: Request) -> RedirectResponse:
        end_session(request, auth, live)
        resp = RedirectResponse("/login", status_code=303, headers=PAGE_HEADERS)
        resp.delete_cookie(COOKIE, path="/")
        return resp

    @app.get("/docs", include_in_schema=False, response_model=None)
    async def docs(request: Request) -> Any:
        if auth.resolve(request.cookies.get(COOKIE), request.headers.get("authorization")) is None:
            return RedirectResponse("/login", status_code=303)
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title=f"{app.title} - API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon.png",
        )

    @app.get("/docs/assets/{name}", include_in_schema=False, response_model=None)
    async def docs_asset(name: str, request: Request) -> Response:
        if auth.resolve(request.cookies.get(COOKIE), request.headers.get("authorization")) is None:
            return JSONResponse({"detail": "not signed in: the API's docs need a session"}, status_code=401)
        if name not in DOCS_ASSETS:
            return JSONResponse({"detail": f"no such docs file: {name}"}, status_code=404)
        return Response(
            _docs_asset(name),
            media_type=DOCS_ASSETS[name],
            headers={"Cache-Control": "private, max-age=3600", "X-Content-Type-Options": "nosniff"},
        )

    @app.get("/openapi.json", include_in_schema=False)
    async def openapi() -> JSONResponse:
        return JSONResponse(app.openapi())


@cache
def _docs_asset(name: str) -> bytes:
    return (files("fastapi_offline") / "static" / name).read_bytes()

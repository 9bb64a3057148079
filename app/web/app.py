"""The FastAPI application of the public port, assembled: the gate in front, then the pages, the API and
the websocket pass-through (see `app.web`)."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.auth import Auth
from app.control.controller import Controller
from app.gui import Dashboard
from app.web.api import add_api
from app.web.gate import Gate
from app.web.pages import add_pages
from app.web.passthrough import LiveSockets, add_passthrough


def make_app(
    controller: Controller,
    dashboard: Dashboard,
    auth: Auth,
    tls: bool = False,
    allowed_hosts: list[str] | None = None,
) -> FastAPI:
    """The application of the public port. `tls`: the port serves HTTPS (Secure cookies, the origin's
    scheme); `allowed_hosts`: host names besides this machine's that browsers may use (`app.gate`)."""
    app = FastAPI(
        title="Seg2Grasp cell dashboard",
        description=(
            "Operator API of the Seg2Grasp suction bin-picking cell (same rules as the GUI). Every route but "
            "POST /api/login needs the session cookie or `Authorization: Bearer <token>`; every error is "
            '`{"detail": "<one line>"}`.'
        ),
        version="1",
        docs_url=None,
        redoc_url=None,
        openapi_url=None,  # served by app.web.pages, behind the login
    )
    live = LiveSockets()

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        parts = []
        for e in exc.errors():
            if e.get("type") == "json_invalid":
                why = (e.get("ctx") or {}).get("error", "")
                return JSONResponse({"detail": f"body: not valid JSON ({why})"}, status_code=400)
            loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body") or "body"
            parts.append(f"{loc}: {e.get('msg', 'invalid')}")
        return JSONResponse({"detail": "; ".join(parts)}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"detail": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers)

    add_pages(app, auth, live, tls)
    add_api(app, controller, auth, live, tls)
    add_passthrough(app, dashboard, auth, live)
    app.add_middleware(Gate, auth=auth, allowed_hosts=allowed_hosts or [], tls=tls)
    return app

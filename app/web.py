"""The public port: FastAPI serving the login page, viser's client, the websocket pass-through and the API.

- `GET /` : viser's single-file client (from the installed wheel) behind the session cookie; `/?token=...`
  (the start-up link) logs in as integrator, sets the cookie and redirects to `/`; no session -> `/login`.
- `WS /` : the pass-through to viser on 127.0.0.1, only with a valid session cookie (else closed before
  the handshake completes: HTTP 403). Browsers drop the query string from the websocket URL and send
  same-origin cookies on the upgrade, so the cookie is the credential.
- `/api/*`: the REST API (OpenAPI at `/docs`), the same commands with the same role rules and the same
  owner (`Controller.submit`) as the GUI. `Authorization: Bearer <token>` is accepted everywhere.
  Bad input is a 4xx with a message: validation errors become 422 with readable text.

Threads: handlers run on uvicorn's event loop; `Controller.submit` blocks, so handlers call it through
`run_in_threadpool` (Starlette's worker threads). The pass-through pumps run on the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser
import websockets
import websockets.asyncio.client
from fastapi import Depends, FastAPI, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.auth import Auth, Principal
from app.control import commands as cmds
from app.control.commands import Command, Invalid, Reply
from app.control.controller import Controller
from app.gui import Dashboard
from app.stop_control import with_stop_control

COOKIE = "seg2grasp_session"
STATIC = Path(__file__).resolve().parent.parent / "static"
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LoginBody(_Strict):
    name: str = Field(min_length=1, max_length=100)
    password: str = Field(max_length=1000)


class WeightsBody(_Strict):
    """Eq. 2's weights `{"w_theta", "w_d", "w_g"}`, normalised by the server (each in [0, 1000]; negative,
    non-finite, too large or all zero: 422). The former names `{"angle", "distance", "count"}` are still
    accepted, with a deprecation notice in the reply."""

    w_theta: float | None = Field(default=None, allow_inf_nan=False)
    w_d: float | None = Field(default=None, allow_inf_nan=False)
    w_g: float | None = Field(default=None, allow_inf_nan=False)
    angle: float | None = Field(default=None, allow_inf_nan=False, json_schema_extra={"deprecated": True})
    distance: float | None = Field(default=None, allow_inf_nan=False, json_schema_extra={"deprecated": True})
    count: float | None = Field(default=None, allow_inf_nan=False, json_schema_extra={"deprecated": True})

    @model_validator(mode="after")
    def _one_set_of_names(self) -> WeightsBody:
        new = (self.w_theta, self.w_d, self.w_g)
        old = (self.angle, self.distance, self.count)
        if all(v is not None for v in new) and all(v is None for v in old):
            return self
        if all(v is not None for v in old) and all(v is None for v in new):
            return self
        raise ValueError("give the three weights w_theta, w_d and w_g")

    @property
    def deprecated_names(self) -> bool:
        return self.w_theta is None

    def values(self) -> tuple[float, float, float]:
        w = (
            (self.angle, self.distance, self.count)
            if self.deprecated_names
            else (self.w_theta, self.w_d, self.w_g)
        )
        return w  # type: ignore[return-value]


class GraspBody(_Strict):
    """Suction parameters of Alg. 2 (omitted ones stay)."""

    cup_radius_m: float | None = Field(default=None, allow_inf_nan=False)
    phi_deg: float | None = Field(default=None, allow_inf_nan=False)
    delta_deg: float | None = Field(default=None, allow_inf_nan=False)
    psi: int | None = None


class TargetBody(_Strict):
    object_id: int | None
    """An object id of the latest frame, or null for the automatic target (Alg. 1)."""


class CategoryBody(_Strict):
    name: str = Field(min_length=1, max_length=60)
    prompts: list[str] = Field(default_factory=list)
    place: tuple[float, float, float] = (0.0, -0.45, 0.15)


class VocabularyBody(_Strict):
    categories: list[CategoryBody] = Field(min_length=1)
    renames: dict[str, str] | None = None
    """Old name -> new name: taught examples follow a renamed category."""


class ModeBody(_Strict):
    mode: str


class ReplayBody(_Strict):
    name: str


class StepBody(_Strict):
    n: int = 1


def _reply(r: Reply) -> JSONResponse:
    body: dict[str, Any] = {"message": r.message}
    if r.data is not None:
        body["data"] = _finite(r.data)
    if not r.ok:
        body["detail"] = r.message
    return JSONResponse(body, status_code=r.code)


def _finite(obj: Any) -> Any:
    """JSON-safe copy (non-finite floats -> null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def make_app(controller: Controller, dashboard: Dashboard, auth: Auth) -> FastAPI:
    """The FastAPI application of the public port."""
    app = FastAPI(
        title="Seg2Grasp cell dashboard",
        description="Operator API of the Seg2Grasp suction bin-picking cell (same rules as the GUI).",
        version="1",
    )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        parts = []
        for e in exc.errors():
            loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body") or "body"
            parts.append(f"{loc}: {e.get('msg', 'invalid')}")
        return JSONResponse({"detail": "; ".join(parts)}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"detail": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers)

    def caller(request: Request) -> Principal:
        who = auth.resolve(request.cookies.get(COOKIE), request.headers.get("authorization"))
        if who is None:
            raise StarletteHTTPException(401, "not signed in: POST /api/login or send Authorization: Bearer")
        return who

    async def submit(build: Callable[[], Command], who: Principal) -> JSONResponse:
        """Build a command (its checks answer 422 with the field named) and run it as `who`."""
        try:
            cmd = build()
        except Invalid as e:
            return JSONResponse({"detail": str(e)}, status_code=e.code)
        return _reply(await run_in_threadpool(controller.submit, cmd, who))

    # pages

    @app.get("/", include_in_schema=False, response_model=None)
    async def index(request: Request, token: str | None = None) -> Any:
        if token is not None:
            who = auth.check_token(token)
            if who is None:
                return RedirectResponse("/login?error=token", status_code=303)
            resp = RedirectResponse("/", status_code=303)
            _set_cookie(resp, auth.new_session(who))
            return resp
        who = auth.session(request.cookies.get(COOKIE))
        if who is None:
            return RedirectResponse("/login", status_code=303)
        return HTMLResponse(with_stop_control(VISER_CLIENT.read_text(encoding="utf-8"), who.role))

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon() -> Any:
        # No icon: an empty answer instead of a 404 in every browser console.
        return Response(status_code=204)

    @app.get("/login", include_in_schema=False)
    async def login_page() -> FileResponse:
        return FileResponse(STATIC / "login.html", media_type="text/html")

    @app.post("/api/login", tags=["access"])
    async def login(body: LoginBody) -> JSONResponse:
        """Check a user's password; sets the session cookie."""
        who = await run_in_threadpool(auth.check_password, body.name, body.password)
        if who is None:
            return JSONResponse({"detail": "wrong user name or password"}, status_code=401)
        resp = JSONResponse({"name": who.name, "role": who.role})
        _set_cookie(resp, auth.new_session(who))
        return resp

    @app.post("/api/logout", tags=["access"])
    async def logout(request: Request) -> JSONResponse:
        sid = request.cookies.get(COOKIE)
        if sid:
            auth.end_session(sid)
        resp = JSONResponse({"message": "signed out"})
        resp.delete_cookie(COOKIE)
        return resp

    @app.get("/api/whoami", tags=["access"])
    async def whoami(who: Principal = Depends(caller)) -> dict[str, str]:
        return {"name": who.name, "role": who.role}

    # state

    @app.get("/api/status", tags=["state"])
    async def status(who: Principal = Depends(caller)) -> JSONResponse:
        """Mode, robot, gripper, camera rate, frame id and pick counters."""
        return JSONResponse(_finite(controller.status()))

    @app.get("/api/picks", tags=["state"])
    async def picks(who: Principal = Depends(caller)) -> JSONResponse:
        """The latest picks, newest first: `[{"plan_id", "time", "object", "label", "score", "outcome",
        "reason", "duration_s", "frame"}]` (`outcome` "success" or how it failed: grasp, failed, refused,
        stopped, fault; `reason` in words; `frame` the recording's frame id while recording, else null)."""
        return JSONResponse(_finite(controller.stats.recent()))

    @app.get("/api/detections/latest", tags=["state"])
    async def detections(who: Principal = Depends(caller)) -> JSONResponse:
        """The `detect --json` document of the latest frame plus frame_id and the offered plan."""
        return JSONResponse(_finite(controller.detections_doc))

    @app.get("/api/events", tags=["state"])
    async def events(request: Request, since: int | None = None, who: Principal = Depends(caller)) -> Any:
        """Server-sent events of every state transition (`id` is the event number; `since` or
        Last-Event-ID resumes)."""
        start = since
        if start is None:
            last = request.headers.get("last-event-id")
            start = int(last) if last and last.isdigit() else controller.bus.last_seq

        async def stream() -> Any:
            seq = start
            while not await request.is_disconnected():
                evs = await asyncio.to_thread(controller.bus.wait, seq, 5.0)
                if not evs:
                    yield ": keep-alive\n\n"
                    continue
                for ev in evs:
                    seq = ev["seq"]
                    yield f"id: {seq}\nevent: {ev['kind']}\ndata: {json.dumps(_finite(ev), default=str)}\n\n"

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"}
        )

    # tuning (integrator)

    @app.put("/api/weights", tags=["tuning"])
    async def put_weights(body: WeightsBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Set Eq. 2's weights w_theta, w_d, w_g; re-ranks the current frame without a new capture."""
        resp = await submit(lambda: cmds.SetWeights(*body.values()), who)
        if body.deprecated_names and resp.status_code == 200:
            doc = json.loads(resp.body)
            doc["message"] += " (angle / distance / count are deprecated names: send w_theta, w_d, w_g)"
            resp = JSONResponse(doc, headers={"Deprecation": "true"})
        return resp

    @app.put("/api/grasp", tags=["tuning"])
    async def put_grasp(body: GraspBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Set cup radius, phi, delta, psi; re-grasps the frozen current frame."""
        return await submit(lambda: cmds.SetGrasp(**body.model_dump()), who)

    @app.get("/api/vocabulary", tags=["vocabulary"])
    async def get_vocabulary(who: Principal = Depends(caller)) -> JSONResponse:
        return JSONResponse(controller.vocabulary.vocabulary_json())

    @app.put("/api/vocabulary", tags=["vocabulary"])
    async def put_vocabulary(body: VocabularyBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Replace the vocabulary: names, prompts and place locations."""
        cats = [c.model_dump() for c in body.categories]
        return await submit(lambda: cmds.SetVocabulary(cats, body.renames), who)

    # picking (operator)

    @app.post("/api/target", tags=["picking"])
    async def post_target(body: TargetBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Override the target (an object id of the latest frame), or null for automatic."""
        return await submit(lambda: cmds.SetTarget(body.object_id), who)

    @app.put("/api/mode", tags=["picking"])
    async def put_mode(body: ModeBody, who: Principal = Depends(caller)) -> JSONResponse:
        """manual, automatic or exception (approve-by-exception)."""
        return await submit(lambda: cmds.SetMode(body.mode), who)  # type: ignore[arg-type]

    @app.post("/api/capture", tags=["picking"])
    async def capture(who: Principal = Depends(caller)) -> JSONResponse:
        """Capture and process a new frame now."""
        return await submit(cmds.Capture, who)

    @app.post("/api/picks/{plan_id}/approve", tags=["picking"], status_code=202)
    async def approve(plan_id: str, who: Principal = Depends(caller)) -> JSONResponse:
        """Approve the offered plan: 202, or 409 when it is stale, expired, already used or unknown."""
        return await submit(lambda: cmds.Approve(plan_id), who)

    @app.post("/api/picks/{plan_id}/reject", tags=["picking"])
    async def reject(plan_id: str, who: Principal = Depends(caller)) -> JSONResponse:
        """Skip the offered plan's object; the next target is offered."""
        return await submit(lambda: cmds.Reject(plan_id), who)

    @app.post("/api/robot/stop", tags=["robot"])
    async def stop(who: Principal = Depends(caller)) -> JSONResponse:
        """Interrupt any motion at once."""
        return await submit(cmds.Stop, who)

    @app.post("/api/robot/acknowledge", tags=["robot"])
    async def acknowledge(who: Principal = Depends(caller)) -> JSONResponse:
        """Clear a fault or a stop after a person looked (never unlocks a protective stop)."""
        return await submit(cmds.Acknowledge, who)

    # recordings (operator)

    @app.get("/api/recordings", tags=["recordings"])
    async def recordings(who: Principal = Depends(caller)) -> JSONResponse:
        return JSONResponse({"recordings": await run_in_threadpool(controller.recordings.list)})

    @app.post("/api/recordings/start", tags=["recordings"])
    async def rec_start(who: Principal = Depends(caller)) -> JSONResponse:
        return await submit(cmds.StartRecording, who)

    @app.post("/api/recordings/stop", tags=["recordings"])
    async def rec_stop(who: Principal = Depends(caller)) -> JSONResponse:
        return await submit(cmds.StopRecording, who)

    @app.post("/api/replay", tags=["recordings"])
    async def replay(body: ReplayBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Serve a recording as the camera (step through it with /api/replay/step)."""
        return await submit(lambda: cmds.Replay(body.name), who)

    @app.post("/api/replay/step", tags=["recordings"])
    async def replay_step(body: StepBody, who: Principal = Depends(caller)) -> JSONResponse:
        return await submit(lambda: cmds.Step(body.n), who)

    @app.post("/api/replay/stop", tags=["recordings"])
    async def replay_stop(who: Principal = Depends(caller)) -> JSONResponse:
        """Back to the cell's camera."""
        return await submit(cmds.LiveCamera, who)

    # the viser pass-through

    @app.websocket("/")
    async def viser_socket(websocket: WebSocket) -> None:
        who = auth.resolve(websocket.cookies.get(COOKIE), websocket.headers.get("authorization"))
        if who is None:
            await websocket.close(code=1008)
            return
        protocols = list(websocket.scope.get("subprotocols") or [])
        nonce = dashboard.register(who)
        try:
            upstream = await websockets.asyncio.client.connect(
                f"ws://127.0.0.1:{dashboard.port}/c/{nonce}",
                subprotocols=protocols or None,  # type: ignore[arg-type]
                max_size=None,
                compression=None,
                open_timeout=10,
            )
        except (OSError, websockets.exceptions.WebSocketException):
            await websocket.close(code=1011)
            return
        await websocket.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:
            async for msg in upstream:
                if isinstance(msg, bytes):
                    await websocket.send_bytes(msg)
                else:
                    await websocket.send_text(msg)

        async def up() -> None:
            while True:
                m = await websocket.receive()
                if m["type"] == "websocket.disconnect":
                    return
                if m.get("bytes") is not None:
                    await upstream.send(m["bytes"])
                elif m.get("text") is not None:
                    await upstream.send(m["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close()

    return app


def _set_cookie(resp: Any, sid: str) -> None:
    resp.set_cookie(COOKIE, sid, httponly=True, samesite="strict", max_age=12 * 3600, path="/")

"""The REST API (`/api/*`): the same typed commands, role rules and owner (`Controller.submit`) as the GUI.

The gate (`app.web.gate`) has authenticated the caller and bounded the body before a route runs; a route
builds a typed command (its checks answer 422 with the field named) and submits it. Every error is
`{"detail": "<one line>"}` (`ErrorBody`), and each route documents the statuses it can answer
(`errors`), so the OpenAPI schema says what is really sent.

`POST /api/robot/stop` calls `Controller.submit` on the event loop itself: Stop acts in the caller's thread
and answers without waiting for the controller (see `app.control.controller`), so it never waits for a
worker thread behind other requests.

`POST /api/login` is throttled per user name and per client address (`app.auth.LoginThrottle`: 429 with
Retry-After) and checks the password on the auth's own pool, off the event loop.

Threads: handlers run on uvicorn's event loop; `Controller.submit` blocks, so the other command routes call
it through `run_in_threadpool` (Starlette's worker threads).
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Path, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.auth import Auth, Principal, retry_after
from app.control import commands as cmds
from app.control.commands import Command, Invalid, Reply
from app.control.controller import Controller
from app.web.bodies import (
    ApproveMoveBody,
    CalibrationStartBody,
    ErrorBody,
    GraspBody,
    HoverBody,
    LoginBody,
    ModeBody,
    ReplayBody,
    StepBody,
    TargetBody,
    VocabularyBody,
    WeightsBody,
    WorldBody,
)
from app.web.gate import COOKIE, body_limit, principal_of
from app.web.pages import end_session, set_session_cookie
from app.web.passthrough import LiveSockets

WHY = {
    400: "the body is not JSON",
    401: "not signed in (no session cookie, no valid Authorization: Bearer)",
    403: "the caller's role is too low, or the request came from another origin or for another host",
    404: "the object, recording or profile named does not exist",
    409: "the request conflicts with the cell's state (stale, expired or used plan, not recording, ...)",
    422: "a value is missing, of the wrong type or out of its range (the field is named)",
    429: "too many failed sign-ins: wait the Retry-After seconds",
    503: "the controller did not answer in time or the command failed",
}


def errors(*codes: int, body: str | None = None) -> dict[int | str, dict[str, Any]]:
    """The `responses=` of a route: each status it can answer, with `ErrorBody`, and 413 (the gate bounds
    every body). `body` ("METHOD /path", for a route with a JSON body) adds 400 and 422 and names its
    limit."""
    out: dict[int | str, dict[str, Any]] = {c: {"model": ErrorBody, "description": WHY[c]} for c in codes}
    method, path = body.split(" ", 1) if body is not None else ("", "")
    if body is not None:
        for c in (400, 422):
            out[c] = {"model": ErrorBody, "description": WHY[c]}
    limit = body_limit(method, path)
    out[413] = {"model": ErrorBody, "description": f"the body is larger than {limit} bytes"}
    return out


SIGNED_IN = (401, 403)
COMMAND = (401, 403, 409, 422, 503)


def reply(r: Reply) -> JSONResponse:
    body: dict[str, Any] = {"message": r.message}
    if r.data is not None:
        body["data"] = finite(r.data)
    if not r.ok:
        body["detail"] = r.message
    return JSONResponse(body, status_code=r.code)


def finite(obj: Any) -> Any:
    """JSON-safe copy (non-finite floats -> null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj


def caller(request: Request) -> Principal:
    """The caller the gate authenticated (every `/api/` route but login)."""
    who = principal_of(request.scope)
    if who is None:  # only if a route were mounted outside the gate's rule
        raise StarletteHTTPException(401, "not signed in")
    return who


def add_api(app: FastAPI, controller: Controller, auth: Auth, live: LiveSockets, tls: bool) -> None:
    """Mount the `/api/` routes on `app`."""

    async def submit(build: Callable[[], Command], who: Principal) -> JSONResponse:
        """Build a command (its checks answer 422 with the field named) and run it as `who`."""
        try:
            cmd = build()
        except Invalid as e:
            return JSONResponse({"detail": str(e)}, status_code=e.code)
        return reply(await run_in_threadpool(controller.submit, cmd, who))

    # access

    @app.post("/api/login", tags=["access"], responses=errors(401, 403, 429, body="POST /api/login"))
    async def login(request: Request, body: LoginBody) -> JSONResponse:
        """Check a user's password; sets the session cookie."""
        address = request.client.host if request.client else "unknown"
        wait = auth.throttle.begin(body.name, address)
        if wait > 0:
            return JSONResponse(
                {"detail": f"too many failed sign-ins: try again in {retry_after(wait)} s"},
                status_code=429,
                headers={"Retry-After": retry_after(wait)},
            )
        who = None
        try:
            loop = asyncio.get_running_loop()
            who = await loop.run_in_executor(auth.hasher, auth.check_password, body.name, body.password)
        finally:
            auth.throttle.end(body.name, address, ok=who is not None)
        if who is None:
            return JSONResponse({"detail": "wrong user name or password"}, status_code=401)
        resp = JSONResponse({"name": who.name, "role": who.role})
        set_session_cookie(resp, auth.new_session(who), tls)
        return resp

    @app.post("/api/logout", tags=["access"], responses=errors(401, 403, 409))
    async def logout(request: Request, who: Principal = Depends(caller)) -> JSONResponse:
        """End the session (and close its websockets); 409 for a Bearer token, which has no session."""
        if not end_session(request, auth, live):
            return JSONResponse(
                {"detail": "no session to end: a Bearer token stays valid until it expires"}, status_code=409
            )
        resp = JSONResponse({"message": "signed out"})
        resp.delete_cookie(COOKIE, path="/")
        return resp

    @app.get("/api/whoami", tags=["access"], responses=errors(*SIGNED_IN))
    async def whoami(who: Principal = Depends(caller)) -> dict[str, str]:
        return {"name": who.name, "role": who.role}

    # state

    @app.get("/api/status", tags=["state"], responses=errors(*SIGNED_IN))
    async def status(who: Principal = Depends(caller)) -> JSONResponse:
        """Mode, robot, gripper, camera rate, frame id and pick counters."""
        return JSONResponse(finite(controller.status()))

    @app.get("/api/picks", tags=["state"], responses=errors(*SIGNED_IN))
    async def picks(who: Principal = Depends(caller)) -> JSONResponse:
        """The latest picks, newest first: `[{"plan_id", "time", "object", "label", "score", "outcome",
        "reason", "duration_s", "frame"}]` (`outcome` "success" or how it failed: grasp, failed, refused,
        stopped, fault; `reason` in words; `frame` the recording's frame id while recording, else null)."""
        return JSONResponse(finite(controller.stats.recent()))

    @app.get("/api/detections/latest", tags=["state"], responses=errors(*SIGNED_IN))
    async def detections(who: Principal = Depends(caller)) -> JSONResponse:
        """The `detect --json` document of the latest frame plus frame_id and the offered plan."""
        return JSONResponse(finite(controller.detections_doc))

    @app.get("/api/events", tags=["state"], responses=errors(*SIGNED_IN, 422))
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
                    yield f"id: {seq}\nevent: {ev['kind']}\ndata: {json.dumps(finite(ev), default=str)}\n\n"

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"}
        )

    # tuning (integrator)

    @app.put("/api/weights", tags=["tuning"], responses=errors(*COMMAND, body="PUT /api/weights"))
    async def put_weights(body: WeightsBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Set Eq. 2's weights w_theta, w_d, w_g; re-ranks the current frame without a new capture."""
        resp = await submit(lambda: cmds.SetWeights(*body.values()), who)
        if body.deprecated_names and resp.status_code == 200:
            doc = json.loads(resp.body)
            doc["message"] += " (angle / distance / count are deprecated names: send w_theta, w_d, w_g)"
            resp = JSONResponse(doc, headers={"Deprecation": "true"})
        return resp

    @app.put("/api/grasp", tags=["tuning"], responses=errors(*COMMAND, body="PUT /api/grasp"))
    async def put_grasp(body: GraspBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Set cup radius, phi, delta, psi; re-grasps the frozen current frame."""
        return await submit(lambda: cmds.SetGrasp(**body.model_dump()), who)

    @app.get("/api/vocabulary", tags=["vocabulary"], responses=errors(*SIGNED_IN))
    async def get_vocabulary(who: Principal = Depends(caller)) -> JSONResponse:
        return JSONResponse(controller.vocabulary.vocabulary_json())

    @app.put("/api/vocabulary", tags=["vocabulary"], responses=errors(*COMMAND, body="PUT /api/vocabulary"))
    async def put_vocabulary(body: VocabularyBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Replace the vocabulary: names, prompts and place locations."""
        cats = [c.model_dump() for c in body.categories]
        return await submit(lambda: cmds.SetVocabulary(cats, body.renames), who)

    # picking (operator)

    @app.post("/api/target", tags=["picking"], responses=errors(*COMMAND, 404, body="POST /api/target"))
    async def post_target(body: TargetBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Override the target (an object id of the latest frame), or null for automatic."""
        return await submit(lambda: cmds.SetTarget(body.object_id), who)

    @app.put("/api/mode", tags=["picking"], responses=errors(*COMMAND, body="PUT /api/mode"))
    async def put_mode(body: ModeBody, who: Principal = Depends(caller)) -> JSONResponse:
        """manual, automatic or exception (approve-by-exception)."""
        return await submit(lambda: cmds.SetMode(body.mode), who)  # type: ignore[arg-type]

    @app.post("/api/capture", tags=["picking"], responses=errors(*COMMAND))
    async def capture(who: Principal = Depends(caller)) -> JSONResponse:
        """Capture and process a new frame now."""
        return await submit(cmds.Capture, who)

    @app.post("/api/refill", tags=["picking"], responses=errors(*COMMAND))
    async def refill(who: Principal = Depends(caller)) -> JSONResponse:
        """The simulated cell only: a new heap of the same level in the bin, then a new frame; 409 while the
        arm is busy, during a replay, or on a real cell."""
        return await submit(cmds.RefillBin, who)

    @app.post("/api/picks/{plan_id}/approve", tags=["picking"], status_code=202, responses=errors(*COMMAND))
    async def approve(plan_id: str, who: Principal = Depends(caller)) -> JSONResponse:
        """Approve the offered plan: 202, or 409 when it is stale, expired, already used or unknown."""
        return await submit(lambda: cmds.Approve(plan_id), who)

    @app.post("/api/picks/{plan_id}/reject", tags=["picking"], responses=errors(*COMMAND))
    async def reject(plan_id: str, who: Principal = Depends(caller)) -> JSONResponse:
        """Skip the offered plan's object; the next target is offered."""
        return await submit(lambda: cmds.Reject(plan_id), who)

    # calibration (integrator)

    @app.get("/api/calibration", tags=["calibration"], responses=errors(*SIGNED_IN))
    async def calibration(who: Principal = Depends(caller)) -> JSONResponse:
        """The hand-eye calibration: state, the move waiting for approval, the residual so far, and at the
        end the result (`seg2grasp calibrate --json`'s fields) until it is accepted or discarded."""
        return JSONResponse(finite(controller.calibration.to_json()))

    @app.post(
        "/api/calibration/start",
        tags=["calibration"],
        status_code=202,
        responses=errors(*COMMAND, body="POST /api/calibration/start"),
    )
    async def calibration_start(body: CalibrationStartBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Start the calibration (manual mode, the arm idle, the live camera); 409 otherwise."""
        return await submit(lambda: cmds.StartCalibration(body.approve_all, body.taught), who)

    @app.post("/api/calibration/poses/record", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_record_pose(who: Principal = Depends(caller)) -> JSONResponse:
        """Record the arm's TCP pose now as a taught calibration pose (`GET /api/calibration` lists them,
        `[x, y, z, rx, ry, rz]` each: the format of `seg2grasp calibrate --poses FILE.json`)."""
        return await submit(cmds.RecordPose, who)

    @app.post("/api/calibration/poses/clear", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_clear_poses(who: Principal = Depends(caller)) -> JSONResponse:
        """Forget the taught calibration poses."""
        return await submit(cmds.ClearPoses, who)

    @app.post(
        "/api/calibration/moves/{plan_id}/approve",
        tags=["calibration"],
        status_code=202,
        responses=errors(*COMMAND, body="POST /api/calibration/moves/{plan_id}/approve"),
    )
    async def calibration_approve(
        plan_id: Annotated[str, Path(pattern=cmds.PLAN_ID_RE.pattern)],
        body: ApproveMoveBody,
        who: Principal = Depends(caller),
    ) -> JSONResponse:
        """Approve the waiting calibration (or hover) move; `rest`: and the later moves of the run."""
        return await submit(lambda: cmds.ApproveMove(plan_id, body.rest), who)

    @app.post("/api/calibration/cancel", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_cancel(who: Principal = Depends(caller)) -> JSONResponse:
        """End the calibration after the move under way (the way home is offered)."""
        return await submit(cmds.CancelCalibration, who)

    @app.post("/api/calibration/accept", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_accept(who: Principal = Depends(caller)) -> JSONResponse:
        """Use the result's camera pose from the next frame on and write it to the cell file."""
        return await submit(cmds.AcceptCalibration, who)

    @app.post("/api/calibration/discard", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_discard(who: Principal = Depends(caller)) -> JSONResponse:
        """Drop the result."""
        return await submit(cmds.DiscardCalibration, who)

    @app.post(
        "/api/calibration/hover",
        tags=["calibration"],
        status_code=202,
        responses=errors(*COMMAND, body="POST /api/calibration/hover"),
    )
    async def calibration_hover(body: HoverBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Offer the move that holds the TCP 10 mm above a world point (approve it as a calibration move)."""
        return await submit(lambda: cmds.Hover(tuple(body.point)), who)  # type: ignore[arg-type]

    @app.post(
        "/api/calibration/world",
        tags=["calibration"],
        responses=errors(*COMMAND, body="POST /api/calibration/world"),
    )
    async def calibration_world(body: WorldBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Teach the world frame from the latest frame's floor and two clicked, diagonally opposite floor
        corners; the answer's data holds T_world_base and the fit. Used only after `/world/accept`."""
        return await submit(
            lambda: cmds.TeachWorld(tuple(body.c1), tuple(body.c2), body.length_m, body.width_m),  # type: ignore[arg-type]
            who,
        )

    @app.post("/api/calibration/world/accept", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_world_accept(who: Principal = Depends(caller)) -> JSONResponse:
        """Use the taught world frame (robot.base_in_world) from now on and write it to the cell file."""
        return await submit(cmds.AcceptWorld, who)

    @app.post("/api/calibration/world/discard", tags=["calibration"], responses=errors(*COMMAND))
    async def calibration_world_discard(who: Principal = Depends(caller)) -> JSONResponse:
        """Drop the taught world frame."""
        return await submit(cmds.DiscardWorld, who)

    @app.post("/api/robot/stop", tags=["robot"], responses=errors(*SIGNED_IN))
    async def stop(who: Principal = Depends(caller)) -> JSONResponse:
        """Interrupt any motion at once (answers without waiting for the controller)."""
        return reply(controller.submit(cmds.Stop(), who))

    @app.post("/api/robot/acknowledge", tags=["robot"], responses=errors(*COMMAND))
    async def acknowledge(who: Principal = Depends(caller)) -> JSONResponse:
        """Clear a fault or a stop after a person looked (never unlocks a protective stop)."""
        return await submit(cmds.Acknowledge, who)

    # recordings (operator)

    @app.get("/api/recordings", tags=["recordings"], responses=errors(*SIGNED_IN))
    async def recordings(who: Principal = Depends(caller)) -> JSONResponse:
        return JSONResponse({"recordings": await run_in_threadpool(controller.recordings.list)})

    @app.post("/api/recordings/start", tags=["recordings"], responses=errors(*COMMAND))
    async def rec_start(who: Principal = Depends(caller)) -> JSONResponse:
        return await submit(cmds.StartRecording, who)

    @app.post("/api/recordings/stop", tags=["recordings"], responses=errors(*COMMAND))
    async def rec_stop(who: Principal = Depends(caller)) -> JSONResponse:
        return await submit(cmds.StopRecording, who)

    @app.post("/api/replay", tags=["recordings"], responses=errors(*COMMAND, 404, body="POST /api/replay"))
    async def replay(body: ReplayBody, who: Principal = Depends(caller)) -> JSONResponse:
        """Serve a recording as the camera (step through it with /api/replay/step)."""
        return await submit(lambda: cmds.Replay(body.name), who)

    @app.post(
        "/api/replay/step", tags=["recordings"], responses=errors(*COMMAND, body="POST /api/replay/step")
    )
    async def replay_step(body: StepBody, who: Principal = Depends(caller)) -> JSONResponse:
        return await submit(lambda: cmds.Step(body.n), who)

    @app.post("/api/replay/stop", tags=["recordings"], responses=errors(*COMMAND))
    async def replay_stop(who: Principal = Depends(caller)) -> JSONResponse:
        """Back to the cell's camera."""
        return await submit(cmds.LiveCamera, who)

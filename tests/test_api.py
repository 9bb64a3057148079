"""The REST API on a real dashboard (uvicorn on 127.0.0.1, the simulated cell, the real executor):
roles, stale and reused approvals, bad input (422, never 500), concurrent approvals, events."""

from __future__ import annotations

import json
import threading
import time

import httpx
import pytest
from dashboard_helpers import HELLO, PASSWORDS, ROLES, TOKEN, make_server, teach_ground_truth, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("api"))
    teach_ground_truth(s)
    yield s
    s.close()


def client(server, user: str | None = None) -> httpx.Client:
    c = httpx.Client(base_url=server.url, timeout=30)
    if user is not None:
        r = c.post("/api/login", json={"name": user, "password": PASSWORDS[user]})
        assert r.status_code == 200, r.text
        assert r.json()["name"] == user
    return c


def plan_id(c: httpx.Client) -> str:
    doc = c.get("/api/detections/latest").json()
    assert doc["plan"] is not None, doc.get("refusal")
    return doc["plan"]["id"]


def test_login_and_roles(server):
    anon = client(server)
    for method, path, body in [
        ("GET", "/api/status", None),
        ("GET", "/api/detections/latest", None),
        ("PUT", "/api/weights", {"w_theta": 1, "w_d": 1, "w_g": 1}),
        ("POST", "/api/picks/x/approve", None),
        ("POST", "/api/robot/stop", None),
        ("GET", "/api/vocabulary", None),
        ("GET", "/api/recordings", None),
    ]:
        assert anon.request(method, path, json=body).status_code == 401, path
    assert anon.post("/api/login", json={"name": "otto", "password": "wrong"}).status_code == 401
    assert anon.post("/api/login", json={"name": "nobody", "password": "x"}).status_code == 401
    assert anon.get("/", follow_redirects=False).headers["location"] == "/login"
    assert "Sign in" in anon.get("/login").text

    viewer = client(server, "vera")
    st = viewer.get("/api/status").json()
    assert set(st) >= {"mode", "robot", "gripper", "camera", "frame_id", "stats"}
    assert set(st["robot"]) >= {"backend", "connected", "state"} and "fps" in st["camera"]
    assert set(st["stats"]) >= {"attempts", "successes", "pr", "or", "picks_per_hour"}
    det = viewer.get("/api/detections/latest").json()
    assert det["frame_id"] == st["frame_id"] and set(det["plan"]) >= {"id", "object_id", "expires_at"}
    assert {"coordinates", "target", "objects", "timings_ms"} <= set(det)
    assert viewer.put("/api/weights", json={"w_theta": 1, "w_d": 1, "w_g": 1}).status_code == 403
    assert viewer.post(f"/api/picks/{det['plan']['id']}/approve").status_code == 403
    assert viewer.post("/api/robot/stop").status_code == 403
    assert viewer.post("/api/target", json={"object_id": None}).status_code == 403

    operator = client(server, "otto")
    assert operator.put("/api/weights", json={"w_theta": 1, "w_d": 1, "w_g": 1}).status_code == 403
    assert operator.post("/api/target", json={"object_id": None}).status_code == 200

    integrator = client(server, "ingrid")
    r = integrator.put("/api/weights", json={"w_theta": 2, "w_d": 1, "w_g": 1})
    assert r.status_code == 200 and r.json()["data"] == pytest.approx(
        {"w_theta": 0.5, "w_d": 0.25, "w_g": 0.25}
    )
    assert "Deprecation" not in r.headers
    # The names of the first API are still accepted, with a deprecation notice.
    r = integrator.put("/api/weights", json={"angle": 1, "distance": 2, "count": 1})
    assert r.status_code == 200 and r.json()["data"]["w_d"] == pytest.approx(0.5)
    assert r.headers["Deprecation"] == "true" and "deprecated" in r.json()["message"]
    assert integrator.get("/api/detections/latest").json()["weights"]["w_d"] == pytest.approx(0.5)
    bearer = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"})
    assert bearer.get("/api/whoami").json() == {"name": "token", "role": "integrator"}
    assert httpx.get(f"{server.url}/api/status", headers={"Authorization": "Bearer nope"}).status_code == 401
    assert "openapi" in integrator.get("/openapi.json").text  # signed in (tests/test_security.py: not else)


BAD = [
    ("PUT", "/api/weights", {"w_theta": -1, "w_d": 1, "w_g": 1}),
    ("PUT", "/api/weights", {"w_theta": 1e308, "w_d": 1e308, "w_g": 1}),
    ("PUT", "/api/weights", {"angle": 1e308, "distance": 1e308, "count": 1}),
    ("PUT", "/api/weights", {"w_theta": 1, "w_d": 1, "w_g": 1, "angle": 1}),
    ("PUT", "/api/weights", {"w_theta": 1, "w_d": 1, "count": 1}),
    ("PUT", "/api/weights", {"angle": -1, "distance": 1, "count": 1}),
    ("PUT", "/api/weights", {"angle": 0, "distance": 0, "count": 0}),
    ("PUT", "/api/weights", {"angle": "a lot", "distance": 1, "count": 1}),
    ("PUT", "/api/weights", {"angle": 1, "distance": 1}),
    ("PUT", "/api/weights", {"angle": 1, "distance": 1, "count": 1, "extra": 2}),
    ("PUT", "/api/weights", '{"angle": NaN, "distance": 1, "count": 1}'),
    ("PUT", "/api/weights", '{"angle": Infinity, "distance": 1, "count": 1}'),
    ("PUT", "/api/weights", "{not json"),
    ("PUT", "/api/weights", [1, 2, 3]),
    ("PUT", "/api/grasp", {"psi": 38}),
    ("PUT", "/api/grasp", {"cup_radius_m": -0.01}),
    ("PUT", "/api/grasp", {"phi_deg": 1000}),
    ("PUT", "/api/grasp", {"phi_deg": 0}),
    # Booleans are not numbers, ids or counts.
    ("PUT", "/api/weights", {"w_theta": True, "w_d": 1, "w_g": 1}),
    ("PUT", "/api/grasp", {"delta_deg": True}),
    ("PUT", "/api/grasp", {"psi": False}),
    ("POST", "/api/target", {"object_id": True}),
    ("PUT", "/api/vocabulary", {"categories": [{"name": "a", "place": [True, 0, 0]}]}),
    ("POST", "/api/replay/step", {"n": True}),
    ("POST", "/api/target", {"object_id": "three"}),
    ("POST", "/api/target", {"object_id": 99999}),
    ("POST", "/api/target", {}),
    ("PUT", "/api/vocabulary", {"categories": []}),
    ("PUT", "/api/vocabulary", {"categories": [{"name": "a"}, {"name": "a"}]}),
    ("PUT", "/api/vocabulary", {"categories": [{"name": "a", "place": [0, 0]}]}),
    ("PUT", "/api/vocabulary", {"categories": [{"name": "a", "place": [0, 0, 99]}]}),
    ("PUT", "/api/vocabulary", {"categories": [{"name": "", "prompts": []}]}),
    ("PUT", "/api/vocabulary", {"categories": [{"name": "a", "prompts": "not a list"}]}),
    ("PUT", "/api/mode", {"mode": "fast"}),
    ("POST", "/api/replay", {"name": "../etc"}),
    ("POST", "/api/replay", {"name": "missing"}),
    ("POST", "/api/replay/step", {"n": 1}),
    ("POST", "/api/picks/not-a-plan/approve", None),
    ("POST", "/api/picks/not-a-plan/reject", None),
    ("POST", "/api/recordings/stop", None),
    ("POST", "/api/calibration/start", {"approve_all": "yes"}),
    ("POST", "/api/calibration/start", None),
    ("POST", "/api/calibration/moves/not-a-plan/approve", {}),
    ("POST", "/api/calibration/moves/x/approve", {"rest": 1}),
    ("POST", "/api/calibration/accept", None),
    ("POST", "/api/calibration/discard", None),
    ("POST", "/api/calibration/cancel", None),
    ("POST", "/api/calibration/hover", {"point": [0, 0]}),
    ("POST", "/api/calibration/hover", {"point": [0, 0, 99]}),
    ("POST", "/api/calibration/hover", '{"point": [0, NaN, 0]}'),
    ("POST", "/api/calibration/hover", {"point": [5, 0, 0]}),
    ("POST", "/api/calibration/world", {"c1": [0, 0, 0], "c2": [0.3, 0.2, 0], "length_m": 0.3}),
    ("POST", "/api/calibration/world", {"c1": [0, 0, 0], "c2": [0.3, 0.2, 0], "length_m": 9, "width_m": 0.2}),
    (
        "POST",
        "/api/calibration/world",
        {"c1": [0, 0, 0], "c2": [0.3, 0.2, 0], "length_m": 0.3, "width_m": 0.2},
    ),
    ("POST", "/api/calibration/world/accept", None),
    ("POST", "/api/calibration/world/discard", None),
]


@pytest.mark.parametrize(("method", "path", "body"), BAD, ids=[f"{m} {p} {b}"[:60] for m, p, b in BAD])
def test_bad_input_is_a_4xx_with_a_message(server, method, path, body):
    c = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
    before = server.controller.tuning.weights
    if isinstance(body, str):
        r = c.request(method, path, content=body, headers={"Content-Type": "application/json"})
    else:
        r = c.request(method, path, json=body)
    assert 400 <= r.status_code < 500, (r.status_code, r.text)
    detail = r.json().get("detail")
    assert isinstance(detail, str) and detail, r.text
    assert server.controller.tuning.weights == before


def test_reused_and_stale_approvals_are_refused(server):
    op = client(server, "otto")
    wait_for(lambda: server.controller.snapshot().plan is not None, 30, "a plan")
    old = plan_id(op)
    frame = op.get("/api/status").json()["frame_id"]
    assert op.post("/api/capture").status_code == 200  # the scene changed since the plan was shown
    assert op.get("/api/status").json()["frame_id"] == frame + 1
    r = op.post(f"/api/picks/{old}/approve")
    assert r.status_code == 409 and "stale" in r.json()["detail"], r.text
    pid = plan_id(op)
    r = op.post(f"/api/picks/{pid}/approve")
    assert r.status_code == 202, r.text
    r2 = op.post(f"/api/picks/{pid}/approve")
    assert r2.status_code == 409, r2.text
    wait_for(
        lambda: server.controller.stats.attempts >= 1 and not server.executor.status().busy, 60, "the pick"
    )
    st = op.get("/api/status").json()["stats"]
    assert st["attempts"] >= 1
    # The History: newest first, the fields of the contract, this pick's plan.
    wait_for(lambda: op.get("/api/picks").json(), 20, "the pick in the history")
    rows = op.get("/api/picks").json()
    fields = {"plan_id", "time", "object", "label", "score", "outcome", "reason", "duration_s", "frame"}
    assert set(rows[0]) == fields and rows[0]["plan_id"] == pid
    assert rows[0]["outcome"] in ("success", "grasp", "failed") and rows[0]["duration_s"] > 0
    assert (rows[0]["outcome"] == "success") == (rows[0]["reason"] == "")
    assert client(server).get("/api/picks").status_code == 401


def test_concurrent_approvals_of_one_plan_exactly_one_accepted(server):
    wait_for(
        lambda: server.controller.snapshot().plan is not None and server.executor.state not in ("moving",),
        60,
        "a plan",
    )
    wait_for(lambda: server.controller.snapshot().plan is not None, 60, "a plan")
    clients = [client(server, "otto") for _ in range(6)] + [
        httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
        for _ in range(2)
    ]
    pid = plan_id(clients[0])
    barrier = threading.Barrier(len(clients))
    codes: list[int] = []

    def go(c: httpx.Client) -> None:
        barrier.wait()
        codes.append(c.post(f"/api/picks/{pid}/approve").status_code)

    threads = [threading.Thread(target=go, args=(c,)) for c in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [202] + [409] * (len(clients) - 1)
    wait_for(lambda: not server.executor.status().busy, 60, "the pick to end")


def test_events_stream_reports_transitions(server):
    seq = server.controller.bus.last_seq
    got: list[dict] = []

    def listen() -> None:
        with httpx.stream(
            "GET",
            f"{server.url}/api/events",
            params={"since": seq},
            headers={"Authorization": f"Bearer {TOKEN}"},
            timeout=30,
        ) as r:
            assert r.headers["content-type"].startswith("text/event-stream")
            for line in r.iter_lines():
                if line.startswith("data: "):
                    got.append(json.loads(line[6:]))
                    if any(e["kind"] == "action" and e["what"] == "capture" for e in got):
                        return

    t = threading.Thread(target=listen)
    t.start()
    c = client(server, "otto")
    assert c.post("/api/capture").status_code == 200
    t.join(timeout=30)
    kinds = [e["kind"] for e in got]
    assert "detections" in kinds and "plan" in kinds and kinds[-1] == "action"
    assert got[-1]["who"] == "otto" and got[-1]["code"] == 200
    assert all(e["seq"] > seq for e in got)


def test_vocabulary_round_trip_and_recordings(server):
    c = client(server, "ingrid")
    voc = c.get("/api/vocabulary").json()
    voc["categories"].append({"name": "mug", "prompts": ["a photo of a {}."], "place": [0.4, -0.4, 0.15]})
    r = c.put("/api/vocabulary", json=voc)
    assert r.status_code == 200, r.text
    assert "mug" in [x["name"] for x in c.get("/api/vocabulary").json()["categories"]]
    assert c.post("/api/recordings/start").status_code == 200
    assert c.post("/api/recordings/start").status_code == 409
    assert c.post("/api/capture").status_code == 200
    r = c.post("/api/recordings/stop")
    assert r.status_code == 200 and r.json()["data"]["frames"] == 2
    recs = c.get("/api/recordings").json()["recordings"]
    assert recs[-1]["frames"] == 2 and recs[-1]["complete"]
    voc = c.get("/api/vocabulary").json()
    voc["categories"][-1]["name"] = "cup"
    assert c.put("/api/vocabulary", json={**voc, "renames": {"mug": "cup"}}).status_code == 200
    assert [x["name"] for x in c.get("/api/vocabulary").json()["categories"]][-1] == "cup"

    # The recording as the camera: step through its frames, then back to the cell's camera.
    name = recs[-1]["name"]
    assert c.post("/api/replay", json={"name": name}).status_code == 200
    r = c.post("/api/replay/step", json={"n": 1})
    assert r.status_code == 200 and r.json()["data"]["index"] == 1, r.text
    st = c.get("/api/status").json()
    assert st["camera"]["source"] == "replay"
    assert c.post("/api/replay/step", json={"n": -5}).json()["data"]["index"] == 0
    assert c.post("/api/replay/stop").status_code == 200
    assert c.post("/api/capture").status_code == 200
    assert c.get("/api/status").json()["camera"]["source"] == "cell"


def test_serve_command_prints_a_working_login_link(tmp_path):
    """`seg2grasp serve` as a user starts it, with the token in the environment (not in `ps`): the printed
    link signs a browser in once and its token works for scripts; Ctrl-C stops it cleanly."""
    import os
    import re
    import signal
    import subprocess
    import sys

    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        f'[app]\nrecordings_dir = "{tmp_path / "rec"}"\n'
        f'[classification]\nexemplar_file = "{tmp_path / "ex.json"}"\n'
    )
    fixed = "a-token-from-the-environment"
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--config", str(cfg), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "SEG2GRASP_TOKEN": fixed},
    )
    try:
        link = None
        printed = []
        for _ in range(50):
            line = proc.stdout.readline()
            printed.append(line)
            m = re.search(r"(http://127\.0\.0\.1:\d+)/\?token=(\S+)", line)
            if m:
                link = m
                break
        assert link is not None, "no login link printed"
        # Only the dashboard's own lines: not viser's banner with its loopback port (browsers can't use it).
        assert not any("viser" in ln or "ws://" in ln or "Websocket" in ln for ln in printed), printed
        assert sum("http://" in ln for ln in printed) == 1, printed
        base, token = link.group(1), link.group(2)
        assert token == fixed
        browser = httpx.Client(base_url=base, timeout=30)
        assert browser.get(f"/?token={token}", follow_redirects=False).headers["location"] == "/"
        assert browser.get("/api/whoami").json()["role"] == "integrator"
        assert (
            httpx.get(f"{base}/?token={token}", follow_redirects=False).headers["location"].endswith("used")
        )
        c = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        wait_for(lambda: c.get("/api/status").json()["frame_id"] >= 1, 60, "the first frame")
        st = c.get("/api/status").json()
        assert st["robot"]["backend"] == "sim" and st["robot"]["connected"]
        assert httpx.get(f"{base}/api/status").status_code == 401
    finally:
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) in (0, 130)  # 130: the CLI's Ctrl-C status
        proc.stdout.close()


def test_automatic_and_exception_modes(server):
    c = server.controller
    op = client(server, "otto")
    wait_for(
        lambda: not c.executor.status().busy and c.snapshot().plan is not None, 60, "an idle cell with a plan"
    )
    before = c.stats.attempts
    # approve-by-exception with thresholds nobody reaches: the plan waits for a person, and says why.
    server.cfg.executor.exception_min_score = 2.0
    seq = c.bus.last_seq
    assert op.put("/api/mode", json={"mode": "exception"}).status_code == 200
    assert any(e["kind"] == "exception" for e in c.bus.since(seq))
    assert c.stats.attempts == before and c.snapshot().plan is not None
    # automatic: the offered plan is approved by the cell itself and picked.
    assert op.put("/api/mode", json={"mode": "automatic"}).status_code == 200
    wait_for(lambda: c.stats.attempts > before, 30, "an automatic approval")
    assert op.put("/api/mode", json={"mode": "manual"}).status_code == 200
    wait_for(lambda: not c.executor.status().busy, 60, "the pick to end")
    approvals = [e for e in c.bus.since(seq) if e["kind"] == "approval" and e["accepted"]]
    assert approvals and approvals[0]["who"] == "auto"
    server.cfg.executor.exception_min_score = 0.6


def test_stop_interrupts_a_pick_at_once_and_acknowledge_clears_it(tmp_path):
    """Arm motions at real speed: Stop during the approach ends the motion; only Acknowledge clears it."""
    s = make_server(tmp_path, seed=3, time_scale=1.0)
    try:
        teach_ground_truth(s)
        op = client(s, "otto")
        wait_for(lambda: s.controller.snapshot().plan is not None, 30, "a plan")
        assert op.post(f"/api/picks/{plan_id(op)}/approve").status_code == 202
        wait_for(lambda: s.executor.state == "moving", 30, "the arm to move")
        q0 = s.cell.arm.state().q.copy()
        assert op.post("/api/robot/stop").status_code == 200
        wait_for(lambda: s.executor.state == "stopped", 2, "the stop")
        q1 = s.cell.arm.state().q.copy()
        time.sleep(0.5)
        assert abs(s.cell.arm.state().q - q1).max() < 1e-6, "the arm kept moving after Stop"
        assert abs(q1 - q0).max() < 0.5
        doc = op.get("/api/status").json()
        assert doc["robot"]["state"] == "stopped"
        vera = client(s, "vera")
        assert vera.post("/api/robot/acknowledge").status_code == 403
        assert op.post("/api/robot/acknowledge").status_code == 200
        wait_for(lambda: s.executor.state not in ("stopped", "fault"), 5, "the acknowledge")
        assert s.controller.stats.attempts == 1 and s.controller.stats.successes == 0
        # A stop says nothing about the suction point: only grasp outcomes enter the failure memory.
        assert s.controller.memory.failures == [] and s.controller.memory.attempts == 0
    finally:
        s.close()


def _raw_viser_socket(server, user: str | None):
    """A websocket through the pass-through as a browser opens it (session cookie, viser's subprotocol)."""
    import viser
    import websockets.sync.client

    headers = {}
    if user is not None:
        r = httpx.post(f"{server.url}/api/login", json={"name": user, "password": PASSWORDS[user]})
        headers["Cookie"] = r.headers["set-cookie"].split(";")[0]
    return websockets.sync.client.connect(
        f"ws://127.0.0.1:{server.port}/",
        additional_headers=headers,
        subprotocols=[f"viser-v{viser.__version__}"],
        max_size=None,
        open_timeout=20,
    )


def _behind_the_pass_through(server, user: str):
    """A websocket straight to viser's socket as `user`, as if the pass-through had let every message by:
    what the server itself checks."""
    import viser
    import websockets.sync.client

    from app.auth import Principal
    from app.gui.guard import SECRET_HEADER

    nonce = server.dashboard.register(Principal(user, ROLES[user]))
    up = server.dashboard.upstream
    return websockets.sync.client.unix_connect(
        up.path,
        uri=f"ws://localhost/c/{nonce}",
        additional_headers={SECRET_HEADER: up.secret},
        subprotocols=[f"viser-v{viser.__version__}"],
        max_size=None,
        open_timeout=20,
    )


def test_raw_websocket_messages_are_checked_by_the_server(server):
    """viser runs a callback for whatever a client sends (even a disabled button's press): behind the
    pass-through's allow-list (tests/test_security.py), the server checks the role and the value itself."""
    import msgspec
    import websockets

    with pytest.raises(websockets.exceptions.InvalidStatus) as e:
        _raw_viser_socket(server, None).close()
    assert e.value.response.status_code == 403

    c = server.controller
    wait_for(
        lambda: not c.executor.status().busy and c.snapshot().plan is not None,
        60,
        lambda: f"a plan (refusal {c.picking.refusal}, executor {c.executor.state})",
    )
    plan = c.snapshot().plan

    def send(ws, handle, value) -> None:
        msg = {"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": {"value": value}}
        ws.send(msgspec.msgpack.encode(msg))

    def hello(ws) -> None:
        """viser counts a client as connected after its first camera message."""
        ws.send(msgspec.msgpack.encode(HELLO))

    def panel_of(name: str):
        wait_for(lambda: any(p.who.name == name for p in server.dashboard.panel_list()), 20, "the panel")
        return next(p for p in server.dashboard.panel_list() if p.who.name == name)

    with _behind_the_pass_through(server, "vera") as ws:
        hello(ws)
        p = panel_of("vera")
        assert p.pick.approve.disabled
        send(ws, p.pick.approve, True)  # a press of the disabled Approve button
        wait_for(lambda: p.last_reply is not None, 10, "the callback")
        assert p.last_reply.code == 403
        assert (
            c.snapshot().plan is not None
            and c.snapshot().plan.id == plan.id
            and c.executor.state == "planned"
        )
    with _raw_viser_socket(server, "otto") as ws:
        hello(ws)
        p = panel_of("otto")
        send(ws, p.pick.mode, "turbo")  # a value outside the dropdown's options
        wait_for(lambda: p.last_reply is not None, 10, "the callback")
        assert p.last_reply.code == 422 and c.picking.mode == "manual"

"""The dashboard's doors (issue 10), each tried as an attacker would on loopback: no share tunnel from any
message, viser unreachable except through the signed-in pass-through, only value updates of the user's own
enabled controls, Origin and Host checks, bodies refused before they are read and Stop answering under a
flood, the login throttle, the single-use and expiring start-up token, signing out, TLS, and the API's
documents behind the login. One dashboard on 127.0.0.1; clients come from other 127.0.0.N addresses where
the throttle must not mix them up."""

from __future__ import annotations

import logging
import os
import re
import socket
import ssl
import stat
import statistics
import subprocess
import threading
import time
from pathlib import Path

import httpx
import msgspec
import pytest
import viser
import websockets
import websockets.sync.client
from dashboard_helpers import HELLO, PASSWORDS, TOKEN, make_server, wait_for

from app.auth import Auth, LoginThrottle, hash_password, hash_problem, verify_password
from app.commands import serve
from app.gui.guard import SECRET_HEADER
from app.server import plain_http_beyond_loopback
from core.config import AppConfig, User
from core.errors import UserError

pytestmark = pytest.mark.slow
SUBPROTOCOL = f"viser-v{viser.__version__}"
"""viser counts a client as connected after its first camera message."""


def _fast_throttle(cfg) -> None:
    cfg.app.login_backoff_s = 0.3
    cfg.app.login_backoff_max_s = 2.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("security"), configure=_fast_throttle)
    yield s
    s.close()


def client(server, user: str | None = None, address: str = "127.0.0.1", **kw) -> httpx.Client:
    """A client from `address` (a 127.0.0.N of its own keeps the throttle's counts apart), signed in."""
    c = httpx.Client(
        base_url=server.url, timeout=30, transport=httpx.HTTPTransport(local_address=address), **kw
    )
    if user is not None:
        r = c.post("/api/login", json={"name": user, "password": PASSWORDS[user]})
        assert r.status_code == 200, r.text
    return c


def cookie_of(server, user: str) -> str:
    r = client(server).post("/api/login", json={"name": user, "password": PASSWORDS[user]})
    return r.headers["set-cookie"].split(";")[0]


def browser_socket(server, cookie: str | None, origin: str | None = None):
    """A websocket through the pass-through as a browser opens it (cookie, Origin, viser's subprotocol)."""
    headers = {"Cookie": cookie} if cookie else {}
    return websockets.sync.client.connect(
        f"ws://127.0.0.1:{server.port}/",
        additional_headers=headers,
        origin=origin,  # type: ignore[arg-type]
        subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
        max_size=None,
        open_timeout=20,
    )


def send(ws, message: dict) -> None:
    ws.send(msgspec.msgpack.encode(message))


def update(handle, **updates) -> dict:
    return {"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": updates}


def panel_of(server, name: str):
    wait_for(lambda: any(p.who.name == name for p in server.dashboard.panel_list()), 20, f"{name}'s panel")
    return next(p for p in server.dashboard.panel_list() if p.who.name == name)


def dropped(caplog, what: str, who: str) -> bool:
    return any(
        "pass-through: dropped" in r.getMessage() and what in r.getMessage() and who in r.getMessage()
        for r in caplog.records
    )


def test_no_message_opens_a_share_tunnel(server, caplog):
    viser_server = server.dashboard.server
    # The server object refuses, and viser's own handlers for the share messages are gone.
    assert viser_server.request_share_url() is None and viser_server._share_tunnel is None
    handlers = viser_server._websock_server._incoming_handlers
    assert viser._messages.ShareUrlRequest not in handlers
    assert viser._messages.ShareUrlDisconnect not in handlers
    caplog.set_level(logging.WARNING, logger="app.web.passthrough")
    with browser_socket(server, cookie_of(server, "ingrid")) as ws:
        send(ws, HELLO)
        send(ws, {"type": "ShareUrlRequest"})
        wait_for(lambda: dropped(caplog, "ShareUrlRequest", "ingrid"), 10, "the drop to be logged")
    # Straight to viser's socket (as if the pass-through let it by): still no tunnel.
    up = server.dashboard.upstream
    with websockets.sync.client.unix_connect(
        up.path,
        uri="ws://localhost/",
        additional_headers={SECRET_HEADER: up.secret},
        subprotocols=[SUBPROTOCOL],
    ) as ws:
        send(ws, HELLO)
        send(ws, {"type": "ShareUrlRequest"})
        time.sleep(0.5)
    assert viser_server._share_tunnel is None


def test_gui_updates_pass_only_as_values_of_the_users_enabled_controls(server, caplog):
    caplog.set_level(logging.WARNING, logger="app.web.passthrough")
    c = server.controller
    wait_for(lambda: not c.executor.status().busy and c.snapshot().plan is not None, 60, "a plan")
    with (
        browser_socket(server, cookie_of(server, "otto")) as otto_ws,
        browser_socket(server, cookie_of(server, "ingrid")) as ingrid_ws,
        browser_socket(server, cookie_of(server, "vera")) as vera_ws,
    ):
        for ws in (otto_ws, ingrid_ws, vera_ws):
            send(ws, HELLO)
        otto, ingrid, vera = (panel_of(server, n) for n in ("otto", "ingrid", "vera"))
        # A viewer's press of the disabled Approve button stops at the pass-through.
        send(vera_ws, update(vera.pick.approve, value=True))
        wait_for(lambda: dropped(caplog, "disabled input 'Approve pick'", "vera"), 10, "the viewer's drop")
        # Another field than the value (this silenced a button for good), a value of the wrong kind, a
        # control of another user's panel, and an "upload" aimed at a slider: all dropped.
        send(otto_ws, update(otto.pick.capture, update_cb=[]))
        send(otto_ws, update(otto.pick.capture, value="now"))
        send(otto_ws, update(ingrid.tune.w_theta, value=0.9))
        upload = {"type": "FileTransferStartUpload", "source_component_uuid": otto.tune.w_theta._impl.uuid}
        send(otto_ws, {**upload, "transfer_uuid": "x", "filename": "a", "mime_type": "b", "part_count": 1})
        for what in ("['update_cb']", "with a str", "not this client's", "FileTransferStartUpload"):
            wait_for(lambda w=what: dropped(caplog, w, "otto"), 10, f"the drop of {what}")
        # A plain press of the operator's own button still works, and nothing else changed.
        frame = c.frame_id
        send(otto_ws, update(otto.pick.capture, value=True))
        wait_for(lambda: otto.last_reply is not None, 20, "the capture")
        assert otto.last_reply.code == 200 and c.frame_id > frame
        assert vera.last_reply is None and c.stats.attempts == 0
        assert ingrid.tune.w_theta.value == pytest.approx(c.tuning.weights.w_theta, abs=0.01)
        # A dropdown value outside its options passes the pass-through (right kind) and the server refuses.
        send(otto_ws, update(otto.pick.mode, value="turbo"))
        wait_for(lambda: otto.last_reply is not None and otto.last_reply.code == 422, 10, "the refusal")
        assert c.picking.mode == "manual"


def _listening_tcp_ports() -> set[int]:
    """The TCP ports this process listens on (from /proc)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        with_target = os.readlink(f"/proc/self/fd/{fd}") if os.path.islink(f"/proc/self/fd/{fd}") else ""
        if m := re.match(r"socket:\[(\d+)\]", with_target):
            inodes.add(m.group(1))
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return ports


def test_viser_cannot_be_reached_except_through_the_pass_through(server):
    up = server.dashboard.upstream
    directory = os.stat(os.path.dirname(up.path))
    assert stat.S_IMODE(directory.st_mode) == 0o700 and directory.st_uid == os.getuid()
    for headers in ({}, {SECRET_HEADER: "guess"}):
        with pytest.raises(websockets.exceptions.InvalidStatus) as e:
            websockets.sync.client.unix_connect(
                up.path, uri="ws://localhost/", additional_headers=headers, subprotocols=[SUBPROTOCOL]
            ).close()
        assert e.value.response.status_code == 403
    # No TCP port of this process hands out the scene without a session: the public port refuses a
    # bare websocket, and viser has none.
    ports = _listening_tcp_ports()
    assert server.port in ports
    for port in ports:
        with pytest.raises(
            (websockets.exceptions.InvalidStatus, websockets.exceptions.InvalidMessage, OSError)
        ):
            websockets.sync.client.connect(
                f"ws://127.0.0.1:{port}/", subprotocols=[SUBPROTOCOL], open_timeout=5
            ).close()
    with pytest.raises(websockets.exceptions.InvalidStatus) as e:
        browser_socket(server, None).close()
    assert e.value.response.status_code == 403


def test_origin_and_host_are_checked(server):
    otto = client(server, "otto")
    own = server.url
    r = otto.post("/api/robot/stop", headers={"Origin": "http://127.0.0.1:1"})
    assert r.status_code == 403 and "cross-origin request from 'http://127.0.0.1:1'" in r.json()["detail"]
    assert server.executor.state != "stopped"
    assert otto.post("/api/capture", headers={"Origin": "null"}).status_code == 403
    assert otto.post("/api/target", json={"object_id": None}, headers={"Origin": own}).status_code == 200
    assert otto.post("/api/target", json={"object_id": None}).status_code == 200  # scripts send no Origin
    r = otto.get("/api/status", headers={"Host": f"evil.example:{server.port}"})
    assert r.status_code == 403 and "host 'evil.example' is not this dashboard's" in r.json()["detail"]
    assert otto.get("/api/status", headers={"Host": f"localhost:{server.port}"}).status_code == 200
    cookie = cookie_of(server, "otto")
    with pytest.raises(websockets.exceptions.InvalidStatus) as e:
        browser_socket(server, cookie, origin="http://127.0.0.1:1").close()
    assert e.value.response.status_code == 403 and b"cross-origin" in e.value.response.body
    with browser_socket(server, cookie, origin=own) as ws:
        send(ws, HELLO)
        assert ws.recv(timeout=20)


def _raw(server, head: str, body: bytes = b"") -> tuple[int, float]:
    """Send a raw HTTP request (headers, then `body`), return the status and the seconds to the answer."""
    t0 = time.perf_counter()
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as so:
        so.sendall(head.encode() + b"\r\n" + body)
        status = int(so.recv(4096).split(b" ", 2)[1])
    return status, time.perf_counter() - t0


def _rss_mb() -> float:
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def test_bodies_are_refused_before_they_are_read_and_stop_answers_under_a_flood(server):
    host = f"Host: 127.0.0.1:{server.port}\r\n"
    put = f"PUT /api/weights HTTP/1.1\r\n{host}Content-Type: application/json\r\n"
    bearer = f"Authorization: Bearer {TOKEN}\r\n"
    # 150 MB declared: answered from the headers alone (the body is never sent, let alone read).
    status, seconds = _raw(server, put + "Content-Length: 157286400\r\n")
    assert status == 401 and seconds < 2.0
    status, seconds = _raw(server, put + bearer + "Content-Length: 157286400\r\n")
    assert status == 413 and seconds < 2.0
    # A chunked body without a length is read only up to the route's limit.
    chunk = b"1000\r\n" + b" " * 4096 + b"\r\n"
    status, _ = _raw(server, put + bearer + "Transfer-Encoding: chunked\r\n", chunk * 3)
    assert status == 413

    done = threading.Event()
    counts = {"floods": 0, "requests": 0}
    rss0 = _rss_mb()

    def flood(authorization: str) -> None:
        """Bodies of 150 MB announced and streamed as fast as the server takes them."""
        piece = b"[" + b"1e308," * 10000
        while not done.is_set():
            try:
                with socket.create_connection(("127.0.0.1", server.port), timeout=5) as so:
                    so.sendall((put + authorization + "Content-Length: 157286400\r\n\r\n").encode())
                    for _ in range(300):
                        so.sendall(piece)
            except OSError:
                pass  # the server answered and closed the connection: go again
            counts["floods"] += 1

    def busy(i: int) -> None:
        """Requests that keep the controller thread and the worker threads busy."""
        c = client(server, headers={"Authorization": f"Bearer {TOKEN}"})
        while not done.is_set():
            i += 1
            if i % 3 == 0:
                c.post("/api/capture")
            elif i % 3 == 1:
                c.put("/api/weights", json={"w_theta": 1 + i % 5, "w_d": 1, "w_g": 1})
            else:
                c.get("/api/status")
            counts["requests"] += 1

    threads = [threading.Thread(target=flood, args=(bearer if i % 2 else "",)) for i in range(6)]
    threads += [threading.Thread(target=busy, args=(i,)) for i in range(24)]
    for t in threads:
        t.start()
    try:
        time.sleep(1.0)
        op = client(server, "otto")
        latencies = []
        for _ in range(20):
            t0 = time.perf_counter()
            r = op.post("/api/robot/stop")
            latencies.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
            time.sleep(0.1)
    finally:
        done.set()
        for t in threads:
            t.join(timeout=30)
    latencies.sort()
    print(
        f"\nStop under {counts['floods']} oversized bodies and {counts['requests']} other requests: median "
        f"{statistics.median(latencies) * 1e3:.0f} ms, max {latencies[-1] * 1e3:.0f} ms"
    )
    # The target is 100 ms (measured: docs/dashboard.md); the margin holds on this loaded 2-core machine.
    assert latencies[-1] < 1.0 and statistics.median(latencies) < 0.5, latencies
    assert counts["floods"] > 10 and _rss_mb() - rss0 < 300
    wait_for(lambda: server.executor.state == "stopped", 10, "the stop")
    assert client(server, "otto").post("/api/robot/acknowledge").status_code == 200


def test_login_is_throttled_per_user_and_per_address(server):
    attacker = client(server, address="127.0.0.5")
    for _ in range(5):
        assert attacker.post("/api/login", json={"name": "vera", "password": "guess"}).status_code == 401
    # The sixth try waits, even with the right password; after the wait the right one is accepted.
    r = attacker.post("/api/login", json={"name": "vera", "password": PASSWORDS["vera"]})
    assert (
        r.status_code == 429 and int(r.headers["Retry-After"]) >= 1 and "try again in" in r.json()["detail"]
    )
    # The user name is throttled from every address, the address for every user name.
    assert (
        client(server, address="127.0.0.6")
        .post("/api/login", json={"name": "vera", "password": PASSWORDS["vera"]})
        .status_code
        == 429
    )
    assert attacker.post("/api/login", json={"name": "otto", "password": "guess"}).status_code == 429
    time.sleep(int(r.headers["Retry-After"]))
    assert (
        attacker.post("/api/login", json={"name": "vera", "password": PASSWORDS["vera"]}).status_code == 200
    )
    # A burst of 50 concurrent guesses from one address: at most two checks run at once, the rest wait
    # (429) at once, and the API stays responsive.
    codes: list[int] = []
    status_s: list[float] = []
    burst = client(server, address="127.0.0.7")
    viewer = client(server, "vera", address="127.0.0.8")

    def guess(i: int) -> None:
        codes.append(burst.post("/api/login", json={"name": f"nobody{i}", "password": "x"}).status_code)

    threads = [threading.Thread(target=guess, args=(i,)) for i in range(50)]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        t0 = time.perf_counter()
        assert viewer.get("/api/status").status_code == 200
        status_s.append(time.perf_counter() - t0)
    for t in threads:
        t.join()
    print(
        f"\n50 concurrent wrong logins: {codes.count(429)} answered 429 at once, GET /api/status meanwhile: "
        f"median {statistics.median(status_s) * 1e3:.0f} ms, max {max(status_s) * 1e3:.0f} ms"
    )
    assert codes.count(429) >= 40 and set(codes) <= {401, 429}, codes
    assert max(status_s) < 1.0, status_s


def test_the_throttle_backs_off_and_forgets_on_success():
    now = [0.0]
    t = LoginThrottle(free=2, base_s=1.0, cap_s=4.0, clock=lambda: now[0])
    waits = []
    for _ in range(6):
        assert t.begin("otto", "a") == 0.0
        t.end("otto", "a", ok=False)
        waits.append(t.begin("otto", "a"))
        now[0] += waits[-1]
    assert waits == [0.0, 1.0, 2.0, 4.0, 4.0, 4.0]  # free tries, then doubling up to the cap
    assert t.begin("otto", "a") == 0.0
    t.end("otto", "a", ok=True)
    assert t.begin("otto", "b") == 0.0 and t.begin("eve", "a") == 0.0  # the success cleared both


def test_password_hashes_and_an_unknown_user_takes_as_long():
    stored = hash_password("s3cret")
    assert stored.startswith("$argon2id$") and hash_problem(stored) == ""
    assert verify_password("s3cret", stored) and not verify_password("nope", stored)
    old = hash_password("s3cret", iterations=1000)  # the former pbkdf2 form still verifies
    assert old.startswith("pbkdf2_sha256$1000$") and verify_password("s3cret", old)
    assert not verify_password("s3cret", "pbkdf2_sha256$x$y$z") and not verify_password(
        "s3cret", "$argon2id$x"
    )
    with pytest.raises(UserError, match=r"app.users\[0\].password_hash must be an argon2id hash"):
        Auth(AppConfig(users=[User("a", "viewer", "plain-text")]))
    auth = Auth(AppConfig(users=[User("otto", "operator", stored)]))

    def seconds(name: str) -> float:
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            assert auth.check_password(name, "wrong") is None
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    known, unknown = seconds("otto"), seconds("nobody")
    print(f"\nwrong password, argon2id: known user {known * 1e3:.0f} ms, unknown user {unknown * 1e3:.0f} ms")
    assert 0.5 < unknown / known < 2.0, (known, unknown)
    auth.close()


def test_the_login_link_is_single_use_and_the_token_expires(server):
    anon = client(server)
    link = anon.get(f"/?token={TOKEN}", follow_redirects=False)
    assert link.status_code == 303 and link.headers["location"] == "/"  # out of the address bar
    assert anon.get("/api/whoami").json() == {"name": "token", "role": "integrator"}  # the session cookie
    again = client(server).get(f"/?token={TOKEN}", follow_redirects=False)
    assert again.status_code == 303 and again.headers["location"] == "/login?error=used"
    assert "seg2grasp_session" not in again.headers.get("set-cookie", "")
    bad = client(server).get("/?token=not-the-token", follow_redirects=False)
    assert bad.headers["location"] == "/login?error=invalid"
    bearer = client(server, headers={"Authorization": f"Bearer {TOKEN}"})
    assert bearer.get("/api/whoami").status_code == 200  # scripts keep using it
    now = [0.0]
    auth = Auth(AppConfig(token_ttl_s=60.0), token=TOKEN, clock=lambda: now[0])
    assert auth.check_token(TOKEN) is not None
    now[0] = 61.0
    assert auth.check_token(TOKEN) is None and auth.redeem_link(TOKEN) == (None, "expired")
    auth.close()
    with pytest.raises(UserError, match="at least 16 characters"):
        Auth(AppConfig(), token="short")


def test_the_start_up_token_comes_from_a_file_or_the_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv(serve.TOKEN_ENV, raising=False)
    monkeypatch.delenv(serve.TOKEN_FILE_ENV, raising=False)

    def token(*argv: str) -> str | None:
        parser = __import__("argparse").ArgumentParser()
        serve.add_arguments(parser)
        return serve.start_up_token(parser.parse_args(list(argv)))

    (tmp_path / "token").write_text("from-a-file-0123456789\n")
    assert token("--token-file", str(tmp_path / "token")) == "from-a-file-0123456789"
    monkeypatch.setenv(serve.TOKEN_FILE_ENV, str(tmp_path / "token"))
    assert token() == "from-a-file-0123456789"
    monkeypatch.delenv(serve.TOKEN_FILE_ENV)
    monkeypatch.setenv(serve.TOKEN_ENV, "from-the-environment-42")
    assert token() == "from-the-environment-42"
    assert token("--token", "on-the-command-line-1") == "on-the-command-line-1"
    assert "--token shows in `ps`" in capsys.readouterr().err
    monkeypatch.delenv(serve.TOKEN_ENV)
    assert token() is None  # random
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(UserError, match="first line is empty"):
        token("--token-file", str(tmp_path / "empty"))
    with pytest.raises(UserError, match="token file not found"):
        token("--token-file", str(tmp_path / "missing"))


def test_signing_out_ends_the_session_and_closes_its_websockets(server):
    cookie = cookie_of(server, "otto")
    headers = {"Cookie": cookie}
    with browser_socket(server, cookie) as ws:
        send(ws, HELLO)
        assert ws.recv(timeout=20)
        r = client(server).post("/logout", headers={**headers, "Origin": server.url}, follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/login"
        assert 'seg2grasp_session=""' in r.headers["set-cookie"]
        with pytest.raises(websockets.exceptions.ConnectionClosed):
            for _ in range(1000):
                ws.recv(timeout=10)
    assert client(server).get("/api/whoami", headers=headers).status_code == 401
    # The API's logout: 401 without a session, 409 for a token (it has none), 200 once for a session.
    assert client(server).post("/api/logout").status_code == 401
    bearer = {"Authorization": f"Bearer {TOKEN}"}
    assert client(server).post("/api/logout", headers=bearer).status_code == 409
    c = client(server, "vera")
    assert c.post("/api/logout").status_code == 200 and c.post("/api/logout").status_code == 401


def test_the_api_documents_are_behind_the_login_and_say_what_is_sent(server):
    anon = client(server)
    assert anon.get("/openapi.json").status_code == 401
    assert anon.get("/docs", follow_redirects=False).headers["location"] == "/login"
    c = client(server, "vera")
    assert "swagger" in c.get("/docs").text.lower()
    schema = c.get("/openapi.json").json()
    assert "HTTPValidationError" not in schema["components"]["schemas"]
    error = schema["components"]["schemas"]["ErrorBody"]
    assert error["properties"]["detail"]["type"] == "string"
    ops = {(m.upper(), p): op for p, item in schema["paths"].items() for m, op in item.items()}
    for (method, path), op in ops.items():
        codes = set(op["responses"])
        assert {"403", "413"} <= codes, (method, path)
        assert path == "/api/login" or "401" in codes, (method, path)
        if "requestBody" in op:
            assert {"400", "422"} <= codes, (method, path)
        for code, resp in op["responses"].items():
            if code.startswith(("4", "5")):
                assert resp["content"]["application/json"]["schema"] == {
                    "$ref": "#/components/schemas/ErrorBody"
                }
    assert "429" in ops[("POST", "/api/login")]["responses"]
    assert {"404", "409"} <= set(ops[("POST", "/api/target")]["responses"])
    assert "409" in ops[("POST", "/api/picks/{plan_id}/approve")]["responses"]
    assert "256 kB" in str(ops) or "262144 bytes" in str(ops[("PUT", "/api/vocabulary")]["responses"]["413"])
    r = c.put("/api/mode", json={"mode": 3})
    assert r.status_code == 422 and isinstance(r.json()["detail"], str)


def test_plain_http_beyond_loopback_is_warned_about():
    for host in ("127.0.0.1", "127.0.0.5", "::1", "localhost"):
        assert not plain_http_beyond_loopback(host, tls=False), host
    for host in ("0.0.0.0", "192.168.1.20", "::", "cell.example"):
        assert plain_http_beyond_loopback(host, tls=False) and not plain_http_beyond_loopback(host, tls=True)


def test_tls_serves_https_with_secure_cookies(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=127.0.0.1",
         "-addext", "subjectAltName=IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
        check=True,
        capture_output=True,
    )  # fmt: skip
    s = make_server(tmp_path, tls_cert=str(cert), tls_key=str(key))
    try:
        assert s.url.startswith("https://") and s.login_link.startswith("https://")
        c = httpx.Client(base_url=s.url, verify=ssl.create_default_context(cafile=str(cert)), timeout=30)
        r = c.post(
            "/api/login", json={"name": "otto", "password": PASSWORDS["otto"]}, headers={"Origin": s.url}
        )
        assert r.status_code == 200 and "Secure" in r.headers["set-cookie"]
        assert c.get("/api/whoami").json()["name"] == "otto"
        r = c.post(
            "/api/target", json={"object_id": None}, headers={"Origin": s.url.replace("https", "http")}
        )
        assert r.status_code == 403
        with pytest.raises(httpx.HTTPError):
            httpx.get(s.url.replace("https://", "http://") + "/login", timeout=10)
    finally:
        s.close()
    with pytest.raises(UserError, match="--tls-cert and --tls-key go together"):
        make_server(tmp_path, tls_cert=str(cert))
    with pytest.raises(UserError, match="cannot load them"):
        make_server(tmp_path, tls_cert=str(key), tls_key=str(key))


@pytest.mark.browser
def test_the_sign_out_button_ends_the_session_in_a_browser(server, browser):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        page.goto(server.url + "/login")
        page.fill("#name", "otto")
        page.fill("#password", PASSWORDS["otto"])
        page.click("button[type=submit]")
        page.wait_for_url(server.url + "/")
        page.wait_for_function("() => !document.body.innerText.includes('Connecting...')", timeout=60000)
        page.get_by_role("button", name="Sign out").click()
        page.wait_for_url(server.url + "/login")
        page.goto(server.url + "/")
        assert page.url == server.url + "/login"  # the session is gone
    finally:
        page.close()

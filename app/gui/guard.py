"""viser behind the dashboard's door: a viser server that nobody but the pass-through can reach and that
can never publish the cell, and the rules for what a browser may send it.

- `start_sealed_viser` builds the `ViserServer` listening on a Unix socket in a fresh private directory
  (mode 0700, `Upstream.path`), never on a TCP port, and answering only requests that carry the secret
  header only the pass-through knows (`Upstream.secret`; anything else gets HTTP 403 before the handshake).
  viser has no option for either: `websockets.asyncio.server.serve` is replaced, only while the server is
  being constructed, by a wrapper that listens on the socket and checks the header (viser calls `serve`
  through the module attribute before its constructor returns).
- `SealedViserServer` refuses to open a share tunnel: `request_share_url` logs and returns None (viser's
  handler looks the method up when a `ShareUrlRequest` arrives), and the handlers of `ShareUrlRequest` and
  `ShareUrlDisconnect` are unregistered as well. The socket also leaves a tunnel nothing to dial.
- `screen(frame)` is the pass-through's allow-list of client messages: a binary msgpack frame of at most
  `MAX_CLIENT_FRAME` bytes that viser can decode, of a type in `ALLOWED` (camera, GUI value updates, scene
  clicks); everything else (share requests, file uploads, forms, commands, transform drags, text frames)
  is dropped. `gui_update_problem` then lets a `GuiUpdateMessage` through only as `{"value": v}` for an
  input of that client's own controls or of the shared ones that is enabled (controls above a role are
  built disabled, `app.gui.panel`) with a value of the input's own kind.

This reads viser 1.1.1's private parts (`_websock_server`, `_gui_input_handle_from_uuid`, the `serve`
call); pyproject.toml pins `viser==1.1.1` and tests/test_security.py connects straight to the socket.

Threads: `start_sealed_viser` on the constructing thread; `screen` and `gui_update_problem` on the
pass-through's event loop (they only read viser's tables).
"""

from __future__ import annotations

import contextlib
import hmac
import http
import io
import logging
import math
import os
import secrets
import shutil
import socket
import tempfile
import threading
from dataclasses import dataclass
from typing import Any

import msgspec
import viser
import websockets.asyncio.server
from viser import _messages

log = logging.getLogger(__name__)
SECRET_HEADER = "X-Seg2Grasp-Upstream"
ALLOWED = frozenset(
    {"ViewerCameraMessage", "GuiUpdateMessage", "SceneNodeClickMessage", "ScenePointerMessage"}
)
"""Client message types the dashboard needs; the first ViewerCameraMessage registers the client."""
MAX_CLIENT_FRAME = 64 * 1024
"""A client frame larger than this is dropped (the allowed messages are a few hundred bytes)."""
MAX_TEXT_VALUE = 10_000
_patch_lock = threading.Lock()


class SealedViserServer(viser.ViserServer):
    """A ViserServer that never opens a public share tunnel (see the module docstring)."""

    def request_share_url(self, verbose: bool = True) -> None:  # type: ignore[override]
        log.warning("refused a request for a public share URL: the dashboard never opens a tunnel")
        return None

    def disconnect_share_url(self) -> None:
        return None


@dataclass(frozen=True)
class Upstream:
    """Where the pass-through reaches viser: a Unix socket in a private directory, and the secret."""

    path: str
    secret: str

    def remove(self) -> None:
        shutil.rmtree(os.path.dirname(self.path), ignore_errors=True)


def start_sealed_viser() -> tuple[SealedViserServer, Upstream]:
    """A started `SealedViserServer` on a fresh private Unix socket, and how to reach it."""
    directory = tempfile.mkdtemp(prefix="seg2grasp-viser-")  # mode 0700: only this user can enter it
    upstream = Upstream(os.path.join(directory, "viser.sock"), secrets.token_urlsafe(32))
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(upstream.path)  # here, so that a failure is raised on this thread
    original = websockets.asyncio.server.serve

    def serve(handler: Any, host: Any = None, port: Any = None, **kwargs: Any) -> Any:
        del host, port  # viser's loopback address: replaced by the socket
        viser_http = kwargs.pop("process_request", None)

        def process_request(connection: Any, request: Any) -> Any:
            given = request.headers.get(SECRET_HEADER, "")
            if not hmac.compare_digest(given.encode(), upstream.secret.encode()):
                return connection.respond(
                    http.HTTPStatus.FORBIDDEN, "viser is reached through the dashboard\n"
                )
            return viser_http(connection, request) if viser_http is not None else None

        return original(handler, unix=True, sock=listener, process_request=process_request, **kwargs)

    with _patch_lock:
        websockets.asyncio.server.serve = serve  # type: ignore[assignment]
        try:
            # viser prints a banner with a (here meaningless) URL whatever `verbose` says: swallowed.
            with contextlib.redirect_stdout(io.StringIO()):
                server = SealedViserServer(host="127.0.0.1", port=0, verbose=False)
        except BaseException:
            listener.close()
            upstream.remove()
            raise
        finally:
            websockets.asyncio.server.serve = original  # type: ignore[assignment]
    for message in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        server._websock_server.unregister_handler(message)  # noqa: SLF001
    return server, upstream


def screen(frame: bytes | str | None) -> tuple[Any, str]:
    """(the decoded message, "") when a client frame may go to viser, else (None, why it is dropped)."""
    if not isinstance(frame, bytes):
        return None, "a text frame"
    if len(frame) > MAX_CLIENT_FRAME:
        return None, f"a {len(frame)}-byte frame"
    try:
        raw = msgspec.msgpack.decode(frame)
    except msgspec.DecodeError:
        return None, "an undecodable frame"
    name = raw.get("type") if isinstance(raw, dict) else None
    if name not in ALLOWED:
        return None, f"a {name} message" if isinstance(name, str) else "a frame without a message type"
    try:
        return _messages.Message.deserialize(frame), ""
    except Exception as e:  # noqa: BLE001 - anything viser cannot build is dropped, never forwarded
        return None, f"a malformed {name} ({type(e).__name__})"


def gui_update_problem(server: viser.ViserServer, client_id: int | None, message: Any) -> str:
    """'' when a `GuiUpdateMessage` sets the value of an enabled input of client `client_id`'s controls or
    of the shared ones, with a value of the input's kind; else why it is dropped."""
    updates = message.updates
    if not isinstance(updates, dict) or set(updates) != {"value"}:
        return f"a GUI update of {sorted(map(str, updates)) if isinstance(updates, dict) else updates!r}"
    client = server.get_clients().get(client_id) if client_id is not None else None
    tables = [server.gui._gui_input_handle_from_uuid]  # noqa: SLF001
    if client is not None:
        tables.insert(0, client.gui._gui_input_handle_from_uuid)  # noqa: SLF001
    handle = next((t[message.uuid] for t in tables if message.uuid in t), None)
    if handle is None or handle._impl.removed:  # noqa: SLF001
        return "a GUI update of an input that is not this client's"
    if handle.disabled or not handle.visible:
        return f"a GUI update of the disabled input {handle.label!r}"
    if not _same_kind(handle._impl.value, updates["value"]):  # noqa: SLF001
        return f"a GUI update of {handle.label!r} with a {type(updates['value']).__name__}"
    return ""


def _same_kind(current: Any, new: Any) -> bool:
    """Whether `new` is a value of the same kind as an input's `current` one (viser casts it after)."""
    if isinstance(current, bool) or isinstance(new, bool):
        return isinstance(current, bool) and isinstance(new, bool)
    if isinstance(current, (int, float)):
        return isinstance(new, (int, float)) and math.isfinite(new)
    if isinstance(current, str):
        return isinstance(new, str) and len(new) <= MAX_TEXT_VALUE
    if isinstance(current, tuple):
        return (
            isinstance(new, (list, tuple))
            and len(new) == len(current)
            and all(_same_kind(c, n) for c, n in zip(current, new, strict=True))
        )
    return False

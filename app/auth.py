"""Users, roles, sessions and the start-up token of the dashboard.

Roles are ordered: viewer < operator < integrator. A viewer sees everything and changes nothing; an
operator picks (approve, skip, stop, target override, recording); an integrator also tunes and edits the
vocabulary. Passwords are stored as `pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>` in the cell
file's `[[app.users]]`; `python -m app.auth hash` prints the hash of a password typed at the prompt (or
read from stdin with `--stdin`). The start-up token grants the integrator role, as a `?token=` login link
or as `Authorization: Bearer <token>`.

Thread safety: `Auth` is called from uvicorn's event loop (HTTP handlers) and from viser's thread pool
(client connect); its session table is guarded by a lock.
"""

from __future__ import annotations

import argparse
import getpass
import hashlib
import hmac
import secrets
import sys
import threading
import time
from dataclasses import dataclass
from typing import Literal

from core.config import User

Role = Literal["viewer", "operator", "integrator"]
ROLES: tuple[Role, ...] = ("viewer", "operator", "integrator")
_RANK = {r: i for i, r in enumerate(ROLES)}
ITERATIONS = 200_000
SESSION_TTL_S = 12 * 3600.0


def hash_password(password: str, iterations: int = ITERATIONS) -> str:
    """The stored form of a password: `pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>`."""
    salt = secrets.token_bytes(16)
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"pbkdf2_sha256${iterations}${salt.hex()}${digest.hex()}"


def verify_password(password: str, stored: str) -> bool:
    """True when `password` matches a stored hash; a malformed hash never matches."""
    try:
        scheme, it, salt_hex, hash_hex = stored.split("$")
        if scheme != "pbkdf2_sha256":
            return False
        digest = hashlib.pbkdf2_hmac("sha256", password.encode(), bytes.fromhex(salt_hex), int(it))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(digest.hex(), hash_hex)


def allowed(role: str, needed: Role) -> bool:
    """Whether `role` may do what needs `needed`."""
    return _RANK.get(role, -1) >= _RANK[needed]


@dataclass(frozen=True)
class Principal:
    """Who is calling: a configured user, or "token" for the start-up token."""

    name: str
    role: Role


class Auth:
    """Password check, session cookies and the start-up token (thread-safe)."""

    def __init__(self, users: list[User], token: str | None = None) -> None:
        self.users = {u.name: u for u in users}
        self.token = token or secrets.token_urlsafe(24)
        self._sessions: dict[str, tuple[Principal, float]] = {}
        self._lock = threading.Lock()

    def check_password(self, name: str, password: str) -> Principal | None:
        user = self.users.get(name)
        if user is None or not verify_password(password, user.password_hash):
            return None
        return Principal(user.name, user.role)

    def check_token(self, token: str) -> Principal | None:
        if token and hmac.compare_digest(token.encode(), self.token.encode()):
            return Principal("token", "integrator")
        return None

    def new_session(self, who: Principal) -> str:
        sid = secrets.token_urlsafe(32)
        with self._lock:
            self._sessions[sid] = (who, time.time() + SESSION_TTL_S)
        return sid

    def session(self, sid: str | None) -> Principal | None:
        if not sid:
            return None
        with self._lock:
            entry = self._sessions.get(sid)
            if entry is None:
                return None
            if entry[1] < time.time():
                del self._sessions[sid]
                return None
            return entry[0]

    def end_session(self, sid: str) -> None:
        with self._lock:
            self._sessions.pop(sid, None)

    def resolve(self, cookie: str | None, authorization: str | None) -> Principal | None:
        """The caller from a session cookie or an `Authorization: Bearer <token>` header."""
        if authorization and authorization.lower().startswith("bearer "):
            return self.check_token(authorization[7:].strip())
        return self.session(cookie)


def main(argv: list[str] | None = None) -> int:
    """`python -m app.auth hash [--stdin]`: print the stored form of a password for `[[app.users]]`."""
    parser = argparse.ArgumentParser(prog="python -m app.auth", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("hash", help="print the pbkdf2 hash of a password")
    h.add_argument("--stdin", action="store_true", help="read the password from stdin instead of a prompt")
    args = parser.parse_args(argv)
    if args.stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass("password: ")
        if getpass.getpass("again: ") != password:
            print("error: the passwords differ", file=sys.stderr)
            return 2
    if not password:
        print("error: empty password", file=sys.stderr)
        return 2
    print(hash_password(password))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Users, roles, sessions, the login throttle and the start-up token of the dashboard.

Roles are ordered: viewer < operator < integrator. A viewer sees everything and changes nothing; an
operator picks (approve, skip, stop, target override, recording); an integrator also tunes and edits the
vocabulary.

Passwords live in the cell file's `[[app.users]]` as argon2id hashes (`$argon2id$v=19$m=19456,t=2,p=1$...`,
OWASP's minimum profile: about 0.13 s per check on this 2-core machine); `python -m app.auth hash` prints
one for a password typed at the prompt (or read from stdin with `--stdin`). The former
`pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>` hashes still verify. A sign-in with an unknown user name
checks the password against a dummy hash made with the first user's scheme and cost, so both answers
take as long (the name cannot be guessed from the time).

`LoginThrottle` counts failed sign-ins in a row per user name and per client address: after
`app.login_free_attempts` failures, each further attempt must wait `app.login_backoff_s`, doubled per
failure up to `app.login_backoff_max_s` (the web layer answers 429 with Retry-After), and at most
`MAX_IN_FLIGHT` checks per address run at once. Password checks run on `Auth.hasher`, a pool of its own
(two threads), never on the event loop.

The start-up token grants the integrator role until it expires (`app.token_ttl_s` after the start): as a
`?token=` login link, once (the link is exchanged for a session cookie; a second use is refused), and as
`Authorization: Bearer <token>` for scripts.

Thread safety: `Auth` and `LoginThrottle` are called from uvicorn's event loop (HTTP handlers), the hasher
pool and viser's thread pool; their tables are guarded by locks.
"""

from __future__ import annotations

import argparse
import collections
import getpass
import hashlib
import hmac
import math
import secrets
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import argon2

from core.config import AppConfig, User
from core.errors import UserError

Role = Literal["viewer", "operator", "integrator"]
ROLES: tuple[Role, ...] = ("viewer", "operator", "integrator")
_RANK = {r: i for i, r in enumerate(ROLES)}
SESSION_TTL_S = 12 * 3600.0
MIN_TOKEN_CHARS = 16
ARGON2 = argon2.PasswordHasher(time_cost=2, memory_cost=19456, parallelism=1)
"""argon2id with OWASP's minimum profile (19 MiB, 2 passes, 1 lane)."""
PBKDF2 = "pbkdf2_sha256"


def hash_password(password: str, iterations: int | None = None) -> str:
    """The stored form of a password: argon2id. `iterations` writes the former
    `pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>` form instead (cheap hashes for tests)."""
    if iterations is None:
        return ARGON2.hash(password)
    salt = secrets.token_bytes(16)
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"{PBKDF2}${iterations}${salt.hex()}${digest.hex()}"


def hash_problem(stored: str) -> str:
    """Why `stored` is not a hash this module can check ('' when it is one)."""
    if stored.startswith("$argon2"):
        try:
            argon2.extract_parameters(stored)
        except argon2.exceptions.InvalidHashError:
            return "is not a valid argon2 hash"
        return ""
    parts = stored.split("$")
    if len(parts) != 4 or parts[0] != PBKDF2:
        return (
            "must be an argon2id hash (python -m app.auth hash) or pbkdf2_sha256$<iterations>$<salt>$<hash>"
        )
    try:
        if not 1 <= int(parts[1]) <= 10_000_000:
            return "has a pbkdf2 iteration count outside [1, 10000000]"
        bytes.fromhex(parts[2]), bytes.fromhex(parts[3])
    except ValueError:
        return "has a pbkdf2 part that is not a number or hex digits"
    return ""


def verify_password(password: str, stored: str) -> bool:
    """True when `password` matches a stored hash (argon2 or pbkdf2); a malformed hash never matches."""
    if stored.startswith("$argon2"):
        try:
            return ARGON2.verify(stored, password)
        except (argon2.exceptions.VerificationError, argon2.exceptions.InvalidHashError):
            return False
    try:
        scheme, it, salt_hex, hash_hex = stored.split("$")
        if scheme != PBKDF2:
            return False
        digest = hashlib.pbkdf2_hmac("sha256", password.encode(), bytes.fromhex(salt_hex), int(it))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(digest.hex(), hash_hex)


def dummy_hash_like(stored: str | None) -> str:
    """A hash of a random password with the same scheme and cost as `stored` (argon2id's when None):
    what an unknown user's password is checked against."""
    secret = secrets.token_urlsafe(16)
    if stored is not None and stored.startswith(PBKDF2 + "$"):
        return hash_password(secret, iterations=int(stored.split("$")[1]))
    if stored is not None and stored.startswith("$argon2"):
        return argon2.PasswordHasher.from_parameters(argon2.extract_parameters(stored)).hash(secret)
    return hash_password(secret)


def allowed(role: str, needed: Role) -> bool:
    """Whether `role` may do what needs `needed`."""
    return _RANK.get(role, -1) >= _RANK[needed]


@dataclass(frozen=True)
class Principal:
    """Who is calling: a configured user, or "token" for the start-up token."""

    name: str
    role: Role


MAX_IN_FLIGHT = 2
"""Password checks from one client address that may run at once; more are refused at once (429)."""
MAX_KEYS = 10_000
"""The throttle forgets its oldest entries beyond this many user names and addresses."""


class LoginThrottle:
    """Failed sign-ins in a row per user name and per client address, with exponential backoff (see the
    module docstring). `begin` before a password check, `end` after it. Thread-safe; `clock` is
    `time.monotonic` (tests pass their own)."""

    def __init__(
        self, free: int, base_s: float, cap_s: float, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.free, self.base_s, self.cap_s, self.clock = free, base_s, cap_s, clock
        self._fails: collections.OrderedDict[str, tuple[int, float]] = collections.OrderedDict()
        """"user:<name>" or "addr:<address>" -> (failures in a row, time of the last one)."""
        self._in_flight: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()

    def _wait(self, key: str, now: float) -> float:
        n, last = self._fails.get(key, (0, 0.0))
        if n < self.free:
            return 0.0
        return max(0.0, last + min(self.cap_s, self.base_s * 2 ** (n - self.free)) - now)

    def begin(self, user: str, address: str) -> float:
        """0 when a password check may run now (it is then counted in flight until `end`), else the
        seconds to wait before the next attempt."""
        now = self.clock()
        with self._lock:
            wait = max(self._wait("user:" + user, now), self._wait("addr:" + address, now))
            if wait > 0:
                return wait
            if self._in_flight[address] >= MAX_IN_FLIGHT:
                return 1.0
            self._in_flight[address] += 1
            return 0.0

    def end(self, user: str, address: str, ok: bool) -> None:
        """After the check that `begin` allowed: a success clears both counts, a failure adds one."""
        now = self.clock()
        with self._lock:
            self._in_flight[address] -= 1
            if self._in_flight[address] <= 0:
                del self._in_flight[address]
            for key in ("user:" + user, "addr:" + address):
                if ok:
                    self._fails.pop(key, None)
                    continue
                self._fails[key] = (self._fails.get(key, (0, 0.0))[0] + 1, now)
                self._fails.move_to_end(key)
            while len(self._fails) > MAX_KEYS:
                self._fails.popitem(last=False)


class Auth:
    """Password check, session cookies, the login throttle and the start-up token (thread-safe)."""

    def __init__(
        self,
        app_cfg: AppConfig,
        token: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Raises UserError as `check` does."""
        self.check(app_cfg, token)
        self.users: dict[str, User] = {u.name: u for u in app_cfg.users}
        self.token = token or secrets.token_urlsafe(24)
        self.clock = clock
        self.token_expires = clock() + app_cfg.token_ttl_s
        self._link_used = False
        self._dummy = dummy_hash_like(app_cfg.users[0].password_hash if app_cfg.users else None)
        self.throttle = LoginThrottle(
            app_cfg.login_free_attempts, app_cfg.login_backoff_s, app_cfg.login_backoff_max_s, clock
        )
        self.hasher = ThreadPoolExecutor(max_workers=2, thread_name_prefix="password")
        """Where password checks run (HTTP handlers hand them over: the event loop never hashes)."""
        self._sessions: dict[str, tuple[Principal, float]] = {}
        self._lock = threading.Lock()

    @staticmethod
    def check(app_cfg: AppConfig, token: str | None) -> None:
        """Refuse (UserError) a user whose password hash cannot be checked and a token that is too short
        (`seg2grasp serve` calls it before building the cell, to fail fast)."""
        for i, u in enumerate(app_cfg.users):
            if problem := hash_problem(u.password_hash):
                raise UserError(f"app.users[{i}].password_hash {problem}")
        if token is not None and len(token) < MIN_TOKEN_CHARS:
            raise UserError(f"the start-up token must have at least {MIN_TOKEN_CHARS} characters")

    def close(self) -> None:
        self.hasher.shutdown(wait=False, cancel_futures=True)

    def check_password(self, name: str, password: str) -> Principal | None:
        """The user when the password matches (blocking, ~0.1 s: call it on `hasher`). An unknown name
        costs the same time as a known one."""
        user = self.users.get(name)
        if user is None:
            verify_password(password, self._dummy)
            return None
        if not verify_password(password, user.password_hash):
            return None
        return Principal(user.name, user.role)

    def _token_matches(self, token: str) -> bool:
        return (
            bool(token)
            and hmac.compare_digest(token.encode(), self.token.encode())
            and self.clock() < self.token_expires
        )

    def check_token(self, token: str) -> Principal | None:
        """The integrator for the start-up token as `Authorization: Bearer` (until it expires)."""
        return Principal("token", "integrator") if self._token_matches(token) else None

    def redeem_link(self, token: str) -> tuple[Principal | None, str]:
        """The start-up token in a login link: the integrator the first time, then never again.
        Returns (who, "") or (None, why: "invalid", "expired" or "used")."""
        with self._lock:
            if not self._token_matches(token):
                expired = hmac.compare_digest(token.encode(), self.token.encode())
                return None, "expired" if expired else "invalid"
            if self._link_used:
                return None, "used"
            self._link_used = True
        return Principal("token", "integrator"), ""

    def new_session(self, who: Principal) -> str:
        sid = secrets.token_urlsafe(32)
        with self._lock:
            now = self.clock()
            for old in [s for s, (_, exp) in self._sessions.items() if exp < now]:
                del self._sessions[old]
            self._sessions[sid] = (who, now + SESSION_TTL_S)
        return sid

    def session(self, sid: str | None) -> Principal | None:
        if not sid:
            return None
        with self._lock:
            entry = self._sessions.get(sid)
            if entry is None:
                return None
            if entry[1] < self.clock():
                del self._sessions[sid]
                return None
            return entry[0]

    def end_session(self, sid: str) -> bool:
        """Forget a session; whether it existed."""
        with self._lock:
            return self._sessions.pop(sid, None) is not None

    def resolve(self, cookie: str | None, authorization: str | None) -> Principal | None:
        """The caller from a session cookie or an `Authorization: Bearer <token>` header."""
        if authorization and authorization.lower().startswith("bearer "):
            return self.check_token(authorization[7:].strip())
        return self.session(cookie)


def retry_after(wait_s: float) -> str:
    """A Retry-After header value: whole seconds, at least 1."""
    return str(max(1, math.ceil(wait_s)))


def main(argv: list[str] | None = None) -> int:
    """`python -m app.auth hash [--stdin]`: print the stored form of a password for `[[app.users]]`."""
    parser = argparse.ArgumentParser(prog="python -m app.auth", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("hash", help="print the argon2id hash of a password")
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

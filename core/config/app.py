"""Configuration of the operator application (`app/`): the dashboard's address, users and recordings.

Part of the typed cell configuration (`core.config`); every field's docstring is its documentation in
`cell.toml`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class User:
    """A dashboard user."""

    name: str
    role: Literal["viewer", "operator", "integrator"]
    password_hash: str
    """argon2id ("$argon2id$v=19$m=...", what `python -m app.auth hash` prints) or the former
    "pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>" (still accepted)."""


@dataclass
class AppConfig:
    """The operator dashboard."""

    host: str = "127.0.0.1"
    """Address the dashboard binds (beyond loopback, use TLS: `seg2grasp serve --tls-cert --tls-key`)."""
    port: int = 8080
    """Public port (FastAPI), the only one: viser listens on a Unix socket that only the dashboard opens."""
    users: list[User] = field(default_factory=list)
    """Dashboard users with roles; the start-up token always grants the integrator role."""
    recordings_dir: str = "recordings"
    """Where recordings are written, relative to the current directory."""
    cloud_voxel_m: float = 0.004
    """Voxel size of the point cloud sent to the browser, metres."""
    twin_full_meshes: bool = False
    """The UR5e twin from the URDF's visual meshes (125k triangles, the vendor's look) instead of its
    collision meshes (7.5k, the same shape in one colour). Browsers without a GPU (software WebGL) spend
    their main thread drawing the full ones, which delays every click (the web Stop's included)."""
    allowed_hosts: list[str] = field(default_factory=list)
    """Host names browsers may use for the dashboard besides localhost, this machine's name and IP
    addresses; a request naming another host is refused (403), which defeats DNS rebinding."""
    token_ttl_s: float = 43200.0
    """The start-up token (its login link, single use, and `Authorization: Bearer`) expires this many
    seconds after the start."""
    login_free_attempts: int = 5
    """Login throttle: failed sign-ins allowed in a row for one user name, and for one client address,
    before each further attempt must wait (429 with Retry-After)."""
    login_backoff_s: float = 1.0
    """Login throttle: the first wait, doubled after every further failure."""
    login_backoff_max_s: float = 300.0
    """Login throttle: the longest wait."""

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
    """"pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>"."""


@dataclass
class AppConfig:
    """The operator dashboard."""

    host: str = "127.0.0.1"
    """Address the dashboard binds."""
    port: int = 8080
    """Public port (FastAPI); viser listens on a loopback port of its own."""
    users: list[User] = field(default_factory=list)
    """Dashboard users with roles; the start-up token always grants the integrator role."""
    recordings_dir: str = "recordings"
    """Where recordings are written, relative to the current directory."""
    cloud_voxel_m: float = 0.004
    """Voxel size of the point cloud sent to the browser, metres."""

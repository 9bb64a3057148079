"""Reading a person's input files with one clear line for every way they can be wrong.

`read_bytes` and `read_text` refuse a missing file, a directory, an unreadable file and a file larger than
the caller's limit (before reading it), and `read_text` bytes that are not UTF-8, each with a `UserError`
subclass chosen by the caller (`ConfigError` for a cell file, `FrameError` for a frame's files).

Thread: any.
"""

from __future__ import annotations

from pathlib import Path

from core.errors import UserError


def read_bytes(
    path: str | Path,
    max_bytes: int,
    error: type[UserError] = UserError,
    what: str = "file",
    prefix: int | None = None,
) -> bytes:
    """The file's bytes (only the first `prefix` of them when given). Raises `error` naming the file when
    it is missing ("<what> not found: <path>"), a directory, unreadable or larger than `max_bytes`
    (checked before reading)."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if p.is_dir():
            raise error(f"{p}: is a directory, not a file")
        if size > max_bytes:
            raise error(f"{p}: {size} bytes is larger than the {max_bytes} bytes such a file may have")
        with open(p, "rb") as fh:
            return fh.read(-1 if prefix is None else prefix)
    except FileNotFoundError:
        raise error(f"{what} not found: {p}") from None
    except PermissionError:
        raise error(f"{p}: cannot be read (permission denied)") from None
    except OSError as e:
        raise error(f"{p}: cannot be read: {e.strerror or e}") from None


def read_text(
    path: str | Path, max_bytes: int, error: type[UserError] = UserError, what: str = "file"
) -> str:
    """The file as UTF-8 text; as `read_bytes`, and refuses bytes that are not UTF-8."""
    raw = read_bytes(path, max_bytes, error, what)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None

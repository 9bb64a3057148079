"""Errors that carry one clear line for a person: the command line prints them without a traceback."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from a person (a file, a flag, a configuration value): its message is the whole report."""


class FrameError(UserError):
    """A frame directory that cannot be loaded: missing file, mismatched sizes, bad depth or intrinsics."""


class ConfigError(UserError):
    """A cell configuration file with an unknown key, a wrong type or a value out of range."""


def one_line(e: BaseException, limit: int = 240) -> str:
    """An exception's message as one line of at most `limit` characters, for a UserError's message."""
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
